//! Evaluator throughput, measured as ratios taken in the same command (this machine is shared and noisy):
//!
//! - ours / floor: the evaluator (fork, sandbox, output checks, Rust scoring) against the same heuristic
//!   in a plain in-process Python loop with the same per-scene reseeding (`benches/python/floor.py`);
//! - published / ours: the published design re-created (`benches/python/published.py`: a new interpreter
//!   per candidate that re-parses the text files and scores with numpy) against one evaluation of ours;
//! - 2 workers / 1 worker: candidates per second with several candidates at once;
//! - numpy / Rust kernel: the same metrics on the same batch (`benches/python/numpy_metrics.py`);
//! - peak memory of the candidate process while scoring UNIV.
//!
//! `cargo bench --bench throughput` (data from $TRAJEVO_DATA, else ../shared/data). Prints a markdown table;
//! `benches/README.md` records one run.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

use trajevo_data::{Part, SceneSet, Split, load_split};
use trajevo_eval::{EvalTarget, Evaluator};
use trajevo_metrics::{MetricMode, score_batch};
use trajevo_python::{ExecutorConfig, ForkServer, Limits};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn data_dir() -> PathBuf {
    let dir =
        std::env::var_os("TRAJEVO_DATA").map(PathBuf::from).unwrap_or_else(|| Path::new(ROOT).join("../shared/data"));
    assert!(dir.join("eth_ucy").is_dir(), "benchmark data not found at {}: set TRAJEVO_DATA", dir.display());
    dir
}

fn python() -> PathBuf {
    Path::new(ROOT).join(".venv/bin/python")
}

fn evaluator(workers: usize) -> Evaluator<ForkServer> {
    let mut config = ExecutorConfig::new(PathBuf::from(env!("CARGO_BIN_EXE_trajevo-rs")));
    config.workers = workers;
    let limits = Limits { timeout: Duration::from_secs(300), ..Limits::default() };
    Evaluator::new(ForkServer::new(config), limits, MetricMode::Joint)
}

/// Best of several runs, on both sides of every ratio: the least-disturbed estimate on a shared machine.
fn best(xs: Vec<f64>) -> f64 {
    xs.into_iter().fold(f64::INFINITY, f64::min)
}

const REPEAT: usize = 5;

