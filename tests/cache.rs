//! The evaluation cache: identical (normalised) code on the same scenes, metric and seed is scored once,
//! across evaluators and runs that share the folder; only deterministic outcomes are kept.

mod common;

use std::time::Duration;

use trajevo_data::{Part, Split, load_split};
use trajevo_eval::{BASELINES, EvalCache, EvalTarget, Evaluator};
use trajevo_metrics::MetricMode;
use trajevo_python::{FailureKind, Limits};

fn evaluator(cache: &std::path::Path, seed: u32) -> Evaluator<trajevo_python::ForkServer> {
    let limits = Limits { timeout: Duration::from_millis(1500), seed, ..Limits::default() };
    Evaluator::new(common::executor(1), limits, MetricMode::Joint).with_cache(EvalCache::new(cache).unwrap())
}

#[tokio::test]
async fn identical_code_is_scored_once_across_evaluators() {
    let dir = tempfile::tempdir().unwrap();
    let target =
        EvalTarget::new(Split::Eth, Part::Test, load_split(&common::data_dir(), Split::Eth, Part::Test).unwrap());
    let cvm_s = BASELINES.iter().find(|b| b.name == "CVM-S").unwrap().source;

    let first = evaluator(dir.path(), 3).evaluate(cvm_s, &target).await.unwrap();
    assert!(!first.from_cache);
    // A new evaluator (a new run) on the same folder: a hit, also for the same code reformatted.
    let second = evaluator(dir.path(), 3);
    let hit = second.evaluate(cvm_s, &target).await.unwrap();
    assert!(hit.from_cache);
    assert_eq!(hit.summary, first.summary);
    let reformatted = format!("# an LLM's comment\n\n{}\n\n", cvm_s.replace("\n\n", "\n\n\n"));
    assert!(second.evaluate(&reformatted, &target).await.unwrap().from_cache);
    // Another seed or other scenes: a miss.
    assert!(!evaluator(dir.path(), 4).evaluate(cvm_s, &target).await.unwrap().from_cache);
    let other =
        EvalTarget::new(Split::Hotel, Part::Test, load_split(&common::data_dir(), Split::Hotel, Part::Test).unwrap());
    assert!(!second.evaluate(cvm_s, &other).await.unwrap().from_cache);
    // Deterministic failures are kept, timeouts are not.
    let raising = "def predict_trajectory(t):\n    raise ValueError('no')\n";
    second.evaluate(raising, &target).await.unwrap();
    let again = second.evaluate(raising, &target).await.unwrap();
    assert!(again.from_cache && again.failure.unwrap().kind == FailureKind::PythonError);
    let looping = "def predict_trajectory(t):\n    while True: pass\n";
    second.evaluate(looping, &target).await.unwrap();
    let again = second.evaluate(looping, &target).await.unwrap();
    assert!(!again.from_cache && again.failure.unwrap().kind == FailureKind::Timeout);
}
