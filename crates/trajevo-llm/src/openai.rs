use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::Semaphore;
use trajevo_config::LlmConfig;

use crate::retry::{AttemptError, parse_retry_after, with_retries};
use crate::{ChatRequest, ChatResponse, CostMeter, Fault, LlmClient, LlmError, RetryPolicy};

/// An API key that never shows in Debug output or logs.
#[derive(Clone)]
struct ApiKey(String);

impl fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("ApiKey(***)")
    }
}

/// A client for `POST {base_url}/chat/completions` in the OpenAI format.
#[derive(Debug, Clone)]
pub struct OpenAiClient {
    http: reqwest::Client,
    base_url: String,
    key: Option<ApiKey>,
    key_env: String,
    policy: RetryPolicy,
    permits: Arc<Semaphore>,
    meter: Arc<CostMeter>,
    max_response_bytes: usize,
    /// Until one answer came back, a connection failure means a wrong URL (fatal), not a blip.
    reached: Arc<AtomicBool>,
    /// Send the call's key and attempt as `X-Trajevo-Call` / `X-Trajevo-Attempt` (for the mock, whose
    /// answers depend on them; not sent to real providers).
    call_headers: bool,
}

impl OpenAiClient {
    /// Reads the key from the environment variable the config names (none when it is empty).
    pub fn new(config: &LlmConfig, base_url: &str, meter: Arc<CostMeter>) -> Result<OpenAiClient, LlmError> {
        let key = if config.api_key_env.is_empty() {
            None
        } else {
            match std::env::var(&config.api_key_env) {
                Ok(k) if !k.trim().is_empty() => Some(ApiKey(k.trim().to_string())),
                _ => {
                    return Err(LlmError::Setup(format!(
                        "the environment variable {} (llm.api_key_env) holds no API key; export it, or set \
                         llm.api_key_env = \"\" for a server that needs none (Ollama, vLLM, llama.cpp)",
                        config.api_key_env
                    )));
                }
            }
        };
        let http = reqwest::Client::builder()
            .timeout(Duration::from_secs_f64(config.request_timeout_s))
            .connect_timeout(Duration::from_secs(10))
            .build()
            .map_err(|e| LlmError::Setup(format!("HTTP client: {e}")))?;
        Ok(OpenAiClient {
            http,
            base_url: base_url.trim_end_matches('/').to_string(),
            key,
            key_env: config.api_key_env.clone(),
            policy: RetryPolicy::new(config.max_retries),
            permits: Arc::new(Semaphore::new(config.max_concurrency.max(1))),
            meter,
            max_response_bytes: config.max_response_bytes,
            reached: Arc::new(AtomicBool::new(false)),
            call_headers: false,
        })
    }

    /// Sends the call's key and attempt number along (see [`MockServer`](crate::MockServer)).
    pub fn with_call_headers(mut self) -> OpenAiClient {
        self.call_headers = true;
        self
    }

    pub fn with_policy(mut self, policy: RetryPolicy) -> OpenAiClient {
        self.policy = policy;
        self
    }

    pub fn meter(&self) -> &Arc<CostMeter> {
        &self.meter
    }

    async fn attempt(&self, request: &ChatRequest, attempt: u32) -> Result<(String, u64, u64), AttemptError> {
        let url = format!("{}/chat/completions", self.base_url);
        let body = serde_json::json!({
            "model": request.model,
            "messages": request.messages,
            "temperature": request.temperature,
        });
        let mut builder = self.http.post(&url).json(&body);
        if let Some(key) = &self.key {
            builder = builder.bearer_auth(&key.0);
        }
        if self.call_headers {
            builder = builder.header(CALL_HEADER, &request.key).header(ATTEMPT_HEADER, attempt);
        }
        let transient = |fault, message: String| AttemptError::Transient { fault, retry_after: None, message };
        let mut response = match builder.send().await {
            Ok(r) => r,
            Err(e) if e.is_timeout() => return Err(transient(Fault::Timeout, format!("no answer from {url} in time"))),
            Err(e) if !self.reached.load(Ordering::Relaxed) && (e.is_connect() || e.is_request()) => {
                return Err(AttemptError::Fatal(LlmError::Permanent {
                    status: 0,
                    message: format!("cannot connect to {url}: {}", error_chain(&e)),
                    hint: "Check llm.base_url (it should end in the API version, e.g. https://api.openai.com/v1) \
                           and that the server is running."
                        .into(),
                }));
            }
            Err(e) => return Err(transient(Fault::Connection, error_chain(&e))),
        };
        self.reached.store(true, Ordering::Relaxed);
        let status = response.status();
        let retry_after =
            response.headers().get("retry-after").and_then(|v| v.to_str().ok()).and_then(parse_retry_after);
        // Read the body with a size bound.
        let mut bytes = Vec::new();
        loop {
            match response.chunk().await {
                Ok(Some(chunk)) => {
                    if bytes.len() + chunk.len() > self.max_response_bytes {
                        return Err(transient(
                            Fault::TooLarge,
                            format!(
                                "response over the {} byte limit (llm.max_response_bytes)",
                                self.max_response_bytes
                            ),
                        ));
                    }
                    bytes.extend_from_slice(&chunk);
                }
                Ok(None) => break,
                Err(e) if e.is_timeout() => {
                    return Err(transient(Fault::Timeout, "timed out reading the answer".into()));
                }
                Err(e) => {
                    return Err(transient(
                        Fault::Connection,
                        format!("connection lost mid-answer: {}", error_chain(&e)),
                    ));
                }
            }
        }
        let text = String::from_utf8_lossy(&bytes);
        if !status.is_success() {
            // Shown to the user and journaled: the provider's words, within reason.
            let message: String =
                api_message(&text).unwrap_or_else(|| text.to_string()).chars().take(MAX_ERROR_CHARS).collect();
            let code = status.as_u16();
            if code == 429 && text.contains("insufficient_quota") {
                return Err(AttemptError::Fatal(LlmError::Permanent {
                    status: code,
                    message,
                    hint: "The account has no quota left: add credit, or use another key or provider.".into(),
                }));
            }
            if matches!(code, 408 | 409 | 425 | 429) || status.is_server_error() {
                let fault = if code == 429 {
                    Fault::RateLimited
                } else if code == 408 {
                    Fault::Timeout
                } else {
                    Fault::ServerError
                };
                return Err(AttemptError::Transient { fault, retry_after, message: format!("HTTP {code}: {message}") });
            }
            let hint = match code {
                401 => format!("Check the API key in ${} (llm.api_key_env).", self.key_env),
                403 => "The key has no access to this model or endpoint.".into(),
                404 => "Model or URL not found: check llm.model and llm.base_url (it should end in /v1 or the provider's equivalent).".into(),
                400 | 422 => "The request was rejected: check llm.model, llm.temperature and that the endpoint is OpenAI-compatible.".into(),
                _ => "Check the llm section of the config.".into(),
            };
            return Err(AttemptError::Fatal(LlmError::Permanent { status: code, message, hint }));
        }
        let value: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| transient(Fault::MalformedJson, format!("the answer is not valid JSON: {e}")))?;
        let Some(content) = value.pointer("/choices/0/message/content").and_then(|c| c.as_str()) else {
            return Err(transient(Fault::EmptyChoices, "the answer has no choices[0].message.content".into()));
        };
        let usage = |key: &str| value.pointer(&format!("/usage/{key}")).and_then(|v| v.as_u64()).unwrap_or(0);
        Ok((content.to_string(), usage("prompt_tokens"), usage("completion_tokens")))
    }
}

