//! `provider = "anthropic"`: Anthropic's Messages API, `POST {base_url}/messages`. Its quirks, all read
//! here: the key in `x-api-key` (not `Authorization`) with an `anthropic-version` header; the system
//! prompt as a top-level `system` field, not a message; `max_tokens` required; `temperature` only
//! (Anthropic refuses it together with `top_p` on recent models, so `top_p` is never sent); the answer
//! as content blocks (`text`; `thinking` and `redacted_thinking` are billed but not the answer);
//! `stop_reason` (`end_turn`, `max_tokens`, `refusal`, ...); usage as `input_tokens` (plus cache reads
//! and writes) and `output_tokens`; errors as `{"type": "error", "error": {"type", "message"}}`, with
//! 529 for an overloaded API and `retry-after` on 429s; and its own event stream (`message_start`,
//! `content_block_delta`, `message_delta`, `error`, ...).

use std::sync::Arc;
use std::time::SystemTime;

use serde_json::Value;
use tokio::time::Instant;

use crate::http::{
    ApiKey, Http, Scrubber, SseReader, describe_body, key_hint, read_key, retry_after, short, unusable_body,
};
use crate::layers::{Layers, Parsed, Reply};
use crate::retry::{AttemptError, Reported};
use crate::status::{ErrorInfo, failure, failure_as};
use crate::{ChatRequest, ChatResponse, ClientOptions, CostMeter, Fault, LlmClient, LlmError, RetryPolicy, Role};

/// The API version this client speaks (the one Anthropic documents for the Messages API).
pub(crate) const ANTHROPIC_VERSION: &str = "2023-06-01";

/// `max_tokens` when the config sets none (the API has no default).
pub(crate) const DEFAULT_MAX_TOKENS: u32 = 4096;

/// A client for Anthropic's Messages API.
#[derive(Debug, Clone)]
pub struct AnthropicClient {
    http: Arc<Http>,
    layers: Arc<Layers>,
    base_url: String,
    key: Option<ApiKey>,
    key_hint: String,
    stream: bool,
    max_tokens: u32,
}

impl AnthropicClient {
    pub fn new(options: &ClientOptions, meter: Arc<CostMeter>) -> Result<AnthropicClient, LlmError> {
        let key = read_key(options, "a local proxy that adds it")?;
        Ok(AnthropicClient {
            http: Arc::new(Http::new(options)?),
            layers: Arc::new(Layers::new(options, meter, Scrubber::new(key.as_ref()))),
            base_url: options.base_url.trim_end_matches('/').to_string(),
            key_hint: key_hint(key.as_ref(), &options.api_key_env),
            key,
            stream: options.stream,
            max_tokens: options.max_tokens.unwrap_or(DEFAULT_MAX_TOKENS),
        })
    }

    /// Retries by `policy` instead of `max_retries`. Call it before cloning the client.
    pub fn with_policy(mut self, policy: RetryPolicy) -> AnthropicClient {
        Layers::unshared(&mut self.layers).set_policy(policy);
        self
    }

    /// Uses `key` instead of the one `llm.api_key_env` names (for a program that holds its key
    /// elsewhere). Call it before cloning the client.
    pub fn with_api_key(mut self, key: impl Into<String>) -> AnthropicClient {
        let key = ApiKey(key.into());
        Layers::unshared(&mut self.layers).set_scrubber(Scrubber::new(Some(&key)));
        self.key_hint = key_hint(Some(&key), "");
        self.key = Some(key);
        self
    }

    pub fn meter(&self) -> &Arc<CostMeter> {
        self.layers.meter()
    }

    /// The request body: system messages go to `system`, the rest alternate user/assistant.
    fn body(&self, request: &ChatRequest) -> Value {
        let system: Vec<&str> =
            request.messages.iter().filter(|m| m.role == Role::System).map(|m| m.content.as_str()).collect();
        let messages: Vec<Value> = request
            .messages
            .iter()
            .filter(|m| m.role != Role::System)
            .map(|m| {
                let role = if m.role == Role::Assistant { "assistant" } else { "user" };
                serde_json::json!({"role": role, "content": m.content})
            })
            .collect();
        let mut body = serde_json::json!({
            "model": request.model,
            "max_tokens": self.max_tokens,
            "messages": messages,
            "temperature": request.temperature,
        });
        if !system.is_empty() {
            body["system"] = system.join("\n\n").into();
        }
        if self.stream {
            body["stream"] = true.into();
        }
        body
    }

