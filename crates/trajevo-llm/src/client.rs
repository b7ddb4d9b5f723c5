use std::future::Future;

use crate::{Fault, LlmError};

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

/// Which step of the search asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Operator {
    Init,
    Reflection,
    Crossover,
    Mutation,
}

impl Operator {
    pub fn as_str(self) -> &'static str {
        match self {
            Operator::Init => "init",
            Operator::Reflection => "reflection",
            Operator::Crossover => "crossover",
            Operator::Mutation => "mutation",
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ChatRequest {
    /// The call's place in the search (`init/3`, `g2/crossover/7`): calls with the same prompt (the
    /// initial population's) are still different calls. Empty outside a search.
    #[serde(default)]
    pub key: String,
    pub operator: Operator,
    pub model: String,
    pub temperature: f64,
    pub messages: Vec<Message>,
}

/// An answer, with what it cost and what it took to get it.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ChatResponse {
    pub content: String,
    pub prompt_tokens: u64,
    pub completion_tokens: u64,
    pub cost_usd: f64,
    /// Requests sent (1 + retries).
    pub attempts: u32,
    /// Transient faults met (and retried) on the way.
    pub faults: Vec<Fault>,
    pub latency_s: f64,
}

/// Something that answers chat requests.
pub trait LlmClient: Send + Sync {
    fn chat(&self, request: ChatRequest) -> impl Future<Output = Result<ChatResponse, LlmError>> + Send;
}
