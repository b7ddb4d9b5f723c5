//! `report`, `export` and `time` on a run made with the mock LLM.

mod common;

use std::path::PathBuf;
use std::process::Command;

use common::trajevo;

#[test]
fn report_export_and_time_on_a_mock_run() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    let cfg = common::quickstart(tmp.path(), &[("latency_ms = 50", "latency_ms = 5")]);
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let run = common::run_folder(&out).unwrap();

    let o = trajevo(&["report", run.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let html = std::fs::read_to_string(run.join("report.html")).unwrap();
    // Self-contained and well-formed: the whole page parses as XML, with every plot inline.
    let options = roxmltree::ParsingOptions { allow_dtd: true, ..roxmltree::ParsingOptions::default() };
    let doc = roxmltree::Document::parse_with_options(&html, options)
        .unwrap_or_else(|e| panic!("report.html is not well-formed: {e}"));
    let svgs: Vec<_> = doc.descendants().filter(|n| n.has_tag_name(("http://www.w3.org/2000/svg", "svg"))).collect();
    assert_eq!(
        svgs.len(),
        4 + 6,
        "per-scene bars, fitness against speed, convergence, histogram and six example scenes"
    );
    assert!(!html.contains("<script") && !html.contains("src=\"http"), "the report needs no network");
    let titled = |t: &str| {
        *svgs
            .iter()
            .find(|s| {
                s.children().any(|c| c.has_tag_name(("http://www.w3.org/2000/svg", "title")) && c.text() == Some(t))
            })
            .unwrap_or_else(|| panic!("no plot titled {t:?}"))
    };
    let convergence = titled("Convergence of J");
    let speed = titled("Fitness against speed");
    let dots = speed.descendants().filter(|n| n.has_tag_name(("http://www.w3.org/2000/svg", "circle"))).count();
    assert!(dots >= 39, "one dot per scored candidate (and rings): {dots}");
    titled("J relative to CVM per training scene");
    let circles =
        convergence.descendants().filter(|n| n.has_tag_name(("http://www.w3.org/2000/svg", "circle"))).count();
    assert!(circles >= 39, "one point per candidate: {circles}");
    for needle in [
        "Held-out test split",
        "CVM-S",
        "CGES pick",
        "best so far",
        "straight",
        "turning",
        "interacting",
        "def predict_trajectory",
    ] {
        assert!(html.contains(needle), "missing {needle}");
    }

    let module = tmp.path().join("best_heuristic.py");
    let o = trajevo(&["export", run.to_str().unwrap(), "--out", module.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&module).unwrap();
    assert!(
        text.starts_with("\"\"\"Trajectory-prediction heuristic evolved by trajevo-rs")
            && text.contains("Held out:  zara1")
    );
    // Importable and callable on its own.
    let python = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    let check = Command::new(python)
        .arg("-c")
        .arg("import importlib.util, numpy as np, sys; s = importlib.util.spec_from_file_location('m', sys.argv[1]); m = importlib.util.module_from_spec(s); s.loader.exec_module(m); print(np.asarray(m.predict_trajectory(np.zeros((3, 8, 2), np.float32))).shape)")
        .arg(&module)
        .output()
        .unwrap();
    assert_eq!(
        String::from_utf8_lossy(&check.stdout).trim(),
        "(20, 3, 12, 2)",
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );

    for file in [module.to_str().unwrap(), "python/baselines/cvm_s.py"] {
        let o = trajevo(&["time", file, "--split", "eth", "--json"]);
        assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["scenes"], 70);
        let (median, p95) = (v["median_ms"].as_f64().unwrap(), v["p95_ms"].as_f64().unwrap());
        assert!(median > 0.0 && p95 >= median, "{v}");
    }
}
