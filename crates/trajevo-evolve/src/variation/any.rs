use trajevo_llm::{AnthropicClient, ChatRequest, ChatResponse, CommandClient, LlmClient, LlmError, OpenAiClient};

use super::{Asked, LlmVariation, OfflineVariation, Pair, Parent, Variation};

/// The LLM client a config picks, as one type.
pub enum AnyLlm {
    Http(OpenAiClient),
    Anthropic(AnthropicClient),
    Command(CommandClient),
}

impl LlmClient for AnyLlm {
    async fn chat(&self, request: ChatRequest) -> Result<ChatResponse, LlmError> {
        match self {
            AnyLlm::Http(c) => c.chat(request).await,
            AnyLlm::Anthropic(c) => c.chat(request).await,
            AnyLlm::Command(c) => c.chat(request).await,
        }
    }
}

/// The variation a config picks: an LLM (`[llm] provider`), or the offline control.
pub enum AnyVariation {
    Llm(LlmVariation<AnyLlm>),
    Offline(OfflineVariation),
}

impl Variation for AnyVariation {
    async fn initial(&self, key: &str, seed: &Parent<'_>) -> Asked {
        match self {
            AnyVariation::Llm(v) => v.initial(key, seed).await,
            AnyVariation::Offline(v) => v.initial(key, seed).await,
        }
    }

    async fn reflect(&self, key: &str, pair: &Pair<'_>) -> Asked {
        match self {
            AnyVariation::Llm(v) => v.reflect(key, pair).await,
            AnyVariation::Offline(v) => v.reflect(key, pair).await,
        }
    }

    async fn crossover(&self, key: &str, pair: &Pair<'_>, hints: Option<&str>) -> Asked {
        match self {
            AnyVariation::Llm(v) => v.crossover(key, pair, hints).await,
            AnyVariation::Offline(v) => v.crossover(key, pair, hints).await,
        }
    }

    async fn long_term(&self, key: &str, previous: &str, short_term: &[String]) -> Asked {
        match self {
            AnyVariation::Llm(v) => v.long_term(key, previous, short_term).await,
            AnyVariation::Offline(v) => v.long_term(key, previous, short_term).await,
        }
    }

    async fn mutate(&self, key: &str, long_term: &str, base: &Parent<'_>) -> Asked {
        match self {
            AnyVariation::Llm(v) => v.mutate(key, long_term, base).await,
            AnyVariation::Offline(v) => v.mutate(key, long_term, base).await,
        }
    }
}
