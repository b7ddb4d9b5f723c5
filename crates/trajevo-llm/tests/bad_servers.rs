//! Servers that misbehave in ways a retry cannot fix, or that never stop talking: a redirect to another
//! origin (the key must not follow), a stream that never ends, usage with a field missing, a web page
//! or a gzip body where JSON was due, the other provider's API. Each fake writes its bytes as the
//! provider (or the login page, or the proxy) does, on a local port; the time-dependent ones run on
//! tokio's paused clock.
//!
//! The invariants checked here: no API key crosses origins; every request ends within
//! `llm.request_timeout_s`, streamed or not, and a stream silent for `llm.stream_idle_timeout_s` ends
//! sooner; missing token counts are derived or estimated (and marked so), never booked as 0; an answer
//! that will be the same on every retry is a permanent error that shows what came back.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::time::Instant;
use trajevo_llm::{
    AnthropicClient, ChatRequest, ChatResponse, ClientOptions, CostMeter, Fault, LlmClient, LlmError, Message,
    OpenAiClient, RetryPolicy,
};

const KEY: &str = "sk-origin-test-4b1d9e77c0a2-SECRET";

/// What the fake does with one request.
#[derive(Clone)]
enum Act {
    /// These bytes (status line, headers, body) as they are, then the connection closed.
    Raw(Vec<u8>),
    /// `head`, then `piece` every `every`, for ever (until the client hangs up).
    Drip { head: Vec<u8>, piece: Vec<u8>, every: Duration },
}

/// A complete response: the status line, `headers`, a `content-length`, `connection: close`, `body`.
fn response(status: &str, headers: &[(&str, &str)], body: &[u8]) -> Act {
    let mut out = format!("HTTP/1.1 {status}\r\n");
    for (k, v) in headers {
        out.push_str(&format!("{k}: {v}\r\n"));
    }
    out.push_str(&format!("content-length: {}\r\nconnection: close\r\n\r\n", body.len()));
    let mut bytes = out.into_bytes();
    bytes.extend_from_slice(body);
    Act::Raw(bytes)
}

fn json(body: &str) -> Act {
    response("200 OK", &[("content-type", "application/json")], body.as_bytes())
}

/// An event stream: the head, then `events` (each followed by a blank line), then the end.
fn events(events: &[&str]) -> Act {
    let mut body = String::new();
    for e in events {
        body.push_str(e);
        body.push_str("\n\n");
    }
    Act::Raw(
        format!("HTTP/1.1 200 OK\r\ncontent-type: text/event-stream\r\ncache-control: no-cache\r\nconnection: close\r\n\r\n{body}")
            .into_bytes(),
    )
}

/// A local server playing `act(n, request, port)` for its n-th request (0-based); it records each
/// request's head and body.
struct Fake {
    port: u16,
    url: String,
    requests: Arc<Mutex<Vec<String>>>,
}

impl Fake {
    async fn start(act: impl Fn(usize, &str, u16) -> Act + Send + Sync + 'static) -> Fake {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let port = listener.local_addr().unwrap().port();
        let requests = Arc::new(Mutex::new(Vec::new()));
        let seen = requests.clone();
        let act = Arc::new(act);
        tokio::spawn(async move {
            loop {
                let Ok((mut socket, _)) = listener.accept().await else { return };
                let (seen, act) = (seen.clone(), act.clone());
                tokio::spawn(async move {
                    let Some(request) = read_request(&mut socket).await else { return };
                    let n = {
                        let mut s = seen.lock().unwrap();
                        s.push(request.clone());
                        s.len() - 1
                    };
                    match act(n, &request, port) {
                        Act::Raw(bytes) => {
                            let _ = socket.write_all(&bytes).await;
                            let _ = socket.shutdown().await;
                        }
                        Act::Drip { head, piece, every } => {
                            if socket.write_all(&head).await.is_err() {
                                return;
                            }
                            // At most a day of virtual time, so that a test that fails still ends.
                            for _ in 0..86_400 {
                                tokio::time::sleep(every).await;
                                if socket.write_all(&piece).await.is_err() {
                                    return;
                                }
                            }
                        }
                    }
                });
            }
        });
        Fake { port, url: format!("http://127.0.0.1:{port}/v1"), requests }
    }

