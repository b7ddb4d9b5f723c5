//! Crash safety: a run is killed with SIGKILL at random moments (during LLM calls, evaluations and
//! journal writes alike) 20 times and resumed each time. Nothing journaled is lost or repeated, the
//! workers die with their run, a torn last line is tolerated, the last resume finishes the run, and
//! its summary is the one of the same run made without interruption.

mod common;

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{journal_so_far, run_folder};
use serde_json::Value;

const KILLS: usize = 20;

fn keys(events: &[Value], kind: &str, field: &str) -> Vec<String> {
    events.iter().filter(|e| e["event"] == kind).map(|e| e[field].as_str().unwrap().to_string()).collect()
}

/// `summary.json` without what two histories of one run differ in by nature: the folder, the times,
/// the number of invocations.
fn comparable(run: &Path) -> Value {
    let mut s: Value = serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    // Times, and what is computed from measured speeds (the fitness-speed front), differ by run; so
    // does how far the journal goes (its lines, and its last `h`, which covers the times).
    for key in ["run_dir", "wall_seconds", "invocations", "front", "fastest_within_5pct", "journal"] {
        s.as_object_mut().unwrap().remove(key);
    }
    s
}

#[test]
fn twenty_kills_and_resumes_lose_and_repeat_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    let cfg = common::quickstart(
        tmp.path(),
        &[("latency_ms = 50", "latency_ms = 400"), ("max_concurrency = 8", "max_concurrency = 2")],
    );

    // The same run without interruption, for the comparison at the end.
    let reference = tmp.path().join("reference");
    let o = Command::new(common::worker_program())
        .args(["run", cfg.to_str().unwrap(), "--output-dir", reference.to_str().unwrap()])
        .env("TRAJEVO_DATA", common::data_dir())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let reference = run_folder(&reference).unwrap();
    let reference_events = common::journal(&reference);
    let on_track = |events: &[Value]| -> Vec<String> {
        let mut off = Vec::new();
        for e in events.iter().filter(|e| e["event"] == "llm" || e["event"] == "candidate") {
            let (field, fields) =
                if e["event"] == "llm" { ("key", ["answer", "error"]) } else { ("id", ["code_hash", "summary"]) };
            let twin = reference_events.iter().find(|r| r["event"] == e["event"] && r[field] == e[field]);
            if twin.is_none_or(|r| fields.iter().any(|f| r[*f] != e[*f])) {
                off.push(e[field].to_string());
            }
        }
        off
    };

    let mut run: Option<PathBuf> = None;
    let mut seen_llm: HashSet<String> = HashSet::new();
    let mut seen_candidates: HashSet<String> = HashSet::new();
    let mut torn_max = 0;
    let mut warned = 0;
    // A fixed pseudo-random schedule of kill times between 0.2 and 1.4 s.
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    for trial in 0..KILLS {
        let mut cmd = Command::new(common::worker_program());
        match &run {
            None => cmd.args(["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]),
            Some(dir) => cmd.args(["resume", dir.to_str().unwrap()]),
        };
        let mut child =
            cmd.env("TRAJEVO_DATA", common::data_dir()).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let wait = Duration::from_millis(200 + state % 1200);
        if run.is_none() {
            // The kill schedule counts from the journal's first line, not from the spawn: on a loaded
            // machine starting the workers alone can take seconds.
            wait_for_journal(&out, &mut child);
        }
        std::thread::sleep(wait);
        let workers: Vec<u32> = common::descendants(child.id()).into_iter().map(|p| p.0).collect();
        child.kill().unwrap();
        let output = child.wait_with_output().unwrap();
        if String::from_utf8_lossy(&output.stderr).contains("a torn last line") {
            warned += 1;
        }
        std::thread::sleep(Duration::from_millis(100));
        let alive: Vec<u32> = workers.into_iter().filter(|&p| common::alive(p)).collect();
        assert!(alive.is_empty(), "trial {trial}: workers outlived their killed run: {alive:?}");

        let dir = run.get_or_insert_with(|| run_folder(&out).unwrap()).clone();
        let (events, torn) = journal_so_far(&dir);
        torn_max = torn_max.max(torn);
        assert!(
            !events.iter().any(|e| e["event"] == "run_finished"),
            "trial {trial}: the run finished before the kill; make it longer"
        );
        let llm = keys(&events, "llm", "key");
        let candidates = keys(&events, "candidate", "id");
        assert_eq!(llm.len(), llm.iter().collect::<HashSet<_>>().len(), "trial {trial}: an LLM call was repeated");
        assert_eq!(
            candidates.len(),
            candidates.iter().collect::<HashSet<_>>().len(),
            "trial {trial}: an evaluation was repeated"
        );
        let (llm, candidates): (HashSet<String>, HashSet<String>) =
            (llm.into_iter().collect(), candidates.into_iter().collect());
        assert!(seen_llm.is_subset(&llm), "trial {trial}: a journaled LLM answer was lost");
        assert!(seen_candidates.is_subset(&candidates), "trial {trial}: a journaled evaluation was lost");
        // Each kill and resume stays on the uninterrupted run's track: the same answers, code, scores.
        let off = on_track(&events);
        assert!(off.is_empty(), "trial {trial}: journaled otherwise than the uninterrupted run: {off:?}");
        seen_llm = llm;
        seen_candidates = candidates;
        if trial == KILLS / 2 {
            // A crash in the middle of a journal write: half an event, no newline.
            let mut file = std::fs::OpenOptions::new().append(true).open(dir.join("events.jsonl")).unwrap();
            std::io::Write::write_all(&mut file, br#"{"event":"llm","key":"torn","oper"#).unwrap();
        }
    }
    let dir = run.unwrap();
    let o = Command::new(common::worker_program())
        .args(["resume", dir.to_str().unwrap()])
        .env("TRAJEVO_DATA", common::data_dir())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        warned > 0 || String::from_utf8_lossy(&o.stderr).contains("a torn last line"),
        "the torn line was not reported"
    );
    let (events, _) = journal_so_far(&dir);
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["status"], "completed");
    assert!(summary["evaluations"].as_u64().unwrap() >= 30);
    assert_eq!(events.iter().filter(|e| e["event"] == "test").count(), 1);
    let llm = keys(&events, "llm", "key");
    assert_eq!(llm.len(), llm.iter().collect::<HashSet<_>>().len());
    assert!(seen_llm.iter().all(|k| llm.contains(k)));
    assert_eq!(
        comparable(&dir),
        comparable(&reference),
        "the interrupted run ended otherwise than the uninterrupted one"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("best.py")).unwrap(),
        std::fs::read_to_string(reference.join("best.py")).unwrap()
    );
    eprintln!(
        "crash safety: {KILLS} kills, {} LLM answers and {} evaluations journaled before the last kill, \
         {torn_max} torn line(s) in the journal, reported by {warned} resume(s); final run: {} LLM calls, {} candidates",
        seen_llm.len(),
        seen_candidates.len(),
        llm.len(),
        keys(&events, "candidate", "id").len()
    );
}

/// Waits (up to two minutes) until the run started in `out` has journaled something; panics if the
/// run exits or never gets there.
fn wait_for_journal(out: &std::path::Path, child: &mut std::process::Child) {
    let started = std::time::Instant::now();
    loop {
        let journaled = std::fs::read_dir(out).into_iter().flatten().flatten().any(|e| {
            !e.file_name().to_string_lossy().starts_with('.')
                && e.path().join("config.toml").is_file()
                && std::fs::metadata(e.path().join("events.jsonl")).is_ok_and(|m| m.len() > 0)
        });
        if journaled {
            return;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run exited ({status}) before journaling anything");
        }
        assert!(started.elapsed() < Duration::from_secs(120), "the run journaled nothing within two minutes");
        std::thread::sleep(Duration::from_millis(20));
    }
}
