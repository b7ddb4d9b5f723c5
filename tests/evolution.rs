//! Whole evolutions against the mock LLM over real HTTP, through the `trajevo-rs` binary: the CI
//! smoke test, injected faults, kill and resume, replay determinism, the cost cap, bad configs.

mod common;

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{assert_nothing_repeated, journal, of_kind, quickstart, run_folder, summary, trajevo};
use serde_json::Value;

/// The one run folder in `output` (the shared evaluation cache lives beside it).
fn only_run_dir(output: &Path) -> PathBuf {
    let dirs: Vec<PathBuf> =
        std::fs::read_dir(output).unwrap().map(|e| e.unwrap().path()).filter(|p| !p.ends_with("cache")).collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    dirs[0].clone()
}

#[test]
fn smoke_whole_run_against_the_mock() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    let cfg = quickstart(tmp.path(), &[]);
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{stdout}{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("mock LLM, not a real model"));
    assert!(stdout.contains("seed J") && stdout.contains("best J") && stdout.contains("test "), "{stdout}");

    let run = only_run_dir(&out);
    for file in ["config.toml", "events.jsonl", "best.py", "summary.json"] {
        assert!(run.join(file).is_file(), "{file} missing");
    }
    // Every journal line parses.
    let text = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
    let events = journal(&run);
    assert_eq!(events.len(), text.lines().count());
    assert_nothing_repeated(&events);

    let s = summary(&run);
    assert_eq!(s["status"], "completed");
    for op in ["init", "reflection", "crossover", "mutation"] {
        assert!(s["llm_calls_by_operator"][op].as_u64().unwrap() > 0, "{op} never ran: {s}");
    }
    assert!(s["best_objective"].as_f64().unwrap() <= s["seed_objective"].as_f64().unwrap());
    assert!(s["evaluations"].as_u64().unwrap() >= 30);
    assert!(s["test_min_ade"].as_f64().is_some());

    let cges = of_kind(&events, "cges");
    assert!(cges.iter().any(|c| c["archive"].as_array().unwrap().len() >= 2), "CGES never drew from 2+ generations");
    for c in &cges {
        let p: f64 = c["probabilities"].as_array().unwrap().iter().map(|p| p.as_f64().unwrap()).sum();
        assert!((p - 1.0).abs() < 1e-9);
        assert_eq!(c["picks"].as_array().unwrap().len(), 5);
    }
    assert_eq!(of_kind(&events, "test").len(), 1, "the test split must be scored exactly once");
    let candidates = of_kind(&events, "candidate");
    for c in &candidates {
        if c["code_hash"].is_string() {
            assert!(run.join("candidates").join(format!("{}.py", c["id"].as_str().unwrap())).is_file());
        }
        for p in c["parents"].as_array().unwrap() {
            assert!(candidates.iter().any(|o| o["id"] == *p), "unknown parent {p}");
        }
    }
    let best_id = s["best_id"].as_str().unwrap();
    assert_eq!(
        std::fs::read_to_string(run.join("best.py")).unwrap(),
        std::fs::read_to_string(run.join(format!("candidates/{best_id}.py"))).unwrap()
    );

    // With the same seed and the recorded answers, a rerun makes the same decisions: replay only
    // the LLM answers into a fresh folder (every candidate is evaluated again).
    let replayed = tmp.path().join("replayed");
    std::fs::create_dir_all(&replayed).unwrap();
    std::fs::copy(run.join("config.toml"), replayed.join("config.toml")).unwrap();
    // A journal put together by hand does not chain: its lines go in without their time and checksum,
    // as lines of a journal of a version before checksums.
    let llm_only: Vec<String> = text
        .lines()
        .filter(|l| l.contains("\"event\":\"llm\""))
        .map(|l| {
            let mut v: Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().retain(|k, _| k != "at" && k != "h");
            v.to_string()
        })
        .collect();
    std::fs::write(replayed.join("events.jsonl"), llm_only.join("\n") + "\n").unwrap();
    let o = trajevo(&["resume", replayed.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let again = journal(&replayed);
    assert_eq!(of_kind(&again, "llm").len(), llm_only.len(), "a replayed run must not call the LLM");
    let decisions = |ev: &[Value]| -> (Vec<Value>, BTreeMap<String, Value>) {
        let cges = of_kind(ev, "cges").into_iter().map(|c| serde_json::json!([c["archive"], c["picks"]])).collect();
        let parents = of_kind(ev, "candidate")
            .into_iter()
            .map(|c| (c["id"].as_str().unwrap().to_string(), c["parents"].clone()))
            .collect();
        (cges, parents)
    };
    assert_eq!(decisions(&events), decisions(&again));
    assert_eq!(summary(&replayed)["best_objective"], s["best_objective"]);
}

#[test]
fn twenty_percent_injected_faults_still_complete_the_budget() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    let cfg = quickstart(
        tmp.path(),
        &[(
            "latency_ms = 50",
            "latency_ms = 5\nrate_429 = 0.1\nretry_after_s = 0\nrate_500 = 0.1\nrate_malformed = 0.03\nrate_no_code = 0.1",
        )],
    );
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&only_run_dir(&out));
    assert_eq!(s["status"], "completed");
    assert!(s["evaluations"].as_u64().unwrap() >= 30, "{s}");
    assert!(s["retries"].as_u64().unwrap() > 0, "{s}");
    for fault in ["rate_limited", "server_error"] {
        assert!(s["faults_by_kind"][fault].as_u64().unwrap_or(0) > 0, "{fault} not counted: {s}");
    }
    // Answers without code are failed individuals, not crashes.
    assert!(s["failures_by_kind"]["no_code"].as_u64().unwrap_or(0) > 0, "{s}");
}