    fn count(&self) -> usize {
        self.requests.lock().unwrap().len()
    }

    fn all(&self) -> Vec<String> {
        self.requests.lock().unwrap().clone()
    }
}

/// One HTTP/1.1 request (head and Content-Length body) as text.
async fn read_request(socket: &mut tokio::net::TcpStream) -> Option<String> {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 8192];
    loop {
        let n = socket.read(&mut chunk).await.ok()?;
        if n == 0 {
            return None;
        }
        buf.extend_from_slice(&chunk[..n]);
        let text = String::from_utf8_lossy(&buf).to_string();
        if let Some(end) = text.find("\r\n\r\n") {
            let length = text[..end]
                .lines()
                .find_map(|l| l.to_ascii_lowercase().strip_prefix("content-length:").map(|v| v.trim().to_string()))
                .and_then(|v| v.parse::<usize>().ok())
                .unwrap_or(0);
            if buf.len() >= end + 4 + length {
                return Some(text);
            }
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Api {
    OpenAi,
    Anthropic,
}

impl Api {
    fn path(self) -> &'static str {
        match self {
            Api::OpenAi => "/v1/chat/completions",
            Api::Anthropic => "/v1/messages",
        }
    }

    /// A valid, whole answer of this API.
    fn answer(self) -> Act {
        match self {
            Api::OpenAi => json(OPENAI_ANSWER),
            Api::Anthropic => json(ANTHROPIC_ANSWER),
        }
    }
}

const OPENAI_ANSWER: &str = r#"{"id":"chatcmpl-1","object":"chat.completion","created":1741569952,"model":"gpt-4o-mini","choices":[{"index":0,"message":{"role":"assistant","content":"def predict_trajectory(t):\n    return t","refusal":null},"logprobs":null,"finish_reason":"stop"}],"usage":{"prompt_tokens":12,"completion_tokens":9,"total_tokens":21}}"#;

const ANTHROPIC_ANSWER: &str = r#"{"id":"msg_01","type":"message","role":"assistant","model":"claude-sonnet-4-20250514","content":[{"type":"text","text":"def predict_trajectory(t):\n    return t"}],"stop_reason":"end_turn","stop_sequence":null,"usage":{"input_tokens":12,"output_tokens":9}}"#;

fn options(stream: bool) -> ClientOptions {
    ClientOptions { api_key_env: String::new(), stream, ..ClientOptions::default() }
}

/// Retries on (2, quickly): a permanent error must show as one request, a transient one as three.
fn policy() -> RetryPolicy {
    RetryPolicy { max_retries: 2, base: Duration::from_millis(1), max_delay: Duration::from_millis(5) }
}

async fn call(api: Api, url: &str, options: &ClientOptions, meter: Arc<CostMeter>) -> Result<ChatResponse, LlmError> {
    let request = ChatRequest::new("mutation", "m", 1.0, vec![Message::user("Write a heuristic.")]);
    match api {
        Api::OpenAi => {
            OpenAiClient::new(options, url, meter).unwrap().with_policy(policy()).with_api_key(KEY).chat(request).await
        }
        Api::Anthropic => {
            let options = ClientOptions { base_url: url.into(), ..options.clone() };
            AnthropicClient::new(&options, meter).unwrap().with_policy(policy()).with_api_key(KEY).chat(request).await
        }
    }
}

fn meter() -> Arc<CostMeter> {
    Arc::new(CostMeter::new(1.0, 1.0, None))
}

/// The permanent error's text, or a panic naming what came instead.
fn permanent(result: &Result<ChatResponse, LlmError>, what: &str) -> String {
    match result {
        Err(e @ LlmError::Permanent { .. }) => e.to_string(),
        other => panic!("{what}: a permanent error was due, got {other:?}"),
    }
}

// ---- no key crosses origins -------------------------------------------------------------------------

/// A redirect to another origin (another port, another host name, another scheme) is refused, naming
/// where it pointed: the other origin never gets the key, nor the request at all, whatever the status.
#[tokio::test]
async fn no_api_key_crosses_to_another_origin_on_a_redirect() {
    for api in [Api::OpenAi, Api::Anthropic] {
        let other = Fake::start(move |_, _, _| api.answer()).await;
        for code in
            ["301 Moved Permanently", "302 Found", "303 See Other", "307 Temporary Redirect", "308 Permanent Redirect"]
        {
            for host in ["127.0.0.1", "localhost"] {
                let location = format!("http://{host}:{}{}", other.port, api.path());
                let loc = location.clone();
                let first = Fake::start(move |_, _, _| response(code, &[("location", &loc)], b"")).await;
                let result = call(api, &first.url, &options(false), meter()).await;
                let leaked: Vec<String> = other.all().into_iter().filter(|r| r.contains(KEY)).collect();
                assert!(leaked.is_empty(), "{api:?}, {code} to {location}: the other origin got the key:\n{leaked:?}");
                let text = permanent(&result, &format!("{api:?}, {code} to {location}"));
                assert!(text.contains(&location) && text.contains("redirect"), "{api:?}, {code}: {text}");
                assert_eq!(first.count(), 1, "{api:?}, {code}: a redirect was retried");
            }
        }
        assert_eq!(other.count(), 0, "{api:?}: the other origin was sent requests");
    }
}

/// Within the origin, a 307 or 308 (which keep the method and the body) is followed, with the key.
#[tokio::test]
async fn a_307_or_308_within_the_origin_is_followed() {
    for api in [Api::OpenAi, Api::Anthropic] {
        for code in ["307 Temporary Redirect", "308 Permanent Redirect"] {
            let fake = Fake::start(move |n, _, port| match n {
                0 => response(code, &[("location", &format!("http://127.0.0.1:{port}/v2/moved"))], b""),
                _ => api.answer(),
            })
            .await;
            let answer = call(api, &fake.url, &options(false), meter()).await.unwrap_or_else(|e| panic!("{e}"));
            assert!(answer.content.contains("def predict_trajectory"));
            let requests = fake.all();
            assert_eq!(requests.len(), 2, "{api:?} {code}");
            assert!(requests[1].starts_with("POST /v2/moved ") && requests[1].contains(KEY), "{}", requests[1]);
            assert!(requests[1].contains("\"messages\""), "the body was not sent again: {}", requests[1]);
        }
    }
}

/// A 301, 302 or 303 turns a POST into a GET in every client that follows it: it is refused, saying a
/// redirect happened (not the 405 the GET would get), and an http:// to https:// one says which to use.
#[tokio::test]
async fn a_301_302_or_303_of_a_post_says_it_was_a_redirect() {
    for api in [Api::OpenAi, Api::Anthropic] {
        for code in ["301 Moved Permanently", "302 Found", "303 See Other"] {
            let fake = Fake::start(move |n, request, port| {
                if request.starts_with("GET ") {
                    return response(
                        "405 Method Not Allowed",
                        &[("content-type", "application/json")],
                        br#"{"error":{"message":"Method Not Allowed"}}"#,
                    );
                }
                let _ = n;
                response(code, &[("location", &format!("http://127.0.0.1:{port}/v1/elsewhere"))], b"")
            })
            .await;
            let result = call(api, &fake.url, &options(false), meter()).await;
            let text = permanent(&result, &format!("{api:?} {code}"));
            assert!(text.contains("redirect") && text.contains("/v1/elsewhere"), "{text}");
            assert!(text.contains("GET") && !text.contains("HTTP 405") && !text.contains("Not Allowed"), "{text}");
            assert_eq!(fake.count(), 1, "{api:?} {code}: {:?}", fake.all());
        }
        let fake = Fake::start(move |_, _, port| {
            response("301 Moved Permanently", &[("location", &format!("https://127.0.0.1:{port}{}", api.path()))], b"")
        })
        .await;
        let text = permanent(&call(api, &fake.url, &options(false), meter()).await, "http to https");
        assert!(text.contains("https://127.0.0.1") && text.contains("llm.base_url"), "{text}");
    }
}

/// A redirect loop within the origin is a permanent error, not "the provider is not answering".
#[tokio::test]
async fn a_redirect_loop_is_a_permanent_error() {
    for api in [Api::OpenAi, Api::Anthropic] {
        let fake = Fake::start(move |_, _, port| {
            response("307 Temporary Redirect", &[("location", &format!("http://127.0.0.1:{port}{}", api.path()))], b"")
        })
        .await;
        let text = permanent(&call(api, &fake.url, &options(false), meter()).await, "a loop");
        assert!(text.contains("redirect"), "{text}");
        assert!(fake.count() <= 11, "{api:?}: {} requests for one call", fake.count());
    }
}

// ---- every request ends in time ---------------------------------------------------------------------

fn sse_head() -> Vec<u8> {
    b"HTTP/1.1 200 OK\r\ncontent-type: text/event-stream\r\ncache-control: no-cache\r\nconnection: close\r\n\r\n"
        .to_vec()
}

/// A call on the paused clock: its result and its virtual duration; a call still going after a day
/// of virtual time is a failure (it would hang a run for ever).
async fn timed(api: Api, url: &str, options: &ClientOptions) -> (Result<ChatResponse, LlmError>, Duration) {
    let started = Instant::now();
    let result = tokio::time::timeout(Duration::from_secs(86_400), call(api, url, options, meter()))
        .await
        .unwrap_or_else(|_| panic!("{api:?}: the call was still going after a day"));
    (result, started.elapsed())
}

fn timeouts(result: &Result<ChatResponse, LlmError>) -> String {
    match result {
        Err(LlmError::Exhausted { spent, last }) if spent.faults.iter().all(|f| *f == Fault::Timeout) => last.clone(),
        other => panic!("timeouts were due, got {other:?}"),
    }
}

/// A stream that keeps sending (a byte a second, keep-alive comments, Anthropic's pings) but never
/// ends is cut at `request_timeout_s`: each of the three attempts takes 60 s, not for ever.
#[tokio::test(start_paused = true)]
async fn a_stream_that_never_ends_is_cut_at_the_request_timeout() {
    let start = r#"data: {"id":"c","object":"chat.completion.chunk","created":1,"model":"m","choices":[{"index":0,"delta":{"role":"assistant","content":""},"finish_reason":null}]}"#;
    let mut first = sse_head();
    first.extend_from_slice(format!("{start}\n\ndata: {{\"id\":\"c\",\"object\":\"chat.completion.chunk\",\"created\":1,\"model\":\"m\",\"choices\":[{{\"index\":0,\"delta\":{{\"content\":\"").as_bytes());
    let anthropic_start = "event: message_start\ndata: {\"type\":\"message_start\",\"message\":{\"id\":\"msg_1\",\"type\":\"message\",\"role\":\"assistant\",\"content\":[],\"model\":\"claude-sonnet-4-20250514\",\"stop_reason\":null,\"stop_sequence\":null,\"usage\":{\"input_tokens\":25,\"output_tokens\":1}}}\n\n";
    let mut pinging = sse_head();
    pinging.extend_from_slice(anthropic_start.as_bytes());
    let cases = [
        (
            "a byte a second",
            Api::OpenAi,
            Act::Drip { head: first, piece: b"x".to_vec(), every: Duration::from_secs(1) },
        ),
        (
            "keep-alive comments",
            Api::OpenAi,
            Act::Drip { head: sse_head(), piece: b": keep-alive\n\n".to_vec(), every: Duration::from_secs(1) },
        ),
        (
            "pings every 2 s",
            Api::Anthropic,
            Act::Drip {
                head: pinging,
                piece: b"event: ping\ndata: {\"type\": \"ping\"}\n\n".to_vec(),
                every: Duration::from_secs(2),
            },
        ),
    ];
    let options = ClientOptions { request_timeout_s: 60.0, ..options(true) };
    for (what, api, act) in cases {
        let fake = Fake::start(move |_, _, _| act.clone()).await;
        let (result, took) = timed(api, &fake.url, &options).await;
        let last = timeouts(&result);
        assert!(last.contains("llm.request_timeout_s"), "{what}: {last}");
        assert_eq!(fake.count(), 3, "{what}");
        assert!(took <= Duration::from_secs(3 * 61), "{what}: {took:?} for 3 attempts of at most 60 s");
    }
}

/// The same for a body that is not streamed: a byte a second of a declared 10 kB body.
#[tokio::test(start_paused = true)]
async fn a_dripping_body_is_cut_at_the_request_timeout() {
    let head = b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\ncontent-length: 10000\r\n\r\n{".to_vec();
    let fake = Fake::start(move |_, _, _| Act::Drip {
        head: head.clone(),
        piece: b" ".to_vec(),
        every: Duration::from_secs(1),
    })
    .await;
    let options = ClientOptions { request_timeout_s: 60.0, ..options(false) };
    let (result, took) = timed(Api::OpenAi, &fake.url, &options).await;
    timeouts(&result);
    assert!(took <= Duration::from_secs(3 * 61), "{took:?}");
}

/// A stream that goes silent ends at `stream_idle_timeout_s` (60 s by default), long before a
/// generous `request_timeout_s`; one that keeps coming is read to its end.
#[tokio::test(start_paused = true)]
async fn a_silent_stream_ends_at_the_idle_bound() {
    let mut head = sse_head();
    head.extend_from_slice(b"data: {\"id\":\"c\",\"object\":\"chat.completion.chunk\",\"created\":1,\"model\":\"m\",\"choices\":[{\"index\":0,\"delta\":{\"role\":\"assistant\",\"content\":\"def \"},\"finish_reason\":null}]}\n\n");
    let fake = Fake::start(move |_, _, _| Act::Drip {
        head: head.clone(),
        piece: Vec::new(),
        every: Duration::from_secs(86_400),
    })
    .await;
    let options = ClientOptions { request_timeout_s: 3600.0, ..options(true) };
    let (result, took) = timed(Api::OpenAi, &fake.url, &options).await;
    let last = timeouts(&result);
    assert!(last.contains("llm.stream_idle_timeout_s"), "{last}");
    assert!(took <= Duration::from_secs(3 * 61), "{took:?}: the idle bound did not hold");
}

// ---- partial usage ----------------------------------------------------------------------------------

fn openai_with_usage(usage: &str) -> String {
    format!(
        r#"{{"id":"chatcmpl-1","object":"chat.completion","created":1,"model":"m","choices":[{{"index":0,"message":{{"role":"assistant","content":"{}"}},"finish_reason":"stop"}}],"usage":{usage}}}"#,
        "y".repeat(2000)
    )
}

/// `usage` with a count missing: what `total_tokens` gives is derived (measured), what nothing gives is
/// estimated and marked so; the meter (and so the cost cap) books those counts, never a 0.
#[tokio::test]
async fn partial_openai_usage_is_derived_or_estimated() {
    // (usage, prompt, completion, estimated); the answer is 2000 characters, about 500 tokens.
    let cases: [(&str, Option<u64>, Option<u64>, bool); 4] = [
        (r#"{"prompt_tokens":1000,"total_tokens":1500}"#, Some(1000), Some(500), false),
        (r#"{"completion_tokens":300,"total_tokens":1300}"#, Some(1000), Some(300), false),
        (r#"{"prompt_tokens":1000}"#, Some(1000), None, true),
        (r#"{"prompt_tokens":1000,"completion_tokens":null,"total_tokens":null}"#, Some(1000), None, true),
    ];
    for (usage, prompt, completion, estimated) in cases {
        let body = openai_with_usage(usage);
        let fake = Fake::start(move |_, _, _| json(&body)).await;
        let m = meter();
        let a = call(Api::OpenAi, &fake.url, &options(false), m.clone()).await.unwrap();
        check_usage(usage, &a, prompt, completion, estimated, &m);
    }
    // The same in a stream's usage chunk.
    let text = "y".repeat(2000);
    let body = [
        format!(r#"data: {{"id":"c","object":"chat.completion.chunk","created":1,"model":"m","choices":[{{"index":0,"delta":{{"role":"assistant","content":"{text}"}},"finish_reason":null}}]}}"#),
        r#"data: {"id":"c","object":"chat.completion.chunk","created":1,"model":"m","choices":[{"index":0,"delta":{},"finish_reason":"stop"}]}"#.into(),
        r#"data: {"id":"c","object":"chat.completion.chunk","created":1,"model":"m","choices":[],"usage":{"prompt_tokens":1000,"total_tokens":1500}}"#.into(),
        "data: [DONE]".into(),
    ];
    let fake = Fake::start(move |_, _, _| events(&body.iter().map(String::as_str).collect::<Vec<_>>())).await;
    let m = meter();
    let a = call(Api::OpenAi, &fake.url, &options(true), m.clone()).await.unwrap();
    check_usage("a stream's usage chunk", &a, Some(1000), Some(500), false, &m);
}

/// Anthropic's `usage` without `output_tokens`, and a stream whose `message_delta` carries no usage
/// (the 1 output token of `message_start` is a placeholder, not the count).
#[tokio::test]
async fn partial_anthropic_usage_is_estimated() {
    let text = "y".repeat(2000);
    let body = format!(
        r#"{{"id":"msg_1","type":"message","role":"assistant","model":"claude-sonnet-4-20250514","content":[{{"type":"text","text":"{text}"}}],"stop_reason":"end_turn","stop_sequence":null,"usage":{{"input_tokens":1000}}}}"#
    );
    let fake = Fake::start(move |_, _, _| json(&body)).await;
    let m = meter();
    let a = call(Api::Anthropic, &fake.url, &options(false), m.clone()).await.unwrap();
    check_usage("no output_tokens", &a, Some(1000), None, true, &m);

    let stream = [
        r#"event: message_start
data: {"type":"message_start","message":{"id":"msg_1","type":"message","role":"assistant","content":[],"model":"claude-sonnet-4-20250514","stop_reason":null,"stop_sequence":null,"usage":{"input_tokens":1000,"output_tokens":1}}}"#.to_string(),
        r#"event: content_block_start
data: {"type":"content_block_start","index":0,"content_block":{"type":"text","text":""}}"#.into(),
        format!("event: content_block_delta\ndata: {{\"type\":\"content_block_delta\",\"index\":0,\"delta\":{{\"type\":\"text_delta\",\"text\":\"{text}\"}}}}"),
        "event: content_block_stop\ndata: {\"type\":\"content_block_stop\",\"index\":0}".into(),
        "event: message_delta\ndata: {\"type\":\"message_delta\",\"delta\":{\"stop_reason\":\"end_turn\",\"stop_sequence\":null}}".into(),
        "event: message_stop\ndata: {\"type\":\"message_stop\"}".into(),
    ];
    let fake = Fake::start(move |_, _, _| events(&stream.iter().map(String::as_str).collect::<Vec<_>>())).await;
    let m = meter();
    let a = call(Api::Anthropic, &fake.url, &options(true), m.clone()).await.unwrap();
    check_usage("a stream without usage in message_delta", &a, Some(1000), None, true, &m);
}

/// `None` for a count means "estimated from the 2000-character answer": about 500.
fn check_usage(
    what: &str,
    a: &ChatResponse,
    prompt: Option<u64>,
    completion: Option<u64>,
    estimated: bool,
    m: &CostMeter,
) {
    if let Some(p) = prompt {
        assert_eq!(a.prompt_tokens, p, "{what}: {a:?}");
    }
    match completion {
        Some(c) => assert_eq!(a.completion_tokens, c, "{what}: {a:?}"),
        None => assert!((450..=550).contains(&a.completion_tokens), "{what}: not estimated: {a:?}"),
    }
    assert_eq!(a.tokens_estimated, estimated, "{what}: {a:?}");
    let t = m.totals();
    assert_eq!((t.prompt_tokens, t.completion_tokens), (a.prompt_tokens, a.completion_tokens), "{what}");
    assert!((t.cost_usd - (a.prompt_tokens + a.completion_tokens) as f64 / 1e6).abs() < 1e-12, "{what}: {t:?}");
    assert_eq!(t.estimated_calls, u64::from(estimated), "{what}");
}

/// The cost cap counts what partial usage leaves out: at $1000 per million, about $1.5 a call against
/// a $2.5 cap, the third call is refused (with the missing 500 tokens booked as 0 it would be the fourth).
#[tokio::test]
async fn the_cost_cap_counts_the_derived_tokens() {
    let body = openai_with_usage(r#"{"prompt_tokens":1000,"total_tokens":1500}"#);
    let fake = Fake::start(move |_, _, _| json(&body)).await;
    let m = Arc::new(CostMeter::new(1000.0, 1000.0, Some(2.5)));
    let mut answered = 0;
    for _ in 0..5 {
        match call(Api::OpenAi, &fake.url, &options(false), m.clone()).await {
            Ok(_) => answered += 1,
            Err(LlmError::CostCap { .. }) => break,
            Err(other) => panic!("{other:?}"),
        }
    }
    assert_eq!(answered, 2, "{:?}", m.totals());
}

// ---- answers that a retry cannot change -------------------------------------------------------------

/// A gzip member holding `data` in one stored (uncompressed) deflate block, as RFC 1952 lays it out.
fn gzip(data: &[u8]) -> Vec<u8> {
    let mut crc = !0u32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    let len = u16::try_from(data.len()).unwrap();
    let mut out = vec![0x1f, 0x8b, 8, 0, 0, 0, 0, 0, 0, 0xff, 1];
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(&(!len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&(!crc).to_le_bytes());
    out.extend_from_slice(&(data.len() as u32).to_le_bytes());
    out
}

const LOGIN_PAGE: &str = "<!DOCTYPE html>\n<html lang=\"en\">\n<head><meta charset=\"utf-8\"><title>Sign in - Corporate Proxy</title></head>\n<body><form method=\"post\" action=\"/login\"><input name=\"user\"><input name=\"password\" type=\"password\"></form></body>\n</html>\n";

/// Answers that come back the same on every retry end the call at the first, as a permanent error
/// that shows what came back: its content type and encoding, and the start of its body, escaped.
#[tokio::test]
async fn answers_no_retry_can_change_are_permanent_and_shown() {
    let tool_calls = r#"{"id":"chatcmpl-abc123","object":"chat.completion","created":1699896916,"model":"gpt-4o-mini","choices":[{"index":0,"message":{"role":"assistant","content":null,"tool_calls":[{"id":"call_abc123","type":"function","function":{"name":"get_current_weather","arguments":"{\n\"location\": \"Boston, MA\"\n}"}}]},"logprobs":null,"finish_reason":"tool_calls"}],"usage":{"prompt_tokens":82,"completion_tokens":17,"total_tokens":99}}"#;
    let anthropic_stream = [
        "event: message_start\ndata: {\"type\":\"message_start\",\"message\":{\"id\":\"msg_1\",\"type\":\"message\",\"role\":\"assistant\",\"content\":[],\"model\":\"claude-sonnet-4-20250514\",\"stop_reason\":null,\"stop_sequence\":null,\"usage\":{\"input_tokens\":25,\"output_tokens\":1}}}",
        "event: content_block_start\ndata: {\"type\":\"content_block_start\",\"index\":0,\"content_block\":{\"type\":\"text\",\"text\":\"\"}}",
        "event: content_block_delta\ndata: {\"type\":\"content_block_delta\",\"index\":0,\"delta\":{\"type\":\"text_delta\",\"text\":\"def predict_trajectory(t): return t\"}}",
        "event: content_block_stop\ndata: {\"type\":\"content_block_stop\",\"index\":0}",
        "event: message_delta\ndata: {\"type\":\"message_delta\",\"delta\":{\"stop_reason\":\"end_turn\",\"stop_sequence\":null},\"usage\":{\"output_tokens\":15}}",
        "event: message_stop\ndata: {\"type\":\"message_stop\"}",
    ];
    let openai_stream = [
        r#"data: {"id":"c","object":"chat.completion.chunk","created":1,"model":"m","choices":[{"index":0,"delta":{"role":"assistant","content":"def predict_trajectory(t): return t"},"finish_reason":null}]}"#,
        r#"data: {"id":"c","object":"chat.completion.chunk","created":1,"model":"m","choices":[{"index":0,"delta":{},"finish_reason":"stop"}]}"#,
        "data: [DONE]",
    ];
    let html = response("200 OK", &[("content-type", "text/html; charset=utf-8")], LOGIN_PAGE.as_bytes());
    // (what, client, stream, act, what the message must show)
    let cases: Vec<(&str, Api, bool, Act, Vec<&str>)> = vec![
        ("tool calls only", Api::OpenAi, false, json(tool_calls), vec!["tool_calls", "get_current_weather"]),
        ("a login page", Api::OpenAi, false, html.clone(), vec!["text/html; charset=utf-8", "<!DOCTYPE html>"]),
        ("a login page", Api::Anthropic, false, html.clone(), vec!["text/html; charset=utf-8", "<!DOCTYPE html>"]),
        ("a login page, streaming asked", Api::OpenAi, true, html, vec!["text/html", "<!DOCTYPE html>"]),
        (
            "gzip not asked for",
            Api::OpenAi,
            false,
            response(
                "200 OK",
                &[("content-type", "application/json"), ("content-encoding", "gzip")],
                &gzip(OPENAI_ANSWER.as_bytes()),
            ),
            vec!["content-encoding gzip", "\\x1f\\x8b"],
        ),
        (
            "gzip not asked for",
            Api::Anthropic,
            false,
            response(
                "200 OK",
                &[("content-type", "application/json"), ("content-encoding", "gzip")],
                &gzip(ANTHROPIC_ANSWER.as_bytes()),
            ),
            vec!["content-encoding gzip", "\\x1f\\x8b"],
        ),
        (
            "a gzip body without its header",
            Api::OpenAi,
            false,
            response("200 OK", &[("content-type", "application/json")], &gzip(OPENAI_ANSWER.as_bytes())),
            vec!["gzip", "\\x1f\\x8b"],
        ),
        ("an Anthropic answer", Api::OpenAi, false, json(ANTHROPIC_ANSWER), vec!["provider = \"anthropic\""]),
        ("an OpenAI answer", Api::Anthropic, false, json(OPENAI_ANSWER), vec!["provider = \"openai\""]),
        ("an Anthropic stream", Api::OpenAi, true, events(&anthropic_stream), vec!["provider = \"anthropic\""]),
        ("an OpenAI stream", Api::Anthropic, true, events(&openai_stream), vec!["provider = \"openai\""]),
    ];
    for (what, api, stream, act, shown) in cases {
        let fake = Fake::start(move |_, _, _| act.clone()).await;
        let result = call(api, &fake.url, &options(stream), meter()).await;
        let text = permanent(&result, &format!("{what} to {api:?}"));
        for s in shown {
            assert!(text.contains(s), "{what} to {api:?}: {s:?} is not shown in: {text}");
        }
        assert!(!text.contains("not answering"), "{what}: {text}");
        assert_eq!(fake.count(), 1, "{what} to {api:?}: retried");
    }
}

/// A mid-stream `overloaded_error` is still retried, but said as what it was: not "HTTP 503".
#[tokio::test]
async fn a_mid_stream_error_is_named_as_such() {
    let stream = [
        "event: message_start\ndata: {\"type\": \"message_start\", \"message\": {\"id\": \"msg_2\", \"type\": \"message\", \"role\": \"assistant\", \"content\": [], \"model\": \"claude-sonnet-4-20250514\", \"stop_reason\": null, \"stop_sequence\": null, \"usage\": {\"input_tokens\": 830, \"output_tokens\": 1}}}",
        "event: error\ndata: {\"type\": \"error\", \"error\": {\"type\": \"overloaded_error\", \"message\": \"Overloaded\"}}",
    ];
    let fake = Fake::start(move |_, _, _| events(&stream)).await;
    let result = call(Api::Anthropic, &fake.url, &options(true), meter()).await;
    let Err(LlmError::Exhausted { last, spent }) = &result else { panic!("{result:?}") };
    assert_eq!(spent.faults, [Fault::ServerError; 3]);
    assert!(!last.contains("HTTP 503") && last.contains("overloaded_error") && last.contains("stream"), "{last}");
    assert!(last.contains("Overloaded"), "{last}");
}
