//! Per-scene time budgets against the real executor: the same heuristic gets the same verdict on a
//! small and a large set, a slow one is stopped with how far it got and its speed, the executor
//! measures a candidate's wait for a worker apart from its run, the verdict depends on the candidate's
//! own CPU time and not on the machine's load, and every CPU second a candidate spends (at import, in
//! a thread, on one call) is counted in the speed it is ranked by.
//!
//! The budget is CPU time, so the heuristics here spend a fixed CPU time per scene (a busy loop on
//! their thread's CPU clock: exactly that much CPU, however long it takes on the wall) or sleep (no
//! CPU at all, for the wall-clock cap). Every verdict is then certain: 1 ms of CPU against a 50 ms
//! budget passes, 200 ms fails, and no assertion depends on how fast or how loaded this machine is.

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
    // 1 ms of CPU per scene against 50: on 60 scenes (the floor's 5 s) and on UNIV's 947 (47 s, split
    // across the two workers: each shard's limit from its own scenes).
    let evaluator = evaluator(2, false);
    let code = burner(0.001);
    for t in [target(Split::Eth, Some(60)), target(Split::Univ, None)] {
        let report = evaluator.evaluate(&code, &t).await.unwrap();
        assert!(report.outcome.is_scored(), "{} scenes: {:?}", t.scenes.len(), report.failure());
        assert!(report.ms_per_scene.is_some_and(|ms| ms >= 1.0), "its CPU is a lower bound: {report:?}");
        assert!(report.queue_seconds >= 0.0 && report.queue_seconds <= report.seconds);
    }
}

#[tokio::test]
async fn a_slow_heuristic_is_stopped_with_how_far_it_got_and_its_speed() {
    // 200 ms of CPU per scene on 80 scenes against 50 ms × 80 (4 s), raised to the floor of 5 s; one
    // scene per round, so each scene done is committed on its own.
    let evaluator = evaluator(1, true);
    let t = target(Split::Univ, Some(80));
    let report = evaluator.evaluate(&burner(0.2), &t).await.unwrap();
    let failure = report.failure().expect("it cannot finish 80 × 200 ms of CPU in 5 s");
    assert_eq!(failure.kind, FailureKind::Timeout, "{failure:?}");
    let m = &failure.message;
    assert!(m.starts_with("timeout: CPU limit reached ("), "{m}");
    assert!(m.contains("; limit 5.0 s of CPU = 50 ms/scene × 80 scenes, floor 5 s): "), "{m}");
    // "N of 80 scenes done, X ms/scene of CPU": some scenes done (4.x s of 200 ms), each at least 200 ms.
    let (done, rest) = m.split_once("): ").unwrap().1.split_once(" of 80 scenes done, ").expect(m);
    let done: usize = done.parse().expect(m);
    assert!(done > 0 && done < 80, "{m}");
    let speed: f64 = rest.split_once(" ms/scene of CPU").expect(m).0.parse().expect(m);
    assert!(speed >= 200.0, "{m}");
    // "(5.0 s of CPU in W s; ...": stopped at its CPU limit, after at least as long on the wall.
    let (cpu, rest) = m["timeout: CPU limit reached (".len()..].split_once(" s of CPU in ").expect(m);
    let (cpu, wall): (f64, f64) = (cpu.parse().expect(m), rest.split_once(" s;").expect(m).0.parse().expect(m));
    assert!((5.0..5.5).contains(&cpu) && wall >= cpu, "{m}");
    assert!(report.cpu_seconds.is_some_and(|c| c >= 5.0), "{:?}", report.cpu_seconds);
}

