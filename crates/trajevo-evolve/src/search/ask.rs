//! Journaled, replayable calls of the variation, and the stop flag they raise. A call made before
//! (its key is in the journal) is answered from the journal; a new call is journaled before its answer
//! is used, so a crash never repeats it.

use std::collections::HashMap;
use std::future::Future;
use std::sync::{Arc, Mutex, MutexGuard};

use trajevo_llm::{ChatResponse, CostMeter, LlmError, Outcome, Spent};

use super::{Progress, ProgressFn};
use crate::EvolveError;
use crate::extract::{extract_code, tidy_code};
use crate::failure::{CandidateFailure, CandidateFailureKind};
use crate::journal::{Event, FailedCall, RunDir};
use crate::variation::{Asked, Operator, Reply};

#[derive(Debug)]
pub enum AskError {
    /// The run is stopping (permanent error or cost cap): the call was not made.
    Stopped,
    /// The call failed after its retries (journaled).
    Failed(String),
    /// The journal could not be written: the run cannot go on.
    Journal(EvolveError),
}

/// What a call gave.
pub enum Answer {
    /// A model's answer (or a journaled one).
    Model(ChatResponse),
    /// A variation's own text (no model).
    Made(String),
}

impl Answer {
    /// The text (a reflection).
    pub fn into_text(self) -> String {
        match self {
            Answer::Model(r) => r.content,
            Answer::Made(text) => text,
        }
    }

    /// The code of the answer, or why there is none.
    pub fn code(&self) -> Result<String, CandidateFailure> {
        match self {
            Answer::Model(response) => code_of(response),
            Answer::Made(source) => tidy_code(source).map_err(|why| {
                CandidateFailure::new(CandidateFailureKind::NoCode, format!("{why}; it began: {source:.200}"))
            }),
        }
    }
}

/// Why the search stops early, shared by every call under way.
#[derive(Default)]
pub struct StopFlag {
    state: Mutex<StopState>,
}

#[derive(Default)]
struct StopState {
    /// A permanent LLM error, the cost cap, a provider not answering.
    stop: Option<LlmError>,
    /// The error of the last LLM call that failed (for the summary of a run whose calls all failed).
    last_llm_error: Option<String>,
}

impl StopFlag {
    fn state(&self) -> MutexGuard<'_, StopState> {
        self.state.lock().expect("stop lock")
    }

    pub fn is_raised(&self) -> bool {
        self.state().stop.is_some()
    }

    /// Raises the flag unless it is raised; whether this call raised it.
    pub fn raise(&self, why: LlmError) -> bool {
        let mut state = self.state();
        if state.stop.is_some() {
            return false;
        }
        state.stop = Some(why);
        true
    }

    pub fn reason(&self) -> Option<String> {
        self.state().stop.as_ref().map(|e| e.to_string())
    }

    /// What the run's status follows from: the error that stopped it.
    pub fn with_reason<T>(&self, f: impl FnOnce(Option<&LlmError>) -> T) -> T {
        f(self.state().stop.as_ref())
    }

    pub fn last_llm_error(&self) -> Option<String> {
        self.state().last_llm_error.clone()
    }

    fn failed_call(&self, message: &str) {
        self.state().last_llm_error = Some(message.to_string());
    }
}

/// The variation's calls, journaled and replayed.
pub struct Asker<V> {
    pub variation: V,
    meter: Arc<CostMeter>,
    journaled: HashMap<String, Result<ChatResponse, FailedCall>>,
    pub stop: StopFlag,
    progress: ProgressFn,
}

impl<V> Asker<V> {
    pub fn new(
        variation: V,
        meter: Arc<CostMeter>,
        journaled: HashMap<String, Result<ChatResponse, FailedCall>>,
        progress: ProgressFn,
    ) -> Asker<V> {
        Asker { variation, meter, journaled, stop: StopFlag::default(), progress }
    }

