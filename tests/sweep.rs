//! `sweep` with the mock over the five splits and two seeds: both tables with the baselines, CSV,
//! and a rerun that resumes (reuses every finished run).

mod common;

use std::process::Command;

#[test]
fn sweep_prints_both_tables_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("sweep.toml");
    let text = common::patched(
        &common::repo_file("configs/quickstart.toml"),
        "configs/quickstart.toml",
        &[
            ("budget = 30", "budget = 10"),
            ("latency_ms = 50", "latency_ms = 5"),
            ("max_scenes_per_file = 60", "max_scenes_per_file = 30"),
        ],
    );
    std::fs::write(&cfg, text).unwrap();
    let folder = tmp.path().join("sweep");
    let csv = tmp.path().join("tables.csv");
    let sweep = || {
        Command::new(common::worker_program())
            .args([
                "sweep",
                cfg.to_str().unwrap(),
                "--seeds",
                "0,1",
                "--output-dir",
                folder.to_str().unwrap(),
                "--csv",
                csv.to_str().unwrap(),
            ])
            .env("TRAJEVO_DATA", common::data_dir())
            .output()
            .unwrap()
    };
    let o = sweep();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("| method | eth | hotel | univ | zara1 | zara2 | avg |"), "{out}");
    for row in ["| CVM |", "| CVM-S |", "| LinReg |", "| trajevo-rs (evolved) |", "sdd (px)"] {
        assert!(out.contains(row), "missing {row}: {out}");
    }
    // CVM on SDD in pixels, as published.
    assert!(out.contains("| CVM | 18.82/37.95 |"), "{out}");
    let runs = std::fs::read_dir(&folder).unwrap().flatten().filter(|e| e.path().is_dir()).count();
    assert_eq!(runs, 10);
    let csv_text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(csv_text.lines().count(), 1 + 4 * 6, "{csv_text}");

    // Rerunning resumes: every run is finished, nothing runs again.
    let started = std::time::Instant::now();
    let o = sweep();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(String::from_utf8_lossy(&o.stdout), out);
    for point in std::fs::read_dir(&folder).unwrap().flatten().filter(|e| e.path().is_dir()) {
        let folders = std::fs::read_dir(point.path())
            .unwrap()
            .flatten()
            .filter(|e| e.path().join("config.toml").is_file())
            .count();
        assert_eq!(folders, 1, "a finished run was started again in {}", point.path().display());
    }
    assert!(started.elapsed().as_secs() < 60);
}

/// Relative paths of a sweep's config are relative to the config's folder, in every point too: the
/// data, the seed heuristic and the cache are the ones beside the config, never looked up (or made)
/// inside a point's folder.
#[test]
fn a_sweep_point_reads_relative_paths_from_the_config_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let config_dir = tmp.path().join("configs");
    std::fs::create_dir(&config_dir).unwrap();
    std::os::unix::fs::symlink(common::data_dir(), config_dir.join("bench")).unwrap();
    std::fs::write(config_dir.join("seed.py"), common::repo_file("python/baselines/cvm.py")).unwrap();
    let cfg = config_dir.join("sweep.toml");
    let text = common::repo_file("configs/quickstart.toml");
    let text = [
        ("budget = 30", "budget = 10"),
        ("latency_ms = 50", "latency_ms = 5"),
        ("max_scenes_per_file = 60", "max_scenes_per_file = 30\ndir = \"bench\""),
        ("cges_temperature = 1.0", "cges_temperature = 1.0\nseed_heuristic = \"seed.py\""),
        ("cache = true ", "cache_dir = \"cache\"\ncache = true "),
    ]
    .iter()
    .fold(text, |text, (from, to)| {
        assert!(text.contains(from), "configs/quickstart.toml has no {from:?} any more");
        text.replacen(from, to, 1)
    });
    std::fs::write(&cfg, text).unwrap();
    let folder = tmp.path().join("sweep");
    let o = Command::new(common::worker_program())
        .args(["sweep", cfg.to_str().unwrap(), "--splits", "eth", "--seeds", "0", "--parallel", "1"])
        .args(["--output-dir", folder.to_str().unwrap()])
        // The data can only come from data.dir.
        .env_remove("TRAJEVO_DATA")
        .current_dir(tmp.path())
        .output()
        .unwrap();
    let point = folder.join("eth-s0");
    let log = std::fs::read_to_string(point.join("log.txt")).unwrap_or_default();
    assert_eq!(o.status.code(), Some(0), "{}\n{log}", String::from_utf8_lossy(&o.stderr));
    // Read from the point's folder: what it records must still point beside the config.
    let recorded = trajevo_config::Config::load(&point.join("run.toml")).unwrap();
    assert_eq!(recorded.data.dir, Some(config_dir.join("bench")));
    assert_eq!(recorded.evolution.seed_heuristic, Some(config_dir.join("seed.py")));
    assert_eq!(recorded.evaluator.cache_dir, Some(config_dir.join("cache")));
    assert!(
        std::fs::read_dir(config_dir.join("cache")).unwrap().next().is_some(),
        "the cache beside the config is empty"
    );
    assert!(!point.join("cache").exists() && !point.join("bench").exists());
}
