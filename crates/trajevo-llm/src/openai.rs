//! `provider = "openai"`: `POST {base_url}/chat/completions` in the OpenAI format, which OpenAI, Gemini's
//! OpenAI endpoint, OpenRouter, DeepSeek, vLLM, llama.cpp, Ollama and LiteLLM serve. Their quirks, all
//! read here: content as a string or a list of parts; `refusal`; `reasoning_content` (DeepSeek) and
//! `reasoning` (OpenRouter, Ollama) besides the answer; errors as `{"error": {...}}` (also with HTTP
//! 200: OpenRouter), as a one-element list (Gemini), or flat with `"object": "error"` (vLLM); codes as
//! strings or numbers; Google's `retryDelay`; server-sent events when `llm.stream` is on.

use std::sync::Arc;
use std::time::{Duration, SystemTime};

use serde_json::Value;
use tokio::time::Instant;

use crate::http::{
    ApiKey, Http, Scrubber, SseReader, describe_body, key_hint, read_key, retry_after, short, text_of, unusable_body,
};
use crate::layers::{Layers, Parsed, Reply};
use crate::retry::{AttemptError, Reported};
use crate::status::{ErrorInfo, failure, failure_as};
use crate::{ChatRequest, ChatResponse, ClientOptions, CostMeter, Fault, LlmClient, LlmError, RetryPolicy};

/// A client for any OpenAI-compatible chat-completions API.
#[derive(Debug, Clone)]
pub struct OpenAiClient {
    http: Arc<Http>,
    layers: Arc<Layers>,
    base_url: String,
    key: Option<ApiKey>,
    key_hint: String,
    stream: bool,
    max_tokens: Option<u32>,
    /// Send the call's key, attempt and label as `X-Trajevo-Call` / `X-Trajevo-Attempt` /
    /// `X-Trajevo-Label` (for the mock, whose answers depend on them; not sent to real providers).
    call_headers: bool,
}

impl OpenAiClient {
    /// Reads the key from the environment variable the config names (none when it is empty).
    pub fn new(options: &ClientOptions, base_url: &str, meter: Arc<CostMeter>) -> Result<OpenAiClient, LlmError> {
        let key = read_key(options, "Ollama, vLLM, llama.cpp")?;
        Ok(OpenAiClient {
            http: Arc::new(Http::new(options)?),
            layers: Arc::new(Layers::new(options, meter, Scrubber::new(key.as_ref()))),
            base_url: base_url.trim_end_matches('/').to_string(),
            key_hint: key_hint(key.as_ref(), &options.api_key_env),
            key,
            stream: options.stream,
            max_tokens: options.max_tokens,
            call_headers: false,
        })
    }

    /// Sends the call's key and attempt number along (see [`MockServer`](crate::MockServer)).
    pub fn with_call_headers(mut self) -> OpenAiClient {
        self.call_headers = true;
        self
    }

    /// Retries by `policy` instead of `max_retries`. Call it before cloning the client.
    pub fn with_policy(mut self, policy: RetryPolicy) -> OpenAiClient {
        Layers::unshared(&mut self.layers).set_policy(policy);
        self
    }

    /// Uses `key` instead of the one `llm.api_key_env` names (for a program that holds its key
    /// elsewhere). Call it before cloning the client.
    pub fn with_api_key(mut self, key: impl Into<String>) -> OpenAiClient {
        let key = ApiKey(key.into());
        Layers::unshared(&mut self.layers).set_scrubber(Scrubber::new(Some(&key)));
        self.key_hint = key_hint(Some(&key), "");
        self.key = Some(key);
        self
    }

    pub fn meter(&self) -> &Arc<CostMeter> {
        self.layers.meter()
    }

    async fn attempt(&self, request: &ChatRequest, attempt: u32) -> Result<Reply, AttemptError> {
        let url = format!("{}/chat/completions", self.base_url);
        let mut body = serde_json::json!({
            "model": request.model,
            "messages": request.messages,
            "temperature": request.temperature,
        });
        if let Some(max) = self.max_tokens {
            body["max_tokens"] = max.into();
        }
        if self.stream {
            body["stream"] = true.into();
            // Without it OpenAI (and servers that follow it) send no usage in a stream.
            body["stream_options"] = serde_json::json!({"include_usage": true});
        }
        let mut builder = self.http.client.post(&url).json(&body);
        if let Some(key) = &self.key {
            builder = builder.bearer_auth(&key.0);
        }
        if self.call_headers {
            builder = builder
                .header(CALL_HEADER, &request.key)
                .header(ATTEMPT_HEADER, attempt)
                .header(LABEL_HEADER, &request.label);
        }
        // One deadline for the whole exchange, streamed or not; a server that ignored `stream`
        // answered with JSON, read the same way.
        let deadline = self.http.deadline();
        let mut response = self.http.send(builder, deadline).await?;
        let status = response.status().as_u16();
        let wait = retry_after(response.headers(), SystemTime::now());
        if status == 200 && Http::is_event_stream(&response) {
            return self.read_stream(&mut response, deadline).await;
        }
        let bytes = self.http.body(&mut response, deadline).await?;
        self.classify(status, response.headers(), &bytes, wait)
    }

