//! Issue 11, through the `trajevo-rs` binary: how a whole run meets each LLM failure (a local server on
//! port 0 plays the provider), what it journals, and how it ends; and a streamed run.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use common::{command, journal, run_folder, summary, trajevo};
use serde_json::Value;

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// About 30 LLM calls: 8 initial, then per generation 4 reflections, 4 crossovers, 1 long-term
/// reflection and 2 mutants; budget 20 is reached in generation 2.
const SMALL: &str = "[run]\nname = \"f\"\nsplit = \"zara1\"\nbudget = 20\n[data]\nmax_scenes_per_file = 20\n\
                     [evolution]\npop_size = 4\ninit_pop_size = 8\n[evaluator]\ncache = false\nworkers = 1\n";

fn run(dir: &Path, llm: &str, envs: &[(&str, &str)]) -> (Output, PathBuf) {
    let config = dir.join("run.toml");
    std::fs::write(&config, format!("{SMALL}{llm}")).unwrap();
    let out = dir.join("runs");
    let o = command(&["run", config.to_str().unwrap(), "--output-dir", out.to_str().unwrap()])
        .envs(envs.iter().copied())
        .output()
        .unwrap();
    let run = run_folder(&out).unwrap();
    (o, run)
}

fn llm_events(run: &Path) -> Vec<Value> {
    journal(run).into_iter().filter(|e| e["event"] == "llm").collect()
}

/// An HTTP server on a thread: `answer(n, request)` gives status, extra headers and body of the n-th
/// request. Each connection is closed after its answer.
fn serve(answer: impl Fn(usize, &str) -> (u16, Vec<(String, String)>, String) + Send + Sync + 'static) -> String {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}/v1", listener.local_addr().unwrap());
    let answer = Arc::new(answer);
    let count = Arc::new(AtomicUsize::new(0));
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let (answer, count) = (answer.clone(), count.clone());
            std::thread::spawn(move || {
                let mut reader = BufReader::new(stream.try_clone().unwrap());
                let mut head = String::new();
                let mut length = 0usize;
                let mut line = String::new();
                while reader.read_line(&mut line).map(|n| n > 2).unwrap_or(false) {
                    if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
                        length = v.trim().parse().unwrap_or(0);
                    }
                    head.push_str(&line);
                    line.clear();
                }
                let mut body = Vec::new();
                let _ = reader.by_ref().take(length as u64).read_to_end(&mut body);
                let request = format!("{head}\r\n{}", String::from_utf8_lossy(&body));
                let (status, headers, body) = answer(count.fetch_add(1, Ordering::SeqCst), &request);
                let mut out = format!(
                    "HTTP/1.1 {status} X\r\ncontent-type: application/json\r\ncontent-length: {}\r\n",
                    body.len()
                );
                for (k, v) in headers {
                    out.push_str(&format!("{k}: {v}\r\n"));
                }
                out.push_str("connection: close\r\n\r\n");
                let _ = stream.write_all(out.as_bytes());
                let _ = stream.write_all(body.as_bytes());
            });
        }
    });
    url
}

/// The constant-velocity heuristic, as a fenced block escaped for a JSON string.
fn code_json() -> String {
    let code = "import numpy as np\n\ndef predict_trajectory(t):\n    v = t[:, -1] - t[:, -2]\n    steps = np.arange(1, 13)[None, :, None]\n    return np.repeat((t[:, -1][:, None, :] + v[:, None, :] * steps)[None], 20, axis=0)\n";
    serde_json::to_string(&format!("Here:\n```python\n{code}```\n")).unwrap()
}

fn http_llm(url: &str, extra: &str) -> String {
    let concurrency = if extra.contains("max_concurrency") { "" } else { "max_concurrency = 4\n" };
    format!("[llm]\nprovider = \"openai\"\nbase_url = \"{url}\"\napi_key_env = \"\"\n{concurrency}{extra}")
}