    async fn attempt(&self, request: &ChatRequest) -> Result<Reply, AttemptError> {
        let url = format!("{}/messages", self.base_url);
        let mut builder =
            self.http.client.post(&url).header("anthropic-version", ANTHROPIC_VERSION).json(&self.body(request));
        if let Some(key) = &self.key {
            builder = builder.header("x-api-key", &key.0);
        }
        let deadline = self.http.deadline();
        let mut response = self.http.send(builder, deadline).await?;
        let status = response.status().as_u16();
        let wait = retry_after(response.headers(), SystemTime::now());
        if status == 200 && Http::is_event_stream(&response) {
            return self.read_stream(&mut response, deadline).await;
        }
        let bytes = self.http.body(&mut response, deadline).await?;
        let text = String::from_utf8_lossy(&bytes);
        let value: Option<Value> = serde_json::from_str(&text).ok();
        if let Some(info) = value.as_ref().and_then(error_info) {
            if status == 200 {
                let what = format!("{} in an HTTP 200 answer", info.name());
                return Err(failure_as(&what, info.implied_status(), &info, wait, None, &self.key_hint));
            }
            return Err(failure(status, &info, wait, None, &self.key_hint));
        }
        if status != 200 {
            return Err(failure(
                status,
                &ErrorInfo { message: short(&text), ..ErrorInfo::default() },
                wait,
                None,
                &self.key_hint,
            ));
        }
        let Some(value) = value else {
            if let Some(unusable) = unusable_body(response.headers(), &bytes, "a Messages API answer in JSON") {
                return Err(unusable);
            }
            return Err(AttemptError::transient(Fault::MalformedJson, "the answer is not valid JSON".into()));
        };
        // Not a message at all (no `type: "message"`, no content blocks): another API's answer, or
        // none's; the same on every retry.
        if value["type"] != "message" && !value["content"].is_array() {
            let openai = value.get("choices").is_some()
                || value["object"].as_str().is_some_and(|o| o.starts_with("chat.completion"));
            return Err(AttemptError::Fatal(LlmError::Permanent {
                status: 200,
                message: format!(
                    "the answer is JSON but not a Messages API message (no \"type\": \"message\", no content blocks): {}",
                    describe_body(response.headers(), &bytes)
                ),
                hint: if openai {
                    OPENAI_HINT
                } else {
                    "Check llm.base_url: it should point at Anthropic's API, up to /v1"
                }
                .into(),
            }));
        }
        let mut answer = Answer::default();
        for block in value["content"].as_array().into_iter().flatten() {
            answer.block(block);
        }
        answer.stop_reason = value["stop_reason"].as_str().map(str::to_string);
        answer.usage(&value["usage"], true);
        Reply::classify(answer.parsed())
    }

    /// The event stream: `message_start` (input tokens), `content_block_delta`s (`text_delta`,
    /// `thinking_delta`), `message_delta` (stop reason, output tokens), `message_stop`; `ping`s
    /// ignored (they do not extend the request's deadline); an `error` event classified like an error
    /// response and said as one (an `overloaded_error` mid-stream is retried).
    async fn read_stream(&self, response: &mut reqwest::Response, deadline: Instant) -> Result<Reply, AttemptError> {
        let mut sse = SseReader::default();
        let mut answer = Answer::default();
        let mut stopped = false;
        loop {
            let (events, ended) = self.http.next_events(response, &mut sse, deadline).await?;
            for event in events {
                if event.data.trim() == "[DONE]" {
                    return Err(openai_stream("data: [DONE]"));
                }
                let data: Value = serde_json::from_str(&event.data).map_err(|e| {
                    AttemptError::transient(Fault::MalformedJson, format!("a streamed event is not valid JSON: {e}"))
                })?;
                let kind =
                    event.event.clone().or_else(|| data["type"].as_str().map(str::to_string)).unwrap_or_default();
                match kind.as_str() {
                    "message_start" => answer.usage(&data["message"]["usage"], false),
                    "content_block_start" => answer.block(&data["content_block"]),
                    "content_block_delta" => answer.delta(&data["delta"]),
                    "message_delta" => {
                        if let Some(r) = data["delta"]["stop_reason"].as_str() {
                            answer.stop_reason = Some(r.to_string());
                        }
                        answer.usage(&data["usage"], true);
                    }
                    "message_stop" => stopped = true,
                    "error" => {
                        let info = error_info(&data).unwrap_or_default();
                        let what = format!("an {} event in the stream (after HTTP 200)", info.name());
                        return Err(failure_as(&what, info.implied_status(), &info, None, None, &self.key_hint));
                    }
                    "" if data.get("choices").is_some()
                        || data["object"].as_str().is_some_and(|o| o.starts_with("chat.completion")) =>
                    {
                        return Err(openai_stream("chat.completion chunks"));
                    }
                    _ => {}
                }
            }
            if ended || stopped {
                break;
            }
        }
        if !stopped && answer.stop_reason.is_none() {
            return Err(AttemptError::transient(
                Fault::Connection,
                "the stream ended before the answer was complete".into(),
            ));
        }
        Reply::classify(answer.parsed())
    }
}

const OPENAI_HINT: &str =
    "It is an OpenAI chat-completions answer: set provider = \"openai\" (with llm.base_url up to /v1)";

/// The client was pointed at an OpenAI-compatible stream: permanent.
fn openai_stream(what: &str) -> AttemptError {
    AttemptError::Fatal(LlmError::Permanent {
        status: 200,
        message: format!("the stream is OpenAI's chat-completions stream ({what}), not Messages API events"),
        hint: OPENAI_HINT.into(),
    })
}

