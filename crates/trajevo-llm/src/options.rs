//! What the clients and the mock take: options of this crate's own, so that it depends on no config
//! format. `trajevo-config` converts its `[llm]` and `[llm.mock]` sections into them (the only place
//! that does), and takes its defaults for these keys from the `Default`s here: one source of each.
//!
//! Messages still name the config keys (`llm.request_timeout_s`): that is where a user changes them.

use std::collections::BTreeMap;

/// How a client reaches its provider and guards each call (the layers every transport shares).
#[derive(Debug, Clone, PartialEq)]
pub struct ClientOptions {
    /// Base URL of an HTTP API, up to and including the version (`.../v1`).
    pub base_url: String,
    /// Name of the environment variable holding the API key; empty for servers without keys.
    pub api_key_env: String,
    /// Calls in flight at once (at least 1).
    pub max_concurrency: usize,
    /// The whole of one request, streamed or not: from sending it to the last byte of its answer
    /// (for a command, its whole run). A call is its requests (each so bounded) and the waits between.
    pub request_timeout_s: f64,
    /// The longest silence (no byte at all) within a streamed answer; `request_timeout_s` still bounds
    /// the whole of it.
    pub stream_idle_timeout_s: f64,
    /// Retries of a transient fault before a call counts as failed.
    pub max_retries: u32,
    /// Largest accepted answer, bytes.
    pub max_response_bytes: usize,
    /// Ask for server-sent events.
    pub stream: bool,
    /// The answer's token limit; `None` leaves it to the provider (Anthropic requires one: 4096).
    pub max_tokens: Option<u32>,
    /// The longest `Retry-After` waited out; a longer one stops the client.
    pub max_retry_after_s: f64,
    /// Calls failing in a row (each after all its retries) that stop the client (at least 1).
    pub max_failed_calls_in_row: u32,
    /// The program a [`CommandClient`](crate::CommandClient) runs.
    pub command: Option<CommandOptions>,
}

impl Default for ClientOptions {
    fn default() -> Self {
        ClientOptions {
            base_url: "https://api.openai.com/v1".into(),
            api_key_env: "OPENAI_API_KEY".into(),
            max_concurrency: 4,
            request_timeout_s: 120.0,
            stream_idle_timeout_s: 60.0,
            max_retries: 6,
            max_response_bytes: 1 << 20,
            stream: false,
            max_tokens: None,
            max_retry_after_s: 120.0,
            max_failed_calls_in_row: 5,
            command: None,
        }
    }
}

/// A local program as the LLM: `argv`, run with `env` added to this process's environment.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CommandOptions {
    pub argv: Vec<String>,
    pub env: BTreeMap<String, String>,
}

/// The mock server's behaviour: its seed, latency and the rate of each injected fault (0..1 per
/// request).
#[derive(Debug, Clone, PartialEq)]
pub struct MockOptions {
    pub seed: u64,
    pub latency_ms: u64,
    pub rate_429: f64,
    /// `Retry-After` seconds sent with half of the injected 429s (the other half have none); never
    /// when negative.
    pub retry_after_s: i64,
    /// 500, 502 and 503 in turn.
    pub rate_500: f64,
    /// Answers delayed by `slow_ms`.
    pub rate_slow: f64,
    pub slow_ms: u64,
    /// Truncated JSON bodies.
    pub rate_malformed: f64,
    /// The connection is reset in the middle of the body.
    pub rate_reset: f64,
    /// `"choices": []`.
    pub rate_empty_choices: f64,
    /// Bodies of 2 MiB (over the default `max_response_bytes`).
    pub rate_oversize: f64,
    /// Answers without code.
    pub rate_no_code: f64,
}

impl Default for MockOptions {
    fn default() -> Self {
        MockOptions {
            seed: 0,
            latency_ms: 20,
            rate_429: 0.0,
            retry_after_s: 1,
            rate_500: 0.0,
            rate_slow: 0.0,
            slow_ms: 2000,
            rate_malformed: 0.0,
            rate_reset: 0.0,
            rate_empty_choices: 0.0,
            rate_oversize: 0.0,
            rate_no_code: 0.0,
        }
    }
}