    /// A whole (non-streamed) response.
    fn classify(
        &self,
        status: u16,
        headers: &reqwest::header::HeaderMap,
        bytes: &[u8],
        wait: Option<Duration>,
    ) -> Result<Reply, AttemptError> {
        let text = &*String::from_utf8_lossy(bytes);
        let value: Option<Value> = serde_json::from_str(text).ok();
        // Gemini wraps its errors in a one-element list.
        let value = match value {
            Some(Value::Array(mut items)) if items.len() == 1 => Some(items.remove(0)),
            other => other,
        };
        let wait = wait.or_else(|| value.as_ref().and_then(google_retry_delay));
        let billed = |value: &Value| usage(value).map(Reported::billed);
        if let Some(info) = value.as_ref().and_then(error_info) {
            if status == 200 {
                let what = format!("{} in an HTTP 200 answer", info.name());
                let usage = value.as_ref().and_then(billed);
                return Err(failure_as(&what, info.implied_status(), &info, wait, usage, &self.key_hint));
            }
            return Err(failure(status, &info, wait, value.as_ref().and_then(billed), &self.key_hint));
        }
        if status != 200 {
            let info = ErrorInfo { message: short(text), ..ErrorInfo::default() };
            return Err(failure(status, &info, wait, None, &self.key_hint));
        }
        let Some(value) = value else {
            if let Some(unusable) = unusable_body(headers, bytes, "a chat completion in JSON") {
                return Err(unusable);
            }
            let e = serde_json::from_str::<Value>(text).err().map(|e| e.to_string()).unwrap_or_default();
            return Err(AttemptError::transient(Fault::MalformedJson, format!("the answer is not valid JSON: {e}")));
        };
        let usage = usage(&value);
        // No `choices` at all is another API (or none): the same on every retry. An empty list is a
        // provider's hiccup, retried.
        let Some(choices) = value.get("choices").and_then(Value::as_array) else {
            return Err(not_a_completion(&value, headers, bytes));
        };
        let Some(choice) = choices.first() else {
            return Err(AttemptError::Transient {
                fault: Fault::EmptyChoices,
                retry_after: None,
                message: "the answer has no choices".into(),
                usage: usage.map(Reported::billed),
            });
        };
        // OpenRouter reports a provider failing mid-answer in the choice itself.
        if let Some(info) = choice.get("error").and_then(error_object) {
            let what = format!("{} in the answer's choice", info.name());
            let billed = usage.map(Reported::billed);
            return Err(failure_as(&what, info.implied_status(), &info, wait, billed, &self.key_hint));
        }
        let message = &choice["message"];
        let finish_reason = choice["finish_reason"].as_str().map(str::to_string);
        let mut p = parsed(
            text_of(&message["content"]).unwrap_or_default(),
            message["refusal"].as_str().map(str::to_string),
            hidden_text(message).len(),
            finish_reason,
            usage,
        );
        p.tool_calls = tool_names(message);
        Reply::classify(p)
    }

    /// Server-sent `chat.completion.chunk`s, accumulated: content, refusal and reasoning deltas, the
    /// finish reason, and the usage chunk (`stream_options.include_usage`). A stream that goes quiet
    /// for `llm.stream_idle_timeout_s`, or is not over by `deadline`, is a timeout.
    async fn read_stream(&self, response: &mut reqwest::Response, deadline: Instant) -> Result<Reply, AttemptError> {
        let mut sse = SseReader::default();
        let mut acc = Stream::default();
        loop {
            let (events, ended) = self.http.next_events(response, &mut sse, deadline).await?;
            for event in events {
                acc.event(&event.data, &self.key_hint)?;
            }
            if ended || acc.done {
                break;
            }
        }
        if !acc.done && acc.finish_reason.is_none() {
            return Err(AttemptError::transient(
                Fault::Connection,
                "the stream ended before the answer was complete".into(),
            ));
        }
        let mut p =
            parsed(acc.content, Some(acc.refusal).filter(|r| !r.is_empty()), acc.hidden, acc.finish_reason, acc.usage);
        p.tool_calls = acc.tools;
        Reply::classify(p)
    }
}

