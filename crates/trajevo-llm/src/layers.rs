//! The layers every provider's call goes through, in one place: the concurrency permit, the halt
//! after a permanent error, the cost cap, the retries, the settlement (tokens measured or estimated,
//! cost booked, the key scrubbed from whatever leaves) and the count of calls failing in a row.
//! A provider only has to make one attempt and classify its reply ([`Reply::classify`]).

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::{Semaphore, watch};

use crate::http::Scrubber;
use crate::retry::{AttemptError, Reported, Stop, Usage, with_retries};
use crate::{ChatRequest, ChatResponse, ClientOptions, CostMeter, Fault, LlmError, Outcome, RetryPolicy, Spent};

/// What one attempt got back: an answer the provider billed, already classified.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Reply {
    pub(crate) content: String,
    pub(crate) refusal: Option<String>,
    pub(crate) finish_reason: Option<String>,
    pub(crate) outcome: Outcome,
    pub(crate) usage: Option<Reported>,
    /// Characters the model wrote besides its answer (reasoning, thinking blocks): billed as
    /// completion tokens, so counted when they must be estimated.
    pub(crate) hidden_chars: usize,
}

/// What a provider's module makes of an answer before it is classified.
#[derive(Debug, Clone, Default)]
pub(crate) struct Parsed {
    pub(crate) content: String,
    pub(crate) refusal: Option<String>,
    pub(crate) finish_reason: Option<String>,
    /// The provider's finish reason says the output limit cut the answer.
    pub(crate) truncated: bool,
    /// The provider's finish reason says a content filter (or the model) declined.
    pub(crate) filtered: bool,
    pub(crate) usage: Option<Reported>,
    pub(crate) hidden_chars: usize,
    /// Names of the tools the model called instead of (or besides) answering.
    pub(crate) tool_calls: Vec<String>,
}

impl Reply {
    /// The one classification of an answer: a refusal (a refusal field or a content filter), a
    /// truncated answer, an answer, tool calls without text (permanent: no tools are sent, so the
    /// endpoint adds them and will again), or (no text at all) an empty answer, which is a transient
    /// fault.
    pub(crate) fn classify(p: Parsed) -> Result<Reply, AttemptError> {
        let refusal = p.refusal.filter(|r| !r.trim().is_empty());
        let outcome = if refusal.is_some() || p.filtered {
            Outcome::Refusal
        } else if p.truncated {
            Outcome::Truncated
        } else if p.content.trim().is_empty() && !p.tool_calls.is_empty() {
            return Err(AttemptError::Fatal(LlmError::Permanent {
                status: 200,
                message: format!(
                    "the model answered with tool calls only ({}; finish reason {}), no text",
                    p.tool_calls.join(", "),
                    p.finish_reason.as_deref().map(|r| format!("{r:?}")).unwrap_or_else(|| "none".into())
                ),
                hint: "trajevo-rs asks for text and sends no tools, so the endpoint (or a proxy in front of it) adds \
                       them and will again: use an endpoint or model without tools"
                    .into(),
            }));
        } else if p.content.trim().is_empty() {
            return Err(AttemptError::Transient {
                fault: Fault::EmptyChoices,
                retry_after: None,
                message: format!(
                    "the answer has no text (finish reason {})",
                    p.finish_reason.as_deref().map(|r| format!("{r:?}")).unwrap_or_else(|| "none".into())
                ),
                usage: p.usage.map(Reported::billed),
            });
        } else {
            Outcome::Answer
        };
        let refusal = match outcome {
            Outcome::Refusal => Some(refusal.unwrap_or_else(|| {
                let why = p.finish_reason.as_deref().unwrap_or("content_filter");
                format!("(no text: the provider stopped the answer, finish reason {why:?})")
            })),
            _ => None,
        };
        Ok(Reply {
            content: p.content,
            refusal,
            finish_reason: p.finish_reason,
            outcome,
            usage: p.usage,
            hidden_chars: p.hidden_chars,
        })
    }
}

