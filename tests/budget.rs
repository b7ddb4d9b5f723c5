//! Per-scene time budgets against the real executor: the same heuristic gets the same verdict on a
//! small and a large set, a slow one is stopped with how far it got and its speed, and the executor
//! measures a candidate's wait for a worker apart from its run. The heuristics sleep a fixed time per
//! scene, so every verdict here is certain: 1 ms against a 50 ms budget passes (the sleep is a lower
//! bound of its cost, the budget 50 times it), 200 ms fails, and no assertion depends on how fast
//! this machine is.

mod common;

use trajevo_data::{Part, Split, load_split};
use trajevo_eval::{EvalTarget, Evaluator};
use trajevo_metrics::MetricMode;
use trajevo_python::{FailureKind, Limits, TimeBudget};

fn sleeper(seconds_per_scene: f64) -> String {
    format!(
        "import time\nimport numpy as np\n\ndef predict_trajectory(t):\n    time.sleep({seconds_per_scene})\n    \
         return np.repeat(t[None, :, -1:, :], 12, axis=2).repeat(20, axis=0)\n"
    )
}

/// 50 ms per scene, a 5 s floor (the start-up), a 600 s cap.
fn budget() -> TimeBudget {
    TimeBudget::from_secs(0.050, 5.0, 600.0)
}

fn evaluator(workers: usize, time_scenes: bool) -> Evaluator<trajevo_python::ForkServer> {
    let b = budget();
    let limits = Limits { timeout: b.cap, budget: Some(b), time_scenes, ..Limits::default() };
    Evaluator::new(common::executor(workers), limits, MetricMode::Joint)
}

fn target(split: Split, first: Option<usize>) -> EvalTarget {
    let scenes = load_split(&common::data_dir(), split, Part::Test).unwrap();
    let scenes = match first {
        Some(n) => scenes.select(&(0..n).collect::<Vec<_>>()),
        None => scenes,
    };
    EvalTarget::new(split, Part::Test, scenes)
}

#[tokio::test]
async fn the_same_heuristic_passes_on_a_small_and_a_large_set_under_one_budget() {
    // 1 ms per scene against 50: on 60 scenes (the floor's 5 s) and on UNIV's 947 (47 s, split across
    // the two workers: each shard's limit from its own scenes).
    let evaluator = evaluator(2, false);
    let code = sleeper(0.001);
    for t in [target(Split::Eth, Some(60)), target(Split::Univ, None)] {
        let report = evaluator.evaluate(&code, &t).await.unwrap();
        assert!(report.outcome.is_scored(), "{} scenes: {:?}", t.scenes.len(), report.failure());
        assert!(report.ms_per_scene.is_some_and(|ms| ms >= 1.0), "the sleep is a lower bound: {report:?}");
        assert!(report.queue_seconds >= 0.0 && report.queue_seconds <= report.seconds);
    }
}

#[tokio::test]
async fn a_slow_heuristic_is_stopped_with_how_far_it_got_and_its_speed() {
    // 200 ms per scene on 300 scenes against 50 ms × 300 = 15 s; one scene per round, so each scene
    // done is committed on its own.
    let evaluator = evaluator(1, true);
    let t = target(Split::Univ, Some(300));
    let report = evaluator.evaluate(&sleeper(0.2), &t).await.unwrap();
    let failure = report.failure().expect("it cannot finish 300 × 200 ms in 15 s");
    assert_eq!(failure.kind, FailureKind::Timeout, "{failure:?}");
    let m = &failure.message;
    assert!(m.starts_with("timeout after "), "{m}");
    assert!(m.contains("(limit 15.0 s = 50 ms/scene × 300 scenes): "), "{m}");
    // "N of 300 scenes done, X ms/scene": some scenes done (14.x s of 200 ms sleeps), each at least 200 ms.
    let (done, rest) = m.split_once(": ").unwrap().1.split_once(" of 300 scenes done, ").expect(m);
    let done: usize = done.parse().expect(m);
    assert!(done > 0 && done < 300, "{m}");
    let speed: f64 = rest.split_once(" ms/scene").expect(m).0.parse().expect(m);
    assert!(speed >= 200.0, "{m}");
    let after: f64 = m["timeout after ".len()..].split_once(" s").unwrap().0.parse().expect(m);
    assert!(after >= 15.0, "{m}");
}

#[tokio::test]
async fn a_small_set_gets_the_floor_and_the_message_says_so() {
    let evaluator = evaluator(1, true);
    let t = target(Split::Eth, Some(20));
    let report = evaluator.evaluate(&sleeper(1.0), &t).await.unwrap();
    let m = &report.failure().expect("20 × 1 s cannot fit in 5 s").message;
    assert!(m.contains("(limit 5.0 s = 50 ms/scene × 20 scenes, floor 5 s): "), "{m}");
}

#[tokio::test]
async fn the_wait_for_a_worker_is_measured_apart_from_the_run() {
    // One worker, two candidates at once: one of them waits at least the other's 300 sleeps of 1 ms.
    let evaluator = evaluator(1, false);
    let t = target(Split::Univ, Some(300));
    let (a, b) = (sleeper(0.001), sleeper(0.0011));
    let (ra, rb) = tokio::join!(evaluator.evaluate(&a, &t), evaluator.evaluate(&b, &t));
    let (ra, rb) = (ra.unwrap(), rb.unwrap());
    assert!(ra.outcome.is_scored() && rb.outcome.is_scored(), "{ra:?} {rb:?}");
    let waited = ra.queue_seconds.max(rb.queue_seconds);
    assert!(waited >= 0.3, "one waited for the other's 300 scenes: {} {}", ra.queue_seconds, rb.queue_seconds);
    for r in [&ra, &rb] {
        assert!(r.queue_seconds <= r.seconds, "{r:?}");
    }
    // The one that waited ran afterwards: its own time is its total less the wait.
    let first = if ra.queue_seconds < rb.queue_seconds { &ra } else { &rb };
    assert!(first.queue_seconds < 0.3, "the first took the idle worker: {first:?}");
}
