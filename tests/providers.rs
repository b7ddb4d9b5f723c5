//! The `command` provider (any local program answers) and the `offline` LLM-free control.

mod common;

use std::path::{Path, PathBuf};

use common::{journal, run_folder, summary, trajevo};
use serde_json::Value;

fn write_config(dir: &Path, text: &str) -> PathBuf {
    let path = dir.join("run.toml");
    std::fs::write(&path, text).unwrap();
    path
}

const BASE: &str = "[run]\nname = \"p\"\nsplit = \"zara1\"\nbudget = 30\n[data]\nmax_scenes_per_file = 40\n[evaluator]\ncache = false\n";

#[test]
fn command_provider_answers_through_the_repository_script() {
    let tmp = tempfile::tempdir().unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/llm-command-mock.py");
    let text = format!(
        "{BASE}[llm]\nprovider = \"command\"\nmodel = \"scripted\"\nmax_concurrency = 4\n[llm.command]\nargv = [\"python3\", {script:?}]\n\
         env = {{ TRAJEVO_BIN = {:?}, MOCK_FAIL_RATE = \"0.2\" }}\n",
        common::worker_program()
    );
    let cfg = write_config(tmp.path(), &text);
    let dry = trajevo(&["run", cfg.to_str().unwrap(), "--dry-run"]);
    let said = String::from_utf8_lossy(&dry.stdout);
    assert!(said.contains("provider: the command"), "{said}");
    // And how its processes are contained (this machine allows a PID namespace per call).
    assert!(said.contains("# command processes: each call is PID 1 of its own PID namespace"), "{said}");
    let out = tmp.path().join("runs");
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let run = run_folder(&out).unwrap();
    let events = journal(&run);
    let llm: Vec<&Value> = events.iter().filter(|e| e["event"] == "llm").collect();
    assert_eq!(llm.len(), 60);
    assert!(llm.iter().all(|e| e["model"] == "scripted"));
    // The journal holds the command's answers.
    let code_answers =
        llm.iter().filter(|e| e["answer"].as_str().is_some_and(|a| a.contains("def predict_trajectory"))).count();
    assert!(code_answers >= 30, "{code_answers}");
    let s = summary(&run);
    assert_eq!(s["status"], "completed");
    assert!(s["faults_by_kind"]["command_failed"].as_u64().unwrap_or(0) > 0, "{s}");
}

#[test]
fn a_failing_command_is_a_failed_call_with_its_stderr_journaled() {
    let tmp = tempfile::tempdir().unwrap();
    let text = format!(
        "{BASE}[llm]\nprovider = \"command\"\nmax_retries = 0\nmax_concurrency = 4\n[llm.command]\n\
         argv = [\"sh\", \"-c\", \"cat > /dev/null; echo model exploded >&2; exit 7\"]\n"
    );
    let cfg = write_config(tmp.path(), &text);
    let out = tmp.path().join("runs");
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    // Every call fails: the run stops after a few in a row, with its own status and exit code.
    assert_eq!(o.status.code(), Some(4), "{}", String::from_utf8_lossy(&o.stderr));
    let run = run_folder(&out).unwrap();
    let events = journal(&run);
    let failed: Vec<&Value> = events.iter().filter(|e| e["event"] == "llm" && e["error"].is_string()).collect();
    assert!(!failed.is_empty());
    let error = failed[0]["error"].as_str().unwrap();
    assert!(error.contains("model exploded") && error.contains("exit status: 7"), "{error}");
    assert_eq!(failed[0]["attempts"], 1);
    let s = summary(&run);
    assert_eq!(s["status"], "llm_unavailable", "{s}");
    assert!(s["stop_reason"].as_str().unwrap().contains("in a row"), "{s}");
    assert!(s["failures_by_kind"]["llm_failed"].as_u64().unwrap() > 0);
    // A program that does not exist stops the run at once, with what to fix.
    let cfg = write_config(
        tmp.path(),
        &format!("{BASE}[llm]\nprovider = \"command\"\n[llm.command]\nargv = [\"no-such-program-xyz\"]\n"),
    );
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", tmp.path().join("runs2").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no-such-program-xyz"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn offline_control_improves_on_the_cvm_seed_without_an_llm() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_config(tmp.path(), &format!("{BASE}[llm]\nprovider = \"offline\"\n"));
    let out = tmp.path().join("runs");
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let run = run_folder(&out).unwrap();
    let s = summary(&run);
    assert_eq!(s["status"], "completed");
    assert!(s["best_objective"].as_f64().unwrap() < s["seed_objective"].as_f64().unwrap(), "{s}");
    let events = journal(&run);
    // Reflections are empty, and the journal says so.
    let reflections: Vec<&Value> =
        events.iter().filter(|e| e["event"] == "llm" && e["operator"] == "reflection").collect();
    assert!(!reflections.is_empty() && reflections.iter().all(|e| e["answer"] == ""));
    // Children are real edits of their parents: constants changed, code otherwise the same.
    let mutant = events
        .iter()
        .find(|e| e["event"] == "candidate" && e["origin"] == "mutation" && e["failure"].is_null())
        .unwrap();
    let parent = mutant["parents"][0].as_str().unwrap();
    let (a, b) = (
        std::fs::read_to_string(run.join(format!("candidates/{parent}.py"))).unwrap(),
        std::fs::read_to_string(run.join(format!("candidates/{}.py", mutant["id"].as_str().unwrap()))).unwrap(),
    );
    assert_eq!(a.lines().count(), b.lines().count());
    assert!(a != b || mutant["cached"] == true);
}

