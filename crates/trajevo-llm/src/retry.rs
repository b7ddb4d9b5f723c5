use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use crate::{Fault, LlmError};

/// Exponential backoff with jitter: retry `n` (0-based) waits `base · 2ⁿ`, capped at `max_delay`, scaled
/// by a jitter factor in [0.5, 1), and never less than the server's `Retry-After`.
#[derive(Debug, Clone)]
pub struct RetryPolicy {
    pub max_retries: u32,
    pub base: Duration,
    pub max_delay: Duration,
}

/// Longest `Retry-After` honoured; beyond it the server is treated as down.
const MAX_RETRY_AFTER: Duration = Duration::from_secs(600);

impl RetryPolicy {
    pub fn new(max_retries: u32) -> RetryPolicy {
        RetryPolicy { max_retries, base: Duration::from_secs(1), max_delay: Duration::from_secs(60) }
    }

    /// `unit` is a uniform draw in [0, 1).
    pub fn delay(&self, retry: u32, retry_after: Option<Duration>, unit: f64) -> Duration {
        let exp = self.base.saturating_mul(1u32.checked_shl(retry.min(20)).unwrap_or(u32::MAX)).min(self.max_delay);
        let jittered = exp.mul_f64(0.5 + 0.5 * unit.clamp(0.0, 1.0));
        jittered.max(retry_after.unwrap_or(Duration::ZERO).min(MAX_RETRY_AFTER))
    }
}

/// One failed attempt.
#[derive(Debug, Clone)]
pub(crate) enum AttemptError {
    Transient { fault: Fault, retry_after: Option<Duration>, message: String },
    Fatal(LlmError),
}

/// A retried call's outcome: the value or the error, with the transient faults met on the way.
pub(crate) type Retried<T> = Result<(T, Vec<Fault>), (LlmError, Vec<Fault>)>;

/// Runs `attempt(n)` until it succeeds, fails fatally, or the retries are used up; sleeps between
/// attempts per `policy` (tokio time, so tests can pause the clock). Returns the value and the faults met.
pub(crate) async fn with_retries<T, F, Fut>(policy: &RetryPolicy, mut attempt: F) -> Retried<T>
where
    F: FnMut(u32) -> Fut,
    Fut: Future<Output = Result<T, AttemptError>>,
{
    let mut faults = Vec::new();
    for n in 0..=policy.max_retries {
        match attempt(n).await {
            Ok(value) => return Ok((value, faults)),
            Err(AttemptError::Fatal(err)) => return Err((err, faults)),
            Err(AttemptError::Transient { fault, retry_after, message }) => {
                faults.push(fault);
                if n == policy.max_retries {
                    let err = LlmError::Exhausted { attempts: n + 1, last: message, faults: faults.clone() };
                    return Err((err, faults));
                }
                tokio::time::sleep(policy.delay(n, retry_after, jitter())).await;
            }
        }
    }
    unreachable!("the loop returns on its last iteration")
}

/// A uniform draw in [0, 1) from a process-wide SplitMix64 sequence: jitter needs spread, not secrecy.
fn jitter() -> f64 {
    static STATE: AtomicU64 = AtomicU64::new(0x9E37_79B9_7F4A_7C15);
    let mut z = STATE.fetch_add(0x9E37_79B9_7F4A_7C15, Ordering::Relaxed);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// Parses `Retry-After`: delta-seconds (HTTP dates are rare for APIs and treated as absent).
pub(crate) fn parse_retry_after(value: &str) -> Option<Duration> {
    value.trim().parse::<f64>().ok().filter(|s| s.is_finite() && *s >= 0.0).map(Duration::from_secs_f64)
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::sync::atomic::AtomicU32;

    use super::*;

    #[test]
    fn delays_grow_exponentially_with_bounded_jitter() {
        let p = RetryPolicy::new(6);
        assert_eq!(p.delay(0, None, 0.0), Duration::from_millis(500));
        assert_eq!(p.delay(3, None, 0.0), Duration::from_secs(4));
        assert!(p.delay(3, None, 0.999) < Duration::from_secs(8));
        // Capped at max_delay (60 s) before jitter.
        assert_eq!(p.delay(10, None, 0.0), Duration::from_secs(30));
        // Retry-After wins when longer, and is bounded.
        assert_eq!(p.delay(0, Some(Duration::from_secs(7)), 0.5), Duration::from_secs(7));
        assert_eq!(p.delay(0, Some(Duration::from_secs(99999)), 0.5), MAX_RETRY_AFTER);
    }

    #[test]
    fn retry_after_parses_seconds() {
        assert_eq!(parse_retry_after(" 3 "), Some(Duration::from_secs(3)));
        assert_eq!(parse_retry_after("0.5"), Some(Duration::from_millis(500)));
        assert_eq!(parse_retry_after("Wed, 21 Oct 2015 07:28:00 GMT"), None);
        assert_eq!(parse_retry_after("-1"), None);
    }

    fn transient(retry_after: Option<Duration>) -> AttemptError {
        AttemptError::Transient { fault: Fault::RateLimited, retry_after, message: "429".into() }
    }

    #[tokio::test(start_paused = true)]
    async fn waits_follow_the_policy_and_retry_after() {
        let policy = RetryPolicy::new(5);
        let calls = Arc::new(AtomicU32::new(0));
        let start = tokio::time::Instant::now();
        let c = calls.clone();
        let result = with_retries(&policy, |n| {
            let c = c.clone();
            async move {
                c.fetch_add(1, Ordering::SeqCst);
                match n {
                    0 => Err(transient(Some(Duration::from_secs(10)))),
                    1 | 2 => Err(transient(None)),
                    _ => Ok("done"),
                }
            }
        })
        .await;
        let (value, faults) = result.unwrap();
        assert_eq!((value, faults.len(), calls.load(Ordering::SeqCst)), ("done", 3, 4));
        // 10 s (Retry-After) + [1, 2) s + [2, 4) s of virtual time.
        let waited = start.elapsed();
        assert!(waited >= Duration::from_secs(13) && waited < Duration::from_secs(16), "{waited:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn gives_up_after_max_retries_and_stops_at_fatal_errors() {
        let policy = RetryPolicy::new(2);
        let err = with_retries(&policy, |_| async { Err::<(), _>(transient(None)) }).await.unwrap_err();
        assert!(matches!(err.0, LlmError::Exhausted { attempts: 3, .. }), "{:?}", err.0);
        assert_eq!(err.1.len(), 3);
        let start = tokio::time::Instant::now();
        let fatal = LlmError::Permanent { status: 401, message: "bad key".into(), hint: String::new() };
        let err = with_retries(&policy, |_| {
            let fatal = fatal.clone();
            async move { Err::<(), _>(AttemptError::Fatal(fatal)) }
        })
        .await
        .unwrap_err();
        assert!(matches!(err.0, LlmError::Permanent { status: 401, .. }));
        assert_eq!(start.elapsed(), Duration::ZERO);
    }
}