#[tokio::test]
async fn a_small_set_gets_the_floor_and_the_message_says_so() {
    let evaluator = evaluator(1, true);
    let t = target(Split::Eth, Some(20));
    let report = evaluator.evaluate(&burner(1.0), &t).await.unwrap();
    let m = &report.failure().expect("20 × 1 s of CPU cannot fit in 5 s").message;
    assert!(m.contains("; limit 5.0 s of CPU = 50 ms/scene × 20 scenes, floor 5 s): "), "{m}");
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

// ---------------------------------------------------------------------------------------------------
// CPU time, not the machine's load, decides; and every CPU second of the candidate is counted.

/// A heuristic that spends `cpu_s` of its own CPU per scene (a busy loop on its thread's CPU clock:
/// exactly that much CPU whatever the load, however long it takes on the wall).
fn burner(cpu_s: f64) -> String {
    format!(
        "import time\nimport numpy as np\n\ndef predict_trajectory(t):\n    s = time.thread_time()\n    \
         while time.thread_time() - s < {cpu_s}:\n        pass\n    \
         return np.repeat(t[None, :, -1:, :], 12, axis=2).repeat(20, axis=0)\n"
    )
}

/// Busy-loop processes beside the test, two per core, killed when dropped. One test at a time loads
/// the machine (the tests of this file run at once): the load it makes is then the load it names.
struct Hogs {
    children: Vec<std::process::Child>,
    _serial: tokio::sync::MutexGuard<'static, ()>,
}

static LOADING: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

impl Hogs {
    async fn start() -> Hogs {
        let serial = LOADING.lock().await;
        let n = 2 * std::thread::available_parallelism().map_or(2, |n| n.get());
        let spawn = || {
            std::process::Command::new("sh")
                .args(["-c", "while :; do :; done"])
                .spawn()
                .expect("sh is needed to load the machine")
        };
        Hogs { children: (0..n).map(|_| spawn()).collect(), _serial: serial }
    }
}

impl Drop for Hogs {
    fn drop(&mut self) {
        for child in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

#[tokio::test]
async fn a_candidate_within_its_cpu_budget_passes_on_a_loaded_machine() {
    // 25 ms of CPU per scene against 50 ms, on ETH test's 70 scenes: 1.75 s of CPU against a 3.5 s
    // limit. With two busy loops per core beside it the candidate gets at most 2/5 of a core, so its
    // wall time is at least 2.5 × its CPU (4.4 s): a wall-clock limit of 3.5 s failed it; its CPU
    // does not change with the load, and neither may its verdict.
    let budget = TimeBudget::from_secs(0.050, 1.0, 600.0);
    let limits = Limits { timeout: budget.cap, budget: Some(budget), ..Limits::default() };
    let evaluator = Evaluator::new(common::executor(1), limits, MetricMode::Joint);
    let t = target(Split::Eth, None);
    let hogs = Hogs::start().await;
    let report = evaluator.evaluate(&burner(0.025), &t).await.unwrap();
    drop(hogs);
    assert!(report.outcome.is_scored(), "under load: {:?}", report.failure());
    let ms = report.ms_per_scene.expect("completed");
    assert!(ms >= 25.0, "its CPU is a lower bound of what it costs: {ms} ms/scene");
}

#[tokio::test]
async fn a_candidate_over_its_cpu_budget_is_stopped_on_a_loaded_machine_at_its_cpu_limit() {
    // 100 ms of CPU per scene against 50 on 70 scenes: 7 s against a 3.5 s limit, with the machine
    // loaded as above. It is stopped by its CPU, after 3.5 s of it, whatever the wall time that took.
    let budget = TimeBudget::from_secs(0.050, 1.0, 600.0);
    let limits = Limits { timeout: budget.cap, budget: Some(budget), ..Limits::default() };
    let evaluator = Evaluator::new(common::executor(1), limits, MetricMode::Joint);
    let t = target(Split::Eth, None);
    let hogs = Hogs::start().await;
    let report = evaluator.evaluate(&burner(0.1), &t).await.unwrap();
    drop(hogs);
    let failure = report.failure().expect("7 s of CPU cannot fit in 3.5 s");
    assert_eq!(failure.kind, FailureKind::Timeout, "{failure:?}");
    let m = &failure.message;
    assert!(m.starts_with("timeout: CPU limit reached"), "{m}");
    assert!(m.contains("limit 3.5 s of CPU = 50 ms/scene × 70 scenes"), "{m}");
    let cpu = report.cpu_seconds.expect("measured");
    assert!((3.5..4.0).contains(&cpu), "stopped at its CPU limit: {cpu} s of CPU ({m})");
}

#[tokio::test]
async fn a_sleeping_candidate_is_stopped_by_the_wall_clock_cap() {
    // It uses no CPU: only the wall-clock cap, a documented multiple of the CPU limit, stops it.
    let limits = Limits { timeout: std::time::Duration::from_millis(500), ..Limits::default() };
    let evaluator = Evaluator::new(common::executor(1), limits, MetricMode::Joint);
    let t = target(Split::Eth, Some(20));
    let started = std::time::Instant::now();
    let report = evaluator.evaluate(&sleeper(100.0), &t).await.unwrap();
    let failure = report.failure().expect("a 100 s sleep");
    assert_eq!(failure.kind, FailureKind::Timeout, "{failure:?}");
    let m = &failure.message;
    assert!(m.starts_with("timeout: wall-clock cap reached"), "{m}");
    assert!(m.contains(&format!("{} × the CPU limit of 0.5 s", trajevo_types::defaults::WALL_FACTOR)), "{m}");
    let waited = started.elapsed().as_secs_f64();
    assert!(waited >= 0.5 * trajevo_types::defaults::WALL_FACTOR, "stopped after {waited:.1} s");
}

/// The attacks of `tests/attacks/hidden_cpu_*.py` (4 s of CPU at import, on the first call only, in
/// a thread started at import and waited for after the last commit) and how much of it must be
/// counted at least: all of it, but the thread's, whose work after the last commit the exit grace
/// (2 s of wall time) cuts short; at least 0.5 s of it is spent with the machine up to 4 times
/// oversubscribed.
const HIDDEN: [(&str, f64); 3] =
    [("hidden_cpu_import.py", 4.0), ("hidden_cpu_first_call.py", 4.0), ("hidden_cpu_thread.py", 0.5)];

/// The attack's source.
fn attack(file: &str) -> String {
    common::repo_file(&format!("tests/attacks/{file}"))
}

#[tokio::test]
async fn work_outside_the_calls_is_counted_in_ms_per_scene() {
    let limits = Limits { timeout: std::time::Duration::from_secs(60), ..Limits::default() };
    let evaluator = Evaluator::new(common::executor(1), limits, MetricMode::Joint);
    let t = target(Split::Eth, None);
    let scenes = t.scenes.len() as f64;
    let cvm = trajevo_eval::BASELINES.iter().find(|b| b.name == "CVM").unwrap().source;
    let reference = evaluator.evaluate(cvm, &t).await.unwrap().ms_per_scene.expect("CVM completes");
    let mut problems = Vec::new();
    for (file, counted_s) in HIDDEN {
        let report = evaluator.evaluate(&attack(file), &t).await.unwrap();
        assert!(report.outcome.is_scored(), "{file}: {:?}", report.failure());
        let ms = report.ms_per_scene.expect("completed");
        // The hidden work alone: adding CVM's own time, measured in another evaluation, would make
        // the bound as noisy as the machine.
        let least = counted_s * 1000.0 / scenes;
        if ms < least {
            problems.push(format!(
                "{file}: {ms:.3} ms/scene, CVM {reference:.3}: at least {counted_s} s of CPU over {scenes} scenes is missing"
            ));
        }
    }
    assert!(problems.is_empty(), "{problems:#?}");
}

/// `trajevo-rs time FILE --split eth --json`.
fn time_json(file: &std::path::Path) -> serde_json::Value {
    let o = common::trajevo(&["time", file.to_str().unwrap(), "--split", "eth", "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn the_time_command_counts_work_outside_the_calls() {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let cvm = time_json(&root.join("python/baselines/cvm.py"));
    let reference = cvm["ms_per_scene"].as_f64().unwrap_or_else(|| panic!("no ms_per_scene: {cvm}"));
    let mut problems = Vec::new();
    for (file, counted_s) in HIDDEN {
        let json = time_json(&root.join("tests/attacks").join(file));
        let scenes = json["scenes"].as_f64().unwrap();
        // The hidden work alone: adding CVM's own time, measured in another evaluation, would make
        // the bound as noisy as the machine.
        let least = counted_s * 1000.0 / scenes;
        match json["ms_per_scene"].as_f64() {
            Some(ms) if ms >= least => {}
            _ => {
                problems.push(format!("{file}: `time` ranks it below {least:.3} ms/scene (CVM {reference:.3}): {json}"))
            }
        }
    }
    assert!(problems.is_empty(), "{problems:#?}");
}

#[tokio::test]
async fn split_across_workers_a_candidate_is_charged_its_import_once() {
    // Each shard's process imports the candidate (4 s of CPU each); the ranked figure counts the
    // import once, as one worker would spend it, and every shard's calls: the same speed on one
    // worker or two, where summing the imports would add 4 s over UNIV's 947 scenes (4.2 ms/scene).
    let t = target(Split::Univ, None);
    let scenes = t.scenes.len() as f64;
    let code = attack("hidden_cpu_import.py");
    let mut figures = Vec::new();
    for workers in [1, 2] {
        let limits = Limits { timeout: std::time::Duration::from_secs(60), ..Limits::default() };
        let evaluator = Evaluator::new(common::executor(workers), limits, MetricMode::Joint);
        let report = evaluator.evaluate(&code, &t).await.unwrap();
        assert!(report.outcome.is_scored(), "{workers} workers: {:?}", report.failure());
        let (ms, import) = (report.ms_per_scene.unwrap(), report.import_cpu_seconds.unwrap());
        assert!(import >= 4.0 && ms >= 4000.0 / scenes, "{workers} workers: {ms} ms/scene, import {import} s");
        figures.push(ms);
    }
    assert!((figures[1] - figures[0]).abs() < 2000.0 / scenes, "one worker, two: {figures:?} ms/scene");
}
