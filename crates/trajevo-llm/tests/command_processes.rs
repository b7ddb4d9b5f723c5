//! Nothing a `command` provider starts outlives its call: a command that detaches children every way
//! a shell or a daemon does (`setsid`, a double fork, `nohup`, a background job holding its stdout)
//! leaves no process once its call ends, by an answer or a timeout. Processes are found by a marker
//! in their environment, which every descendant inherits (and in their command line).
//! (`tests/providers.rs` SIGKILLs a whole run with such a command.)

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use trajevo_llm::{
    ChatRequest, ClientOptions, CommandClient, CommandOptions, CostMeter, Fault, LlmClient, LlmError, Message,
};

/// Starts five detached processes (each sleeps for 1000+ s) in every way a program detaches:
/// `setsid`, a subshell's background job (double fork), `nohup`, Python's double fork with
/// `setsid`, and a `setsid` job that keeps the command's stdout open. Then waits for Python's
/// grandchild to exist.
const DETACH: &str = r#"
setsid sleep 1001 </dev/null >/dev/null 2>&1 &
( sleep 1002 </dev/null >/dev/null 2>&1 & )
nohup sleep 1003 </dev/null >/dev/null 2>&1 &
python3 -c 'import os, time
if os.fork(): os._exit(0)
os.setsid()
if os.fork(): os._exit(0)
time.sleep(1004)' </dev/null >/dev/null 2>&1
setsid sleep 1005 2>/dev/null &
"#;

/// A marker unique to this test and process.
fn marker(test: &str) -> String {
    format!("{test}-{}", std::process::id())
}

fn client(script: &str, mark: &str, request_timeout_s: f64) -> CommandClient {
    let options = ClientOptions {
        max_retries: 0,
        request_timeout_s,
        command: Some(CommandOptions {
            argv: vec!["sh".into(), "-c".into(), script.into()],
            env: BTreeMap::from([("TRAJEVO_TEST_MARK".to_string(), mark.to_string())]),
        }),
        ..ClientOptions::default()
    };
    CommandClient::new(&options, Arc::new(CostMeter::new(0.0, 0.0, None))).unwrap()
}

fn request() -> ChatRequest {
    ChatRequest::new("mutation", "m", 1.0, vec![Message::user("x")])
}

/// Live (not zombie) processes whose environment or command line holds `mark`.
fn marked(mark: &str) -> Vec<(u32, String)> {
    let env = format!("TRAJEVO_TEST_MARK={mark}");
    let mut found = Vec::new();
    for pid in std::fs::read_dir("/proc").unwrap().flatten().filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
    {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        if stat.rfind(')').is_some_and(|i| stat[i + 2..].starts_with('Z')) {
            continue;
        }
        let environ = std::fs::read(format!("/proc/{pid}/environ")).unwrap_or_default();
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        let has = |b: &[u8], s: &str| b.windows(s.len()).any(|w| w == s.as_bytes());
        if environ.split(|&b| b == 0).any(|l| l == env.as_bytes()) || has(&cmdline, mark) {
            found.push((pid, String::from_utf8_lossy(&cmdline).replace('\0', " ")));
        }
    }
    found
}

/// The processes still marked after a short grace (a killed process takes a moment to go); they
/// are killed, so that a failing test leaves nothing behind.
fn left_behind(mark: &str) -> Vec<(u32, String)> {
    let started = Instant::now();
    let mut left = marked(mark);
    while !left.is_empty() && started.elapsed() < Duration::from_secs(2) {
        std::thread::sleep(Duration::from_millis(50));
        left = marked(mark);
    }
    for (pid, _) in &left {
        let _ = std::process::Command::new("kill").args(["-KILL", &pid.to_string()]).status();
    }
    left
}

#[tokio::test]
async fn nothing_a_command_detaches_outlives_its_answer() {
    let mark = marker("answered");
    // The background job that holds stdout would keep the answer from ending: it goes too, and the
    // answer is still read (the command's end closes its namespace, and so the pipe).
    let script = format!("{DETACH}\ncat >/dev/null; echo 'def predict_trajectory(t): return t'");
    let started = Instant::now();
    let answer = client(&script, &mark, 30.0).chat(request()).await;
    let left = left_behind(&mark);
    assert!(left.is_empty(), "left running after the call answered: {left:?}");
    let answer = answer.unwrap_or_else(|e| panic!("{e}"));
    assert!(answer.content.contains("def predict_trajectory"), "{answer:?}");
    assert!(started.elapsed() < Duration::from_secs(20), "{:?}", started.elapsed());
}

#[tokio::test]
async fn a_timeout_ends_what_the_command_detached() {
    let mark = marker("timed-out");
    let script = format!("{DETACH}\ncat >/dev/null; sleep 1000");
    let err = client(&script, &mark, 2.0).chat(request()).await.unwrap_err();
    let left = left_behind(&mark);
    assert!(left.is_empty(), "left running after the call timed out: {left:?}");
    assert!(matches!(&err, LlmError::Exhausted { spent, .. } if spent.faults == [Fault::Timeout]), "{err:?}");
}

#[tokio::test]
async fn a_failed_command_ends_what_it_detached() {
    let mark = marker("failed");
    let script = format!("{DETACH}\ncat >/dev/null; echo broke >&2; exit 3");
    let err = client(&script, &mark, 30.0).chat(request()).await.unwrap_err();
    let left = left_behind(&mark);
    assert!(left.is_empty(), "left running after the command failed: {left:?}");
    assert!(err.to_string().contains("exit status: 3") && err.to_string().contains("broke"), "{err}");
}
