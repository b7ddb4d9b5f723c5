//! `llm.stream = true`: the client reads server-sent events and accumulates the deltas; the mock
//! serves them when asked. Time-dependent cases run on tokio's paused clock.

use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use trajevo_llm::{
    ChatRequest, ClientOptions, CostMeter, Fault, LlmClient, LlmError, Message, MockOptions, MockServer, OpenAiClient,
    RetryPolicy,
};

fn request(text: &str) -> ChatRequest {
    ChatRequest::new("mutation", "m", 1.0, vec![Message::user(text)])
}

fn client(url: &str, request_timeout_s: f64) -> OpenAiClient {
    let config = ClientOptions {
        api_key_env: String::new(),
        stream: true,
        request_timeout_s,
        stream_idle_timeout_s: 60.0,
        ..ClientOptions::default()
    };
    OpenAiClient::new(&config, url, Arc::new(CostMeter::new(1.0, 1.0, None))).unwrap().with_policy(RetryPolicy::new(0))
}

#[tokio::test]
async fn the_mock_streams_and_the_client_accumulates_the_deltas() {
    let server = MockServer::start(MockOptions { latency_ms: 0, ..MockOptions::default() }, 0).await.unwrap();
    let answer = client(&server.base_url(), 30.0).chat(request("Write a heuristic.")).await.unwrap();
    assert!(
        answer.content.contains("```python\nimport numpy as np") && answer.content.contains("def predict_trajectory")
    );
    assert_eq!(answer.finish_reason.as_deref(), Some("stop"));
    // The usage chunk (stream_options.include_usage) was read: measured, not estimated.
    assert!(!answer.tokens_estimated && answer.completion_tokens == (answer.content.len() / 4) as u64, "{answer:?}");
}

#[tokio::test]
async fn the_mocks_faults_reach_a_streaming_client_as_faults() {
    for (config, fault) in [
        (MockOptions { rate_reset: 1.0, ..MockOptions::default() }, Fault::Connection),
        (MockOptions { rate_malformed: 1.0, ..MockOptions::default() }, Fault::MalformedJson),
        (MockOptions { rate_empty_choices: 1.0, ..MockOptions::default() }, Fault::EmptyChoices),
        (MockOptions { rate_500: 1.0, ..MockOptions::default() }, Fault::ServerError),
    ] {
        let server = MockServer::start(MockOptions { latency_ms: 0, ..config }, 0).await.unwrap();
        let err = client(&server.base_url(), 30.0).chat(request("Write a heuristic.")).await.unwrap_err();
        match &err {
            LlmError::Exhausted { spent, .. } => assert_eq!(spent.faults, [fault], "{err}"),
            other => panic!("{fault:?}: {other:?}"),
        }
    }
}

/// Serves one streamed answer: a chunk every `gap` (virtual time), `pieces` of them, then `[DONE]`,
/// or nothing after the first when `stall`.
async fn trickling(gap: Duration, pieces: usize, stall: bool) -> String {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}/v1", listener.local_addr().unwrap());
    tokio::spawn(async move {
        let (mut socket, _) = listener.accept().await.unwrap();
        let mut buf = [0u8; 8192];
        let _ = socket.read(&mut buf).await;
        let head = "HTTP/1.1 200 OK\r\ncontent-type: text/event-stream\r\nconnection: close\r\n\r\n";
        socket.write_all(head.as_bytes()).await.unwrap();
        for i in 0..pieces {
            let chunk = serde_json::json!({"choices": [{"index": 0, "delta": {"content": format!("part {i}. ")}, "finish_reason": null}]});
            socket.write_all(format!("data: {chunk}\n\n").as_bytes()).await.unwrap();
            if stall {
                tokio::time::sleep(Duration::from_secs(100_000)).await;
            }
            tokio::time::sleep(gap).await;
        }
        let end = serde_json::json!({"choices": [{"index": 0, "delta": {}, "finish_reason": "stop"}]});
        let _ = socket.write_all(format!("data: {end}\n\ndata: [DONE]\n\n").as_bytes()).await;
    });
    url
}

/// The idle bound (60 s here) covers the silence between two events and the request timeout the
/// whole answer: a long answer that keeps coming within it is read to its end (5 × 50 s against a
/// 300 s timeout), the same answer against a 200 s timeout is a timeout at 200 s, and one that goes
/// quiet is a timeout after 60 s of silence.
#[tokio::test(start_paused = true)]
async fn a_stream_is_bounded_by_its_silence_and_by_the_request_timeout() {
    let started = tokio::time::Instant::now();
    let url = trickling(Duration::from_secs(50), 5, false).await;
    let answer = client(&url, 300.0).chat(request("x")).await.unwrap();
    assert_eq!(answer.content, "part 0. part 1. part 2. part 3. part 4. ");
    assert!(answer.tokens_estimated, "no usage was sent");
    assert!(started.elapsed() >= Duration::from_secs(250), "{:?}", started.elapsed());

    let timed_out = |err: &LlmError, key: &str| match err {
        LlmError::Exhausted { spent, last } => {
            assert_eq!(spent.faults, [Fault::Timeout], "{err}");
            assert!(last.contains(key), "{last}");
        }
        other => panic!("{other:?}"),
    };
    let started = tokio::time::Instant::now();
    let url = trickling(Duration::from_secs(50), 5, false).await;
    let err = client(&url, 200.0).chat(request("x")).await.unwrap_err();
    timed_out(&err, "llm.request_timeout_s");
    assert_eq!(started.elapsed().as_secs(), 200);

    let started = tokio::time::Instant::now();
    let url = trickling(Duration::ZERO, 3, true).await;
    let err = client(&url, 300.0).chat(request("x")).await.unwrap_err();
    timed_out(&err, "llm.stream_idle_timeout_s");
    assert_eq!(started.elapsed().as_secs(), 60);
}