/// The shared state of one provider's calls (one per client, shared by its clones).
#[derive(Debug)]
pub(crate) struct Layers {
    policy: RetryPolicy,
    permits: Semaphore,
    meter: Arc<CostMeter>,
    scrub: Scrubber,
    max_wait: Duration,
    max_failed_in_row: u32,
    failed_in_row: AtomicU32,
    /// The error that stopped this client (a permanent error, calls failing in a row): calls waiting
    /// for a permit, or in flight, end with it at once instead of going out.
    halt: watch::Sender<Option<LlmError>>,
}

impl Layers {
    pub(crate) fn new(options: &ClientOptions, meter: Arc<CostMeter>, scrub: Scrubber) -> Layers {
        Layers {
            policy: RetryPolicy::new(options.max_retries),
            permits: Semaphore::new(options.max_concurrency.max(1)),
            meter,
            scrub,
            max_wait: Duration::from_secs_f64(options.max_retry_after_s),
            max_failed_in_row: options.max_failed_calls_in_row.max(1),
            failed_in_row: AtomicU32::new(0),
            halt: watch::Sender::new(None),
        }
    }

    pub(crate) fn meter(&self) -> &Arc<CostMeter> {
        &self.meter
    }

    /// The layers of a client being built (not yet cloned), to change its policy or its key.
    pub(crate) fn unshared(layers: &mut Arc<Layers>) -> &mut Layers {
        Arc::get_mut(layers).expect("a client is configured (with_policy, with_api_key) before it is cloned")
    }

    pub(crate) fn set_policy(&mut self, policy: RetryPolicy) {
        self.policy = policy;
    }

    pub(crate) fn set_scrubber(&mut self, scrub: Scrubber) {
        self.scrub = scrub;
    }

    fn halted(&self) -> Option<LlmError> {
        self.halt.borrow().clone()
    }

    /// Keeps the first error that stops the client.
    fn stop(&self, err: &LlmError) {
        self.halt.send_if_modified(|h| {
            if h.is_none() {
                *h = Some(err.clone());
                true
            } else {
                false
            }
        });
    }