#[test]
fn every_fault_type_is_survived_and_counted() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    // The faults are drawn from the requests (the mock is a pure function of them): rates high enough
    // that each kind is met in ~60 calls whatever the prompts' wording (p(no oversize) = 0.88^60 < 0.1%).
    let faults = "latency_ms = 5\nretry_after_s = 0\nrate_429 = 0.06\nrate_500 = 0.06\nrate_slow = 0.03\nslow_ms = 2500\n\
                  rate_malformed = 0.06\nrate_reset = 0.06\nrate_empty_choices = 0.06\nrate_oversize = 0.12\nrate_no_code = 0.05";
    let cfg = quickstart(
        tmp.path(),
        &[("latency_ms = 50", faults), ("max_concurrency = 8", "max_concurrency = 8\nrequest_timeout_s = 1.0")],
    );
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&only_run_dir(&out));
    assert_eq!(s["status"], "completed");
    assert!(s["evaluations"].as_u64().unwrap() >= 30, "{s}");
    for fault in
        ["rate_limited", "server_error", "timeout", "connection", "malformed_json", "empty_choices", "too_large"]
    {
        assert!(
            s["faults_by_kind"][fault].as_u64().unwrap_or(0) > 0,
            "{fault} not met or not counted: {}",
            s["faults_by_kind"]
        );
    }
    let counted: u64 = s["faults_by_kind"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
    // Every fault is followed by a retry, except the last one of a call that gave up.
    assert_eq!(counted, s["retries"].as_u64().unwrap() + s["llm_failed_calls"].as_u64().unwrap());
}

