use trajevo_llm::{AnthropicClient, ChatRequest, ChatResponse, CommandClient, LlmClient, LlmError, OpenAiClient};

use super::{Asked, Context, LlmVariation, OfflineVariation, Pair, Parent, Variation};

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
    async fn initial(&self, key: &str, seed: &Parent<'_>, ctx: &Context) -> Asked {
        match self {
            AnyVariation::Llm(v) => v.initial(key, seed, ctx).await,
            AnyVariation::Offline(v) => v.initial(key, seed, ctx).await,
        }
    }

    async fn reflect(&self, key: &str, pair: &Pair<'_>, ctx: &Context) -> Asked {
        match self {
            AnyVariation::Llm(v) => v.reflect(key, pair, ctx).await,
            AnyVariation::Offline(v) => v.reflect(key, pair, ctx).await,
        }
    }

    async fn crossover(&self, key: &str, pair: &Pair<'_>, hints: Option<&str>, ctx: &Context) -> Asked {
        match self {
            AnyVariation::Llm(v) => v.crossover(key, pair, hints, ctx).await,
            AnyVariation::Offline(v) => v.crossover(key, pair, hints, ctx).await,
        }
    }

    async fn long_term(&self, key: &str, previous: &str, short_term: &[String], ctx: &Context) -> Asked {
        match self {
            AnyVariation::Llm(v) => v.long_term(key, previous, short_term, ctx).await,
            AnyVariation::Offline(v) => v.long_term(key, previous, short_term, ctx).await,
        }
    }

    async fn mutate(&self, key: &str, long_term: &str, base: &Parent<'_>, ctx: &Context) -> Asked {
        match self {
            AnyVariation::Llm(v) => v.mutate(key, long_term, base, ctx).await,
            AnyVariation::Offline(v) => v.mutate(key, long_term, base, ctx).await,
        }
    }
}
