use std::future::Future;

use crate::{Fault, LlmError, Spent};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    System,
    User,
    Assistant,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Message {
    pub role: Role,
    pub content: String,
}

impl Message {
    pub fn system(content: impl Into<String>) -> Message {
        Message { role: Role::System, content: content.into() }
    }

    pub fn user(content: impl Into<String>) -> Message {
        Message { role: Role::User, content: content.into() }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ChatRequest {
    /// The call's place in the search (`init/3`, `g2/crossover/7`): calls with the same prompt (the
    /// initial population's) are still different calls. Empty outside a search.
    #[serde(default)]
    pub key: String,
    /// What the caller asks for, in its own words (the search's operator: `init`, `reflection`, ...):
    /// opaque here. The cost meter counts calls per label, and the mock answers a `reflection` with
    /// hints instead of code.
    pub label: String,
    pub model: String,
    pub temperature: f64,
    pub messages: Vec<Message>,
}

impl ChatRequest {
    /// A request outside a search (tests, tools): the fields a provider needs.
    pub fn new(
        label: impl Into<String>,
        model: impl Into<String>,
        temperature: f64,
        messages: Vec<Message>,
    ) -> ChatRequest {
        ChatRequest { key: String::new(), label: label.into(), model: model.into(), temperature, messages }
    }
}

/// How a billed answer came out, classified once, by the provider's module, from the answer itself
/// (its text, its refusal field, its finish or stop reason). Whether an answer holds code is the
/// caller's to judge.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The model answered in full.
    #[default]
    Answer,
    /// The model (or the provider's content filter) declined: an answer without code, not a fault,
    /// and not retried. Its text is in [`ChatResponse::refusal`].
    Refusal,
    /// The answer was cut at the output token limit (`finish_reason: "length"`, `stop_reason:
    /// "max_tokens"`): whatever code it holds may be incomplete.
    Truncated,
}

impl Outcome {
    pub fn as_str(self) -> &'static str {
        match self {
            Outcome::Answer => "answer",
            Outcome::Refusal => "refusal",
            Outcome::Truncated => "truncated",
        }
    }
}

/// An answer, with what it cost and what it took to get it.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ChatResponse {
    /// The answer's text (its text parts joined; empty for a refusal without text).
    pub content: String,
    pub prompt_tokens: u64,
    pub completion_tokens: u64,
    pub cost_usd: f64,
    /// Requests sent (1 + retries).
    pub attempts: u32,
    /// Transient faults met (and retried) on the way.
    pub faults: Vec<Fault>,
    pub latency_s: f64,
    /// The tokens are estimates (characters / 4): the provider reported no usage.
    #[serde(default)]
    pub tokens_estimated: bool,
    #[serde(default)]
    pub outcome: Outcome,
    /// The provider's own finish (or stop) reason, as sent.
    #[serde(default)]
    pub finish_reason: Option<String>,
    /// What the model said when it declined.
    #[serde(default)]
    pub refusal: Option<String>,
}

impl ChatResponse {
    /// What the call took.
    pub fn spent(&self) -> Spent {
        Spent {
            prompt_tokens: self.prompt_tokens,
            completion_tokens: self.completion_tokens,
            tokens_estimated: self.tokens_estimated,
            cost_usd: self.cost_usd,
            attempts: self.attempts,
            faults: self.faults.clone(),
            latency_s: self.latency_s,
        }
    }
}

/// Something that answers chat requests.
pub trait LlmClient: Send + Sync {
    fn chat(&self, request: ChatRequest) -> impl Future<Output = Result<ChatResponse, LlmError>> + Send;
}
