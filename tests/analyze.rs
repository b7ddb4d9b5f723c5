//! `analyze` on a small mock run: the picks follow from the per-group figures it reports, the
//! re-evaluated fitness agrees with the journal, analysis.json is written and labelled, the report
//! shows it, and a missing candidate file or missing data is an error.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn trajevo(args: &[&str], data: &Path) -> Output {
    Command::new(common::worker_program()).args(args).env("TRAJEVO_DATA", data).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A finished mock run holding HOTEL out: 20 scenes per training file, budget 10 (one generation).
fn mock_run(tmp: &Path) -> PathBuf {
    let out = tmp.join("runs");
    let cfg = tmp.join("run.toml");
    let config = common::repo_file("configs/quickstart.toml")
        .replacen("budget = 30 ", "budget = 10 ", 1)
        .replacen("split = \"zara1\"", "split = \"hotel\"", 1)
        .replacen("max_scenes_per_file = 60 ", "max_scenes_per_file = 20 ", 1)
        .replacen("latency_ms = 50", "latency_ms = 1", 1);
    assert!(config.contains("budget = 10 ") && config.contains("split = \"hotel\""), "quickstart.toml changed");
    std::fs::write(&cfg, config).unwrap();
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()], &common::data_dir());
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    std::fs::read_dir(&out).unwrap().flatten().map(|e| e.path()).find(|p| !p.ends_with("cache")).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// Every aggregation of one row's groups, computed here from the figures `analyze` reported.
fn by_hand(groups: &[Value], cvm: &[Value]) -> Vec<(&'static str, f64)> {
    let j: Vec<f64> = groups.iter().map(|g| f(&g["objective"])).collect();
    let n: Vec<f64> = groups.iter().map(|g| f(&g["scenes"])).collect();
    let r: Vec<f64> = groups
        .iter()
        .map(|g| {
            let c = cvm.iter().find(|c| c["group"] == g["group"]).unwrap();
            assert_eq!(c["scenes"], g["scenes"]);
            f(&g["objective"]) / f(&c["objective"])
        })
        .collect();
    let k = groups.len() as f64;
    let mean_r = r.iter().sum::<f64>() / k;
    let sd = (r.iter().map(|x| (x - mean_r).powi(2)).sum::<f64>() / (k - 1.0)).sqrt();
    vec![
        ("pooled", j.iter().zip(&n).map(|(j, n)| j * n).sum::<f64>() / n.iter().sum::<f64>()),
        ("macro", j.iter().sum::<f64>() / k),
        ("relative", mean_r),
        ("worst", r.iter().cloned().fold(f64::MIN, f64::max)),
        ("upper", mean_r + sd * (1.0 + 1.0 / k).sqrt()),
    ]
}

