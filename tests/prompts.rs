//! What the prompts tell the model, read from a mock run's journal (issue 12, point 2): the seed's and
//! the best-so-far J in every generation prompt, failures fed back, distinct init and mutation
//! prompts, no pair reflected on twice, tie-aware ADE and FDE histograms, the ranked population in the
//! long-term reflection, the exact RNG contract.

mod common;

use std::collections::HashSet;
use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

/// The quickstart run with a third of the answers without code (failures to feed back).
fn mock_run(dir: &std::path::Path) -> Vec<Value> {
    let text = common::repo_file("configs/quickstart.toml").replacen(
        "latency_ms = 50",
        "latency_ms = 5\nrate_no_code = 0.3",
        1,
    );
    let cfg = dir.join("run.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = dir.join("runs");
    let o = Command::new(common::worker_program())
        .args(["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()])
        .env("TRAJEVO_DATA", common::data_dir())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let run: PathBuf = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| !p.ends_with("cache"))
        .expect("a run folder");
    std::fs::read_to_string(run.join("events.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

fn user_prompt(e: &Value) -> String {
    e["prompt"].as_array().unwrap().iter().find(|m| m["role"] == "user").unwrap()["content"].as_str().unwrap().into()
}

#[test]
fn a_mock_runs_prompts_inform_the_model() {
    let tmp = tempfile::tempdir().unwrap();
    let events = mock_run(tmp.path());
    let llm: Vec<&Value> = events.iter().filter(|e| e["event"] == "llm").collect();
    let candidates: Vec<&Value> = events.iter().filter(|e| e["event"] == "candidate").collect();
    let of = |prefix: &str| -> Vec<(String, String)> {
        llm.iter()
            .filter(|e| e["key"].as_str().unwrap().starts_with(prefix) || e["key"].as_str().unwrap().contains(prefix))
            .map(|e| (e["key"].as_str().unwrap().to_string(), user_prompt(e)))
            .collect()
    };
    let seed_j = candidates.iter().find(|c| c["id"] == "seed").unwrap()["summary"]["objective"].as_f64().unwrap();
    let seed_line = format!("The seed seed scores J {seed_j:.4}");

    // Init: the seed's J, a different shipped baseline and direction per slot, all prompts distinct.
    let init = of("init/");
    assert_eq!(init.len(), 8);
    let distinct: HashSet<&String> = init.iter().map(|(_, p)| p).collect();
    assert_eq!(distinct.len(), init.len(), "init prompts repeat");
    for (key, p) in &init {
        assert!(p.contains(&format!("J {seed_j:.4}")), "{key} lacks the seed's J");
        let slot = key.trim_start_matches("init/");
        assert!(p.contains(&format!("(initial slot {slot})")) && p.contains("Another shipped heuristic"), "{p}");
    }
    let baselines: HashSet<String> = init
        .iter()
        .map(|(_, p)| p.split("## Another shipped heuristic, for ideas (").nth(1).unwrap()[..10].to_string())
        .collect();
    assert!(baselines.len() >= 6, "init slots share baselines: {baselines:?}");

    // Every generation prompt: the seed's and the best-so-far J; the exact RNG contract in the task.
    let generation: Vec<(String, String)> = of("g");
    assert!(generation.len() > 20);
    for (key, p) in &generation {
        assert!(
            p.contains(&seed_line) && p.contains("the best so far g") || p.contains("the best so far seed"),
            "{key}: {p}"
        );
    }
    for (key, p) in init.iter().chain(&of("/mutate/")).chain(&of("/crossover/")) {
        assert!(p.contains("np.random.seed(3)") && p.contains("`random` module"), "{key} lacks the RNG contract");
    }

    // The tie-aware histograms, of minADE and of minFDE winners, with the ties counted.
    for (key, p) in of("/reflect/").iter().chain(&of("/mutate/")) {
        assert!(p.contains("with the lowest ADE: {0: ") && p.contains("with the lowest FDE: {0: "), "{key}: {p}");
        assert!(p.contains("scenes tied for the lowest ADE and count for none"), "{key}");
    }

    // No pair reflected on twice in one generation; no two mutation prompts alike in one.
    for g in 1..=2 {
        // In slot order (candidates are journaled as they finish).
        let prefix = format!("g{g}-x");
        let mut slots: Vec<(usize, &Value)> = candidates
            .iter()
            .filter_map(|c| Some((c["id"].as_str()?.strip_prefix(&prefix)?.parse().ok()?, &c["parents"])))
            .collect();
        slots.sort_by_key(|s| s.0);
        let pairs: Vec<&Value> = slots.into_iter().map(|s| s.1).collect();
        assert!(!pairs.is_empty());
        // Every pair of the pool is drawn before one is drawn again (k parents make k(k-1)/2 pairs).
        let parents: HashSet<String> =
            pairs.iter().flat_map(|p| p.as_array().unwrap().iter().map(|i| i.to_string())).collect();
        let possible = parents.len() * (parents.len() - 1) / 2;
        let first = pairs.len().min(possible);
        let unique: HashSet<String> = pairs[..first].iter().map(|p| p.to_string()).collect();
        assert_eq!(unique.len(), first, "generation {g} reflects on a pair twice: {pairs:?}");
        let mutations = of(&format!("g{g}/mutate/"));
        let unique: HashSet<&String> = mutations.iter().map(|(_, p)| p).collect();
        assert_eq!(unique.len(), mutations.len(), "generation {g} repeats a mutation prompt");
    }

    // Failures fed back: every failed candidate of generation 1 shows in generation 1's long-term
    // reflection and in generation 2's mutation prompts (bounded), with its kind.
    let failed: Vec<&str> = candidates
        .iter()
        .filter(|c| c["failure"].is_object() && c["id"].as_str().unwrap().starts_with("g1-x"))
        .map(|c| c["id"].as_str().unwrap())
        .collect();
    assert!(!failed.is_empty(), "the run should have failed crossover children (rate_no_code)");
    let long_term = &of("g1/long_term")[0].1;
    for id in failed.iter().take(5) {
        assert!(long_term.contains(&format!("- {id} no_code (")), "{id} not fed back: {long_term}");
    }
    assert!(long_term.lines().filter(|l| l.starts_with("- g")).count() <= 6, "the failure list is bounded");
    for (key, p) in of("/mutate/") {
        assert!(p.contains("## Failures to learn from\n- g") || key.starts_with("g1/"), "{key}: {p}");
    }
    // The long-term reflection sees the ranked population with scores and origins.
    assert!(
        long_term.contains("1. g") && long_term.contains(", minADE ") && long_term.contains("crossover of "),
        "{long_term}"
    );
    let js: Vec<f64> = long_term
        .lines()
        .filter(|l| l.chars().next().is_some_and(|c| c.is_ascii_digit()) && l.contains(" J "))
        .map(|l| l.split(" J ").nth(1).unwrap().split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(js.len() >= 2 && js.windows(2).all(|w| w[0] <= w[1]), "not ranked: {js:?}");
}