/// A 200 JSON answer without `choices`: another API's answer (Anthropic's, when it has its `type`
/// or content blocks), or no API's. Permanent, showing what came.
fn not_a_completion(value: &Value, headers: &reqwest::header::HeaderMap, bytes: &[u8]) -> AttemptError {
    let anthropic = value["type"] == "message" || (value["content"].is_array() && value.get("stop_reason").is_some());
    let hint = if anthropic {
        "It is an answer of Anthropic's Messages API: set provider = \"anthropic\" (with llm.base_url up to /v1)"
    } else {
        "Check llm.base_url: it should point at an OpenAI-compatible API, up to its version (e.g. /v1)"
    };
    AttemptError::Fatal(LlmError::Permanent {
        status: 200,
        message: format!(
            "the answer is JSON but not a chat completion (no \"choices\"): {}",
            describe_body(headers, bytes)
        ),
        hint: hint.into(),
    })
}

/// The events of Anthropic's stream, which a chat-completions client can be pointed at by mistake.
const ANTHROPIC_EVENTS: &[&str] = &[
    "message_start",
    "content_block_start",
    "content_block_delta",
    "content_block_stop",
    "message_delta",
    "message_stop",
    "ping",
];

/// The names of the tools a message (or a delta) calls: `tool_calls[].function.name`, or the legacy
/// `function_call.name`.
fn tool_names(message: &Value) -> Vec<String> {
    let mut names: Vec<String> = message["tool_calls"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|c| c["function"]["name"].as_str().unwrap_or("a tool").to_string())
        .collect();
    if let Some(f) = message.get("function_call").filter(|f| f.is_object()) {
        names.push(f["name"].as_str().unwrap_or("a function").to_string());
    }
    names
}

/// A streamed answer so far.
#[derive(Debug, Default)]
struct Stream {
    content: String,
    refusal: String,
    hidden: usize,
    finish_reason: Option<String>,
    usage: Option<Reported>,
    /// Tools called (a streamed tool call names its function in its first delta).
    tools: Vec<String>,
    /// `data: [DONE]` came.
    done: bool,
}

impl Stream {
    fn event(&mut self, data: &str, key_hint: &str) -> Result<(), AttemptError> {
        if data.trim() == "[DONE]" {
            self.done = true;
            return Ok(());
        }
        let chunk: Value = serde_json::from_str(data).map_err(|e| {
            AttemptError::transient(Fault::MalformedJson, format!("a streamed chunk is not valid JSON: {e}"))
        })?;
        // An error mid-stream (OpenRouter, LiteLLM): classified like an error response, and said as
        // what it is (the HTTP status was a 200).
        if let Some(info) = error_info(&chunk) {
            let what = format!("{} in the stream (after HTTP 200)", info.name());
            let billed = usage(&chunk).or(self.usage).map(Reported::billed);
            return Err(failure_as(&what, info.implied_status(), &info, None, billed, key_hint));
        }
        if let Some(kind) =
            chunk["type"].as_str().filter(|t| ANTHROPIC_EVENTS.contains(t) && chunk.get("choices").is_none())
        {
            return Err(AttemptError::Fatal(LlmError::Permanent {
                status: 200,
                message: format!(
                    "the stream is Anthropic's Messages API event stream (a {kind} event), not chat.completion chunks"
                ),
                hint: "Set provider = \"anthropic\" (with llm.base_url up to /v1)".into(),
            }));
        }
        if let Some(u) = usage(&chunk) {
            self.usage = Some(u);
        }
        let Some(choice) = chunk.pointer("/choices/0") else { return Ok(()) };
        if let Some(info) = choice.get("error").and_then(error_object) {
            let what = format!("{} in the stream (after HTTP 200)", info.name());
            return Err(failure_as(
                &what,
                info.implied_status(),
                &info,
                None,
                self.usage.map(Reported::billed),
                key_hint,
            ));
        }
        let delta = &choice["delta"];
        self.tools.extend(
            delta["tool_calls"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|c| c["function"]["name"].as_str().map(str::to_string)),
        );
        self.content.push_str(&text_of(&delta["content"]).unwrap_or_default());
        self.refusal.push_str(delta["refusal"].as_str().unwrap_or_default());
        self.hidden += hidden_text(delta).len();
        if let Some(r) = choice["finish_reason"].as_str() {
            self.finish_reason = Some(r.to_string());
        }
        Ok(())
    }
}

