//! Issue 11: each defect found against real providers, as a test of the client against a local
//! server (port 0) that answers with a script. Time-dependent ones run on tokio's paused clock.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use trajevo_llm::{
    ChatRequest, ClientOptions, CostMeter, LlmClient, LlmError, Message, OpenAiClient, Outcome, RetryPolicy,
};

/// What the server does with one request.
#[derive(Clone)]
enum Act {
    /// Status line, extra header lines, body.
    Answer(u16, Vec<(String, String)>, String),
    /// Read the request, then close the connection without a word.
    Close,
}

fn ok(body: &str) -> Act {
    Act::Answer(200, vec![("content-type".into(), "application/json".into())], body.to_string())
}

fn status(code: u16, headers: &[(&str, &str)], body: &str) -> Act {
    let mut h: Vec<(String, String)> = headers.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    h.push(("content-type".into(), "application/json".into()));
    Act::Answer(code, h, body.to_string())
}

/// A server that plays `script` (its last act repeats) and records each request's head and body.
struct Scripted {
    url: String,
    requests: Arc<Mutex<Vec<String>>>,
}

impl Scripted {
    async fn start(script: Vec<Act>) -> Scripted {
        Scripted::start_with(move |n, _| script[n.min(script.len() - 1)].clone()).await
    }

    /// `act(n, request)` decides the answer to the n-th request (0-based).
    async fn start_with(act: impl Fn(usize, &str) -> Act + Send + Sync + 'static) -> Scripted {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let url = format!("http://{}/v1", listener.local_addr().unwrap());
        let requests = Arc::new(Mutex::new(Vec::new()));
        let seen = requests.clone();
        let act = Arc::new(act);
        tokio::spawn(async move {
            loop {
                let Ok((mut socket, _)) = listener.accept().await else { return };
                let seen = seen.clone();
                let act = act.clone();
                tokio::spawn(async move {
                    let Some(request) = read_request(&mut socket).await else { return };
                    let n = {
                        let mut s = seen.lock().unwrap();
                        s.push(request.clone());
                        s.len() - 1
                    };
                    match act(n, &request) {
                        Act::Close => drop(socket),
                        Act::Answer(code, headers, body) => {
                            let mut head = format!("HTTP/1.1 {code} X\r\ncontent-length: {}\r\n", body.len());
                            for (k, v) in headers {
                                head.push_str(&format!("{k}: {v}\r\n"));
                            }
                            head.push_str("connection: close\r\n\r\n");
                            let _ = socket.write_all(head.as_bytes()).await;
                            let _ = socket.write_all(body.as_bytes()).await;
                            let _ = socket.shutdown().await;
                        }
                    }
                });
            }
        });
        Scripted { url, requests }
    }

    fn count(&self) -> usize {
        self.requests.lock().unwrap().len()
    }

    fn request(&self, n: usize) -> String {
        self.requests.lock().unwrap()[n].clone()
    }
}

/// Reads one HTTP/1.1 request (head and Content-Length body) as text.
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

fn config() -> ClientOptions {
    ClientOptions { api_key_env: String::new(), ..ClientOptions::default() }
}

fn client(url: &str, config: &ClientOptions, meter: Arc<CostMeter>, retries: u32) -> OpenAiClient {
    let policy =
        RetryPolicy { max_retries: retries, base: Duration::from_millis(1), max_delay: Duration::from_millis(5) };
    OpenAiClient::new(config, url, meter).unwrap().with_policy(policy)
}

