use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use crate::error::sentences;
use crate::{Fault, LlmError};

/// Exponential backoff with jitter: retry `n` (0-based) waits `base · 2ⁿ`, capped at `max_delay`, scaled
/// by a jitter factor in [0.5, 1), and never less than the server's `Retry-After`.
#[derive(Debug, Clone)]
pub struct RetryPolicy {
    pub max_retries: u32,
    pub base: Duration,
    pub max_delay: Duration,
}

impl RetryPolicy {
    pub fn new(max_retries: u32) -> RetryPolicy {
        RetryPolicy { max_retries, base: Duration::from_secs(1), max_delay: Duration::from_secs(60) }
    }

    /// `unit` is a uniform draw in [0, 1). A `Retry-After` past the ceiling never gets here: the call
    /// fails first.
    pub fn delay(&self, retry: u32, retry_after: Option<Duration>, unit: f64) -> Duration {
        let exp = self.base.saturating_mul(1u32.checked_shl(retry.min(20)).unwrap_or(u32::MAX)).min(self.max_delay);
        let jittered = exp.mul_f64(0.5 + 0.5 * unit.clamp(0.0, 1.0));
        jittered.max(retry_after.unwrap_or(Duration::ZERO))
    }
}

/// Tokens a response reported (`usage`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct Usage {
    pub(crate) prompt: u64,
    pub(crate) completion: u64,
}

impl Usage {
    pub(crate) fn add(self, other: Usage) -> Usage {
        Usage { prompt: self.prompt + other.prompt, completion: self.completion + other.completion }
    }
}

/// Token counts as an answer reported them; a count it left out is `None` (never a 0 that nobody
/// said): the settlement estimates it and marks the call's tokens estimated.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct Reported {
    pub(crate) prompt: Option<u64>,
    pub(crate) completion: Option<u64>,
}

impl Reported {
    #[cfg(test)]
    pub(crate) fn both(prompt: u64, completion: u64) -> Reported {
        Reported { prompt: Some(prompt), completion: Some(completion) }
    }

    /// Whether it says anything: a count above zero.
    pub(crate) fn says_something(self) -> bool {
        self.prompt.unwrap_or(0) + self.completion.unwrap_or(0) > 0
    }

    /// What a faulty response (no answer to estimate from) was billed: its counts, a missing one as 0.
    pub(crate) fn billed(self) -> Usage {
        Usage { prompt: self.prompt.unwrap_or(0), completion: self.completion.unwrap_or(0) }
    }
}

/// One failed attempt.
#[derive(Debug, Clone)]
pub(crate) enum AttemptError {
    /// Worth retrying. `usage`: what the response was billed, when it said (an empty answer with
    /// `usage` still costs).
    Transient {
        fault: Fault,
        retry_after: Option<Duration>,
        message: String,
        usage: Option<Usage>,
    },
    Fatal(LlmError),
}

impl AttemptError {
    pub(crate) fn transient(fault: Fault, message: String) -> AttemptError {
        AttemptError::Transient { fault, retry_after: None, message, usage: None }
    }
}

/// Why a retried call ended without a value.
#[derive(Debug, Clone)]
pub(crate) enum Stop {
    /// Every attempt met a transient fault; the last one's message.
    Exhausted(String),
    Fatal(LlmError),
}

/// A retried call: its value or why it stopped, the transient faults met, the requests sent and the
/// usage that faulty responses reported.
#[derive(Debug)]
pub(crate) struct Tried<T> {
    pub(crate) result: Result<T, Stop>,
    pub(crate) faults: Vec<Fault>,
    pub(crate) attempts: u32,
    pub(crate) billed: Usage,
}

/// Runs `attempt(n)` until it succeeds, fails fatally, or the retries are used up; sleeps between
/// attempts per `policy` (tokio time, so tests can pause the clock). A server asking to wait longer
/// than `max_wait` ends the call at once: it is saying "not now", and waiting silently for hours
/// would look like a hang.
pub(crate) async fn with_retries<T, F, Fut>(policy: &RetryPolicy, max_wait: Duration, mut attempt: F) -> Tried<T>
where
    F: FnMut(u32) -> Fut,
    Fut: Future<Output = Result<T, AttemptError>>,
{
    let mut tried = Tried {
        result: Err(Stop::Exhausted(String::new())),
        faults: Vec::new(),
        attempts: 0,
        billed: Usage::default(),
    };
    for n in 0..=policy.max_retries {
        tried.attempts = n + 1;
        match attempt(n).await {
            Ok(value) => {
                tried.result = Ok(value);
                return tried;
            }
            Err(AttemptError::Fatal(err)) => {
                tried.result = Err(Stop::Fatal(err));
                return tried;
            }
            Err(AttemptError::Transient { fault, retry_after, message, usage }) => {
                tried.faults.push(fault);
                tried.billed = tried.billed.add(usage.unwrap_or_default());
                if let Some(wait) = retry_after.filter(|w| *w > max_wait) {
                    tried.result = Err(Stop::Fatal(LlmError::Unavailable {
                        message: format!(
                            "{message}; the provider asks to wait {} before the next request, longer than llm.max_retry_after_s ({} s)",
                            human(wait),
                            max_wait.as_secs_f64()
                        ),
                        hint: sentences(&[
                            "Its rate limit or quota is probably used up for now: resume the run later, or raise \
                             llm.max_retry_after_s to wait that long",
                        ]),
                    }));
                    return tried;
                }
                if n == policy.max_retries {
                    tried.result = Err(Stop::Exhausted(message));
                    return tried;
                }
                tokio::time::sleep(policy.delay(n, retry_after, jitter())).await;
            }
        }
    }
    unreachable!("the loop returns on its last iteration")
}

