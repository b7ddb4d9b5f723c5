//! LLM access: the [`LlmClient`] trait the evolution engine calls, the [`OpenAiClient`] for any
//! OpenAI-compatible chat-completions API (OpenAI, Gemini, OpenRouter, DeepSeek, Ollama, vLLM,
//! llama.cpp, LiteLLM), the [`AnthropicClient`] for Anthropic's Messages API, a [`CommandClient`] for
//! any local program, and the [`MockServer`] used by the quickstart and the tests.
//!
//! The clients and the mock take options of this crate's own ([`ClientOptions`], [`MockOptions`]);
//! the run configuration converts into them.
//!
//! A [`ChatRequest`] carries an opaque label from the caller (the search's operator: init,
//! reflection, crossover, mutation) so that usage can be told apart. Every provider's call goes through the same layers (`layers.rs`): a
//! concurrency permit, the halt after a permanent error, the cost cap of the shared [`CostMeter`],
//! retries of transient faults with [`RetryPolicy`] (exponential backoff, jitter, `Retry-After`,
//! `retry-after-ms`), and settlement: the answer classified once ([`Outcome`]: answer, refusal,
//! truncated), its tokens measured from `usage` or estimated, its cost booked, the API key scrubbed
//! from whatever leaves. Errors ([`LlmError`]) say what happened and what to do.
//!
//! Invariants (`docs/llm.md`): no API key crosses origins (redirects are followed only within the
//! request's origin, `http.rs`); every request ends within `request_timeout_s`, streamed or not;
//! nothing a [`CommandClient`] starts outlives its call or the run ([`Containment`], `sys.rs`).

pub use anthropic::AnthropicClient;
pub use client::{ChatRequest, ChatResponse, LlmClient, Message, Outcome, Role};
pub use command::CommandClient;
pub use cost::{CostMeter, Totals};
pub use error::{Fault, LlmError, Spent};
pub use mock::{MockServer, mock_answer};
pub use openai::OpenAiClient;
pub use options::{ClientOptions, CommandOptions, MockOptions};
pub use retry::RetryPolicy;
pub use sys::Containment;

mod anthropic;
mod client;
mod command;
mod cost;
mod error;
mod http;
mod layers;
mod mock;
mod openai;
mod options;
mod retry;
mod status;
mod sys;