#[test]
fn sigkill_mid_run_then_resume_finishes_without_repeating_anything() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    let cfg = quickstart(
        tmp.path(),
        &[("latency_ms = 50", "latency_ms = 400"), ("max_concurrency = 8", "max_concurrency = 4")],
    );
    let mut child = Command::new(common::worker_program())
        .args(["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()])
        .env("TRAJEVO_DATA", common::data_dir())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Kill once some of the work is journaled.
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    loop {
        std::thread::sleep(Duration::from_millis(100));
        let run = run_folder(&out);
        let n = run.map(|r| common::journal_so_far(&r).0.iter().filter(|e| e["event"] == "llm").count()).unwrap_or(0);
        if n >= 12 || std::time::Instant::now() > deadline {
            break;
        }
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let run = only_run_dir(&out);
    let before = common::journal_so_far(&run).0;
    assert!(!before.iter().any(|e| e["event"] == "run_finished"), "killed too late to test anything");
    let answered: HashSet<String> =
        of_kind(&before, "llm").iter().map(|e| e["key"].as_str().unwrap().to_string()).collect();

    let o = trajevo(&["resume", run.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let after = journal(&run);
    assert_nothing_repeated(&after);
    assert_eq!(summary(&run)["status"], "completed");
    assert_eq!(of_kind(&after, "test").len(), 1);
    let keys: HashSet<String> = of_kind(&after, "llm").iter().map(|e| e["key"].as_str().unwrap().to_string()).collect();
    assert!(answered.is_subset(&keys));
    assert_eq!(of_kind(&after, "run_started").iter().filter(|e| e["resumed"] == true).count(), 1);
    // The walk's own events are not journaled again by the resumed walk.
    for kind in ["cges", "generation"] {
        let generations: Vec<u64> = of_kind(&after, kind).iter().map(|e| e["generation"].as_u64().unwrap()).collect();
        let unique: HashSet<u64> = generations.iter().copied().collect();
        assert_eq!(generations.len(), unique.len(), "{kind} events journaled twice: {generations:?}");
    }
    // The time of both sessions: the resumed one alone is shorter.
    let finished = of_kind(&after, "run_finished");
    let resumed_seconds = finished.last().unwrap()["seconds"].as_f64().expect("each session records its time");
    assert!(summary(&run)["wall_seconds"].as_f64().unwrap() > resumed_seconds, "{}", summary(&run));
}

#[test]
fn ctrl_c_stops_cleanly_and_the_run_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    let cfg = quickstart(tmp.path(), &[("latency_ms = 50", "latency_ms = 400")]);
    let child = Command::new(common::worker_program())
        .args(["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()])
        .env("TRAJEVO_DATA", common::data_dir())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
        let run = run_folder(&out);
        if run.is_some_and(|r| common::journal_so_far(&r).0.iter().filter(|e| e["event"] == "llm").count() >= 5) {
            break;
        }
    }
    let workers: Vec<u32> = common::descendants(child.id()).into_iter().map(|p| p.0).collect();
    assert!(!workers.is_empty(), "the run should have evaluator workers");
    // SAFETY: signals our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(130), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("trajevo-rs resume"));
    let run = only_run_dir(&out);
    assert_eq!(summary(&run)["status"], "interrupted");
    std::thread::sleep(Duration::from_millis(100));
    let alive: Vec<u32> = workers.into_iter().filter(|&p| common::alive(p)).collect();
    assert!(alive.is_empty(), "worker processes outlived the interrupted run: {alive:?}");
    let o = trajevo(&["resume", run.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(summary(&run)["status"], "completed");
    assert_nothing_repeated(&journal(&run));
}

#[test]
fn cost_cap_ends_the_run_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    // About 1000 tokens a call at $1000 per million tokens: ~$1 a call, capped at $3.
    let cfg = quickstart(
        tmp.path(),
        &[(
            "max_concurrency = 8",
            "max_concurrency = 1\nprice_input_per_mtok = 1000.0\nprice_output_per_mtok = 1000.0\nmax_cost_usd = 3.0",
        )],
    );
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let run = only_run_dir(&out);
    let s = summary(&run);
    assert_eq!(s["status"], "cost_cap", "{s}");
    assert!(s["cost_usd"].as_f64().unwrap() >= 3.0);
    assert!(s["llm_calls"].as_u64().unwrap() < 8, "{s}");
    assert_eq!(of_kind(&journal(&run), "test").len(), 1, "a capped run still scores its best once");
}

#[test]
fn dry_run_and_config_errors() {
    let o = trajevo(&["run", "configs/quickstart.toml", "--dry-run"]);
    assert_eq!(o.status.code(), Some(0));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("budget 30 → 2 generation(s): 39 candidates") && text.contains("60 LLM calls"), "{text}");
    assert!(text.contains("mock LLM"), "{text}");

    let tmp = tempfile::tempdir().unwrap();
    let cfg = quickstart(tmp.path(), &[("pop_size = 10", "pop_size = 0")]);
    let o = trajevo(&["run", cfg.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("`evolution.pop_size`") && err.contains("run.toml:"), "{err}");
    let cfg = quickstart(tmp.path(), &[("pop_size = 10", "pop_sise = 10")]);
    let err = String::from_utf8_lossy(&trajevo(&["run", cfg.to_str().unwrap()]).stderr).into_owned();
    assert!(err.contains("pop_sise") && err.contains("line"), "{err}");
    let o = trajevo(&["run", "/nonexistent.toml"]);
    assert_eq!(o.status.code(), Some(2));
    let o = trajevo(&["resume", tmp.path().to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("is not a run directory (no config.toml)"), "{err}");
}

#[test]
fn a_second_run_reuses_the_evaluation_cache() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    let cfg = quickstart(tmp.path(), &[("latency_ms = 50", "latency_ms = 5")]);
    for _ in 0..2 {
        let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
        std::thread::sleep(Duration::from_millis(1100)); // a new timestamp for the next folder
    }
    let mut runs: Vec<PathBuf> =
        std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().path()).filter(|p| !p.ends_with("cache")).collect();
    runs.sort();
    assert_eq!(runs.len(), 2);
    let second = journal(&runs[1]);
    let candidates = of_kind(&second, "candidate");
    let seed = candidates.iter().find(|c| c["id"] == "seed").unwrap();
    assert_eq!(seed["cached"], true, "the seed was scored again in the second run");
    assert!(out.join("cache").read_dir().unwrap().count() > 10);
}