    /// One call (`call`, made only when the journal does not answer it and the run is not stopping).
    pub async fn ask<F>(&self, run: &RunDir, key: &str, operator: Operator, call: F) -> Result<Answer, AskError>
    where
        F: Future<Output = Asked>,
    {
        if let Some(previous) = self.journaled.get(key) {
            return match previous {
                Ok(response) => {
                    self.meter.replay(operator.as_str(), response);
                    Ok(Answer::Model(response.clone()))
                }
                Err(failed) => {
                    self.meter.replay_failure(operator.as_str(), &failed.spent);
                    self.stop.failed_call(&failed.error);
                    Err(AskError::Failed(failed.error.clone()))
                }
            };
        }
        if self.stop.is_raised() {
            return Err(AskError::Stopped);
        }
        let Asked { model, prompt, reply } = call.await;
        // A failed call is journaled with what it took too (attempts, faults, latency, billed tokens),
        // so that a resumed run's summary counts it as this session does.
        let event =
            |answer: Option<String>, error: Option<String>, spent: Spent, r: Option<&ChatResponse>| Event::Llm {
                key: key.to_string(),
                operator,
                model: model.clone(),
                prompt: prompt.clone(),
                answer,
                error,
                prompt_tokens: spent.prompt_tokens,
                completion_tokens: spent.completion_tokens,
                cost_usd: spent.cost_usd,
                attempts: spent.attempts,
                faults: spent.faults,
                latency_s: spent.latency_s,
                tokens_estimated: spent.tokens_estimated,
                outcome: r.map(|r| r.outcome),
                finish_reason: r.and_then(|r| r.finish_reason.clone()),
                refusal: r.and_then(|r| r.refusal.clone()),
            };
        match reply {
            Ok(Reply::Answer(response)) => {
                // Journaled before use: a crash after this line never repeats the call.
                let line = event(Some(response.content.clone()), None, response.spent(), Some(&response));
                run.append(&line).map_err(AskError::Journal)?;
                Ok(Answer::Model(response))
            }
            Ok(Reply::Made { text, latency_s }) => {
                // The journal keeps answers as text a replay reads code from: made code is journaled
                // as the one python block of its answer.
                let answer = if operator == Operator::Reflection || text.is_empty() {
                    text.clone()
                } else {
                    format!("```python\n{}\n```\n", text.trim_end())
                };
                let response = ChatResponse { content: answer, attempts: 1, latency_s, ..ChatResponse::default() };
                run.append(&event(Some(response.content.clone()), None, response.spent(), Some(&response)))
                    .map_err(AskError::Journal)?;
                Ok(Answer::Made(text))
            }
            Err(err) if err.is_fatal() => {
                // Not journaled: after a fix (key, cap) a resumed run makes this call.
                let notice = format!("stopping: {err}");
                if self.stop.raise(err) {
                    (self.progress)(Progress::Notice(notice));
                }
                Err(AskError::Stopped)
            }
            Err(err) => {
                let message = err.to_string();
                // The attempts, faults and billed tokens of a call that gave up count in the run's
                // figures too.
                run.append(&event(None, Some(message.clone()), err.spent(), None)).map_err(AskError::Journal)?;
                self.stop.failed_call(&message);
                Err(AskError::Failed(message))
            }
        }
    }
}

/// The code of an answer, or why there is none: a refusal, an answer cut off inside its code, or an
/// answer without code.
pub fn code_of(response: &ChatResponse) -> Result<String, CandidateFailure> {
    let no_code = |message: String| CandidateFailure::new(CandidateFailureKind::NoCode, message);
    let reason = response.finish_reason.as_deref().unwrap_or("length");
    match response.outcome {
        Outcome::Refusal => {
            let said = response.refusal.as_deref().unwrap_or_default();
            return Err(no_code(format!("the model refused: {:.300}", said.trim())));
        }
        // An open fence (or code without any) at the end of a cut answer: the code is incomplete, and
        // evaluating it would only report a syntax error.
        Outcome::Truncated if cut_in_code(&response.content) => {
            return Err(no_code(format!(
                "the answer was cut off at the model's output limit (finish reason {reason:?}) before its code ended;                  raise llm.max_tokens (or the provider's limit), or ask for shorter code"
            )));
        }
        _ => {}
    }
    extract_code(&response.content).map_err(|why| {
        let cut = if response.outcome == Outcome::Truncated {
            format!(" (the answer was cut off at the model's output limit, finish reason {reason:?})")
        } else {
            String::new()
        };
        no_code(format!("{why}{cut}; the answer began: {:.200}", response.content))
    })
}

/// Whether a cut answer ends inside code: an odd number of fence lines, or no fence at all.
fn cut_in_code(answer: &str) -> bool {
    let fences = answer.lines().filter(|l| l.trim_start().starts_with("```")).count();
    fences % 2 == 1 || fences == 0
}