impl LlmClient for OpenAiClient {
    async fn chat(&self, request: ChatRequest) -> Result<ChatResponse, LlmError> {
        let _permit = self.permits.acquire().await.expect("semaphore never closed");
        self.meter.admit()?;
        let started = Instant::now();
        let result = with_retries(&self.policy, |n| self.attempt(&request, n)).await;
        self.meter.settle(request.operator, result, started.elapsed().as_secs_f64())
    }
}

/// Headers of [`OpenAiClient::with_call_headers`].
pub(crate) const CALL_HEADER: &str = "x-trajevo-call";
pub(crate) const ATTEMPT_HEADER: &str = "x-trajevo-attempt";

/// Longest error text kept from a provider's refusal.
const MAX_ERROR_CHARS: usize = 500;

/// The provider's own error message, when the body has the usual `{"error": {"message": ...}}`.
fn api_message(body: &str) -> Option<String> {
    let v: serde_json::Value = serde_json::from_str(body).ok()?;
    let e = v.get("error")?;
    e.get("message").and_then(|m| m.as_str()).map(str::to_string).or_else(|| e.as_str().map(str::to_string))
}

fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::AtomicU64;

    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    use super::*;
    use crate::{Message, Operator};

    /// Serves one endless 200 answer (no Content-Length) and counts the body bytes it got to send.
    async fn flooding_server(sent: Arc<AtomicU64>) -> String {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let url = format!("http://{}/v1", listener.local_addr().unwrap());
        tokio::spawn(async move {
            let (mut socket, _) = listener.accept().await.unwrap();
            let mut request = [0u8; 4096];
            let _ = socket.read(&mut request).await;
            let head = "HTTP/1.1 200 OK\r\ncontent-type: application/json\r\nconnection: close\r\n\r\n";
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
            operator: Operator::Mutation,
            model: "m".into(),
            temperature: 1.0,
            messages: vec![Message::user("x")],
        }
    }

    fn config(max_response_bytes: usize) -> LlmConfig {
        LlmConfig { api_key_env: String::new(), max_retries: 0, max_response_bytes, ..LlmConfig::default() }
    }

    #[tokio::test]
    async fn a_refusals_text_is_kept_short() {
        let long = "x".repeat(100_000);
        for body in [format!("{{\"error\": {{\"message\": \"{long}\"}}}}"), long.clone()] {
            let url = one_answer("401 Unauthorized", body).await;
            let client = OpenAiClient::new(&config(1 << 20), &url, Arc::new(CostMeter::new(0.0, 0.0, None))).unwrap();
            match client.chat(request()).await.unwrap_err() {
                LlmError::Permanent { status: 401, message, .. } => assert_eq!(message.len(), MAX_ERROR_CHARS),
                other => panic!("{other:?}"),
            }
        }
    }

    #[tokio::test]
    async fn a_huge_body_is_refused_while_it_streams() {
        let sent = Arc::new(AtomicU64::new(0));
        let url = flooding_server(sent.clone()).await;
        let config = LlmConfig {
            api_key_env: String::new(),
            max_retries: 0,
            max_response_bytes: 1 << 20,
            ..LlmConfig::default()
        };
        let client = OpenAiClient::new(&config, &url, Arc::new(CostMeter::new(0.0, 0.0, None))).unwrap();
        let request = ChatRequest {
            key: String::new(),
            operator: Operator::Mutation,
            model: "m".into(),
            temperature: 1.0,
            messages: vec![Message::user("x")],
        };
        let err = client.chat(request).await.unwrap_err();
        match &err {
            LlmError::Exhausted { faults, last, .. } => {
                assert_eq!(faults, &[Fault::TooLarge]);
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
