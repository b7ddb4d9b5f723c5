//! LLM access: the [`LlmClient`] trait the evolution engine calls, the [`OpenAiClient`] for any
//! OpenAI-compatible chat-completions API (OpenAI, Gemini, Ollama, vLLM, llama.cpp, OpenRouter), and
//! a [`CommandClient`] for any local program, and the [`MockServer`] used by the quickstart and the
//! tests.
//!
//! A [`ChatRequest`] carries the [`Operator`] that asks (init, reflection, crossover, mutation) so
//! usage can be told apart. The client bounds concurrency, retries transient faults with
//! [`RetryPolicy`] (exponential backoff, jitter, `Retry-After`), stops at permanent errors with a hint
//! ([`LlmError`]), and books every call's tokens and cost in a shared [`CostMeter`], which refuses new
//! calls once the configured cap is reached.

pub use client::{ChatRequest, ChatResponse, LlmClient, Message, Operator, Role};
pub use command::CommandClient;
pub use cost::{CostMeter, Totals};
pub use error::{Fault, LlmError};
pub use mock::{MockServer, mock_answer};
pub use openai::OpenAiClient;
pub use retry::RetryPolicy;

mod client;
mod command;
mod cost;
mod error;
mod mock;
mod openai;
mod retry;