impl LlmClient for AnthropicClient {
    async fn chat(&self, request: ChatRequest) -> Result<ChatResponse, LlmError> {
        self.layers.call(&request, |_| self.attempt(&request)).await
    }
}

/// An answer being put together from content blocks (whole, or as streamed deltas).
#[derive(Debug, Default)]
struct Answer {
    text: String,
    hidden_chars: usize,
    stop_reason: Option<String>,
    input: Option<u64>,
    output: Option<u64>,
    tools: Vec<String>,
}

impl Answer {
    fn block(&mut self, block: &Value) {
        match block["type"].as_str() {
            Some("text") => self.text.push_str(block["text"].as_str().unwrap_or_default()),
            Some("thinking") => self.hidden_chars += block["thinking"].as_str().map_or(0, str::len),
            Some("redacted_thinking") => self.hidden_chars += block["data"].as_str().map_or(0, str::len),
            Some("tool_use" | "server_tool_use") => {
                self.tools.push(block["name"].as_str().unwrap_or("a tool").to_string());
            }
            _ => {}
        }
    }

    fn delta(&mut self, delta: &Value) {
        match delta["type"].as_str() {
            Some("text_delta") => self.text.push_str(delta["text"].as_str().unwrap_or_default()),
            Some("thinking_delta") => self.hidden_chars += delta["thinking"].as_str().map_or(0, str::len),
            _ => {}
        }
    }

    /// Input tokens are the uncached ones plus cache reads and writes (all billed); a stream reports
    /// them in `message_start` and the output tokens, cumulatively, in `message_delta`. The
    /// `output_tokens` of `message_start` is a placeholder (1), not a count: only a `final` usage
    /// (the message's, or a `message_delta`'s) gives the output tokens, else they are estimated.
    fn usage(&mut self, usage: &Value, last: bool) {
        if !usage.is_object() {
            return;
        }
        let input: Option<u64> = ["input_tokens", "cache_creation_input_tokens", "cache_read_input_tokens"]
            .iter()
            .filter_map(|k| usage[*k].as_u64())
            .reduce(|a, b| a + b);
        if let Some(i) = input.filter(|&i| i > 0 || self.input.is_none()) {
            self.input = Some(i);
        }
        if let Some(o) = usage["output_tokens"].as_u64().filter(|_| last) {
            self.output = Some(o);
        }
    }

    fn parsed(self) -> Parsed {
        let reason = self.stop_reason.as_deref().unwrap_or_default();
        Parsed {
            truncated: matches!(reason, "max_tokens" | "model_context_window_exceeded"),
            filtered: reason == "refusal",
            refusal: None,
            finish_reason: self.stop_reason.clone(),
            usage: (self.input.is_some() || self.output.is_some())
                .then_some(Reported { prompt: self.input, completion: self.output }),
            hidden_chars: self.hidden_chars,
            tool_calls: self.tools,
            content: self.text,
        }
    }
}

/// `{"type": "error", "error": {"type": "overloaded_error", "message": ...}}`.
fn error_info(value: &Value) -> Option<ErrorInfo> {
    let e = value.get("error").filter(|e| e.is_object())?;
    Some(ErrorInfo {
        message: short(e["message"].as_str().unwrap_or("(no message)")),
        code: None,
        kind: e["type"].as_str().map(str::to_string),
        reason: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Message;

    #[test]
    fn the_body_has_a_top_level_system_and_never_top_p() {
        let options = ClientOptions {
            base_url: "https://api.anthropic.com/v1".into(),
            api_key_env: String::new(),
            ..ClientOptions::default()
        };
        let client = AnthropicClient::new(&options, Arc::new(CostMeter::new(0.0, 0.0, None))).unwrap();
        let request = ChatRequest {
            key: String::new(),
            label: "init".into(),
            model: "claude-x".into(),
            temperature: 0.7,
            messages: vec![Message::system("be brief"), Message::user("hello")],
        };
        let body = client.body(&request);
        assert_eq!(body["system"], "be brief");
        assert_eq!(body["messages"], serde_json::json!([{"role": "user", "content": "hello"}]));
        assert_eq!((body["max_tokens"].as_u64(), body["temperature"].as_f64()), (Some(4096), Some(0.7)));
        assert!(body.get("top_p").is_none() && body.get("stream").is_none(), "{body}");
    }

    #[test]
    fn a_refusal_and_a_cut_answer_are_read_from_stop_reason() {
        let mut a = Answer { stop_reason: Some("refusal".into()), ..Answer::default() };
        a.usage(&serde_json::json!({"input_tokens": 10, "cache_read_input_tokens": 5, "output_tokens": 0}), true);
        let reply = Reply::classify(a.parsed()).unwrap();
        assert_eq!(reply.outcome, crate::Outcome::Refusal);
        assert_eq!(reply.usage, Some(Reported::both(15, 0)));
        let a =
            Answer { text: "```python\ndef f(".into(), stop_reason: Some("max_tokens".into()), ..Answer::default() };
        assert_eq!(Reply::classify(a.parsed()).unwrap().outcome, crate::Outcome::Truncated);
    }
}
