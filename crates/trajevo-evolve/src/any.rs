use trajevo_llm::{AnthropicClient, ChatRequest, ChatResponse, CommandClient, LlmClient, LlmError, OpenAiClient};

use crate::OfflineClient;

/// The provider a config picks, as one type for the search.
pub enum AnyLlm {
    Http(OpenAiClient),
    Anthropic(AnthropicClient),
    Command(CommandClient),
    Offline(OfflineClient),
}

impl LlmClient for AnyLlm {
    async fn chat(&self, request: ChatRequest) -> Result<ChatResponse, LlmError> {
        match self {
            AnyLlm::Http(c) => c.chat(request).await,
            AnyLlm::Anthropic(c) => c.chat(request).await,
            AnyLlm::Command(c) => c.chat(request).await,
            AnyLlm::Offline(c) => c.chat(request).await,
        }
    }
}
