//! The recorded-shapes suite: a local server (port 0) serves the response shapes real providers send
//! (`tests/shapes/<provider>/<case>.json`, written from each provider's documented API: OpenAI, Gemini's
//! OpenAI endpoint, OpenRouter, DeepSeek, vLLM, Ollama, LiteLLM and Anthropic's Messages API), and
//! for each one:
//! - our client's outcome is the one the fixture documents (an answer with or without code, a
//!   refusal, a truncated answer, a transient fault, a permanent error, "not now"), with its tokens
//!   measured or estimated, and the request it sent is right for that provider;
//! - a whole run (about 30 calls) against that shape ends with the documented status and exit code,
//!   and the key is in no output and no run file.
//!
//! A fixture holds `status`, optional `headers` (a `content-type` there replaces the one its body implies),
//! and the answer as `body` (JSON), `raw` (text) or
//! `events` (server-sent events, one per element); `{{CODE}}` stands for a fenced heuristic and
//! `{{CUT_CODE}}` for one cut in the middle.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use serde_json::Value;
use trajevo_config::{LlmConfig, Provider};
use trajevo_llm::{
    AnthropicClient, ChatRequest, ClientOptions, CostMeter, LlmClient, LlmError, Message, OpenAiClient, Outcome,
    RetryPolicy,
};

const KEY: &str = "sk-shapes-7d1e0b9c44f2-SECRET";

struct Fixture {
    name: String,
    value: Value,
}

impl Fixture {
    fn anthropic(&self) -> bool {
        self.value["provider"] == "anthropic"
    }

    fn stream(&self) -> bool {
        self.value["stream"].as_bool().unwrap_or(false)
    }

    fn expect(&self, key: &str) -> &Value {
        &self.value["expect"][key]
    }

    /// The response to the `n`-th request: status, headers, body.
    fn response(&self, n: usize) -> (u16, Vec<(String, String)>, String) {
        let v = &self.value;
        let mut headers: Vec<(String, String)> = v["headers"]
            .as_object()
            .map(|h| h.iter().map(|(k, v)| (k.clone(), v.as_str().unwrap().to_string())).collect())
            .unwrap_or_default();
        // The fixture's own content type, else the one its body implies.
        let typed = headers.iter().any(|(k, _)| k.eq_ignore_ascii_case("content-type"));
        let body = if let Some(events) = v["events"].as_array() {
            if !typed {
                headers.push(("content-type".into(), "text/event-stream".into()));
            }
            events.iter().map(|e| format!("{}\n\n", e.as_str().unwrap())).collect()
        } else {
            if !typed {
                headers.push(("content-type".into(), "application/json".into()));
            }
            v["raw"].as_str().map(str::to_string).unwrap_or_else(|| v["body"].to_string())
        };
        (v["status"].as_u64().unwrap() as u16, headers, fill(&body, n))
    }
}

