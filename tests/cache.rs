//! The evaluation cache: identical code on the same scenes, metric, seed and limits is scored once,
//! across evaluators and runs that share the folder; only deterministic outcomes are kept, and an
//! entry is used only under the key it was stored with.

mod common;

use std::time::Duration;

use trajevo_data::{Part, Split, load_split};
use trajevo_eval::{BASELINES, EvalCache, EvalTarget, Evaluator};
use trajevo_metrics::MetricMode;
use trajevo_python::{FailureKind, Limits};

fn evaluator(cache: &std::path::Path, seed: u32) -> Evaluator<trajevo_python::ForkServer> {
    let limits = Limits { timeout: Duration::from_millis(1500), seed, ..Limits::default() };
    let cache = EvalCache::new(cache, &limits).unwrap();
    Evaluator::new(common::executor(1), limits, MetricMode::Joint).with_cache(cache)
}

#[tokio::test]
async fn identical_code_is_scored_once_across_evaluators() {
    let dir = tempfile::tempdir().unwrap();
    let target =
        EvalTarget::new(Split::Eth, Part::Test, load_split(&common::data_dir(), Split::Eth, Part::Test).unwrap());
    let cvm_s = BASELINES.iter().find(|b| b.name == "CVM-S").unwrap().source;

    let first = evaluator(dir.path(), 3).evaluate(cvm_s, &target).await.unwrap();
    assert!(!first.from_cache);
    // A new evaluator (a new run) on the same folder: a hit.
    let second = evaluator(dir.path(), 3);
    let hit = second.evaluate(cvm_s, &target).await.unwrap();
    assert!(hit.from_cache);
    assert_eq!(hit.summary(), first.summary());
    // The key is the exact source: even a comment added is another program to the cache.
    let commented = format!("# an LLM's comment\n{cvm_s}");
    assert!(!second.evaluate(&commented, &target).await.unwrap().from_cache);
    // Another seed or other scenes: a miss.
    assert!(!evaluator(dir.path(), 4).evaluate(cvm_s, &target).await.unwrap().from_cache);
    let other =
        EvalTarget::new(Split::Hotel, Part::Test, load_split(&common::data_dir(), Split::Hotel, Part::Test).unwrap());
    assert!(!second.evaluate(cvm_s, &other).await.unwrap().from_cache);
    // Deterministic failures are kept, timeouts are not.
    let raising = "def predict_trajectory(t):\n    raise ValueError('no')\n";
    second.evaluate(raising, &target).await.unwrap();
    let again = second.evaluate(raising, &target).await.unwrap();
    assert!(again.from_cache && again.failure().unwrap().kind == FailureKind::PythonError);
    let looping = "def predict_trajectory(t):\n    while True: pass\n";
    second.evaluate(looping, &target).await.unwrap();
    let again = second.evaluate(looping, &target).await.unwrap();
    assert!(!again.from_cache && again.failure().unwrap().kind == FailureKind::Timeout);
}

/// A CVM whose speed is read from a string: two programs that differ only in a line of that string
/// (a line starting with `#`) predict differently, so they must not share a cache entry.
fn scaled_cvm(hash_line: &str) -> String {
    format!(
        "import numpy as np\n\nCONFIG = \"\"\"\n{hash_line}\n\"\"\"\nSCALE = float(CONFIG.split()[1])\n\n\
         def predict_trajectory(t):\n    v = (t[:, -1] - t[:, -2]) * SCALE\n    steps = np.arange(1, 13)[None, :, None]\n    \
         f = t[:, -1][:, None, :] + v[:, None, :] * steps\n    return np.repeat(f[None], 20, axis=0)\n"
    )
}

#[tokio::test]
async fn programs_differing_inside_a_string_are_scored_apart() {
    let dir = tempfile::tempdir().unwrap();
    let target =
        EvalTarget::new(Split::Eth, Part::Test, load_split(&common::data_dir(), Split::Eth, Part::Test).unwrap());
    let evaluator = evaluator(dir.path(), 3);
    let slow = evaluator.evaluate(&scaled_cvm("# 1.0"), &target).await.unwrap();
    let fast = evaluator.evaluate(&scaled_cvm("# 9.0"), &target).await.unwrap();
    assert!(!fast.from_cache, "a different program was credited with another's score");
    assert_ne!(slow.summary().unwrap().objective, fast.summary().unwrap().objective);
}

#[tokio::test]
async fn other_limits_are_a_miss() {
    let dir = tempfile::tempdir().unwrap();
    let target =
        EvalTarget::new(Split::Eth, Part::Test, load_split(&common::data_dir(), Split::Eth, Part::Test).unwrap());
    let cvm = BASELINES[0].source;
    let with = |limits: Limits| {
        let cache = EvalCache::new(dir.path(), &limits).unwrap();
        Evaluator::new(common::executor(1), limits, MetricMode::Joint).with_cache(cache)
    };
    let base = Limits { timeout: Duration::from_secs(20), ..Limits::default() };
    assert!(!with(base.clone()).evaluate(cvm, &target).await.unwrap().from_cache);
    assert!(with(base.clone()).evaluate(cvm, &target).await.unwrap().from_cache);
    // A 20 s run's result says nothing of a 2 s run, nor of a smaller memory cap.
    let shorter = Limits { timeout: Duration::from_secs(2), ..base.clone() };
    assert!(!with(shorter).evaluate(cvm, &target).await.unwrap().from_cache);
    let smaller = Limits { memory_bytes: 1 << 30, ..base.clone() };
    assert!(!with(smaller).evaluate(cvm, &target).await.unwrap().from_cache);
}

/// The one `.json` entry in `dir` that is not in `before`.
fn new_entry(dir: &std::path::Path, before: &[std::path::PathBuf]) -> std::path::PathBuf {
    let now: Vec<_> = std::fs::read_dir(dir).unwrap().flatten().map(|e| e.path()).collect();
    let added: Vec<_> = now.into_iter().filter(|p| !before.contains(p)).collect();
    assert_eq!(added.len(), 1, "{added:?}");
    added[0].clone()
}

#[tokio::test]
async fn an_entry_under_another_entrys_name_is_ignored() {
    let dir = tempfile::tempdir().unwrap();
    let target =
        EvalTarget::new(Split::Eth, Part::Test, load_split(&common::data_dir(), Split::Eth, Part::Test).unwrap());
    let (cvm, cvm_s) = (BASELINES[0].source, BASELINES[1].source);
    let evaluator = evaluator(dir.path(), 3);
    let cvm_report = evaluator.evaluate(cvm, &target).await.unwrap();
    let cvm_entry = new_entry(dir.path(), &[]);
    let cvm_s_report = evaluator.evaluate(cvm_s, &target).await.unwrap();
    let cvm_s_entry = new_entry(dir.path(), std::slice::from_ref(&cvm_entry));
    assert_ne!(cvm_report.summary(), cvm_s_report.summary());
    // CVM's result under CVM-S's name: not trusted, CVM-S is scored again.
    std::fs::copy(&cvm_entry, &cvm_s_entry).unwrap();
    let again = evaluator.evaluate(cvm_s, &target).await.unwrap();
    assert!(!again.from_cache, "a copied entry was trusted");
    assert_eq!(again.summary(), cvm_s_report.summary());
}