/// "86400 s (24 h)": a wait as asked, and in a unit a reader takes in at once.
fn human(wait: Duration) -> String {
    let s = wait.as_secs_f64();
    if s >= 3600.0 {
        format!("{s:.0} s ({:.1} h)", s / 3600.0)
    } else if s >= 120.0 {
        format!("{s:.0} s ({:.0} min)", s / 60.0)
    } else {
        format!("{s:.1} s")
    }
}

/// A uniform draw in [0, 1) from a process-wide SplitMix64 sequence (its state an atomic counter, so
/// that concurrent calls draw without a lock): jitter needs spread, not secrecy.
fn jitter() -> f64 {
    use trajevo_types::rng::{GOLDEN_GAMMA, mix, unit};
    static STATE: AtomicU64 = AtomicU64::new(GOLDEN_GAMMA);
    unit(mix(STATE.fetch_add(GOLDEN_GAMMA, Ordering::Relaxed)))
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::sync::atomic::AtomicU32;

    use super::*;

    const CEILING: Duration = Duration::from_secs(120);

    #[test]
    fn delays_grow_exponentially_with_bounded_jitter() {
        let p = RetryPolicy::new(6);
        assert_eq!(p.delay(0, None, 0.0), Duration::from_millis(500));
        assert_eq!(p.delay(3, None, 0.0), Duration::from_secs(4));
        assert!(p.delay(3, None, 0.999) < Duration::from_secs(8));
        // Capped at max_delay (60 s) before jitter.
        assert_eq!(p.delay(10, None, 0.0), Duration::from_secs(30));
        // Retry-After wins when longer.
        assert_eq!(p.delay(0, Some(Duration::from_secs(7)), 0.5), Duration::from_secs(7));
    }

    fn transient(retry_after: Option<Duration>) -> AttemptError {
        AttemptError::Transient { fault: Fault::RateLimited, retry_after, message: "429".into(), usage: None }
    }

    #[tokio::test(start_paused = true)]
    async fn waits_follow_the_policy_and_retry_after() {
        let policy = RetryPolicy::new(5);
        let calls = Arc::new(AtomicU32::new(0));
        let start = tokio::time::Instant::now();
        let c = calls.clone();
        let tried = with_retries(&policy, CEILING, |n| {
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
        assert_eq!((tried.result.unwrap(), tried.faults.len(), tried.attempts), ("done", 3, 4));
        assert_eq!(calls.load(Ordering::SeqCst), 4);
        // 10 s (Retry-After) + [1, 2) s + [2, 4) s of virtual time.
        let waited = start.elapsed();
        assert!(waited >= Duration::from_secs(13) && waited < Duration::from_secs(16), "{waited:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn gives_up_after_max_retries_and_stops_at_fatal_errors() {
        let policy = RetryPolicy::new(2);
        let tried = with_retries(&policy, CEILING, |_| async { Err::<(), _>(transient(None)) }).await;
        assert!(matches!(tried.result, Err(Stop::Exhausted(_))));
        assert_eq!((tried.faults.len(), tried.attempts), (3, 3));
        let start = tokio::time::Instant::now();
        let fatal = LlmError::Permanent { status: 401, message: "bad key".into(), hint: String::new() };
        let tried = with_retries(&policy, CEILING, |_| {
            let fatal = fatal.clone();
            async move { Err::<(), _>(AttemptError::Fatal(fatal)) }
        })
        .await;
        assert!(matches!(tried.result, Err(Stop::Fatal(LlmError::Permanent { status: 401, .. }))));
        assert_eq!(start.elapsed(), Duration::ZERO);
    }

    #[tokio::test(start_paused = true)]
    async fn a_wait_past_the_ceiling_ends_the_call_at_once() {
        let start = tokio::time::Instant::now();
        let tried = with_retries(&RetryPolicy::new(6), CEILING, |_| async {
            Err::<(), _>(transient(Some(Duration::from_secs(86400))))
        })
        .await;
        let Err(Stop::Fatal(err)) = tried.result else { panic!("{:?}", tried.result) };
        assert!(
            err.to_string().contains("86400 s (24.0 h)") && err.to_string().contains("llm.max_retry_after_s"),
            "{err}"
        );
        assert_eq!((tried.attempts, start.elapsed()), (1, Duration::ZERO));
    }

    #[tokio::test(start_paused = true)]
    async fn usage_of_faulty_responses_is_kept() {
        let tried = with_retries(&RetryPolicy::new(1), CEILING, |_| async {
            Err::<(), _>(AttemptError::Transient {
                fault: Fault::EmptyChoices,
                retry_after: None,
                message: "empty".into(),
                usage: Some(Usage { prompt: 10, completion: 2 }),
            })
        })
        .await;
        assert_eq!(tried.billed, Usage { prompt: 20, completion: 4 });
    }
}
