//! The metric modes other than the reference one, on real data: `mse` against the published TrajEvo
//! code's definition (re-implemented in numpy, `benches/python/published_mse.py`) on its own evolved ETH
//! heuristic, and the two per-agent averagings (`docs/protocol.md`, Metrics; the README's table).

mod common;

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use trajevo_data::{Part, Split, load_split};
use trajevo_eval::{BASELINES, EvalTarget, Evaluator, Status};
use trajevo_metrics::{MetricMode, Summary};
use trajevo_python::Limits;

fn evaluator(mode: MetricMode) -> Evaluator<trajevo_python::ForkServer> {
    let limits = Limits { timeout: Duration::from_secs(120), ..Limits::default() };
    Evaluator::new(common::executor(2), limits, mode)
}

async fn score(mode: MetricMode, source: &str, split: Split) -> Summary {
    let root = common::data_dir();
    let target = EvalTarget::new(split, Part::Test, load_split(&root, split, Part::Test).unwrap());
    let report = evaluator(mode).evaluate(source, &target).await.unwrap();
    assert_eq!(report.status(), Status::Ok, "{mode} on {split}: {:?}", report.failure());
    assert_eq!(report.metric, mode);
    report.outcome.into_summary().unwrap()
}

fn baseline(name: &str) -> &'static str {
    BASELINES.iter().find(|b| b.name == name).unwrap().source
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mse_mode_reproduces_the_published_codes_own_number_on_eth() {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let heuristic = repo.join("benches/heuristics/trajevo_published_eth.py");
    let ours = score(MetricMode::Mse, &std::fs::read_to_string(&heuristic).unwrap(), Split::Eth).await;

    let output = Command::new(repo.join(".venv/bin/python"))
        .arg(repo.join("benches/python/published_mse.py"))
        .arg(&heuristic)
        .arg(common::data_dir())
        .args(["eth", "test"])
        .output()
        .expect("the .venv interpreter (scripts/bootstrap makes it)");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let theirs: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(theirs["scenes"], 70);
    assert_eq!(ours.scenes, 70);
    // Within 1e-4 of both the float64 and the float32 computation of the definition.
    for precision in ["float64", "float32"] {
        let t = &theirs[precision];
        for (what, mine, want) in [
            ("minADE", ours.min_ade, t["min_ade"].as_f64().unwrap()),
            ("minFDE", ours.min_fde, t["min_fde"].as_f64().unwrap()),
            ("J = mean minimum MSE", ours.objective, t["mse"].as_f64().unwrap()),
        ] {
            assert!((mine - want).abs() < 1e-4, "{what}: ours {mine}, the definition in {precision} {want}");
        }
        let counts: Vec<u64> = t["best_index_counts"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
        assert_eq!(ours.best_index_counts, counts, "the histogram counts the MSE winner ({precision})");
    }
    assert_eq!(ours.min_mse, Some(ours.objective));
    // A heuristic whose 20 samples differ: the MSE winner is not always the ADE winner.
    let joint = score(MetricMode::Joint, &std::fs::read_to_string(&heuristic).unwrap(), Split::Eth).await;
    assert!(joint.min_ade < ours.min_ade - 1e-3, "joint {} vs mse {}", joint.min_ade, ours.min_ade);
    assert_ne!(joint.best_index_counts, ours.best_index_counts);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn per_agent_pooled_and_scene_weighted_differ_as_published_in_the_readme() {
    // CVM-S on ETH test (README, "Protocols"): pooled 0.8562/1.8934, scene-weighted 0.8840/1.9211.
    let near = |x: f64, want: f64| (x - want).abs() <= 5e-5 + 1e-9;
    let pooled = score(MetricMode::PerAgent, baseline("CVM-S"), Split::Eth).await;
    assert!(near(pooled.min_ade, 0.8562) && near(pooled.min_fde, 1.8934), "{pooled:?}");
    let scene = score(MetricMode::PerAgentScene, baseline("CVM-S"), Split::Eth).await;
    assert!(near(scene.min_ade, 0.8840) && near(scene.min_fde, 1.9211), "{scene:?}");
    assert_eq!((pooled.collision_rate_selected, scene.collision_rate_selected), (None, None));
    assert_eq!(pooled.collision_rate, scene.collision_rate);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cvm_figures_of_the_readme_table() {
    // CVM's 20 samples are identical: every mode that selects one sample gives the joint figures;
    // J in mse mode is the mean minimum MSE. ETH test: 1.0139/2.2369, MSE 1.5941, collisions 1.23%.
    let near = |x: f64, want: f64| (x - want).abs() <= 5e-5 + 1e-9;
    for mode in [MetricMode::Joint, MetricMode::Single, MetricMode::Mse, MetricMode::PerAgentScene] {
        let s = score(mode, baseline("CVM"), Split::Eth).await;
        assert!(near(s.min_ade, 1.0139) && near(s.min_fde, 2.2369), "{mode}: {s:?}");
        assert_eq!((s.jade, s.jfde), (Some(s.min_ade), Some(s.min_fde)), "{mode}");
        assert!(near(s.min_mse.unwrap(), 1.5941), "{mode}: {s:?}");
        assert!((100.0 * s.collision_rate.unwrap() - 1.23).abs() < 0.005, "{mode}: {s:?}");
        if mode == MetricMode::Mse {
            assert!(near(s.objective, 1.5941), "{s:?}");
        }
    }
    let pooled = score(MetricMode::PerAgent, baseline("CVM"), Split::Eth).await;
    assert!(near(pooled.min_ade, 0.9954) && near(pooled.min_fde, 2.2344), "{pooled:?}");
}