    /// One call: a permit, the cost cap, `attempt(n)` with retries, then settlement. A call cut short
    /// by the halt is neither booked nor journaled (a resumed run makes it).
    pub(crate) async fn call<F, Fut>(&self, request: &ChatRequest, attempt: F) -> Result<ChatResponse, LlmError>
    where
        F: FnMut(u32) -> Fut,
        Fut: Future<Output = Result<Reply, AttemptError>>,
    {
        let mut halt = self.halt.subscribe();
        let halted = async move {
            let err = halt.wait_for(Option::is_some).await.map(|e| e.clone());
            match err {
                Ok(err) => err.expect("waited for it"),
                // The sender lives as long as `self`.
                Err(_) => std::future::pending().await,
            }
        };
        tokio::pin!(halted);
        if let Some(err) = self.halted() {
            return Err(err);
        }
        let _permit = tokio::select! {
            permit = self.permits.acquire() => permit.expect("semaphore never closed"),
            err = &mut halted => return Err(err),
        };
        if let Some(err) = self.halted() {
            return Err(err);
        }
        self.meter.admit()?;
        let started = Instant::now();
        let tried = tokio::select! {
            biased;
            tried = with_retries(&self.policy, self.max_wait, attempt) => tried,
            err = &mut halted => return Err(err),
        };
        let latency_s = started.elapsed().as_secs_f64();
        let retries = u64::from(tried.attempts.saturating_sub(1));
        match tried.result {
            Ok(reply) => {
                self.failed_in_row.store(0, Ordering::Relaxed);
                // A count the provider did not report (no usage, all zeros for a non-empty answer,
                // or one field missing) is estimated, so that the cost report and the cap still
                // hold; the call's tokens are then marked estimated.
                let reported = reply.usage.filter(|u| u.says_something()).unwrap_or_default();
                let usage = Usage {
                    prompt: reported.prompt.unwrap_or_else(|| estimate_prompt(request)),
                    completion: reported.completion.unwrap_or_else(|| {
                        estimate(
                            reply.content.len() + reply.refusal.as_ref().map_or(0, String::len) + reply.hidden_chars,
                        )
                    }),
                };
                let tokens_estimated = reported.prompt.is_none() || reported.completion.is_none();
                let usage = usage.add(tried.billed);
                let cost_usd = self.meter.record(
                    &request.label,
                    usage.prompt,
                    usage.completion,
                    &tried.faults,
                    retries,
                    true,
                    tokens_estimated,
                );
                Ok(ChatResponse {
                    content: self.scrub.clean(&reply.content),
                    prompt_tokens: usage.prompt,
                    completion_tokens: usage.completion,
                    cost_usd,
                    attempts: tried.attempts,
                    faults: tried.faults,
                    latency_s,
                    tokens_estimated,
                    outcome: reply.outcome,
                    finish_reason: reply.finish_reason.map(|r| self.scrub.clean(&r)),
                    refusal: reply.refusal.map(|r| self.scrub.clean(&r)),
                })
            }
            Err(Stop::Exhausted(last)) => {
                let cost_usd = self.meter.record(
                    &request.label,
                    tried.billed.prompt,
                    tried.billed.completion,
                    &tried.faults,
                    retries,
                    false,
                    false,
                );
                let spent = Spent {
                    prompt_tokens: tried.billed.prompt,
                    completion_tokens: tried.billed.completion,
                    tokens_estimated: false,
                    cost_usd,
                    attempts: tried.attempts,
                    faults: tried.faults,
                    latency_s,
                };
                let last = self.scrub.clean(&last);
                let in_row = self.failed_in_row.fetch_add(1, Ordering::Relaxed) + 1;
                if in_row >= self.max_failed_in_row {
                    self.stop(&LlmError::Unavailable {
                        message: format!(
                            "{in_row} LLM calls in a row failed after all their retries; the last: {last}"
                        ),
                        hint: "The provider is not answering for now: check its status, then resume the run \
                               (llm.max_failed_calls_in_row sets how many failures in a row stop it)"
                            .into(),
                    });
                }
                Err(LlmError::Exhausted { last, spent })
            }
            Err(Stop::Fatal(err)) => {
                let err = self.scrub.clean_error(err);
                self.meter.record(
                    &request.label,
                    tried.billed.prompt,
                    tried.billed.completion,
                    &tried.faults,
                    retries,
                    false,
                    false,
                );
                self.stop(&err);
                Err(err)
            }
        }
    }
}

/// Characters / 4, rounded up: the usual rule of thumb for English and code with BPE tokenizers.
pub(crate) fn estimate(chars: usize) -> u64 {
    (chars as u64).div_ceil(4)
}

/// The prompt's tokens: its messages' text, plus a few tokens of framing per message.
pub(crate) fn estimate_prompt(request: &ChatRequest) -> u64 {
    request.messages.iter().map(|m| estimate(m.content.len()) + 4).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parsed(content: &str) -> Parsed {
        Parsed { content: content.into(), finish_reason: Some("stop".into()), ..Parsed::default() }
    }

    #[test]
    fn replies_are_classified_once() {
        assert_eq!(Reply::classify(parsed("hello")).unwrap().outcome, Outcome::Answer);
        let refusal = Reply::classify(Parsed { refusal: Some("No.".into()), ..parsed("") }).unwrap();
        assert_eq!((refusal.outcome, refusal.refusal.as_deref()), (Outcome::Refusal, Some("No.")));
        let filtered =
            Reply::classify(Parsed { filtered: true, finish_reason: Some("content_filter".into()), ..parsed("") })
                .unwrap();
        assert_eq!(filtered.outcome, Outcome::Refusal);
        assert!(filtered.refusal.unwrap().contains("content_filter"));
        // Cut, even with no text at all (the reasoning used the whole budget).
        assert_eq!(Reply::classify(Parsed { truncated: true, ..parsed("") }).unwrap().outcome, Outcome::Truncated);
        let empty = Reply::classify(Parsed { usage: Some(Reported::both(3, 0)), ..parsed("  ") }).unwrap_err();
        assert!(
            matches!(empty, AttemptError::Transient { fault: Fault::EmptyChoices, usage: Some(_), .. }),
            "{empty:?}"
        );
    }
}
