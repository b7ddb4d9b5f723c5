//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use serde_json::Value;

use trajevo_eval::Evaluator;
use trajevo_metrics::MetricMode;
use trajevo_python::{ExecutorConfig, ForkServer, Limits};

/// The benchmark folder: `$TRAJEVO_DATA`, else `../shared/data` beside the checkout. Panics (does not
/// skip) when it is missing: these tests are meaningless without the data.
pub fn data_dir() -> PathBuf {
    let dir = std::env::var_os("TRAJEVO_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    assert!(
        dir.join("eth_ucy").is_dir() && dir.join("sdd").is_dir(),
        "benchmark data not found at {}: set TRAJEVO_DATA (CI uses ../shared/data) or run `trajevo-rs data fetch`",
        dir.display()
    );
    dir
}

/// The binary under test, used as the evaluator worker.
pub fn worker_program() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_trajevo-rs"))
}

/// `trajevo-rs <args>` with the benchmark data, to adjust (environment, pipes) before it runs.
pub fn command(args: &[&str]) -> Command {
    let mut c = Command::new(worker_program());
    c.args(args).env("TRAJEVO_DATA", data_dir());
    c
}

/// Runs `trajevo-rs <args>` with the benchmark data to its end.
pub fn trajevo(args: &[&str]) -> Output {
    command(args).output().unwrap()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `text` with each `(from, to)` substitution applied once. Panics naming the first `from` not found,
/// so that a test whose config changed under it fails instead of silently running unpatched.
pub fn patched(text: &str, what: &str, patches: &[(&str, &str)]) -> String {
    let mut text = text.to_string();
    for (from, to) in patches {
        assert!(text.contains(from), "patch target {from:?} is not in {what}:\n{text}");
        text = text.replacen(from, to, 1);
    }
    text
}

/// `configs/quickstart.toml` with `patches` applied (see [`patched`]), written as `dir/run.toml`.
pub fn quickstart(dir: &Path, patches: &[(&str, &str)]) -> PathBuf {
    let text = patched(&repo_file("configs/quickstart.toml"), "configs/quickstart.toml", patches);
    let path = dir.join("run.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// A run folder's journal, every line parsed: a line that is not JSON fails the test, naming it.
pub fn journal(run: &Path) -> Vec<Value> {
    let path = run.join("events.jsonl");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let events: Vec<Value> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| serde_json::from_str(l).unwrap_or_else(|e| panic!("{}:{}: {e}: {l}", path.display(), i + 1)))
        .collect();
    // The tests read the raw lines (a format check of their own); the commands read the folder
    // through `RunRecord`, which must see the same events.
    if run.join("config.toml").is_file() {
        let record = trajevo_evolve::RunRecord::load(run)
            .unwrap_or_else(|e| panic!("RunRecord::load({}) failed: {e}", run.display()));
        assert_eq!(record.events().count(), events.len(), "RunRecord reads another number of events");
    }
    events
}

/// The journal of a run that may have been killed: the events of the lines that parse, and how many
/// did not (a kill in the middle of a write tears the last line). Nothing when there is no journal yet.
pub fn journal_so_far(run: &Path) -> (Vec<Value>, usize) {
    let text = std::fs::read_to_string(run.join("events.jsonl")).unwrap_or_default();
    let (mut events, mut torn) = (Vec::new(), 0);
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        match serde_json::from_str(line) {
            Ok(v) => events.push(v),
            Err(_) => torn += 1,
        }
    }
    (events, torn)
}

/// No LLM call and no candidate appears twice in a journal, and the test part is scored at most once.
pub fn assert_nothing_repeated(events: &[Value]) {
    let mut keys = std::collections::HashSet::new();
    for e in of_kind(events, "llm") {
        assert!(keys.insert(e["key"].as_str().unwrap().to_string()), "LLM call {} journaled twice", e["key"]);
    }
    let mut ids = std::collections::HashSet::new();
    for e in of_kind(events, "candidate") {
        assert!(ids.insert(e["id"].as_str().unwrap().to_string()), "candidate {} journaled twice", e["id"]);
    }
    assert!(of_kind(events, "test").len() <= 1, "the test part was scored twice");
}

/// The run folder in `output`, once it exists: it is made under a hidden name and renamed into place
/// with its config, manifest and first journal line; the shared evaluation cache lives beside it.
pub fn run_folder(output: &Path) -> Option<PathBuf> {
    std::fs::read_dir(output)
        .ok()?
        .flatten()
        .map(|e| e.path())
        .find(|p| p.join("config.toml").is_file() && !p.file_name().unwrap().to_string_lossy().starts_with('.'))
}

/// A run folder's `summary.json`.
pub fn summary(run: &Path) -> Value {
    let path = run.join("summary.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The events of one kind (`"candidate"`, `"llm"`, ...).
pub fn of_kind<'a>(events: &'a [Value], kind: &str) -> Vec<&'a Value> {
    events.iter().filter(|e| e["event"] == kind).collect()
}

pub fn executor(workers: usize) -> ForkServer {
    let mut config = ExecutorConfig::new(worker_program());
    config.workers = workers;
    ForkServer::new(config)
}

pub fn evaluator(workers: usize, timeout: Duration) -> Evaluator<ForkServer> {
    let limits = Limits { timeout, ..Limits::default() };
    Evaluator::new(executor(workers), limits, MetricMode::Joint)
}

pub fn repo_file(path: &str) -> String {
    std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(path)).unwrap()
}