/// Every fixture, in a stable order.
fn fixtures() -> Vec<Fixture> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/shapes");
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&root)
        .unwrap()
        .flatten()
        .flat_map(|d| std::fs::read_dir(d.path()).unwrap().flatten().map(|f| f.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    paths.sort();
    paths
        .into_iter()
        .map(|p| {
            let name = p.strip_prefix(&root).unwrap().with_extension("").display().to_string();
            let value =
                serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap_or_else(|e| panic!("{name}: {e}"));
            Fixture { name, value }
        })
        .collect()
}

/// A constant-velocity heuristic whose speed scale varies with `n`, so that a run's answers differ.
fn code(n: usize) -> String {
    let scale = 0.90 + 0.01 * (n % 15) as f64;
    format!(
        "```python\nimport numpy as np\n\n\ndef predict_trajectory(trajectory):\n    v = (trajectory[:, -1] - trajectory[:, -2]) * {scale:.2}\n    \
         steps = np.arange(1, 13)[None, :, None]\n    one = trajectory[:, -1][:, None, :] + v[:, None, :] * steps\n    \
         return np.repeat(one[None], 20, axis=0)\n```\n"
    )
}

/// `text` with the placeholders filled in, escaped as the inside of a JSON string.
fn fill(text: &str, n: usize) -> String {
    let escaped = |s: &str| serde_json::to_string(s).unwrap().trim_matches('"').to_string();
    let cut = "```python\nimport numpy as np\n\n\ndef predict_trajectory(trajectory):\n    v = (trajectory[:, -1] -";
    text.replace("{{CODE}}", &escaped(&code(n))).replace("{{CUT_CODE}}", &escaped(cut))
}

/// A server on a thread serving `fixture` to every request; returns its base URL and the requests
/// it got (head and body).
fn serve(fixture: Arc<Fixture>) -> (String, Arc<Mutex<Vec<String>>>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}/v1", listener.local_addr().unwrap());
    let seen = Arc::new(Mutex::new(Vec::new()));
    let count = Arc::new(AtomicUsize::new(0));
    let log = seen.clone();
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let (fixture, log, count) = (fixture.clone(), log.clone(), count.clone());
            std::thread::spawn(move || {
                let mut reader = BufReader::new(stream.try_clone().unwrap());
                let (mut head, mut line, mut length) = (String::new(), String::new(), 0usize);
                while reader.read_line(&mut line).map(|n| n > 2).unwrap_or(false) {
                    if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
                        length = v.trim().parse().unwrap_or(0);
                    }
                    head.push_str(&line);
                    line.clear();
                }
                let mut body = Vec::new();
                let _ = reader.by_ref().take(length as u64).read_to_end(&mut body);
                log.lock().unwrap().push(format!("{head}\r\n{}", String::from_utf8_lossy(&body)));
                let (status, headers, body) = fixture.response(count.fetch_add(1, Ordering::SeqCst));
                let mut out = format!("HTTP/1.1 {status} X\r\ncontent-length: {}\r\n", body.len());
                for (k, v) in headers {
                    out.push_str(&format!("{k}: {v}\r\n"));
                }
                out.push_str("connection: close\r\n\r\n");
                let _ = stream.write_all(out.as_bytes());
                let _ = stream.write_all(body.as_bytes());
            });
        }
    });
    (url, seen)
}

fn llm_config(fixture: &Fixture, url: &str) -> LlmConfig {
    LlmConfig {
        provider: if fixture.anthropic() { Provider::Anthropic } else { Provider::Openai },
        base_url: url.into(),
        model: "shape-model".into(),
        api_key_env: String::new(),
        stream: fixture.stream(),
        max_retries: 0,
        ..LlmConfig::default()
    }
}

/// What happened, in the fixtures' words.
fn outcome_of(result: &Result<trajevo_llm::ChatResponse, LlmError>) -> String {
    match result {
        Ok(r) => match r.outcome {
            Outcome::Answer if trajevo_evolve::extract_code(&r.content).is_ok() => "answer_with_code",
            Outcome::Answer => "answer_without_code",
            Outcome::Refusal => "refusal",
            Outcome::Truncated => "truncated",
        }
        .into(),
        Err(LlmError::Exhausted { .. }) => "transient".into(),
        Err(LlmError::Permanent { .. }) => "permanent".into(),
        Err(LlmError::Unavailable { .. }) => "unavailable".into(),
        Err(other) => format!("{other:?}"),
    }
}

