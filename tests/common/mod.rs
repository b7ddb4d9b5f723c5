//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;
use std::time::Duration;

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
