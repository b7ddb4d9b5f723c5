//! An OpenAI-compatible mock LLM over HTTP, for the quickstart demo and the tests. Prompts that ask
//! for code get a valid heuristic built from a small pool of real strategies with randomised
//! constants; prompts that ask for an answer without code (reflections) get short hints. Latency and
//! faults (429 with or without `Retry-After`, 500, slow answers, malformed JSON, answers without code)
//! are injected at the configured rates.
//!
//! Everything is a function of the request and the seed, never of the order requests arrive in: the
//! answer of the model, the messages and the call's key (header `X-Trajevo-Call`), and the faults of
//! that plus the attempt number (header `X-Trajevo-Attempt`, else how often this very request came
//! before). So a run is reproducible, and a resumed run continues it exactly. (Only `created` is the
//! time of the answer; streaming or not changes the form of an answer, never its content.)
//!
//! It is the reference others test against, so it speaks OpenAI's schema strictly (checked with the
//! official `openai` Python client by `tests/conformance.rs`): completions carry `id`, `object`,
//! `created`, `model`, `system_fingerprint`, `choices` (with `message.refusal`, `logprobs`,
//! `finish_reason`) and `usage`; errors are JSON `{"error": {"message", "type", "param", "code"}}`;
//! `"stream": true` is answered with server-sent `chat.completion.chunk`s (and a usage chunk when
//! `stream_options.include_usage` asks); `GET /v1/models` lists a model.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use trajevo_types::SplitMix64;

use crate::MockOptions;
use crate::openai::{ATTEMPT_HEADER, CALL_HEADER, LABEL_HEADER};

/// A running mock server; stopped when dropped.
pub struct MockServer {
    addr: SocketAddr,
    state: Arc<MockState>,
    task: tokio::task::JoinHandle<()>,
}

struct MockState {
    config: MockOptions,
    requests: AtomicU64,
    /// Requests seen per identity, the attempt number of clients that do not send it.
    seen: Mutex<HashMap<u64, u32>>,
}

impl MockServer {
    /// Listens on 127.0.0.1:`port` (0 = any free port).
    pub async fn start(config: MockOptions, port: u16) -> std::io::Result<MockServer> {
        let listener = tokio::net::TcpListener::bind(("127.0.0.1", port)).await?;
        let addr = listener.local_addr()?;
        let state = Arc::new(MockState { config, requests: AtomicU64::new(0), seen: Mutex::new(HashMap::new()) });
        let app = axum::Router::new()
            .route("/v1/chat/completions", post(chat))
            .route("/v1/models", get(models))
            .route("/v1/models/{model}", get(model))
            .fallback(not_found)
            .with_state(state.clone());
        let task = tokio::spawn(async move {
            let _ = axum::serve(listener, app).await;
        });
        Ok(MockServer { addr, state, task })
    }

    /// The base URL to put in `llm.base_url`.
    pub fn base_url(&self) -> String {
        format!("http://{}/v1", self.addr)
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Requests received so far (faulty ones included).
    pub fn requests(&self) -> u64 {
        self.state.requests.load(Ordering::Relaxed)
    }

    /// Serves until the task ends (for `trajevo-rs mock-llm`).
    pub async fn wait(self) {
        let _ = (&mut { self }.task).await;
    }
}

impl Drop for MockServer {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// The mock's draws: SplitMix64 (`trajevo-types`), a stream per (seed, n), its first draw skipped.
struct Rng(SplitMix64);

impl Rng {
    fn new(seed: u64, n: u64) -> Rng {
        let mut r = Rng(SplitMix64::from_state(seed ^ n.wrapping_mul(trajevo_types::rng::GOLDEN_GAMMA)));
        r.next();
        r
    }

    fn next(&mut self) -> u64 {
        self.0.next_u64()
    }