/// Everything that differs from what `fixture` documents, for one call of our client.
async fn check(fixture: Arc<Fixture>) -> Vec<String> {
    let (url, requests) = serve(fixture.clone());
    // Through the run config's conversion, as a run builds its client.
    let config = ClientOptions::from(&llm_config(&fixture, &url));
    let meter = Arc::new(CostMeter::new(1.0, 1.0, None));
    let request = ChatRequest {
        key: String::new(),
        label: "mutation".into(),
        model: "shape-model".into(),
        temperature: 0.8,
        messages: vec![Message::system("You write Python heuristics."), Message::user("Improve this heuristic.")],
    };
    let policy = RetryPolicy::new(0);
    let result = if fixture.anthropic() {
        AnthropicClient::new(&config, meter).unwrap().with_policy(policy).with_api_key(KEY).chat(request).await
    } else {
        OpenAiClient::new(&config, &url, meter).unwrap().with_policy(policy).with_api_key(KEY).chat(request).await
    };
    let mut wrong = Vec::new();
    let mut expect = |what: &str, ok: bool, detail: String| {
        if !ok {
            wrong.push(format!("{}: {what}: {detail}", fixture.name));
        }
    };
    let outcome = outcome_of(&result);
    expect("outcome", fixture.expect("outcome") == outcome.as_str(), format!("{outcome} ({result:?})"));
    match &result {
        Ok(r) => {
            let estimated = fixture.expect("tokens") == "estimated";
            expect("tokens", r.tokens_estimated == estimated, format!("estimated: {}", r.tokens_estimated));
            expect("tokens", r.prompt_tokens > 0, format!("{} prompt tokens", r.prompt_tokens));
            for (key, got) in [("prompt_tokens", r.prompt_tokens), ("completion_tokens", r.completion_tokens)] {
                if let Some(want) = fixture.expect(key).as_u64() {
                    expect(key, got == want, format!("{got}, documented {want}"));
                }
            }
            if let Some(refusal) = fixture.expect("refusal").as_str() {
                expect("refusal", r.refusal.as_deref() == Some(refusal), format!("{:?}", r.refusal));
            }
            expect("attempts", r.attempts == 1, format!("{}", r.attempts));
        }
        Err(e) => {
            let text = e.to_string();
            if let Some(m) = fixture.expect("message").as_str() {
                expect("message", text.contains(m), text.clone());
            }
            if let Some(h) = fixture.expect("hint").as_str() {
                expect("hint", text.contains(h), text.clone());
            }
            if let (Some(status), LlmError::Permanent { status: got, .. }) = (fixture.expect("status").as_u64(), e) {
                expect("status", u64::from(*got) == status, format!("{got}"));
            }
            if let (Some(fault), LlmError::Exhausted { spent, .. }) = (fixture.expect("fault").as_str(), e) {
                let got: Vec<&str> = spent.faults.iter().map(|f| f.as_str()).collect();
                expect("fault", got == [fault], format!("{got:?}"));
            }
        }
    }
    // The request, as this provider wants it.
    let requests = requests.lock().unwrap();
    expect("requests", requests.len() == 1, format!("{} requests", requests.len()));
    if let Some(sent) = requests.first() {
        let lower = sent.to_ascii_lowercase();
        let (head, body) = sent.split_once("\r\n\r\n").unwrap_or((sent, ""));
        let body: Value = serde_json::from_str(body.trim()).unwrap_or(Value::Null);
        expect("user-agent", lower.contains("\r\nuser-agent: trajevo-rs/"), head.into());
        if fixture.anthropic() {
            expect("path", head.starts_with("POST /v1/messages "), head.lines().next().unwrap_or("").into());
            expect("x-api-key", lower.contains(&format!("\r\nx-api-key: {}", KEY.to_ascii_lowercase())), head.into());
            expect("no bearer", !lower.contains("authorization:"), head.into());
            expect("anthropic-version", lower.contains("\r\nanthropic-version: 2023-06-01"), head.into());
            expect("system", body["system"] == "You write Python heuristics.", body.to_string());
            expect(
                "roles",
                body["messages"].as_array().is_some_and(|m| m.iter().all(|m| m["role"] == "user")),
                body.to_string(),
            );
            expect("max_tokens", body["max_tokens"].as_u64().is_some(), body.to_string());
            expect("temperature alone", body["temperature"] == 0.8 && body.get("top_p").is_none(), body.to_string());
        } else {
            expect("path", head.starts_with("POST /v1/chat/completions "), head.lines().next().unwrap_or("").into());
            expect(
                "bearer",
                lower.contains(&format!("\r\nauthorization: bearer {}", KEY.to_ascii_lowercase())),
                head.into(),
            );
            expect("messages", body["messages"][0]["role"] == "system", body.to_string());
            if fixture.stream() {
                expect(
                    "stream",
                    body["stream"] == true && body["stream_options"]["include_usage"] == true,
                    body.to_string(),
                );
            }
        }
    }
    wrong
}

#[tokio::test]
async fn every_recorded_shape_is_classified_as_documented() {
    let all = fixtures();
    let providers: std::collections::BTreeSet<String> =
        all.iter().map(|f| f.name.split('/').next().unwrap().to_string()).collect();
    assert_eq!(
        providers.into_iter().collect::<Vec<_>>(),
        ["anthropic", "deepseek", "gemini", "litellm", "ollama", "openai", "openrouter", "vllm"],
        "a provider's shapes are missing"
    );
    let mut wrong = Vec::new();
    for fixture in all {
        wrong.extend(check(Arc::new(fixture)).await);
    }
    assert!(wrong.is_empty(), "{} mismatch(es):\n{}", wrong.len(), wrong.join("\n"));
}