/// Defect 1: Connections reset before an answer are retried (never "cannot be reached"); when every call
/// fails, the run ends with its own status and a non-zero exit.
#[test]
fn resets_are_retried_and_a_run_whose_calls_all_fail_says_so() {
    let tmp = tempfile::tempdir().unwrap();
    let (o, run) = run(
        tmp.path(),
        "[llm]\nprovider = \"mock\"\nmax_retries = 1\nmax_concurrency = 4\n[llm.mock]\nlatency_ms = 0\nrate_reset = 1.0\n",
        &[],
    );
    let out = text(&o);
    assert!(!out.contains("cannot be reached"), "{out}");
    assert_eq!(o.status.code(), Some(4), "{out}");
    let s = summary(&run);
    assert_eq!(s["status"], "llm_unavailable", "{s}");
    let failed: Vec<Value> = llm_events(&run).into_iter().filter(|e| e["error"].is_string()).collect();
    assert!(!failed.is_empty());
    for e in &failed {
        assert_eq!(e["attempts"], 2, "{e}");
        assert_eq!(e["faults"], serde_json::json!(["connection", "connection"]), "{e}");
    }
    assert!(out.contains("trajevo-rs resume"), "{out}");
}

/// The same with every answer a 500 and the default 6 retries: the run gives up after a few calls
/// in a row instead of spending every call's retries.
#[test]
fn a_provider_failing_every_call_stops_the_run_after_a_few() {
    let tmp = tempfile::tempdir().unwrap();
    let url = serve(|_, _| (500, vec![], r#"{"error":{"message":"boom","type":"server_error"}}"#.into()));
    let (o, run) = run(tmp.path(), &http_llm(&url, "max_retries = 1\n"), &[]);
    assert_eq!(o.status.code(), Some(4), "{}", text(&o));
    assert_eq!(summary(&run)["status"], "llm_unavailable");
    let calls = llm_events(&run).len();
    assert!(calls <= 8, "{calls} calls journaled: the run did not stop");
}

/// Defects 2 and 4: A refusal is a billed answer without code: journaled with its text and tokens, its
/// candidate failed with the reason, nothing retried.
#[test]
fn refusals_are_journaled_billed_answers() {
    let tmp = tempfile::tempdir().unwrap();
    let url = serve(|_, _| {
        let body = r#"{"id":"c","object":"chat.completion","created":1,"model":"m","choices":[{"index":0,"message":{"role":"assistant","content":null,"refusal":"I cannot help with pedestrians."},"finish_reason":"stop"}],"usage":{"prompt_tokens":40,"completion_tokens":9,"total_tokens":49}}"#;
        (200, vec![], body.into())
    });
    let (o, run) = run(tmp.path(), &http_llm(&url, "price_input_per_mtok = 1.0\nprice_output_per_mtok = 1.0\n"), &[]);
    let s = summary(&run);
    let llm = llm_events(&run);
    assert!(!llm.is_empty());
    for e in &llm {
        assert_eq!(e["refusal"], "I cannot help with pedestrians.", "{e}");
        assert_eq!((e["prompt_tokens"].as_u64(), e["attempts"].as_u64()), (Some(40), Some(1)), "{e}");
    }
    assert_eq!(s["retries"], 0, "{s}");
    assert!(s["cost_usd"].as_f64().unwrap() > 0.0, "{s}");
    let failed = journal(&run).into_iter().find(|e| e["event"] == "candidate" && e["origin"] != "seed").unwrap();
    assert!(failed["failure"]["message"].as_str().unwrap().contains("refused"), "{failed}");
    // Every call was answered (none with code): the run is not a provider failure.
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
}

/// Defect 2: Without `usage` tokens are estimated (and marked so), and the cost cap ends the run.
#[test]
fn without_usage_the_cost_cap_still_ends_the_run() {
    let tmp = tempfile::tempdir().unwrap();
    let url = serve(|_, _| {
        let body = format!(
            r#"{{"id":"c","object":"chat.completion","created":1,"model":"m","choices":[{{"index":0,"message":{{"role":"assistant","content":{}}},"finish_reason":"stop"}}]}}"#,
            code_json()
        );
        (200, vec![], body)
    });
    let llm = http_llm(
        &url,
        "price_input_per_mtok = 1000.0\nprice_output_per_mtok = 1000.0\nmax_cost_usd = 2.0\nmax_concurrency = 1\n",
    );
    let (o, run) = run(tmp.path(), &llm, &[]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let s = summary(&run);
    assert_eq!(s["status"], "cost_cap", "{s}");
    assert_eq!(s["llm_calls_tokens_estimated"], s["llm_calls"], "{s}");
    assert!(text(&o).contains("estimated for"), "{}", text(&o));
    let llm = llm_events(&run);
    assert!(
        llm.iter().all(|e| e["tokens_estimated"] == true && e["prompt_tokens"].as_u64().unwrap() > 100),
        "{:?}",
        llm[0]
    );
    assert!(llm.len() < 8, "{} calls under a $2 cap at about $1 a call", llm.len());
}

/// Defect 8: Failed calls are journaled with their attempts, faults and latency, so a resumed run's summary
/// counts them as the first session did.
#[test]
fn failed_calls_keep_their_attempts_and_faults_through_a_resume() {
    let tmp = tempfile::tempdir().unwrap();
    // Every third request fails: with one retry, a call fails when two in a row do.
    let url = serve(|n, _| {
        if n % 3 != 2 {
            (503, vec![], r#"{"error":{"message":"overloaded","type":"server_error"}}"#.into())
        } else {
            let body = format!(
                r#"{{"id":"c","object":"chat.completion","created":1,"model":"m","choices":[{{"index":0,"message":{{"role":"assistant","content":{}}},"finish_reason":"stop"}}],"usage":{{"prompt_tokens":5,"completion_tokens":5,"total_tokens":10}}}}"#,
                code_json()
            );
            (200, vec![], body)
        }
    });
    let (o, run) = run(tmp.path(), &http_llm(&url, "max_retries = 1\nmax_concurrency = 1\n"), &[]);
    let first = summary(&run);
    let failed: Vec<Value> = llm_events(&run).into_iter().filter(|e| e["error"].is_string()).collect();
    assert!(!failed.is_empty(), "{}", text(&o));
    for e in &failed {
        assert_eq!((e["attempts"].as_u64(), e["faults"].as_array().map(Vec::len)), (Some(2), Some(2)), "{e}");
        assert!(e["latency_s"].as_f64().unwrap() > 0.0, "{e}");
    }
    // Resume from the journal alone, cut before its end (so the run goes on, said with
    // --allow-truncated, as a journal shorter than the run recorded is refused): every call is replayed.
    std::fs::remove_file(run.join("summary.json")).unwrap();
    let journal = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
    let kept: Vec<&str> = journal.lines().filter(|l| !l.contains("\"run_finished\"")).collect();
    std::fs::write(run.join("events.jsonl"), kept.join("\n") + "\n").unwrap();
    let o = trajevo(&["resume", "--allow-truncated", run.to_str().unwrap()]);
    let again = summary(&run);
    for key in ["llm_calls", "llm_failed_calls", "retries", "faults_by_kind", "prompt_tokens"] {
        assert_eq!(first[key], again[key], "{key} after resume: {}", text(&o));
    }
}

const KEY: &str = "sk-trajevo-test-5f0c1d2e3a4b-DO-NOT-LEAK";

/// Every file below `dir`, with its contents.
fn files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let path = entry.path();
        if path.is_dir() {
            out.extend(files(&path));
        } else {
            out.push((path.clone(), std::fs::read(&path).unwrap()));
        }
    }
    out
}

fn authorization(request: &str) -> String {
    request.lines().find(|l| l.to_ascii_lowercase().starts_with("authorization:")).unwrap_or("").trim().to_string()
}

/// Defect 9: The key is never printed nor written, even when the server echoes it: in 500 bodies (retried,
/// journaled), in answers, and in a 401 (printed, in `summary.json`).
#[test]
fn the_api_key_never_reaches_output_or_run_files() {
    let tmp = tempfile::tempdir().unwrap();
    let envs = [("TRAJEVO_TEST_KEY", KEY)];
    let url = serve(|n, request| {
        let auth = authorization(request);
        assert!(auth.contains(KEY), "the key was not sent: {request}");
        if n % 2 == 0 {
            (500, vec![], format!(r#"{{"error":{{"message":"internal error for {auth}","type":"server_error"}}}}"#))
        } else {
            let content = serde_json::to_string(&format!(
                "You sent {auth}. {}",
                serde_json::from_str::<String>(&code_json()).unwrap()
            ))
            .unwrap();
            let body = format!(
                r#"{{"id":"c","object":"chat.completion","created":1,"model":"m","choices":[{{"index":0,"message":{{"role":"assistant","content":{content}}},"finish_reason":"stop"}}],"usage":{{"prompt_tokens":5,"completion_tokens":5,"total_tokens":10}}}}"#
            );
            (200, vec![], body)
        }
    });
    let llm = format!(
        "[llm]\nprovider = \"openai\"\nbase_url = \"{url}\"\napi_key_env = \"TRAJEVO_TEST_KEY\"\nmax_retries = 0\n"
    );
    let (o, _) = run(tmp.path(), &llm, &envs);
    assert!(!text(&o).contains(KEY), "{}", text(&o));

    let denied = tmp.path().join("denied");
    std::fs::create_dir_all(&denied).unwrap();
    let url = serve(|_, request| {
        (
            401,
            vec![],
            format!(
                r#"{{"error":{{"message":"Incorrect API key provided: {}","type":"invalid_request_error","code":"invalid_api_key"}}}}"#,
                authorization(request)
            ),
        )
    });
    let llm = format!("[llm]\nprovider = \"openai\"\nbase_url = \"{url}\"\napi_key_env = \"TRAJEVO_TEST_KEY\"\n");
    let (o, _) = run(&denied, &llm, &envs);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("Incorrect API key provided"), "{}", text(&o));
    assert!(!text(&o).contains(KEY), "{}", text(&o));
    for (path, bytes) in files(tmp.path()) {
        assert!(!String::from_utf8_lossy(&bytes).contains(KEY), "the key is in {}", path.display());
    }
}

/// Defect 10: `finish_reason: "length"`: the journal says the answer was cut, and so does its failure.
#[test]
fn a_truncated_answer_is_journaled_and_its_failure_says_so() {
    let tmp = tempfile::tempdir().unwrap();
    let url = serve(|_, _| {
        let cut = serde_json::to_string(
            "Here:\n```python\nimport numpy as np\n\ndef predict_trajectory(t):\n    v = t[:, -1] - (",
        )
        .unwrap();
        let body = format!(
            r#"{{"id":"c","object":"chat.completion","created":1,"model":"m","choices":[{{"index":0,"message":{{"role":"assistant","content":{cut}}},"finish_reason":"length"}}],"usage":{{"prompt_tokens":50,"completion_tokens":30,"total_tokens":80}}}}"#
        );
        (200, vec![], body)
    });
    let (o, run) = run(tmp.path(), &http_llm(&url, ""), &[]);
    let llm = llm_events(&run);
    assert!(llm.iter().all(|e| e["finish_reason"] == "length"), "{}: {:?}", text(&o), llm.first());
    let child = journal(&run).into_iter().find(|e| e["event"] == "candidate" && e["origin"] == "init").unwrap();
    let message = child["failure"]["message"].as_str().unwrap();
    assert!(message.contains("cut off") && message.contains("length"), "{message}");
}

/// `mock-llm` has a flag for every fault the mock can inject.
#[test]
fn the_mock_cli_exposes_every_fault() {
    let o = trajevo(&["mock-llm", "--help"]);
    let help = String::from_utf8_lossy(&o.stdout);
    let keys = serde_json::to_value(trajevo_config::MockConfig::default()).unwrap();
    for key in keys.as_object().unwrap().keys() {
        let flag = format!("--{}", key.replace('_', "-"));
        assert!(help.contains(&flag), "mock-llm has no {flag}:\n{help}");
    }
    assert!(help.contains("half"), "the help must say how often a 429 carries Retry-After:\n{help}");
}

/// A `command` call that times out takes its whole process group with it (a foreground `sleep` in
/// `sh -c` included), so nothing is left running after the run.
#[test]
fn a_timed_out_command_leaves_no_process_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let marker = format!("sleep 3{}", std::process::id() % 10);
    let llm = format!(
        "[llm]\nprovider = \"command\"\nmax_retries = 0\nrequest_timeout_s = 0.5\nmax_concurrency = 4\n[llm.command]\n\
         argv = [\"sh\", \"-c\", \"{marker}7; echo late\"]\n"
    );
    let (_, _) = run(tmp.path(), &llm, &[]);
    std::thread::sleep(std::time::Duration::from_millis(200));
    let left: Vec<String> = std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter_map(|e| std::fs::read(e.path().join("cmdline")).ok())
        .map(|c| String::from_utf8_lossy(&c).replace('\0', " "))
        .filter(|c| c.trim() == format!("{marker}7"))
        .collect();
    assert!(left.is_empty(), "left running: {left:?}");
}

/// `llm.stream = true` against the mock: the run completes on streamed answers, with measured tokens.
#[test]
fn a_streamed_run_against_the_mock_completes() {
    let tmp = tempfile::tempdir().unwrap();
    let (o, run) = run(
        tmp.path(),
        "[llm]\nprovider = \"mock\"\nstream = true\nmax_concurrency = 4\n[llm.mock]\nlatency_ms = 0\n",
        &[],
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let s = summary(&run);
    assert_eq!(
        (s["status"].as_str(), s["llm_calls"].as_u64(), s["llm_failed_calls"].as_u64()),
        (Some("completed"), Some(30), Some(0)),
        "{s}"
    );
    let llm = llm_events(&run);
    assert!(
        llm.iter().all(|e| e["finish_reason"] == "stop" && e["tokens_estimated"] == false && e["outcome"] == "answer"),
        "{:?}",
        llm[0]
    );
}

/// Every example config is valid, and `--dry-run` names the provider that will answer.
#[test]
fn every_example_config_dry_runs() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap().flatten() {
        let path = entry.path();
        let o = trajevo(&["run", path.to_str().unwrap(), "--dry-run"]);
        assert_eq!(o.status.code(), Some(0), "{}: {}", path.display(), text(&o));
        let out = text(&o);
        assert!(out.contains("# provider: "), "{out}");
        if path.ends_with("anthropic.toml") {
            assert!(out.contains("Anthropic Messages API") && out.contains("$ANTHROPIC_API_KEY"), "{out}");
        }
        seen += 1;
    }
    assert!(seen >= 9, "{seen} configs");
}

/// A server on a thread that reads each request and hands the socket to `answer(n, request, socket)`.
fn serve_raw(answer: impl Fn(usize, &str, &mut std::net::TcpStream) + Send + Sync + 'static) -> (String, u16) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let answer = Arc::new(answer);
    let count = Arc::new(AtomicUsize::new(0));
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let (answer, count) = (answer.clone(), count.clone());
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
                let request = format!("{head}\r\n{}", String::from_utf8_lossy(&body));
                answer(count.fetch_add(1, Ordering::SeqCst), &request, &mut stream);
            });
        }
    });
    (format!("http://127.0.0.1:{port}/v1"), port)
}