    fn unit(&mut self) -> f64 {
        self.0.unit()
    }

    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    fn pick(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// FNV-1a over the parts (each followed by a separator), 64 bits: stable across platforms and
/// versions, unlike std's hasher.
fn fnv(parts: &[&[u8]]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for part in parts {
        for &b in part.iter().chain(&[0xff]) {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

/// What makes a request the one it is: model, temperature, messages and the call's key.
fn identity(request: &serde_json::Value, key: &str) -> u64 {
    let model = request["model"].as_str().unwrap_or_default();
    let temperature = request["temperature"].as_f64().unwrap_or_default().to_bits().to_le_bytes();
    let mut parts: Vec<&[u8]> = vec![model.as_bytes(), &temperature, key.as_bytes()];
    for m in request["messages"].as_array().into_iter().flatten() {
        parts.push(m["role"].as_str().unwrap_or_default().as_bytes());
        parts.push(m["content"].as_str().unwrap_or_default().as_bytes());
    }
    fnv(&parts)
}

async fn chat(State(state): State<Arc<MockState>>, headers: HeaderMap, body: String) -> Response {
    state.requests.fetch_add(1, Ordering::Relaxed);
    let c = &state.config;
    tokio::time::sleep(Duration::from_millis(c.latency_ms)).await;
    let request: serde_json::Value = match serde_json::from_str(&body) {
        Ok(v) => v,
        Err(e) => {
            return api_error(
                StatusCode::BAD_REQUEST,
                "invalid_request_error",
                None,
                &format!("the body is not JSON: {e}"),
            );
        }
    };
    // `model = "status-401"` (and so on) answers with that error: a way for tests to reach every
    // permanent-error path. `status-429-quota` is OpenAI's out-of-quota 429.
    if let Some(code) = request["model"].as_str().and_then(|m| m.strip_prefix("status-")) {
        return refusal_by_status(code);
    }
    let header = |name: &str| headers.get(name).and_then(|v| v.to_str().ok());
    let id = identity(&request, header(CALL_HEADER).unwrap_or_default());
    let attempt = match header(ATTEMPT_HEADER).and_then(|a| a.parse::<u32>().ok()) {
        Some(a) => a,
        None => {
            let mut seen = state.seen.lock().expect("mock lock");
            let n = seen.entry(id).or_insert(0);
            *n += 1;
            *n - 1
        }
    };
    // Faults: a stream of their own per attempt, each drawn in a fixed order.
    let mut faults = Rng::new(c.seed ^ id, 1 + u64::from(attempt));
    let draws: Vec<f64> = (0..9).map(|_| faults.unit()).collect();
    let [f429, f500, fslow, fmal, freset, fempty, fbig, half, which] = draws[..] else { unreachable!() };
    if f429 < c.rate_429 {
        let mut headers = HeaderMap::new();
        // Half of the 429s say when to come back, half do not.
        if c.retry_after_s >= 0 && half < 0.5 {
            headers.insert(header::RETRY_AFTER, HeaderValue::from(c.retry_after_s));
        }
        let error = api_error(
            StatusCode::TOO_MANY_REQUESTS,
            "requests",
            Some("rate_limit_exceeded"),
            "Rate limit reached (mock)",
        );
        return (headers, error).into_response();
    }
    if f500 < c.rate_500 {
        let status = [StatusCode::INTERNAL_SERVER_ERROR, StatusCode::BAD_GATEWAY, StatusCode::SERVICE_UNAVAILABLE]
            [(which * 3.0) as usize % 3];
        return api_error(status, "server_error", None, "The server had an error while processing your request (mock)");
    }
    if fslow < c.rate_slow {
        tokio::time::sleep(Duration::from_millis(c.slow_ms)).await;
    }
    let shape = Shape::of(&request, format!("mock-{id:016x}"));
    if freset < c.rate_reset {
        return shape.reset();
    }
    if fempty < c.rate_empty_choices {
        return shape.empty();
    }
    if fbig < c.rate_oversize {
        return shape.answer("x".repeat(2 << 20), 1);
    }
    if fmal < c.rate_malformed {
        return shape.malformed();
    }
    let prompt: String = request["messages"]
        .as_array()
        .map(|m| m.iter().filter_map(|x| x["content"].as_str()).collect::<Vec<_>>().join("\n"))
        .unwrap_or_default();
    // The answer: the same at every attempt of this request.
    let mut rng = Rng::new(c.seed ^ id, 0);
    let hints_wanted = wants_hints(&prompt, header(LABEL_HEADER));
    let content = if rng.unit() < c.rate_no_code && !hints_wanted {
        "I would improve the heuristic by considering the social context of each pedestrian.".to_string()
    } else {
        answer(hints_wanted, &mut rng, &Lengths::of(&prompt))
    };
    let prompt_tokens = (prompt.len() / 4) as u64;
    shape.answer(content, prompt_tokens)
}

/// A JSON error body in OpenAI's shape: `{"error": {"message", "type", "param", "code"}}`.
fn api_error(status: StatusCode, kind: &str, code: Option<&str>, message: &str) -> Response {
    let body = serde_json::json!({"error": {"message": message, "type": kind, "param": null, "code": code}});
    (status, Json(body)).into_response()
}

/// `model = "status-<code>"`: the error a real provider sends with that status.
fn refusal_by_status(code: &str) -> Response {
    let (status, kind, code, message) = match code {
        "429-quota" => (
            429,
            "insufficient_quota",
            Some("insufficient_quota"),
            "You exceeded your current quota, please check your plan and billing details (mock)",
        ),
        "401" => (401, "invalid_request_error", Some("invalid_api_key"), "Incorrect API key provided (mock)"),
        "403" => (
            403,
            "invalid_request_error",
            Some("unsupported_country_region_territory"),
            "Country, region, or territory not supported (mock)",
        ),
        "404" => (
            404,
            "invalid_request_error",
            Some("model_not_found"),
            "The model does not exist or you do not have access to it (mock)",
        ),
        "400" => (400, "invalid_request_error", None, "Invalid request (mock)"),
        other => (other.parse().unwrap_or(500), "server_error", None, "refused by the mock"),
    };
    api_error(StatusCode::from_u16(status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR), kind, code, message)
}

/// How a completion is put: whole (`chat.completion`) or, when the request asked for `stream`, as
/// server-sent `chat.completion.chunk`s.
struct Shape {
    id: String,
    model: String,
    created: u64,
    stream: bool,
    include_usage: bool,
}

/// Sent with every completion, as OpenAI does (its value names the mock's "backend").
const FINGERPRINT: &str = "fp_trajevo_mock";

impl Shape {
    fn of(request: &serde_json::Value, id: String) -> Shape {
        Shape {
            id,
            model: request["model"].as_str().unwrap_or("mock").to_string(),
            created: std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs()),
            stream: request["stream"].as_bool().unwrap_or(false),
            include_usage: request["stream_options"]["include_usage"].as_bool().unwrap_or(false),
        }
    }

    fn usage(prompt_tokens: u64, completion_tokens: u64) -> serde_json::Value {
        serde_json::json!({"prompt_tokens": prompt_tokens, "completion_tokens": completion_tokens, "total_tokens": prompt_tokens + completion_tokens})
    }

    fn chunk(&self, choices: serde_json::Value, usage: Option<serde_json::Value>) -> String {
        let mut chunk = serde_json::json!({
            "id": self.id, "object": "chat.completion.chunk", "created": self.created, "model": self.model,
            "system_fingerprint": FINGERPRINT, "choices": choices,
        });
        if let Some(u) = usage {
            chunk["usage"] = u;
        }
        format!("data: {chunk}\n\n")
    }

    fn events(parts: Vec<Result<String, std::io::Error>>) -> Response {
        (
            [(header::CONTENT_TYPE, "text/event-stream"), (header::CACHE_CONTROL, "no-cache")],
            axum::body::Body::from_stream(futures_util::stream::iter(parts)),
        )
            .into_response()
    }

    /// The answer, with its usage (completion tokens: characters / 4).
    fn answer(&self, content: String, prompt_tokens: u64) -> Response {
        let completion_tokens = (content.len() / 4) as u64;
        let usage = Shape::usage(prompt_tokens, completion_tokens);
        if !self.stream {
            return Json(serde_json::json!({
                "id": self.id, "object": "chat.completion", "created": self.created, "model": self.model,
                "system_fingerprint": FINGERPRINT,
                "choices": [{"index": 0, "message": {"role": "assistant", "content": content, "refusal": null}, "logprobs": null, "finish_reason": "stop"}],
                "usage": usage,
            }))
            .into_response();
        }
        let mut parts = vec![Ok(self.chunk(
            serde_json::json!([{"index": 0, "delta": {"role": "assistant", "content": "", "refusal": null}, "logprobs": null, "finish_reason": null}]),
            self.include_usage.then_some(serde_json::Value::Null),
        ))];
        // Pieces of about 64 characters, on character boundaries.
        let chars: Vec<char> = content.chars().collect();
        for piece in chars.chunks(64) {
            let piece: String = piece.iter().collect();
            parts.push(Ok(self.chunk(
                serde_json::json!([{"index": 0, "delta": {"content": piece}, "logprobs": null, "finish_reason": null}]),
                self.include_usage.then_some(serde_json::Value::Null),
            )));
        }
        parts.push(Ok(self.chunk(
            serde_json::json!([{"index": 0, "delta": {}, "logprobs": null, "finish_reason": "stop"}]),
            self.include_usage.then_some(serde_json::Value::Null),
        )));
        if self.include_usage {
            parts.push(Ok(self.chunk(serde_json::json!([]), Some(usage))));
        }
        parts.push(Ok("data: [DONE]\n\n".into()));
        Shape::events(parts)
    }

    /// No choice at all (billed, as a real provider's would be).
    fn empty(&self) -> Response {
        if self.stream {
            let usage = self.include_usage.then(|| Shape::usage(1, 0));
            return Shape::events(vec![Ok(self.chunk(serde_json::json!([]), usage)), Ok("data: [DONE]\n\n".into())]);
        }
        Json(serde_json::json!({
            "id": self.id, "object": "chat.completion", "created": self.created, "model": self.model,
            "system_fingerprint": FINGERPRINT, "choices": [], "usage": Shape::usage(1, 0),
        }))
        .into_response()
    }

    /// The start of an answer, then the connection drops.
    fn reset(&self) -> Response {
        let start = if self.stream {
            self.chunk(serde_json::json!([{"index": 0, "delta": {"role": "assistant", "content": "```python\nimport"}, "logprobs": null, "finish_reason": null}]), None)
        } else {
            format!(
                r#"{{"id":"{}","object":"chat.completion","created":{},"choices":[{{"message":{{"content":"```python\nimport"#,
                self.id, self.created
            )
        };
        let parts: Vec<Result<String, std::io::Error>> = vec![Ok(start), Err(std::io::Error::other("reset"))];
        let kind = if self.stream { "text/event-stream" } else { "application/json" };
        ([(header::CONTENT_TYPE, kind)], axum::body::Body::from_stream(futures_util::stream::iter(parts)))
            .into_response()
    }

    /// A body cut in the middle of its JSON (the whole of what is sent).
    fn malformed(&self) -> Response {
        if self.stream {
            return Shape::events(vec![
                Ok(r#"data: {"id":"mock","object":"chat.completion.chunk","choices":[{"delta":{"content":"def predi"#
                    .to_string()
                    + "\n\n"),
                Ok("data: [DONE]\n\n".into()),
            ]);
        }
        ([(header::CONTENT_TYPE, "application/json")], r#"{"id":"mock","choices":[{"message":{"content":"def predi"#)
            .into_response()
    }
}

/// `GET /v1/models`: the mock answers to any model name; it lists one.
async fn models() -> Response {
    Json(serde_json::json!({"object": "list", "data": [model_object("mock")]})).into_response()
}

async fn model(axum::extract::Path(id): axum::extract::Path<String>) -> Response {
    Json(model_object(&id)).into_response()
}

fn model_object(id: &str) -> serde_json::Value {
    serde_json::json!({"id": id, "object": "model", "created": 1_700_000_000, "owned_by": "trajevo-rs"})
}

async fn not_found(uri: axum::http::Uri) -> Response {
    api_error(
        StatusCode::NOT_FOUND,
        "invalid_request_error",
        Some("unknown_url"),
        &format!("Unknown request URL: {} (mock)", uri.path()),
    )
}

/// Whether a call wants hints (a reflection) rather than code: its label says so (`X-Trajevo-Label:
/// reflection`, which trajevo-rs's own client sends); a request without one (the official `openai`
/// client of the conformance suite, the command provider's example script) is judged by its prompt,
/// which asks for an answer without code.
fn wants_hints(prompt: &str, label: Option<&str>) -> bool {
    match label {
        Some(label) => label == "reflection",
        None => prompt.contains("without code"),
    }
}

/// Hints for a reflection, else a heuristic.
fn answer(hints_wanted: bool, rng: &mut Rng, lengths: &Lengths) -> String {
    if hints_wanted {
        hints(rng)
    } else {
        format!("Here is an improved heuristic.\n\n```python\n{}```\n", heuristic(rng, lengths))
    }
}

/// The observed and predicted frames a prompt states (`observed for 8 frames`, `predict their next
/// 12 frames`), as a model would read them; the benchmark's 8 and 12 when it states none.
struct Lengths {
    obs: usize,
    pred: usize,
}

impl Lengths {
    fn of(prompt: &str) -> Lengths {
        let after = |marker: &str| -> Option<usize> {
            let rest = &prompt[prompt.find(marker)? + marker.len()..];
            rest.split_whitespace().next()?.parse().ok()
        };
        Lengths { obs: after("observed for ").unwrap_or(8), pred: after("predict their next ").unwrap_or(12) }
    }
}

/// The mock's answer to a prompt of the call `key`, without the server (for `trajevo-rs mock-answer`
/// and the command provider's example script): a function of its arguments.
pub fn mock_answer(prompt: &str, key: &str, seed: u64) -> String {
    let mut rng = Rng::new(seed ^ fnv(&[key.as_bytes(), prompt.as_bytes()]), 0);
    answer(wants_hints(prompt, None), &mut rng, &Lengths::of(prompt))
}

const HINTS: &[&str] = &[
    "Average the velocity over the last few observed steps instead of using only the last displacement: it removes jitter.",
    "Spread the 20 samples over a range of headings; most scenes reward at least one slightly turning hypothesis.",
    "Use a few speed scales below and above the observed speed: pedestrians often slow down.",
    "Dampen the velocity over the horizon; long extrapolations overshoot.",
    "Keep sample 0 as the plain constant-velocity guess; it wins most scenes.",
    "Combine heading and speed variations in a grid so the samples cover both kinds of error.",
];

fn hints(rng: &mut Rng) -> String {
    let a = rng.pick(HINTS.len());
    let b = (a + 1 + rng.pick(HINTS.len() - 1)) % HINTS.len();
    format!("1. {}\n2. {}", HINTS[a], HINTS[b])
}

/// A valid heuristic from the strategy pool, with random constants, for scenes of `lengths`.
fn heuristic(rng: &mut Rng, lengths: &Lengths) -> String {
    // Velocity over the last k steps: at most what the observation has.
    let k = (1 + rng.pick(4)).min(lengths.obs.max(2) - 1);
    let end = lengths.pred + 1;
    match rng.pick(4) {
        0 => {
            let (lo, hi, damp) = (rng.range(0.6, 0.95), rng.range(1.0, 1.3), rng.range(0.9, 1.0));
            format!(
                r#"import numpy as np


def predict_trajectory(trajectory: np.ndarray) -> np.ndarray:
    """Velocity averaged over the last {k} steps, 20 speed scales, damped over the horizon."""
    v = (trajectory[:, -1] - trajectory[:, -1 - {k}]) / {k}
    scales = np.linspace({lo:.3}, {hi:.3}, 20)
    steps = np.cumsum({damp:.3} ** np.arange(1, {end}))
    start = trajectory[:, -1][None, :, None, :]
    return start + scales[:, None, None, None] * v[None, :, None, :] * steps[None, None, :, None]
"#
            )
        }
        1 => {
            let spread = rng.range(8.0, 40.0);
            format!(
                r#"import numpy as np


def predict_trajectory(trajectory: np.ndarray) -> np.ndarray:
    """Velocity averaged over the last {k} steps, rotated by 20 evenly spread headings."""
    v = (trajectory[:, -1] - trajectory[:, -1 - {k}]) / {k}
    angles = np.deg2rad(np.linspace(-{spread:.1}, {spread:.1}, 20))
    order = np.argsort(np.abs(angles), kind="stable")
    angles = angles[order]
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    rotated = np.stack([c * v[None, :, 0] - s * v[None, :, 1], s * v[None, :, 0] + c * v[None, :, 1]], axis=-1)
    steps = np.arange(1, {end})[None, None, :, None]
    return trajectory[:, -1][None, :, None, :] + rotated[:, :, None, :] * steps
"#
            )
        }
        2 => {
            let (spread, lo, hi) = (rng.range(8.0, 30.0), rng.range(0.7, 0.95), rng.range(1.0, 1.25));
            format!(
                r#"import numpy as np


def predict_trajectory(trajectory: np.ndarray) -> np.ndarray:
    """A 5 x 4 grid of headings and speed scales around the averaged velocity."""
    v = (trajectory[:, -1] - trajectory[:, -1 - {k}]) / {k}
    angles = np.repeat(np.deg2rad(np.array([0.0, -{spread:.1}, {spread:.1}, -{spread:.1} / 2, {spread:.1} / 2])), 4)
    scales = np.tile(np.array([1.0, {lo:.3}, {hi:.3}, ({lo:.3} + 1.0) / 2]), 5)
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    rotated = np.stack([c * v[None, :, 0] - s * v[None, :, 1], s * v[None, :, 0] + c * v[None, :, 1]], axis=-1)
    rotated = rotated * scales[:, None, None]
    steps = np.arange(1, {end})[None, None, :, None]
    return trajectory[:, -1][None, :, None, :] + rotated[:, :, None, :] * steps
"#
            )
        }
        _ => {
            let sigma = rng.range(10.0, 35.0);
            format!(
                r#"import numpy as np


def predict_trajectory(trajectory: np.ndarray) -> np.ndarray:
    """Constant velocity (averaged over {k} steps) with random headings, N(0, {sigma:.1} deg); sample 0 unrotated."""
    v = (trajectory[:, -1] - trajectory[:, -1 - {k}]) / {k}
    angles = np.deg2rad(np.random.normal(0, {sigma:.1}, 20))
    angles[0] = 0.0
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    rotated = np.stack([c * v[None, :, 0] + s * v[None, :, 1], -s * v[None, :, 0] + c * v[None, :, 1]], axis=-1)
    steps = np.arange(1, {end})[None, None, :, None]
    return trajectory[:, -1][None, :, None, :] + rotated[:, :, None, :] * steps
"#
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::{ChatRequest, ClientOptions, CostMeter, LlmClient, LlmError, Message, OpenAiClient, RetryPolicy};

    fn client(server: &MockServer, retries: u32) -> OpenAiClient {
        let options = ClientOptions { api_key_env: String::new(), ..ClientOptions::default() };
        let meter = Arc::new(CostMeter::new(1.0, 1.0, None));
        let policy =
            RetryPolicy { max_retries: retries, base: Duration::from_millis(1), max_delay: Duration::from_millis(5) };
        OpenAiClient::new(&options, &server.base_url(), meter).unwrap().with_policy(policy).with_call_headers()
    }

    fn request(text: &str) -> ChatRequest {
        ChatRequest {
            key: String::new(),
            label: "mutation".into(),
            model: "m".into(),
            temperature: 1.0,
            messages: vec![Message::user(text)],
        }
    }

    #[tokio::test]
    async fn answers_code_or_hints() {
        let server = MockServer::start(MockOptions { latency_ms: 0, ..MockOptions::default() }, 0).await.unwrap();
        let c = client(&server, 0);
        let code = c.chat(request("Write a heuristic.")).await.unwrap();
        assert!(
            code.content.contains("```python\nimport numpy as np") && code.content.contains("def predict_trajectory")
        );
        assert!(code.prompt_tokens > 0 && code.completion_tokens > 0 && code.cost_usd > 0.0);
        // A reflection is told by its label, whatever its prompt says.
        let reflection = ChatRequest { label: "reflection".into(), ..request("Compare them.") };
        let hints = c.chat(reflection).await.unwrap();
        assert!(hints.content.starts_with("1. ") && !hints.content.contains("```"), "{}", hints.content);
        let mutation = c.chat(request("Compare them. Answer in plain text, without code.")).await.unwrap();
        assert!(mutation.content.contains("def predict_trajectory"), "{}", mutation.content);
    }

    /// A request without a label (a real client's) is judged by its prompt.
    #[test]
    fn without_a_label_the_prompt_tells_a_reflection() {
        assert!(wants_hints("Answer in plain text, without code.", None));
        assert!(!wants_hints("Write a heuristic.", None));
        assert!(!wants_hints("Answer in plain text, without code.", Some("mutation")));
    }

    /// Issue 16, 7: an answer depends on the request (and the seed), not on when it arrives.
    #[tokio::test]
    async fn answers_depend_on_the_request_not_on_the_arrival_order() {
        let config = MockOptions { latency_ms: 0, rate_429: 0.3, retry_after_s: 0, ..MockOptions::default() };
        let prompts: Vec<String> = (0..6).map(|i| format!("Write a heuristic, variant {i}.")).collect();
        let mut answers = Vec::new();
        for order in [vec![0, 1, 2, 3, 4, 5], vec![5, 3, 1, 0, 2, 4]] {
            let server = MockServer::start(config.clone(), 0).await.unwrap();
            let c = client(&server, 20);
            let mut got = vec![String::new(); prompts.len()];
            for i in order {
                got[i] = c.chat(request(&prompts[i])).await.unwrap().content;
            }
            answers.push((got, c.meter().totals().retries));
        }
        assert_eq!(answers[0], answers[1]);
        assert!(answers[0].0.iter().collect::<std::collections::HashSet<_>>().len() > 1);
    }

    /// The initial population's calls share one prompt: their keys tell them apart.
    #[tokio::test]
    async fn calls_with_one_prompt_differ_by_their_key() {
        let server = MockServer::start(MockOptions { latency_ms: 0, ..MockOptions::default() }, 0).await.unwrap();
        let c = client(&server, 0);
        let ask = |key: &str| {
            let mut r = request("Write a heuristic.");
            r.key = key.into();
            c.chat(r)
        };
        let (a, b, again) = (ask("init/0").await.unwrap(), ask("init/1").await.unwrap(), ask("init/0").await.unwrap());
        assert_ne!(a.content, b.content);
        assert_eq!(a.content, again.content);
        assert_eq!(mock_answer("p", "init/0", 7), mock_answer("p", "init/0", 7));
        assert_ne!(mock_answer("p", "init/0", 7), mock_answer("p", "init/1", 7));
    }

    #[tokio::test]
    async fn injected_faults_are_retried_and_counted() {
        let config = MockOptions {
            latency_ms: 0,
            rate_429: 0.3,
            retry_after_s: 0,
            rate_500: 0.2,
            rate_malformed: 0.1,
            ..MockOptions::default()
        };
        let server = MockServer::start(config, 0).await.unwrap();
        let c = client(&server, 20);
        for _ in 0..20 {
            c.chat(request("code please")).await.unwrap();
        }
        let totals = c.meter().totals();
        assert_eq!(totals.calls, 20);
        assert!(totals.retries > 0, "{totals:?}");
        assert_eq!(server.requests(), 20 + totals.retries);
        assert!(
            totals.faults.keys().all(|f| matches!(
                f,
                crate::Fault::RateLimited | crate::Fault::ServerError | crate::Fault::MalformedJson
            ))
        );
    }

    #[tokio::test]
    async fn unreachable_server_fails_fast_with_a_hint() {
        let server = MockServer::start(MockOptions::default(), 0).await.unwrap();
        let url = server.base_url();
        drop(server);
        tokio::time::sleep(Duration::from_millis(50)).await;
        let options = ClientOptions { api_key_env: String::new(), ..ClientOptions::default() };
        let c = OpenAiClient::new(&options, &url, Arc::new(CostMeter::new(0.0, 0.0, None))).unwrap();
        let started = std::time::Instant::now();
        let err = c.chat(request("x")).await.unwrap_err();
        assert!(matches!(err, LlmError::Permanent { status: 0, .. }), "{err:?}");
        assert!(err.to_string().contains("llm.base_url"), "{err}");
        assert!(started.elapsed() < Duration::from_secs(5));
    }

    #[tokio::test]
    async fn permanent_errors_stop_at_once_with_what_to_fix() {
        let server = MockServer::start(MockOptions { latency_ms: 0, ..MockOptions::default() }, 0).await.unwrap();
        for (model, status, hint) in [
            ("status-401", 401, "llm.api_key_env"),
            ("status-403", 403, "no access"),
            ("status-404", 404, "llm.model"),
            ("status-400", 400, "rejected"),
            ("status-429-quota", 429, "quota"),
        ] {
            // A client stops at its first permanent error: one client each.
            let c = client(&server, 5);
            let mut r = request("x");
            r.model = model.into();
            let err = c.chat(r.clone()).await.unwrap_err();
            assert!(matches!(err, LlmError::Permanent { status: s, .. } if s == status), "{model}: {err:?}");
            assert!(err.to_string().contains(hint), "{model}: {err}");
            // The next call on that client ends with the same error, without a request.
            let again = c.chat(r).await.unwrap_err();
            assert_eq!(again.to_string(), err.to_string());
        }
        // One request each: no retries on permanent errors.
        assert_eq!(server.requests(), 5);
    }

    #[tokio::test]
    async fn missing_key_variable_is_a_setup_error_that_does_not_show_a_key() {
        let options = ClientOptions { api_key_env: "TRAJEVO_TEST_NO_SUCH_KEY".into(), ..ClientOptions::default() };
        let err =
            OpenAiClient::new(&options, "http://127.0.0.1:9/v1", Arc::new(CostMeter::new(0.0, 0.0, None))).unwrap_err();
        assert!(err.to_string().contains("TRAJEVO_TEST_NO_SUCH_KEY"), "{err}");
    }
}
