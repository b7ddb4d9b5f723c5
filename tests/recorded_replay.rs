//! The recorded runs with a capable model, replayed: each run's journal is cut after its last
//! generation and resumed by today's binary, which takes every answer and every evaluation from the
//! journal (legacy code hashes included), so no model is needed. The decisions that depend only on
//! the journaled values come out as recorded (each generation's elitist and J, the CGES
//! probabilities), the best by fitness is the recorded best, and its held-out test figures,
//! evaluated again by today's evaluator, are the recorded ones. The run then ends as runs end today:
//! the final pick on the validation part, journaled before the test part is opened.

mod common;

use std::path::{Path, PathBuf};

use serde_json::Value;

use common::of_kind;

/// The recorded runs' folder. Panics (does not skip) when it is missing.
fn recorded_dir() -> PathBuf {
    let dir = std::env::var_os("TRAJEVO_RECORDED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/recorded"));
    assert!(dir.is_dir(), "recorded runs not found at {}: set TRAJEVO_RECORDED", dir.display());
    dir
}

fn lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

#[test]
fn the_recorded_runs_replay_to_their_recorded_decisions_and_best() {
    for run in ["zara1-capable-model", "eth-capable-model"] {
        let source = recorded_dir().join(run);
        let recorded = lines(&source.join("events.jsonl"));
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join(run);
        copy_dir(&source, &dir);
        // Cut after the last generation: the test and the end are to be done again.
        let text = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
        let all: Vec<&str> = text.lines().collect();
        let last = all.iter().rposition(|l| l.contains("\"event\":\"generation\"")).unwrap();
        std::fs::write(dir.join("events.jsonl"), all[..=last].join("\n") + "\n").unwrap();
        std::fs::remove_file(dir.join("summary.json")).unwrap();
        // No evaluation cache: the figures below are computed by this binary, and nothing is written
        // beside the working directory (the recorded config's cache is relative to it).
        let config = std::fs::read_to_string(dir.join("config.toml")).unwrap();
        assert!(config.contains("cache = true\n"), "{run}: the recorded config changed");
        std::fs::write(dir.join("config.toml"), config.replacen("cache = true\n", "cache = false\n", 1)).unwrap();

        let o = common::trajevo(&["resume", dir.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(0), "{run}: {}", common::stderr(&o));
        let replayed = lines(&dir.join("events.jsonl"));

        // Nothing asked, nothing evaluated again: the same calls and candidate records.
        for kind in ["llm", "candidate"] {
            assert_eq!(of_kind(&replayed, kind), of_kind(&recorded, kind), "{run}: {kind} events changed");
        }
        // Each generation's elitist and its J, as recorded (the walk journals no other).
        let generations = |events: &[Value]| -> Vec<(Value, Value)> {
            of_kind(events, "generation").iter().map(|g| (g["best_id"].clone(), g["best_objective"].clone())).collect()
        };
        assert_eq!(generations(&replayed), generations(&recorded), "{run}");
        // CGES: the same archive and probabilities in every generation. (The picks may differ: the
        // pair draw no longer repeats a pair while another is left, which takes other draws from
        // the seeded stream; a walk that draws otherwise journals its draw anew.)
        let probabilities = |events: &[Value], g: u64| -> Vec<Value> {
            of_kind(events, "cges")
                .iter()
                .filter(|c| c["generation"] == g)
                .map(|c| c["probabilities"].clone())
                .collect()
        };
        for c in of_kind(&recorded, "cges") {
            let g = c["generation"].as_u64().unwrap();
            for p in probabilities(&replayed, g) {
                let (a, b) = (p.as_array().unwrap(), c["probabilities"].as_array().unwrap());
                assert_eq!(a.len(), b.len());
                for (x, y) in a.iter().zip(b) {
                    assert!((x.as_f64().unwrap() - y.as_f64().unwrap()).abs() < 1e-12, "{run} g{g}");
                }
            }
        }

        // The best by fitness is the recorded best; today's evaluator gives its recorded test figures.
        let recorded_test = of_kind(&recorded, "test")[0].clone();
        let best = recorded_test["id"].as_str().unwrap();
        let pick = of_kind(&replayed, "final_pick")[0].clone();
        assert_eq!(pick["rule"], "validation");
        assert_eq!(pick["finalists"][0], best, "{run}: the best by fitness");
        let tests: Vec<&Value> =
            replayed.iter().filter(|e| e["event"] == "test" || e["event"] == "finalist_test").collect();
        let ours = tests.iter().find(|t| t["id"] == best).unwrap_or_else(|| panic!("{run}: {best} not tested"));
        for key in ["min_ade", "min_fde", "objective"] {
            let (a, b) = (ours["summary"][key].as_f64().unwrap(), recorded_test["summary"][key].as_f64().unwrap());
            assert!((a - b).abs() < 1e-9, "{run}: test {key} {a} vs recorded {b}");
        }
        // The pick was journaled before the test part was opened, and the summary follows it.
        let at = |kind: &str| replayed.iter().position(|e| e["event"] == kind).unwrap();
        assert!(at("final_pick") < at("test"));
        let summary = common::summary(&dir);
        assert_eq!(summary["best_id"], pick["id"]);
        assert_eq!(summary["status"], "completed");
    }
}