fn meter() -> Arc<CostMeter> {
    Arc::new(CostMeter::new(0.0, 0.0, None))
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

const CODE: &str = "```python\\nimport numpy as np\\n\\ndef predict_trajectory(t):\\n    return t\\n```";

fn completion(content: &str) -> String {
    format!(
        r#"{{"id":"c","object":"chat.completion","created":1,"model":"m","choices":[{{"index":0,"message":{{"role":"assistant","content":"{content}"}},"finish_reason":"stop"}}],"usage":{{"prompt_tokens":11,"completion_tokens":7,"total_tokens":18}}}}"#
    )
}

/// Defect 1: A connection closed before any answer (accepted, request read, closed) is a transient fault,
/// retried; only a refused connection or a DNS failure means the URL is wrong.
#[tokio::test]
async fn d1_a_connection_closed_before_an_answer_is_retried() {
    let server = Scripted::start(vec![Act::Close, ok(&completion(CODE))]).await;
    let c = client(&server.url, &config(), meter(), 2);
    let answer = c.chat(request("x")).await.expect("a closed connection is a blip, not an unreachable URL");
    assert!(answer.content.contains("def predict_trajectory"));
    assert_eq!(answer.attempts, 2);
    assert_eq!(server.count(), 2);
}

/// Defects 2 and 4: A refusal (`content: null` + `refusal`) is a billed answer: booked, not retried.
#[tokio::test]
async fn d2_d4_a_refusal_is_a_billed_answer_not_a_fault() {
    let body = r#"{"id":"c","object":"chat.completion","created":1,"model":"m","choices":[{"index":0,"message":{"role":"assistant","content":null,"refusal":"I can't help with that."},"finish_reason":"stop"}],"usage":{"prompt_tokens":40,"completion_tokens":9,"total_tokens":49}}"#;
    let server = Scripted::start(vec![ok(body)]).await;
    let m = Arc::new(CostMeter::new(1.0, 1.0, None));
    let c = client(&server.url, &config(), m.clone(), 3);
    let answer = c.chat(request("x")).await.expect("a refusal is an answer");
    assert_eq!((answer.prompt_tokens, answer.completion_tokens), (40, 9));
    assert_eq!(server.count(), 1, "a refusal must not be retried");
    assert_eq!((answer.outcome, answer.refusal.as_deref()), (Outcome::Refusal, Some("I can't help with that.")));
    assert!(!answer.tokens_estimated);
    let t = m.totals();
    assert_eq!((t.prompt_tokens, t.completion_tokens, t.retries, t.failed_calls), (40, 9, 0, 0));
}

/// Defects 2 and 3: Content as a list of parts: its text parts, joined; booked with its usage.
#[tokio::test]
async fn d2_d3_content_as_a_list_of_parts_is_joined() {
    let body = r#"{"id":"c","object":"chat.completion","created":1,"model":"m","choices":[{"index":0,"message":{"role":"assistant","content":[{"type":"text","text":"Here it is.\n"},{"type":"text","text":"```python\ndef predict_trajectory(t):\n    return t\n```"}]},"finish_reason":"stop"}],"usage":{"prompt_tokens":30,"completion_tokens":20,"total_tokens":50}}"#;
    let server = Scripted::start(vec![ok(body)]).await;
    let c = client(&server.url, &config(), meter(), 3);
    let answer = c.chat(request("x")).await.expect("content parts are an answer");
    assert_eq!(answer.content, "Here it is.\n```python\ndef predict_trajectory(t):\n    return t\n```");
    assert_eq!((answer.prompt_tokens, answer.completion_tokens), (30, 20));
    assert_eq!(server.count(), 1);
}

/// Defect 2: Without `usage` (absent or null) tokens are estimated, so the cost cap still holds.
#[tokio::test]
async fn d2_without_usage_tokens_are_estimated_and_the_cap_holds() {
    for usage in ["", r#","usage":null"#] {
        let body = format!(
            r#"{{"id":"c","object":"chat.completion","created":1,"model":"m","choices":[{{"index":0,"message":{{"role":"assistant","content":"{}"}},"finish_reason":"stop"}}]{usage}}}"#,
            "y".repeat(4000)
        );
        let server = Scripted::start(vec![ok(&body)]).await;
        // About 1000 + 1000 tokens a call at $500 per million: about $1 a call, capped at $2.
        let m = Arc::new(CostMeter::new(500.0, 500.0, Some(2.0)));
        let c = client(&server.url, &config(), m.clone(), 0);
        let prompt = "x".repeat(4000);
        let mut answered = 0;
        for _ in 0..10 {
            match c.chat(request(&prompt)).await {
                Ok(a) => {
                    assert!(a.prompt_tokens >= 900 && a.completion_tokens >= 900, "{a:?}");
                    assert!(a.tokens_estimated, "{a:?}");
                    answered += 1;
                }
                Err(LlmError::CostCap { .. }) => break,
                Err(other) => panic!("{other:?}"),
            }
        }
        assert_eq!(answered, 2, "usage {usage:?}: the cap must stop the third call");
        assert!(m.totals().cost_usd >= 2.0);
        assert_eq!(m.totals().estimated_calls, 2);
    }
}

/// Defect 5: HTTP 200 with an `{"error": ...}` body (OpenRouter): the provider's message is kept, and a
/// permanent one (403) stops at once.
#[tokio::test]
async fn d5_http_200_with_an_error_body_is_classified_by_its_code() {
    let body = r#"{"error":{"code":403,"message":"This model is not available in your region","metadata":{"provider_name":"X"}}}"#;
    let server = Scripted::start(vec![ok(body)]).await;
    let c = client(&server.url, &config(), meter(), 3);
    let err = c.chat(request("x")).await.unwrap_err();
    assert!(matches!(err, LlmError::Permanent { status: 403, .. }), "{err:?}");
    assert!(err.to_string().contains("not available in your region"), "{err}");
    assert_eq!(server.count(), 1);
    // A transient one (502 in the body) is retried, with its message.
    let body = r#"{"error":{"code":502,"message":"upstream provider returned an error"}}"#;
    let server = Scripted::start(vec![ok(body), ok(&completion(CODE))]).await;
    let c = client(&server.url, &config(), meter(), 3);
    let answer = c.chat(request("x")).await.unwrap();
    assert_eq!((answer.attempts, server.count()), (2, 2));
}

/// Defect 6: `Retry-After: 86400` is the provider saying "not now": the call fails at once, visibly, with
/// the wait it asked for; nothing sleeps for hours.
#[tokio::test(start_paused = true)]
async fn d6_a_retry_after_past_the_ceiling_fails_at_once() {
    let server = Scripted::start(vec![status(
        429,
        &[("retry-after", "86400")],
        r#"{"error":{"message":"Too many requests","type":"requests"}}"#,
    )])
    .await;
    let policy = RetryPolicy::new(3);
    let c = OpenAiClient::new(&config(), &server.url, meter()).unwrap().with_policy(policy);
    let started = tokio::time::Instant::now();
    let err = c.chat(request("x")).await.unwrap_err();
    assert!(err.is_fatal(), "{err:?}");
    assert!(err.to_string().contains("86400"), "{err}");
    assert!(started.elapsed() < Duration::from_secs(1), "waited {:?}", started.elapsed());
    assert_eq!(server.count(), 1);
}

/// Defect 7: `retry-after-ms` is honoured (it wins over `retry-after`), and so is an HTTP-date `Retry-After`.
#[tokio::test(start_paused = true)]
async fn d7_retry_after_ms_and_http_dates_are_honoured() {
    let limited = r#"{"error":{"message":"Rate limit","type":"requests","code":"rate_limit_exceeded"}}"#;
    let server = Scripted::start(vec![
        status(429, &[("retry-after-ms", "2500"), ("retry-after", "1")], limited),
        ok(&completion(CODE)),
    ])
    .await;
    let c = OpenAiClient::new(&config(), &server.url, meter()).unwrap().with_policy(RetryPolicy::new(3));
    let started = tokio::time::Instant::now();
    c.chat(request("x")).await.unwrap();
    let waited = started.elapsed();
    assert!(waited >= Duration::from_millis(2500), "retried after {waited:?}; 2.5 s was asked");

    let date = httpdate(std::time::SystemTime::now() + Duration::from_secs(30));
    let server = Scripted::start(vec![status(429, &[("retry-after", &date)], limited), ok(&completion(CODE))]).await;
    let c = OpenAiClient::new(&config(), &server.url, meter()).unwrap().with_policy(RetryPolicy::new(3));
    let started = tokio::time::Instant::now();
    c.chat(request("x")).await.unwrap();
    let waited = started.elapsed();
    assert!(waited >= Duration::from_secs(28), "retried after {waited:?}; {date} was asked");
}

/// An IMF-fixdate (`Sun, 06 Nov 1994 08:49:37 GMT`).
fn httpdate(t: std::time::SystemTime) -> String {
    let secs = t.duration_since(std::time::UNIX_EPOCH).unwrap().as_secs() as i64;
    let (days, rem) = (secs.div_euclid(86400), secs.rem_euclid(86400));
    // Civil from days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    let weekday = ["Thu", "Fri", "Sat", "Sun", "Mon", "Tue", "Wed"][days.rem_euclid(7) as usize];
    let month = ["Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec"][m as usize - 1];
    format!("{weekday}, {d:02} {month} {y} {:02}:{:02}:{:02} GMT", rem / 3600, rem % 3600 / 60, rem % 60)
}

const KEY: &str = "sk-test-0123456789abcdef-SECRET";

/// Defect 9: The key never shows, even when the server echoes it back (in an error or in an answer).
#[tokio::test]
async fn d9_the_api_key_is_scrubbed_from_what_the_server_echoes() {
    let echo = |code: u16| {
        move |_: usize, request: &str| {
            let auth = request.lines().find(|l| l.to_ascii_lowercase().starts_with("authorization:")).unwrap_or("");
            let body =
                format!(r#"{{"error":{{"message":"bad header {}","type":"invalid_request_error"}}}}"#, auth.trim());
            status(code, &[], &body)
        }
    };
    // The key as the environment would give it (the binary's tests read it from there).
    let config = config();
    for code in [401, 500] {
        let server = Scripted::start_with(echo(code)).await;
        let c = client(&server.url, &config, meter(), 1).with_api_key(KEY);
        let err = c.chat(request("x")).await.unwrap_err();
        assert!(server.request(0).contains(KEY), "the key was not sent");
        assert!(!err.to_string().contains(KEY) && !format!("{err:?}").contains(KEY), "HTTP {code}: {err}");
    }
    let server = Scripted::start_with(|_, request: &str| {
        let auth = request.lines().find(|l| l.to_ascii_lowercase().starts_with("authorization:")).unwrap_or("");
        ok(&completion(&format!("you sent {}", auth.trim())))
    })
    .await;
    let answer = client(&server.url, &config, meter(), 0).with_api_key(KEY).chat(request("x")).await.unwrap();
    assert!(!answer.content.contains(KEY), "{}", answer.content);
}

/// After a permanent error the other calls of the phase are not sent.
#[tokio::test]
async fn a_permanent_error_stops_the_calls_still_waiting() {
    let server = Scripted::start(vec![status(
        401,
        &[],
        r#"{"error":{"message":"Incorrect API key provided","type":"invalid_request_error","code":"invalid_api_key"}}"#,
    )])
    .await;
    let config = ClientOptions { max_concurrency: 2, ..config() };
    let c = client(&server.url, &config, meter(), 3);
    let calls = futures_util::future::join_all((0..10).map(|_| c.chat(request("x")))).await;
    assert!(calls.iter().all(|r| r.as_ref().is_err_and(|e| e.is_fatal())), "{calls:?}");
    assert!(server.count() <= 2, "{} requests went out after the first 401", server.count());
}

/// `context_length_exceeded` points at the prompt's length, not at the model or temperature.
#[tokio::test]
async fn context_length_exceeded_says_the_prompt_is_too_long() {
    let body = r#"{"error":{"message":"This model's maximum context length is 8192 tokens. However, your messages resulted in 9000 tokens.","type":"invalid_request_error","param":"messages","code":"context_length_exceeded"}}"#;
    let server = Scripted::start(vec![status(400, &[], body)]).await;
    let err = client(&server.url, &config(), meter(), 3).chat(request("x")).await.unwrap_err();
    let text = err.to_string();
    assert!(text.contains("prompt") && text.contains("context"), "{text}");
    assert!(!text.contains("temperature"), "{text}");
}

/// A User-Agent is sent.
#[tokio::test]
async fn a_user_agent_is_sent() {
    let server = Scripted::start(vec![ok(&completion(CODE))]).await;
    client(&server.url, &config(), meter(), 0).chat(request("x")).await.unwrap();
    let head = server.request(0).to_ascii_lowercase();
    assert!(head.contains("\r\nuser-agent: trajevo-rs/"), "{head}");
}

/// The provider's message and our hint do not meet in a double period.
#[tokio::test]
async fn messages_carry_no_double_period() {
    let body = r#"{"error":{"message":"Incorrect API key provided.","type":"invalid_request_error","code":"invalid_api_key"}}"#;
    let server = Scripted::start(vec![status(401, &[], body)]).await;
    let err = client(&server.url, &config(), meter(), 0).chat(request("x")).await.unwrap_err();
    assert!(!err.to_string().contains(".."), "{err}");
}

/// When every call fails (`rate_500 = 1.0`, the default 6 retries), the client gives up after a few
/// calls in a row instead of spending every call's full retry schedule.
#[tokio::test(start_paused = true)]
async fn calls_failing_in_a_row_stop_the_rest() {
    let mock = trajevo_llm::MockOptions { latency_ms: 0, rate_500: 1.0, ..Default::default() };
    let server = trajevo_llm::MockServer::start(mock, 0).await.unwrap();
    let config = ClientOptions { max_concurrency: 4, ..config() };
    let c = OpenAiClient::new(&config, &server.base_url(), meter()).unwrap();
    let calls = futures_util::future::join_all((0..20).map(|_| c.chat(request("x")))).await;
    assert!(calls.iter().all(|r| r.is_err()));
    // At most the calls in flight when the fifth failed in a row: (5 + 3) calls of 7 attempts.
    assert!(server.requests() <= 8 * 7, "{} requests for 20 calls", server.requests());
}