/// An Anthropic endpoint that answers every request with a 307 to another port (another origin)
/// stops the run with what to fix (the `Location` named), and the other origin never gets the key,
/// nor any request: before, all 34 requests of such a run carried `x-api-key` there.
#[test]
fn a_redirect_to_another_origin_stops_the_run_and_the_key_stays_home() {
    let tmp = tempfile::tempdir().unwrap();
    let elsewhere: Arc<std::sync::Mutex<Vec<String>>> = Arc::default();
    let seen = elsewhere.clone();
    let (_, other) = serve_raw(move |_, request, socket| {
        seen.lock().unwrap().push(request.to_string());
        let body = format!(
            r#"{{"id":"msg_1","type":"message","role":"assistant","model":"m","content":[{{"type":"text","text":{}}}],"stop_reason":"end_turn","stop_sequence":null,"usage":{{"input_tokens":5,"output_tokens":5}}}}"#,
            code_json()
        );
        let _ = write!(
            socket,
            "HTTP/1.1 200 OK\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
            body.len()
        );
    });
    let asked = Arc::new(AtomicUsize::new(0));
    let count = asked.clone();
    let (url, _) = serve_raw(move |_, _, socket| {
        count.fetch_add(1, Ordering::SeqCst);
        let _ = write!(
            socket,
            "HTTP/1.1 307 Temporary Redirect\r\nlocation: http://127.0.0.1:{other}/v1/messages\r\ncontent-length: 0\r\nconnection: close\r\n\r\n"
        );
    });
    let llm = format!(
        "[llm]\nprovider = \"anthropic\"\nbase_url = \"{url}\"\nmodel = \"m\"\napi_key_env = \"TRAJEVO_TEST_KEY\"\nmax_concurrency = 4\n"
    );
    let (o, run) = run(tmp.path(), &llm, &[("TRAJEVO_TEST_KEY", KEY)]);
    let out = text(&o);
    assert_eq!(o.status.code(), Some(2), "{out}");
    assert_eq!(summary(&run)["status"], "llm_error");
    assert!(out.contains(&format!("http://127.0.0.1:{other}/v1/messages")) && out.contains("another origin"), "{out}");
    let got = elsewhere.lock().unwrap().clone();
    assert!(got.iter().all(|r| !r.contains(KEY)), "the other origin got the key: {got:?}");
    assert!(got.is_empty(), "the other origin got {} requests", got.len());
    // The calls in flight when the first came back, no more (and none retried).
    assert!(asked.load(Ordering::SeqCst) <= 4, "{} requests", asked.load(Ordering::SeqCst));
    assert!(!out.contains(KEY));
}