#[test]
fn analyze_a_mock_run() {
    let tmp = tempfile::tempdir().unwrap();
    let run = mock_run(tmp.path());
    let data = common::data_dir();

    let o = trajevo(&["analyze", run.to_str().unwrap(), "--json"], &data);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stderr(&o).contains("[1/"), "progress goes to stderr: {}", stderr(&o));
    let a: Value = serde_json::from_slice(&o.stdout).unwrap();
    let written: Value = serde_json::from_str(&std::fs::read_to_string(run.join("analysis.json")).unwrap()).unwrap();
    assert_eq!(a, written, "--json prints what analysis.json holds");
    assert_eq!(a["kind"], "analysis");
    let label = a["label"].as_str().unwrap();
    assert!(label.starts_with("ANALYSIS") && label.contains("held-out test part"), "{label}");

    // The groups of HOTEL's training part, 20 scenes per file (univ has three files).
    let groups: Vec<(String, u64)> = a["groups"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| (g[0].as_str().unwrap().into(), g[1].as_u64().unwrap()))
        .collect();
    let expected: Vec<(String, u64)> = [("eth", 20), ("univ", 60), ("zara1", 20), ("zara2", 20), ("zara3", 20)]
        .map(|(n, k)| (n.to_string(), k))
        .to_vec();
    assert_eq!(groups, expected);
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["fitness_scenes"], 140);

    // CVM on HOTEL test is the reference figure of docs/protocol.md: 0.3186 / 0.6120.
    let cvm = &a["reference"];
    assert!((f(&cvm["test"]["min_ade"]) - 0.3186).abs() < 5e-5 && (f(&cvm["test"]["min_fde"]) - 0.6120).abs() < 5e-5);
    assert_eq!(a["test_scenes"], 301);
    let cvm_groups = cvm["groups"].as_array().unwrap().clone();
    assert_eq!(cvm_groups.len(), 5);

    // Every candidate: its fitness J re-evaluated agrees with the journal, and its aggregations are
    // those of the per-group figures it reports.
    let candidates = a["candidates"].as_array().unwrap();
    assert!(candidates.len() >= 10, "{}", candidates.len());
    assert_eq!(a["agreement"]["checked"].as_u64().unwrap() as usize, candidates.len());
    assert!(a["agreement"]["disagreeing"].as_array().unwrap().is_empty(), "{}", a["agreement"]);
    assert!(f(&a["agreement"]["max_abs_diff"]) < 1e-6);
    for c in candidates {
        assert!(c["failure"].is_null(), "{c}");
        assert!((f(&c["journal_objective"]) - f(&c["fitness"]["objective"])).abs() < 1e-6, "{}", c["id"]);
        for (name, value) in by_hand(c["groups"].as_array().unwrap(), &cvm_groups) {
            assert!((f(&c["aggregations"][name]) - value).abs() < 1e-12, "{} {name}: {value}", c["id"]);
        }
    }
    // Each pick is the first candidate with the lowest value of its aggregation, with that
    // candidate's test figures.
    let picks = a["picks"].as_array().unwrap();
    assert_eq!(picks.len(), 5);
    for p in picks {
        let name = p["fitness"].as_str().unwrap();
        let values: Vec<f64> = candidates.iter().map(|c| f(&c["aggregations"][name])).collect();
        let lowest = values.iter().cloned().fold(f64::INFINITY, f64::min);
        let first = values.iter().position(|v| *v == lowest).unwrap();
        assert_eq!(p["id"], candidates[first]["id"], "{name}");
        assert_eq!(f(&p["value"]), lowest);
        assert_eq!(p["test"], candidates[first]["test"]);
        let ratio = f(&p["test"]["objective"]) / f(&cvm["test"]["objective"]);
        assert!((f(&p["test_ratio_to_cvm"]) - ratio).abs() < 1e-12);
    }
    // The pooled pick is the run's best by fitness (same fitness, same order): its first finalist.
    assert_eq!(picks[0]["fitness"], "pooled");
    assert_eq!(picks[0]["id"], summary["finalists"][0]["id"]);
    assert_eq!(a["run_best"], summary["best_id"]);

    // The text: the label first, a line per aggregation naming its pick, the per-group table.
    let o = trajevo(&["analyze", run.to_str().unwrap()], &data);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(text.starts_with("ANALYSIS (post-hoc"), "{text}");
    for p in picks {
        let line = format!("{:<10} {:<10}", p["fitness"].as_str().unwrap(), p["id"].as_str().unwrap());
        assert!(text.contains(&line), "{line:?} not in\n{text}");
    }
    assert!(text.contains("they agree") && text.contains("zara3"), "{text}");

    // The report shows it, labelled.
    let o = trajevo(&["report", run.to_str().unwrap()], &data);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let html = std::fs::read_to_string(run.join("report.html")).unwrap();
    assert!(html.contains("ANALYSIS (post-hoc") && html.contains("which candidate each fitness aggregation"));

    // Without the data, or without a candidate's code, it stops and says why.
    let empty = tmp.path().join("no-data");
    std::fs::create_dir_all(&empty).unwrap();
    let o = trajevo(&["analyze", run.to_str().unwrap()], &empty);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("data fetch"), "{}", stderr(&o));
    let best = run.join("candidates").join(format!("{}.py", summary["best_id"].as_str().unwrap()));
    std::fs::remove_file(&best).unwrap();
    let o = trajevo(&["analyze", run.to_str().unwrap()], &data);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains(best.to_str().unwrap()), "{}", stderr(&o));
}