/// Every live process below `root` in the process tree, as (pid, parent pid, command line).
pub fn descendants(root: u32) -> Vec<(u32, u32, String)> {
    let mut all = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        // Fields after the parenthesised command: state, ppid, ...
        let Some(rest) = stat.rfind(')').map(|i| &stat[i + 2..]) else { continue };
        let mut fields = rest.split_whitespace();
        let state = fields.next().unwrap_or("");
        let ppid: u32 = fields.next().and_then(|p| p.parse().ok()).unwrap_or(0);
        if state == "Z" {
            continue;
        }
        let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        all.push((pid, ppid, String::from_utf8_lossy(&cmd).replace('\0', " ")));
    }
    let mut out = Vec::new();
    let mut frontier = vec![root];
    while let Some(parent) = frontier.pop() {
        for p in all.iter().filter(|p| p.1 == parent) {
            frontier.push(p.0);
            out.push(p.clone());
        }
    }
    out
}

/// Processes that outlived their candidate: anything below a worker (a worker is idle between
/// candidates), and direct children beyond the `workers` expected (orphans reparented to this process
/// when it is a child subreaper).
pub fn leftover_processes(workers: usize) -> Vec<(u32, u32, String)> {
    // Give the kernel a moment to deliver SIGKILLs and reparent orphans.
    std::thread::sleep(Duration::from_millis(50));
    let me = std::process::id();
    let all = descendants(me);
    let direct: Vec<_> = all.iter().filter(|p| p.1 == me).cloned().collect();
    // Each worker has one zygote (its pristine copy that forks the candidates); anything else below a
    // worker is a leftover.
    let mut out = Vec::new();
    for worker in &direct {
        let below: Vec<_> = all.iter().filter(|p| p.1 == worker.0).cloned().collect();
        if below.len() > 1 {
            out.extend(below.iter().cloned());
        }
        for z in &below {
            out.extend(all.iter().filter(|p| p.1 == z.0).cloned());
        }
    }
    if direct.len() > workers {
        out.extend(direct);
    }
    out
}

/// Whether a process is alive (not a zombie).
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| s.rfind(')').map(|i| s[i + 2..].starts_with(|c| c != 'Z')))
        .unwrap_or(false)
}

/// Runs the project's `scripts/make-synthetic-data` into a fresh folder (constant acceleration: see
/// tests/custom_data.rs). Fails (never skips) without python3.
pub fn synthetic() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts/make-synthetic-data");
    let o = Command::new("python3")
        .arg(&script)
        .arg(dir.path())
        .output()
        .unwrap_or_else(|e| panic!("cannot run python3 {}: {e}; python3 is required", script.display()));
    assert!(o.status.success(), "{}: {}", script.display(), String::from_utf8_lossy(&o.stderr));
    dir
}

/// The `[data]` of a custom dataset of `format` under `root`, with its own scale and frame step.
pub fn data_section(root: &Path, format: &str, obs: usize, pred: usize) -> String {
    let (step, scale) = match format {
        "csv" => (1, 0.01), // centimetres, frame ids 1 apart
        _ => (10, 1.0),
    };
    let dir = root.join(format);
    format!(
        "[data]\ndataset = \"custom\"\nformat = \"{format}\"\ndir = \"{}\"\ntrain = [\"train\"]\nval = [\"val\"]\n\
         test = [\"test\"]\nobs_len = {obs}\npred_len = {pred}\nframe_step = {step}\nframe_rate = 5.0\nscale = {scale}\n",
        dir.display()
    )
}