/// A stream that never ends (a keep-alive comment every 100 ms, for ever) no longer hangs the run:
/// each request ends at `request_timeout_s`, and the run stops as "not answering" after a few calls
/// in a row.
#[test]
fn a_stream_that_never_ends_does_not_hang_the_run() {
    let tmp = tempfile::tempdir().unwrap();
    let (url, _) = serve_raw(|_, _, socket| {
        let head = "HTTP/1.1 200 OK\r\ncontent-type: text/event-stream\r\ncache-control: no-cache\r\n\r\n";
        if socket.write_all(head.as_bytes()).is_err() {
            return;
        }
        // At most 10 minutes, so that a failing test still ends.
        for _ in 0..6000 {
            std::thread::sleep(std::time::Duration::from_millis(100));
            if socket.write_all(b": keep-alive\n\n").is_err() {
                return;
            }
        }
    });
    let started = std::time::Instant::now();
    let (o, run) = run(tmp.path(), &http_llm(&url, "stream = true\nrequest_timeout_s = 1\nmax_retries = 0\n"), &[]);
    assert_eq!(o.status.code(), Some(4), "{}", text(&o));
    assert_eq!(summary(&run)["status"], "llm_unavailable");
    let failed: Vec<Value> = llm_events(&run).into_iter().filter(|e| e["error"].is_string()).collect();
    assert!(!failed.is_empty());
    for e in &failed {
        assert_eq!(e["faults"], serde_json::json!(["timeout"]), "{e}");
        assert!(e["error"].as_str().unwrap().contains("llm.request_timeout_s"), "{e}");
    }
    assert!(started.elapsed() < std::time::Duration::from_secs(120), "{:?}", started.elapsed());
}