impl LlmClient for OpenAiClient {
    async fn chat(&self, request: ChatRequest) -> Result<ChatResponse, LlmError> {
        self.layers.call(&request, |n| self.attempt(&request, n)).await
    }
}

/// Headers of [`OpenAiClient::with_call_headers`].
pub(crate) const CALL_HEADER: &str = "x-trajevo-call";
pub(crate) const ATTEMPT_HEADER: &str = "x-trajevo-attempt";
pub(crate) const LABEL_HEADER: &str = "x-trajevo-label";

/// The OpenAI vocabulary of finish reasons: `length` (vLLM and Ollama say it too) is the output limit,
/// `content_filter` a declined answer.
fn parsed(
    content: String,
    refusal: Option<String>,
    hidden_chars: usize,
    finish_reason: Option<String>,
    usage: Option<Reported>,
) -> Parsed {
    let reason = finish_reason.as_deref().unwrap_or_default();
    Parsed {
        content,
        refusal,
        truncated: matches!(reason, "length" | "max_tokens"),
        filtered: matches!(reason, "content_filter" | "safety" | "refusal"),
        finish_reason,
        usage,
        hidden_chars,
        tool_calls: Vec::new(),
    }
}

/// Reasoning text a model sent besides its answer.
fn hidden_text(message: &Value) -> String {
    ["reasoning_content", "reasoning"].iter().filter_map(|k| message[*k].as_str()).collect()
}

/// `usage`, when the response has one with numbers (`prompt_tokens`/`completion_tokens`, or the
/// `input_tokens`/`output_tokens` some proxies pass through). A count left out is derived from
/// `total_tokens` when that is there (exact), else left `None` (to be estimated).
fn usage(value: &Value) -> Option<Reported> {
    let u = value.get("usage").filter(|u| u.is_object())?;
    let n = |keys: &[&str]| keys.iter().find_map(|k| u[*k].as_u64());
    let (prompt, completion) = (n(&["prompt_tokens", "input_tokens"]), n(&["completion_tokens", "output_tokens"]));
    let total = n(&["total_tokens"]);
    let less = |total: Option<u64>, part: Option<u64>| total?.checked_sub(part?);
    let reported = Reported {
        prompt: prompt.or_else(|| less(total, completion)),
        completion: completion.or_else(|| less(total, prompt)),
    };
    (reported.prompt.is_some() || reported.completion.is_some()).then_some(reported)
}

/// The error a body carries: `{"error": {...}}` (or `{"error": "text"}`), or vLLM's flat
/// `{"object": "error", "message": ...}`.
fn error_info(value: &Value) -> Option<ErrorInfo> {
    if let Some(e) = value.get("error").filter(|e| !e.is_null()) {
        return error_object(e);
    }
    (value["object"] == "error").then(|| error_object(value)).flatten()
}

fn error_object(e: &Value) -> Option<ErrorInfo> {
    let text = |v: &Value| match v {
        Value::String(s) => Some(s.clone()),
        Value::Number(n) => Some(n.to_string()),
        _ => None,
    };
    if let Some(s) = e.as_str() {
        return Some(ErrorInfo { message: short(s), ..ErrorInfo::default() });
    }
    // Google's `details`: `[{"@type": ".../google.rpc.ErrorInfo", "reason": "API_KEY_INVALID"}]`.
    let reason = e["details"].as_array().into_iter().flatten().find_map(|d| d["reason"].as_str()).map(str::to_string);
    if !e.is_object() {
        return None;
    }
    // OpenRouter puts the upstream provider's own words in `metadata.raw`.
    let mut message = text(&e["message"]).unwrap_or_else(|| "(no message)".into());
    if let Some(raw) = e.pointer("/metadata/raw").and_then(|r| r.as_str()) {
        message = format!("{message} ({raw})");
    }
    Some(ErrorInfo {
        message: short(&message),
        code: text(&e["code"]),
        kind: text(&e["type"]).or_else(|| text(&e["status"])),
        reason,
    })
}