/// About 30 LLM calls: 8 initial, then per generation 4 reflections, 4 crossovers, 1 long-term
/// reflection and 2 mutants; budget 20 is reached in generation 2.
const RUN: &str = "[run]\nname = \"shape\"\nsplit = \"zara1\"\nbudget = 20\n[data]\nmax_scenes_per_file = 20\n\
                   [evolution]\npop_size = 4\ninit_pop_size = 8\n[evaluator]\ncache = false\nworkers = 1\n";

/// The exit code each documented run status gets.
fn exit_code(status: &str) -> i32 {
    match status {
        "completed" | "cost_cap" => 0,
        "llm_error" => 2,
        "llm_unavailable" => 4,
        other => panic!("undocumented status {other}"),
    }
}

/// Whole runs against each shape of `provider`.
fn runs(provider: &str) {
    let mut wrong = Vec::new();
    for fixture in fixtures().into_iter().filter(|f| f.name.starts_with(&format!("{provider}/"))) {
        let fixture = Arc::new(fixture);
        let (url, requests) = serve(fixture.clone());
        let tmp = tempfile::tempdir().unwrap();
        let name = if fixture.anthropic() { "anthropic" } else { "openai" };
        let config = format!(
            "{RUN}[llm]\nprovider = \"{name}\"\nbase_url = \"{url}\"\nmodel = \"shape-model\"\napi_key_env = \"TRAJEVO_SHAPES_KEY\"\n\
             temperature = 0.9\nstream = {}\nmax_retries = 1\nmax_concurrency = 4\n",
            fixture.stream()
        );
        let path = tmp.path().join("run.toml");
        std::fs::write(&path, config).unwrap();
        let out = tmp.path().join("runs");
        let o = Command::new(common::worker_program())
            .args(["run", path.to_str().unwrap(), "--output-dir", out.to_str().unwrap()])
            .env("TRAJEVO_DATA", common::data_dir())
            .env("TRAJEVO_SHAPES_KEY", KEY)
            .output()
            .unwrap();
        let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        let run = std::fs::read_dir(&out).unwrap().flatten().map(|e| e.path()).find(|p| !p.ends_with("cache")).unwrap();
        let summary: Value = serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
        let want = fixture.expect("run").as_str().unwrap();
        let n = requests.lock().unwrap().len();
        if summary["status"] != want || o.status.code() != Some(exit_code(want)) {
            wrong.push(format!(
                "{}: status {} exit {:?} after {n} requests, documented {want}: {}",
                fixture.name,
                summary["status"],
                o.status.code(),
                text.lines().last().unwrap_or_default()
            ));
        }
        // Answers with code make the whole planned run: 8 initial calls, then 11 per generation.
        if fixture.expect("outcome") == "answer_with_code" && summary["llm_calls"] != 30 {
            wrong.push(format!("{}: {} LLM calls, 30 planned", fixture.name, summary["llm_calls"]));
        }
        if want == "completed" && summary["llm_failed_calls"] != 0 {
            wrong.push(format!("{}: {} failed calls in a completed run", fixture.name, summary["llm_failed_calls"]));
        }
        if text.contains(KEY) {
            wrong.push(format!("{}: the key is in the output", fixture.name));
        }
        for entry in walk(&run) {
            if std::fs::read(&entry).is_ok_and(|b| String::from_utf8_lossy(&b).contains(KEY)) {
                wrong.push(format!("{}: the key is in {}", fixture.name, entry.display()));
            }
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        if e.path().is_dir() {
            out.extend(walk(&e.path()));
        } else {
            out.push(e.path());
        }
    }
    out
}

#[test]
fn runs_against_openai_shapes() {
    runs("openai");
}

#[test]
fn runs_against_gemini_shapes() {
    runs("gemini");
}

#[test]
fn runs_against_openrouter_shapes() {
    runs("openrouter");
}

#[test]
fn runs_against_deepseek_shapes() {
    runs("deepseek");
}

#[test]
fn runs_against_vllm_shapes() {
    runs("vllm");
}

#[test]
fn runs_against_ollama_shapes() {
    runs("ollama");
}

#[test]
fn runs_against_litellm_shapes() {
    runs("litellm");
}

#[test]
fn runs_against_anthropic_shapes() {
    runs("anthropic");
}
