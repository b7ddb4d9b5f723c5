//! The recorded runs with a capable model (`../shared/recorded/`, or `$TRAJEVO_RECORDED`) as test
//! material: what a real model answers, not what our mock does.

use std::collections::HashMap;
use std::path::PathBuf;

use serde_json::Value;
use trajevo_evolve::extract_code;

/// The recorded runs' folder. Panics (does not skip) when it is missing.
fn recorded_dir() -> PathBuf {
    let dir = std::env::var_os("TRAJEVO_RECORDED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/recorded"));
    assert!(
        dir.join("zara1-capable-model/events.jsonl").is_file() && dir.join("eth-capable-model/events.jsonl").is_file(),
        "recorded runs not found at {}: set TRAJEVO_RECORDED (CI uses ../shared/recorded)",
        dir.display()
    );
    dir
}

const RUNS: [&str; 2] = ["zara1-capable-model", "eth-capable-model"];

fn events(run: &str) -> Vec<Value> {
    let text = std::fs::read_to_string(recorded_dir().join(run).join("events.jsonl")).unwrap();
    text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// The candidate an LLM call's answer became: `init/3` → `g0-init3`, `g2/crossover/7` → `g2-x7`,
/// `g1/mutate/0` → `g1-m0`; reflections make none.
fn candidate_of(key: &str) -> Option<String> {
    if let Some(i) = key.strip_prefix("init/") {
        return Some(format!("g0-init{i}"));
    }
    let mut parts = key.split('/');
    let (g, op, n) = (parts.next()?, parts.next()?, parts.next()?);
    match op {
        "crossover" => Some(format!("{g}-x{n}")),
        "mutate" => Some(format!("{g}-m{n}")),
        _ => None,
    }
}

/// Every code-bearing answer of both runs extracts to exactly the code the run evaluated (the
/// candidate file), and every answer the run could not use fails to extract.
#[test]
fn the_extractor_takes_the_evaluated_code_from_every_recorded_answer() {
    let mut checked = 0;
    for run in RUNS {
        let events = events(run);
        let failures: HashMap<String, Option<String>> = events
            .iter()
            .filter(|e| e["event"] == "candidate")
            .map(|e| (e["id"].as_str().unwrap().to_string(), e["failure"]["kind"].as_str().map(str::to_string)))
            .collect();
        for e in events.iter().filter(|e| e["event"] == "llm") {
            let key = e["key"].as_str().unwrap();
            let Some(id) = candidate_of(key) else { continue };
            let answer = e["answer"].as_str().unwrap_or_else(|| panic!("{run} {key}: no answer recorded"));
            let file = recorded_dir().join(run).join("candidates").join(format!("{id}.py"));
            match (extract_code(answer), std::fs::read_to_string(&file)) {
                (Ok(code), Ok(evaluated)) => {
                    assert_eq!(code, evaluated, "{run} {key}: extracted code differs from {id}.py")
                }
                (Err(why), Err(_)) => {
                    assert_eq!(failures[&id].as_deref(), Some("no_code"), "{run} {key}: {why}")
                }
                (Ok(_), Err(_)) => panic!("{run} {key}: code extracted, but the run has no {id}.py"),
                (Err(why), Ok(_)) => panic!("{run} {key}: the run evaluated {id}.py, the extractor says: {why}"),
            }
            checked += 1;
        }
    }
    // 8 initial + 2 generations × (10 crossovers + 5 mutants) per run.
    assert_eq!(checked, 2 * 38);
}