/// Google's `RetryInfo`: `"retryDelay": "30s"` somewhere in the error's details.
fn google_retry_delay(value: &Value) -> Option<Duration> {
    match value {
        Value::Object(map) => map.iter().find_map(|(k, v)| {
            if k == "retryDelay" {
                v.as_str()?
                    .trim()
                    .strip_suffix('s')?
                    .parse::<f64>()
                    .ok()
                    .filter(|s| s.is_finite() && *s >= 0.0)
                    .map(Duration::from_secs_f64)
            } else {
                google_retry_delay(v)
            }
        }),
        Value::Array(items) => items.iter().find_map(google_retry_delay),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicU64, Ordering};

    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    use super::*;
    use crate::Message;

    /// Serves one endless 200 answer (no Content-Length) and counts the body bytes it got to send.
    async fn flooding_server(sent: Arc<AtomicU64>, head: &'static str) -> String {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let url = format!("http://{}/v1", listener.local_addr().unwrap());
        tokio::spawn(async move {
            let (mut socket, _) = listener.accept().await.unwrap();
            let mut request = [0u8; 4096];
            let _ = socket.read(&mut request).await;
            socket.write_all(head.as_bytes()).await.unwrap();
            let chunk = vec![b' '; 64 << 10];
            // At most 1 GiB, so the test ends even if the client never stops reading.
            for _ in 0..(1 << 14) {
                if socket.write_all(&chunk).await.is_err() {
                    break;
                }
                sent.fetch_add(chunk.len() as u64, Ordering::Relaxed);
            }
        });
        url
    }

    /// Answers one request with `status` and `body`.
    async fn one_answer(status: &'static str, body: String) -> String {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let url = format!("http://{}/v1", listener.local_addr().unwrap());
        tokio::spawn(async move {
            let (mut socket, _) = listener.accept().await.unwrap();
            let mut request = [0u8; 4096];
            let _ = socket.read(&mut request).await;
            let head = format!("HTTP/1.1 {status}\r\ncontent-length: {}\r\nconnection: close\r\n\r\n", body.len());
            let _ = socket.write_all(head.as_bytes()).await;
            let _ = socket.write_all(body.as_bytes()).await;
        });
        url
    }

    fn request() -> ChatRequest {
        ChatRequest {
            key: String::new(),
            label: "mutation".into(),
            model: "m".into(),
            temperature: 1.0,
            messages: vec![Message::user("x")],
        }
    }

    fn options(max_response_bytes: usize) -> ClientOptions {
        ClientOptions { api_key_env: String::new(), max_retries: 0, max_response_bytes, ..ClientOptions::default() }
    }

    #[tokio::test]
    async fn a_refusals_text_is_kept_short() {
        let long = "x".repeat(100_000);
        for body in [format!("{{\"error\": {{\"message\": \"{long}\"}}}}"), long.clone()] {
            let url = one_answer("401 Unauthorized", body).await;
            let client = OpenAiClient::new(&options(1 << 20), &url, Arc::new(CostMeter::new(0.0, 0.0, None))).unwrap();
            match client.chat(request()).await.unwrap_err() {
                LlmError::Permanent { status: 401, message, .. } => {
                    assert_eq!(message.len(), crate::http::MAX_ERROR_CHARS)
                }
                other => panic!("{other:?}"),
            }
        }
    }

    #[tokio::test]
    async fn a_huge_body_is_refused_while_it_streams() {
        for (head, stream) in [
            ("HTTP/1.1 200 OK\r\ncontent-type: application/json\r\nconnection: close\r\n\r\n", false),
            ("HTTP/1.1 200 OK\r\ncontent-type: text/event-stream\r\nconnection: close\r\n\r\n", true),
        ] {
            let sent = Arc::new(AtomicU64::new(0));
            let url = flooding_server(sent.clone(), head).await;
            let options = ClientOptions { stream, ..options(1 << 20) };
            let client = OpenAiClient::new(&options, &url, Arc::new(CostMeter::new(0.0, 0.0, None))).unwrap();
            let err = client.chat(request()).await.unwrap_err();
            match &err {
                LlmError::Exhausted { spent, last } => {
                    assert_eq!(spent.faults, &[Fault::TooLarge]);
                    assert!(last.contains("1048576") && last.contains("llm.max_response_bytes"), "{last}");
                }
                other => panic!("{other:?}"),
            }
            // The connection was dropped at the limit: the server got nowhere near the end of its body
            // (what it sent beyond the limit sits in the socket buffers).
            tokio::time::sleep(Duration::from_millis(100)).await;
            let sent = sent.load(Ordering::Relaxed);
            assert!(sent < 64 << 20, "{sent} bytes were sent: the body was read past the limit");
        }
    }

    #[test]
    fn google_retry_delay_is_found_in_the_details() {
        let v: Value = serde_json::from_str(
            r#"{"error":{"code":429,"status":"RESOURCE_EXHAUSTED","details":[{"@type":"type.googleapis.com/google.rpc.RetryInfo","retryDelay":"31s"}]}}"#,
        )
        .unwrap();
        assert_eq!(google_retry_delay(&v), Some(Duration::from_secs(31)));
    }
}