/// Starts detached processes in every way a program detaches (`setsid`, a subshell's background job,
/// `nohup`, Python's double fork with `setsid`, a `setsid` job holding stdout); each inherits the
/// marker in its environment.
const DETACH: &str = "setsid sleep 1001 </dev/null >/dev/null 2>&1 &\n( sleep 1002 </dev/null >/dev/null 2>&1 & )\n\
    nohup sleep 1003 </dev/null >/dev/null 2>&1 &\n\
    python3 -c 'import os, time\nif os.fork(): os._exit(0)\nos.setsid()\nif os.fork(): os._exit(0)\ntime.sleep(1004)' </dev/null >/dev/null 2>&1\n\
    setsid sleep 1005 2>/dev/null &\n";

/// Live processes whose environment holds `TRAJEVO_TEST_MARK=<mark>`.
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
        if environ.split(|&b| b == 0).any(|l| l == env.as_bytes()) {
            let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            found.push((pid, String::from_utf8_lossy(&cmdline).replace('\0', " ")));
        }
    }
    found
}

/// What is still marked after a grace of 3 s; killed, so that a failing test leaves nothing behind.
fn left_behind(mark: &str) -> Vec<(u32, String)> {
    let started = std::time::Instant::now();
    let mut left = marked(mark);
    while !left.is_empty() && started.elapsed() < std::time::Duration::from_secs(3) {
        std::thread::sleep(std::time::Duration::from_millis(100));
        left = marked(mark);
    }
    for (pid, _) in &left {
        let _ = std::process::Command::new("kill").args(["-KILL", &pid.to_string()]).status();
    }
    left
}

fn command_config(dir: &Path, script: &str, mark: &str, extra: &str) -> PathBuf {
    let text = format!(
        "{BASE}[llm]\nprovider = \"command\"\nmax_retries = 0\nmax_concurrency = 2\n{extra}[llm.command]\nargv = [\"sh\", \"-c\", {script:?}]\n\
         env = {{ TRAJEVO_TEST_MARK = {mark:?} }}\n"
    );
    write_config(dir, &text)
}

/// A run SIGKILLed while its two calls hang, each with five processes it detached: nothing of them
/// is left (before, all 12 kept running: the relay-less command had no PDEATHSIG, and what it
/// detached had left its process group).
#[test]
fn a_sigkilled_run_leaves_no_process_of_its_command() {
    let tmp = tempfile::tempdir().unwrap();
    let mark = format!("sigkilled-run-{}", std::process::id());
    let script = format!("{DETACH}cat >/dev/null; sleep 1000");
    let cfg = command_config(tmp.path(), &script, &mark, "request_timeout_s = 600\n");
    let out = tmp.path().join("runs");
    let mut run = common::command(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Both calls in flight, each with its command, its five detached processes and its sleep.
    let started = std::time::Instant::now();
    while marked(&mark).len() < 2 * 7 {
        assert!(
            started.elapsed() < std::time::Duration::from_secs(120),
            "the calls never started: {:?}",
            marked(&mark)
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    run.kill().unwrap();
    run.wait().unwrap();
    let left = left_behind(&mark);
    assert!(left.is_empty(), "{} processes outlived the SIGKILLed run: {left:?}", left.len());
}

/// Calls that time out in a real run take what their command detached with them.
#[test]
fn a_timed_out_call_leaves_nothing_it_detached() {
    let tmp = tempfile::tempdir().unwrap();
    let mark = format!("timed-out-run-{}", std::process::id());
    let script = format!("{DETACH}cat >/dev/null; sleep 1000");
    let cfg = command_config(tmp.path(), &script, &mark, "request_timeout_s = 2\n");
    let out = tmp.path().join("runs");
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(4), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&run_folder(&out).unwrap());
    assert_eq!(s["faults_by_kind"]["timeout"].as_u64(), s["llm_failed_calls"].as_u64(), "{s}");
    let left = left_behind(&mark);
    assert!(left.is_empty(), "{} processes outlived their calls: {left:?}", left.len());
}

/// The same SIGKILL as an unprivileged user (uid 65534, no capabilities: `tests/unprivileged.sh`), where
/// each call gets a user namespace with its PID namespace: nothing is left either, and `--dry-run`
/// says so.
#[test]
fn a_sigkilled_unprivileged_run_leaves_no_process_of_its_command() {
    let tmp = tempfile::tempdir().unwrap();
    let wrapper = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/unprivileged.sh");
    let mark = format!("sigkilled-unprivileged-{}", std::process::id());
    let script = format!("{DETACH}cat >/dev/null; sleep 1000");
    let cfg = command_config(tmp.path(), &script, &mark, "request_timeout_s = 600\n");
    let unprivileged = |args: &[&str]| {
        let mut c = std::process::Command::new("/bin/sh");
        c.arg(&wrapper).arg(common::worker_program()).args(args).env("TRAJEVO_DATA", common::data_dir());
        c.env("TMPDIR", tmp.path());
        c
    };
    let dry = unprivileged(&["run", cfg.to_str().unwrap(), "--dry-run"]).output().unwrap();
    let said = String::from_utf8_lossy(&dry.stdout);
    assert!(said.contains("PID namespace (in a user namespace that maps this uid to itself)"), "{said}{dry:?}");
    let out = tmp.path().join("runs");
    let mut run = unprivileged(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let started = std::time::Instant::now();
    while marked(&mark).len() < 2 * 7 {
        assert!(
            started.elapsed() < std::time::Duration::from_secs(120),
            "the calls never started: {:?}",
            marked(&mark)
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    // The wrapper execs all the way down: this pid is trajevo-rs itself.
    let comm = std::fs::read_to_string(format!("/proc/{}/comm", run.id())).unwrap();
    assert_eq!(comm.trim(), "trajevo-rs");
    run.kill().unwrap();
    run.wait().unwrap();
    let left = left_behind(&mark);
    assert!(left.is_empty(), "{} processes outlived the SIGKILLed run: {left:?}", left.len());
}