fn write_f32(path: &Path, v: &[f32]) {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

fn write_u32(path: &Path, v: &[u32]) {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

fn run_json(cmd: &mut Command) -> serde_json::Value {
    let out = cmd.output().expect("python runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn floor_seconds(scenes: &SceneSet, heuristic: &Path, tmp: &Path) -> f64 {
    let (obs, agents) = (tmp.join("obs.f32"), tmp.join("agents.u32"));
    write_f32(&obs, &scenes.obs);
    write_u32(&agents, &scenes.agent_counts());
    let v = run_json(
        Command::new(python())
            .arg(Path::new(ROOT).join("benches/python/floor.py"))
            .args([&obs, &agents, heuristic])
            .arg(REPEAT.to_string()),
    );
    v["seconds"].as_f64().unwrap()
}

struct Row {
    label: String,
    value: String,
}

fn main() {
    // `cargo bench` passes --bench; a filter argument is ignored (one table).
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    rt.block_on(bench());
}

async fn bench() {
    let root = data_dir();
    let tmp = tempfile::tempdir().unwrap();
    let cvm_s_path = Path::new(ROOT).join("python/baselines/cvm_s.py");
    let multi_path = Path::new(ROOT).join("benches/heuristics/multi_strategy.py");
    // CVM (the cheapest heuristic there is: the delivery rounds' cost shows most) and a known 1 ms per
    // scene (the cheapest real heuristics cost that much: the evaluator's overhead must stay small).
    let only_floor = std::env::var_os("TRAJEVO_BENCH_ONLY_FLOOR").is_some();
    // And what a real model wrote: the bests of the two recorded runs (`../shared/recorded`, or
    // $TRAJEVO_RECORDED), a vectorised one and a heavy one.
    let recorded = std::env::var_os("TRAJEVO_RECORDED")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(ROOT).join("../shared/recorded"));
    let recorded_best = |run: &str| {
        let path = recorded.join(run).join("best.py");
        assert!(path.is_file(), "no recorded heuristic at {} (set TRAJEVO_RECORDED)", path.display());
        path
    };
    let heuristics = [
        ("CVM", Path::new(ROOT).join("python/baselines/cvm.py")),
        ("CVM-S", cvm_s_path.clone()),
        ("multi-strategy (loops over agents)", multi_path),
        ("1 ms per scene (spin)", Path::new(ROOT).join("benches/heuristics/spin_1ms.py")),
        ("recorded ETH run's best (real, vectorised)", recorded_best("eth-capable-model")),
        ("recorded ZARA1 run's best (real, heavy)", recorded_best("zara1-capable-model")),
    ];
    let targets = [(Split::Zara1, Part::Train), (Split::Univ, Part::Test)];
    let mut rows = Vec::new();
    let one = evaluator(1);
    one.executor().warm_up().await.unwrap();

    for (split, part) in targets {
        let scenes = load_split(&root, split, part).unwrap();
        let target = EvalTarget::new(split, part, scenes.clone());
        for (name, path) in &heuristics {
            let source = std::fs::read_to_string(path).unwrap();
            one.evaluate(&source, &target).await.unwrap(); // warm: the split is loaded into the worker
            let mut ours = Vec::new();
            let mut rss = 0;
            for _ in 0..REPEAT {
                let started = Instant::now();
                let report = one.evaluate(&source, &target).await.unwrap();
                ours.push(started.elapsed().as_secs_f64());
                assert!(report.failure().is_none(), "{name}: {:?}", report.failure());
                rss = rss.max(report.max_rss_kb);
            }
            let ours = best(ours);
            let floor = floor_seconds(&scenes, path, tmp.path());
            let n = scenes.len() as f64;
            rows.push(Row {
                label: format!("{name}, {split} {part} ({} scenes): ours / floor", scenes.len()),
                value: format!(
                    "{:.3} ({:.1} µs/scene vs {:.1}; {:.2} candidates/s; overhead {:.1} ms per candidate)",
                    ours / floor,
                    ours * 1e6 / n,
                    floor * 1e6 / n,
                    1.0 / ours,
                    (ours - floor) * 1e3
                ),
            });
            if split == Split::Univ {
                rows.push(Row {
                    label: format!("{name}, univ test: peak RSS of the candidate process"),
                    value: format!("{:.0} MB", rss as f64 / 1024.0),
                });
            }
        }

        if split == Split::Zara1 && !only_floor {
            // The published design, per candidate, on the same scenes: for CVM (whose own time is small,
            // so the design's costs show) and for CVM-S (whose own Python time bounds the ratio).
            let cvm_path = Path::new(ROOT).join("python/baselines/cvm.py");
            for (name, path) in [("CVM", &cvm_path), ("CVM-S", &cvm_s_path)] {
                let source = std::fs::read_to_string(path).unwrap();
                let mut ours = Vec::new();
                for _ in 0..REPEAT {
                    let started = Instant::now();
                    one.evaluate(&source, &target).await.unwrap();
                    ours.push(started.elapsed().as_secs_f64());
                }
                let mut published = Vec::new();
                let mut check = serde_json::Value::Null;
                for _ in 0..3 {
                    let started = Instant::now();
                    check = run_json(
                        Command::new(python())
                            .arg(Path::new(ROOT).join("benches/python/published.py"))
                            .arg(path)
                            .arg(&root)
                            .args(["zara1", "train"]),
                    );
                    published.push(started.elapsed().as_secs_f64());
                }
                let (ours, published) = (best(ours), best(published));
                assert_eq!(
                    check["scenes"].as_u64().unwrap() as usize,
                    scenes.len(),
                    "the re-creation must see the same scenes"
                );
                rows.push(Row {
                    label: format!("{name}, zara1 train: published design / ours, per candidate"),
                    value: format!("{:.1}× ({:.2} s vs {:.3} s)", published / ours, published, ours),
                });
            }
            let source = std::fs::read_to_string(&cvm_s_path).unwrap();

            // Scaling: 8 candidates at once, 1 worker vs 2.
            let two = Arc::new(evaluator(2));
            two.executor().warm_up().await.unwrap();
            let one_arc = Arc::new(evaluator(1));
            one_arc.executor().warm_up().await.unwrap();
            let target = Arc::new(target);
            let mut per = Vec::new();
            for ev in [one_arc, two] {
                let started = Instant::now();
                let jobs: Vec<_> = (0..8)
                    .map(|_| {
                        let (ev, target, source) = (ev.clone(), target.clone(), source.clone());
                        tokio::spawn(async move { ev.evaluate(&source, &target).await.unwrap() })
                    })
                    .collect();
                for j in jobs {
                    j.await.unwrap();
                }
                per.push(8.0 / started.elapsed().as_secs_f64());
            }
            rows.push(Row {
                label: "CVM-S, zara1 train, 8 candidates at once: 2 workers / 1 worker".into(),
                value: format!("{:.2}× ({:.2} vs {:.2} candidates/s)", per[1] / per[0], per[1], per[0]),
            });
        }
    }

    if only_floor {
        print_rows(rows);
        return;
    }
    // The kernel against numpy on the same batch: CVM-S-like predictions for UNIV test.
    let scenes = load_split(&root, Split::Univ, Part::Test).unwrap();
    let agents = scenes.agent_counts();
    let mut pred = Vec::with_capacity(scenes.total_agents() * 480);
    for s in 0..scenes.len() {
        let fut = scenes.fut(s);
        for k in 0..20 {
            pred.extend(fut.iter().enumerate().map(|(i, v)| v + ((k * 7 + i) % 13) as f32 * 0.01));
        }
    }
    let mut times = Vec::new();
    let mut rust_scores = None;
    for _ in 0..5 {
        let started = Instant::now();
        rust_scores = Some(score_batch(&pred, &scenes.fut, &agents, 20, MetricMode::Joint).unwrap());
        times.push(started.elapsed().as_secs_f64());
    }
    let rust = times.into_iter().fold(f64::INFINITY, f64::min);
    let scores = rust_scores.unwrap();
    let rust_ade = scores.iter().map(|s| s.min_ade).sum::<f64>() / scores.len() as f64;
    let (pf, gf, af) = (tmp.path().join("pred.f32"), tmp.path().join("gt.f32"), tmp.path().join("agents.u32"));
    write_f32(&pf, &pred);
    write_f32(&gf, &scenes.fut);
    write_u32(&af, &agents);
    let v = run_json(
        Command::new(python())
            .arg(Path::new(ROOT).join("benches/python/numpy_metrics.py"))
            .args([&pf, &gf, &af])
            .arg("5"),
    );
    assert!((v["min_ade"].as_f64().unwrap() - rust_ade).abs() < 1e-6, "numpy and the kernel must agree");
    let numpy = v["seconds"].as_f64().unwrap();
    rows.push(Row {
        label: format!(
            "metrics kernel, univ test ({} scenes, {} agents): numpy / Rust",
            scenes.len(),
            scenes.total_agents()
        ),
        value: format!("{:.1}× ({:.2} ms vs {:.2} ms)", numpy / rust, numpy * 1e3, rust * 1e3),
    });

    print_rows(rows);
}

fn print_rows(rows: Vec<Row>) {
    println!("\n| measurement | result |\n|---|---|");
    for r in rows {
        println!("| {} | {} |", r.label, r.value);
    }
}
