//! The search on an in-memory executor and a scripted variation: no Python, no data, no LLM. A
//! candidate's source says how it fares (`# value 0.5`: every prediction is 0.5, on scenes whose
//! pedestrians stand at the origin, so its J grows with the value; `# fail timeout`: it fails so;
//! `# sleep 5`: it takes 5 s of tokio time first; `# val 0.3`: its value on the validation scenes,
//! which have four pedestrians where the others have three).

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use trajevo_config::Config;
use trajevo_data::{Part, Row, SceneSet, Split, build_scenes};
use trajevo_eval::{EvalTarget, Evaluator};
use trajevo_llm::{ChatResponse, CostMeter, LlmError, Message};
use trajevo_metrics::MetricMode;
use trajevo_python::{CandidateExecutor, Execution, ExecutorError, Failure, FailureKind, Limits, ObsBatch, RunOutcome};
use trajevo_types::Fitness;

use super::*;
use crate::manifest::RunManifest;
use crate::variation::{Asked, Context, Pair, Parent, Reply};

/// Scenes of `agents` pedestrians standing at the origin for `frames` frames (`frames - 19` scenes).
fn scenes(frames: usize, agents: usize) -> SceneSet {
    scenes_of("made-up.txt", frames, agents)
}

fn scenes_of(file: &str, frames: usize, agents: usize) -> SceneSet {
    let rows: Vec<Row> = (0..frames)
        .flat_map(|f| (0..agents).map(move |a| Row { frame: f as f64 * 10.0, ped: a as f64, x: 0.0, y: 0.0, line: 0 }))
        .collect();
    build_scenes(&rows, Path::new(file)).unwrap()
}

/// How a source fares, by its marker lines.
#[derive(Debug, Default)]
struct Fake {
    /// Every execution: the source and how many scenes it was given.
    runs: Mutex<Vec<(String, usize)>>,
}

impl Fake {
    fn runs_of(&self, marker: &str) -> Vec<usize> {
        self.runs.lock().unwrap().iter().filter(|(s, _)| s.contains(marker)).map(|r| r.1).collect()
    }

    fn total(&self) -> usize {
        self.runs.lock().unwrap().len()
    }
}

fn marker<'a>(source: &'a str, name: &str) -> Option<&'a str> {
    source.lines().find_map(|l| l.trim().strip_prefix(&format!("# {name} ")))
}

/// The executor the evaluator owns, sharing its record with the test.
struct Shared(Arc<Fake>);

impl CandidateExecutor for Shared {
    type Predictions = Vec<f32>;

    async fn execute(
        &self,
        source: &str,
        batch: &Arc<ObsBatch>,
        _limits: &Limits,
    ) -> Result<Execution<Vec<f32>>, ExecutorError> {
        self.0.runs.lock().unwrap().push((source.to_string(), batch.agents.len()));
        if let Some(seconds) = marker(source, "sleep") {
            tokio::time::sleep(Duration::from_secs(seconds.parse().unwrap())).await;
        }
        if let Some(kind) = marker(source, "fail") {
            let kind = FailureKind::parse(kind).unwrap();
            let failure = Failure { kind, message: format!("made to fail ({kind})") };
            return Ok(Execution {
                outcome: RunOutcome { failure: Some(failure), ..Default::default() },
                predictions: None,
            });
        }
        let on_val = batch.agents.iter().all(|&a| a == 4);
        let value: f32 = match (on_val, marker(source, "val")) {
            (true, Some(v)) => v.parse().unwrap(),
            _ => marker(source, "value").map_or(1.0, |v| v.parse().unwrap()),
        };
        // `# small x`: its value on scenes of two pedestrians (`small.txt`, a second scene group).
        let small: Option<f32> = marker(source, "small").map(|v| v.parse().unwrap());
        let mut predictions = vec![value; batch.prediction_len()];
        if let Some(small) = small {
            let mut at = 0;
            for &a in batch.agents.iter() {
                let len = batch.prediction_len() / batch.agents.iter().map(|&a| a as usize).sum::<usize>() * a as usize;
                if a == 2 {
                    predictions[at..at + len].fill(small);
                }
                at += len;
            }
        }
        // `# queue s`: as if it had waited s seconds for a worker; `# call s`: its process used s
        // seconds of CPU (and twice that on the wall clock).
        let queue_seconds = marker(source, "queue").map_or(0.0, |v| v.parse().unwrap());
        let call_seconds = marker(source, "call").map_or(0.0, |v| v.parse().unwrap());
        let outcome = RunOutcome {
            scenes_done: batch.agents.len(),
            call_seconds: Some(call_seconds),
            cpu_seconds: Some(call_seconds),
            import_cpu_seconds: Some(0.0),
            wall_seconds: 2.0 * call_seconds,
            queue_seconds,
            ..Default::default()
        };
        Ok(Execution { outcome, predictions: Some(predictions) })
    }
}

/// A candidate's source with its markers.
fn source(markers: &str) -> String {
    format!("{markers}\ndef predict_trajectory(t):\n    return t\n")
}

type Script = dyn Fn(&str) -> Result<Option<String>, LlmError> + Send + Sync;

/// Answers each code call by `script(key)` (`None`: an answer without code), each reflection with a
/// hint; counts its calls.
struct Scripted {
    script: Box<Script>,
    calls: AtomicUsize,
}

impl Scripted {
    fn new(script: impl Fn(&str) -> Result<Option<String>, LlmError> + Send + Sync + 'static) -> Scripted {
        Scripted { script: Box::new(script), calls: AtomicUsize::new(0) }
    }

    fn answer(&self, key: &str, code: bool) -> Asked {
        self.calls.fetch_add(1, Ordering::SeqCst);
        let reply = if code {
            (self.script)(key).map(|code| {
                let content = match code {
                    Some(code) => format!("Here it is.\n```python\n{code}```\n"),
                    None => "No code today.".into(),
                };
                Reply::Answer(ChatResponse { content, attempts: 1, prompt_tokens: 5, ..ChatResponse::default() })
            })
        } else {
            Ok(Reply::Answer(ChatResponse { content: "Keep it simple.".into(), attempts: 1, ..Default::default() }))
        };
        Asked { model: "scripted".into(), prompt: vec![Message::user(key)], reply }
    }
}

impl Variation for Scripted {
    async fn initial(&self, key: &str, _seed: &Parent<'_>, _ctx: &Context) -> Asked {
        self.answer(key, true)
    }
    async fn reflect(&self, key: &str, _pair: &Pair<'_>, _ctx: &Context) -> Asked {
        self.answer(key, false)
    }
    async fn crossover(&self, key: &str, _pair: &Pair<'_>, _hints: Option<&str>, _ctx: &Context) -> Asked {
        self.answer(key, true)
    }
    async fn long_term(&self, key: &str, _previous: &str, _short_term: &[String], _ctx: &Context) -> Asked {
        self.answer(key, false)
    }
    async fn mutate(&self, key: &str, _long_term: &str, _base: &Parent<'_>, _ctx: &Context) -> Asked {
        self.answer(key, true)
    }
}

/// A variation that must not be asked (every answer is in the journal).
struct Unreachable;

impl Variation for Unreachable {
    async fn initial(&self, key: &str, _seed: &Parent<'_>, _ctx: &Context) -> Asked {
        panic!("asked {key}")
    }
    async fn reflect(&self, key: &str, _pair: &Pair<'_>, _ctx: &Context) -> Asked {
        panic!("asked {key}")
    }
    async fn crossover(&self, key: &str, _pair: &Pair<'_>, _hints: Option<&str>, _ctx: &Context) -> Asked {
        panic!("asked {key}")
    }
    async fn long_term(&self, key: &str, _previous: &str, _short_term: &[String], _ctx: &Context) -> Asked {
        panic!("asked {key}")
    }
    async fn mutate(&self, key: &str, _long_term: &str, _base: &Parent<'_>, _ctx: &Context) -> Asked {
        panic!("asked {key}")
    }
}

const CONFIG: &str = "[run]\nsplit = \"eth\"\nbudget = 14\nseed = 4\n[evolution]\npop_size = 4\ninit_pop_size = 4\n";

fn config(extra: &str) -> Config {
    Config::parse(&format!("{CONFIG}{extra}"), Path::new("t.toml")).unwrap()
}

struct Harness {
    fake: Arc<Fake>,
    notices: Arc<Mutex<Vec<String>>>,
    /// The fitness part: one group (`made-up`) unless a test adds another.
    fitness: Mutex<Option<SceneSet>>,
}

impl Harness {
    fn new() -> Harness {
        Harness { fake: Arc::new(Fake::default()), notices: Arc::default(), fitness: Mutex::new(None) }
    }

    fn search<V: Variation>(&self, config: &Config, variation: V, run: RunDir) -> Search<V, Shared> {
        let notices = self.notices.clone();
        let progress: ProgressFn = Arc::new(move |p| {
            if let Progress::Notice(n) = p {
                notices.lock().unwrap().push(n);
            }
        });
        Search::new(SearchSetup {
            config: config.clone(),
            variation,
            meter: Arc::new(CostMeter::new(0.0, 0.0, None)),
            evaluator: Evaluator::new(Shared(self.fake.clone()), Limits::default(), MetricMode::Joint),
            fitness: EvalTarget::new(
                Split::Eth,
                Part::Train,
                self.fitness.lock().unwrap().clone().unwrap_or_else(|| scenes(30, 3)),
            ),
            test: EvalTarget::new(Split::Eth, Part::Test, scenes(24, 2)),
            // Four pedestrians a scene, where the fitness scenes have three: `# val x` tells them apart.
            validation: (config.evolution.validation == trajevo_config::Validation::Val)
                .then(|| EvalTarget::new(Split::Eth, Part::Val, scenes(24, 4))),
            run,
            seed_code: source("# value 2.0"),
            progress,
        })
        .unwrap()
    }
}

fn new_run(dir: &Path, config: &Config) -> RunDir {
    RunDir::create(dir, "t", &config.to_toml(), &RunManifest::sample(), "run").unwrap()
}

fn events(run: &RunDir) -> Vec<Event> {
    run.entries().into_iter().map(|e| e.event).collect()
}

fn candidates(run: &RunDir) -> Vec<CandidateRecord> {
    events(run)
        .into_iter()
        .filter_map(|e| match e {
            Event::Candidate(r) => Some(r),
            _ => None,
        })
        .collect()
}

/// Children get better by their place: a mutant of generation g is `0.1 * m`-ish below 1.
fn improving(key: &str) -> Result<Option<String>, LlmError> {
    let n: f64 = key.rsplit('/').next().unwrap().parse().unwrap();
    let g: f64 = key.strip_prefix('g').and_then(|k| k.split('/').next()).map_or(0.0, |g| g.parse().unwrap());
    Ok(Some(source(&format!("# value {}", 1.0 / (1.0 + g + 0.1 * n)))))
}

#[tokio::test(start_paused = true)]
async fn the_journal_records_queue_wait_run_time_and_speed_apart() {
    let dir = tempfile::tempdir().unwrap();
    let h = Harness::new();
    let config = config("");
    // Every child is the same code: the first evaluates it, the others share that evaluation.
    let child = source("# value 0.5\n# queue 0.25\n# call 1.1");
    let search = h.search(&config, Scripted::new(move |_| Ok(Some(child.clone()))), new_run(dir.path(), &config));
    search.run().await.unwrap();
    let records = candidates(search.run_dir());
    let fitness_scenes = 11.0; // scenes(30, 3)
    let seed = records.iter().find(|r| r.origin == Origin::Seed).unwrap();
    assert_eq!(seed.queue_seconds, Some(0.0), "{seed:?}");
    assert!(seed.run_seconds.is_some_and(|r| r >= 0.0), "{seed:?}");
    let children: Vec<_> = records.iter().filter(|r| r.origin != Origin::Seed).collect();
    let own: Vec<_> = children.iter().filter(|r| !r.cached).collect();
    assert_eq!(own.len(), 1, "one evaluation of the shared code: {children:?}");
    assert_eq!(own[0].queue_seconds, Some(0.25));
    let run = own[0].run_seconds.unwrap();
    assert!(run >= 0.0 && run <= own[0].seconds, "{:?}", own[0]);
    assert_eq!((own[0].cpu_seconds, own[0].wall_seconds), (Some(1.1), Some(2.2)), "{:?}", own[0]);
    for r in children.iter().filter(|r| r.cached) {
        assert_eq!((r.queue_seconds, r.run_seconds), (None, None), "a shared result ran nothing itself: {r:?}");
        assert_eq!((r.cpu_seconds, r.wall_seconds), (None, None), "{r:?}");
    }
    for r in &children {
        let ms = r.ms_per_scene.unwrap();
        assert!((ms - 1100.0 / fitness_scenes).abs() < 1e-9, "its speed is its code's: {r:?}");
    }
    // Written as fields of the journal's candidate lines.
    let journal = std::fs::read_to_string(search.run_dir().path.join("events.jsonl")).unwrap();
    assert!(journal.contains("\"queue_seconds\":0.25") && journal.contains("\"run_seconds\":"), "{journal}");
    assert!(journal.contains("\"cpu_seconds\":1.1") && journal.contains("\"wall_seconds\":2.2"), "{journal}");
}

#[tokio::test(start_paused = true)]
async fn the_search_selects_draws_cges_and_keeps_the_elitist() {
    let dir = tempfile::tempdir().unwrap();
    let h = Harness::new();
    let config = config("");
    let search = h.search(&config, Scripted::new(improving), new_run(dir.path(), &config));
    let summary = search.run().await.unwrap();
    assert_eq!(summary.status, RunStatus::Completed);
    let run = search.run_dir();
    let records = candidates(run);
    assert_eq!(summary.evaluations as usize, records.len());
    assert!(summary.evaluations >= config.run.budget, "{summary:?}");
    // The best is the candidate of lowest J, and beats the seed.
    let best = records.iter().filter(|r| r.summary().is_some()).min_by(|a, b| a.objective().total_cmp(&b.objective()));
    assert_eq!(summary.best_id, best.unwrap().id);
    assert!(summary.best_objective.unwrap() < summary.seed_objective.unwrap());
    // Every generation drew its mutation bases from the archive of bests, with probabilities that sum
    // to 1, and only from generations that had a best.
    let draws: Vec<_> = events(run)
        .into_iter()
        .filter_map(|e| match e {
            Event::Cges { generation, archive, probabilities, picks, .. } => {
                Some((generation, archive, probabilities, picks))
            }
            _ => None,
        })
        .collect();
    assert!(!draws.is_empty());
    for (generation, archive, probabilities, picks) in &draws {
        assert_eq!(archive.len(), *generation as usize + 1);
        assert!((probabilities.iter().sum::<f64>() - 1.0).abs() < 1e-9, "{probabilities:?}");
        assert_eq!(picks.len(), config.mutants());
        assert!(picks.iter().all(|p| archive.iter().flatten().any(|a| a == p)));
    }
    // Crossover children name two parents; mutants one.
    for r in &records {
        let parents = match r.origin {
            Origin::Seed => 0,
            Origin::Init | Origin::Mutation => 1,
            Origin::Crossover => 2,
        };
        assert_eq!(r.parents.len(), parents, "{r:?}");
    }
    // The test part was scored once, for the best.
    let tests: Vec<_> = events(run).into_iter().filter(|e| matches!(e, Event::Test { .. })).collect();
    assert_eq!(tests.len(), 1);
    assert!(summary.test_objective.is_some());
}

#[tokio::test(start_paused = true)]
async fn identical_code_runs_once_and_failures_become_failed_individuals() {
    let dir = tempfile::tempdir().unwrap();
    let h = Harness::new();
    let config = config("");
    let script = |key: &str| match key {
        "init/0" => Ok(None),
        "init/1" => Err(LlmError::Exhausted { last: "503 again".into(), spent: Default::default() }),
        "init/2" => Ok(Some(source("# fail syntax_error"))),
        // Every other child is one and the same source.
        _ => Ok(Some(source("# value 0.5\n# sleep 3"))),
    };
    let search = h.search(&config, Scripted::new(script), new_run(dir.path(), &config));
    let summary = search.run().await.unwrap();
    assert_eq!(summary.status, RunStatus::Completed);
    for kind in ["no_code", "llm_failed", "syntax_error"] {
        assert_eq!(summary.failures_by_kind.get(kind), Some(&1), "{kind}: {summary:?}");
    }
    // The shared source ran once (plus its test), though many children have it; the others are
    // marked cached and carry the same figures.
    let same: Vec<_> = candidates(search.run_dir()).into_iter().filter(|r| r.code_hash.is_some()).collect();
    let shared: Vec<_> = same.iter().filter(|r| r.summary().is_some_and(|s| s.objective < 1.0)).collect();
    assert!(shared.len() > 3, "{same:#?}");
    assert_eq!(shared.iter().filter(|r| !r.cached).count(), 1);
    assert!(shared.iter().all(|r| r.summary() == shared[0].summary()));
    assert_eq!(h.fake.runs_of("# value 0.5"), [11, 5, 5], "fitness once, validation once, test once");
}

#[tokio::test(start_paused = true)]
async fn hopeless_children_are_stopped_on_the_subset_and_never_become_elites() {
    let dir = tempfile::tempdir().unwrap();
    let h = Harness::new();
    let config = config("[evaluator]\nearly_stop_scenes = 4\nearly_stop_factor = 1.5\n");
    // The initial population is good; every later child is far worse (J 14 against at most 1.4).
    let script = |key: &str| {
        Ok(Some(if key.starts_with("init/") {
            source(&format!("# value 0.{}", key.len() + 1))
        } else {
            source("# value 10")
        }))
    };
    let search = h.search(&config, Scripted::new(script), new_run(dir.path(), &config));
    let summary = search.run().await.unwrap();
    let records = candidates(search.run_dir());
    let stopped: Vec<_> =
        records.iter().filter(|r| r.failure().is_some_and(|f| f.kind == CandidateFailureKind::EarlyStopped)).collect();
    assert!(!stopped.is_empty());
    assert!(stopped.iter().all(|r| r.generation > 0 && r.failure().unwrap().message.contains("partial J")));
    assert!(!stopped.iter().any(|r| r.id == summary.best_id));
    // The hopeless source ran on the 4-scene subset only; the initial population (no bar yet) on all 11.
    assert_eq!(h.fake.runs_of("# value 10"), [4]);
    assert!(h.fake.runs_of("# value 0.").iter().all(|&n| n == 11 || n == 5));
}

#[tokio::test(start_paused = true)]
async fn a_resumed_search_takes_every_answer_and_evaluation_from_the_journal() {
    let dir = tempfile::tempdir().unwrap();
    let config = config("");
    let first = Harness::new();
    let search = first.search(&config, Scripted::new(improving), new_run(dir.path(), &config));
    let before = search.run().await.unwrap();
    let path = search.run_dir().path.clone();
    drop(search);
    let ran = first.fake.total();

    // Resumed: nothing is asked and nothing runs again but the test (a completed test is kept).
    let again = Harness::new();
    let run =
        RunDir::open(&path, "resume", false).unwrap().continue_run(&RunManifest::sample(), &[], "resume").unwrap();
    let search = again.search(&config, Unreachable, run);
    let after = search.run().await.unwrap();
    assert_eq!(again.fake.total(), 0, "ran again: {:?}", again.fake.runs.lock().unwrap());
    assert!(ran > 0);
    assert!(again.notices.lock().unwrap().iter().all(|n| !n.contains("decides otherwise")));
    assert_eq!(
        (after.best_id.as_str(), after.best_objective, after.evaluations, after.test_objective),
        (before.best_id.as_str(), before.best_objective, before.evaluations, before.test_objective)
    );
    assert_eq!(after.invocations, 2);
}

#[tokio::test(start_paused = true)]
async fn a_permanent_llm_error_raises_the_stop_flag_and_skips_the_test() {
    let dir = tempfile::tempdir().unwrap();
    let h = Harness::new();
    let config = config("");
    let calls = Arc::new(AtomicUsize::new(0));
    let counted = calls.clone();
    let script = move |key: &str| {
        if key.starts_with("g1/") && counted.fetch_add(1, Ordering::SeqCst) >= 1 {
            return Err(LlmError::Permanent { status: 401, message: "bad key".into(), hint: "fix it".into() });
        }
        improving(key)
    };
    let search = h.search(&config, Scripted::new(script), new_run(dir.path(), &config));
    let summary = search.run().await.unwrap();
    assert_eq!(summary.status, RunStatus::LlmError);
    assert!(summary.stop_reason.as_deref().unwrap().contains("bad key"));
    assert!(h.notices.lock().unwrap().iter().any(|n| n.starts_with("stopping:")));
    let events = events(search.run_dir());
    assert!(!events.iter().any(|e| matches!(e, Event::Test { .. })));
    // No generation after the stop.
    assert!(!events.iter().any(|e| matches!(e, Event::Generation { generation: 2, .. })));
    // The failing call is not journaled (a resumed run makes it again), nor any after it.
    let code_calls =
        |e: &&Event| matches!(e, Event::Llm { key, .. } if key.starts_with("g1/") && !key.contains("reflect"));
    assert_eq!(events.iter().filter(code_calls).count(), 1);
}

#[tokio::test(start_paused = true)]
async fn a_failing_seed_ends_the_search_before_any_call() {
    let dir = tempfile::tempdir().unwrap();
    let h = Harness::new();
    let config = config("");
    // The variation panics when asked: the seed is scored before any call.
    let mut search = h.search(&config, Unreachable, new_run(dir.path(), &config));
    search.seed_code = source("# fail timeout");
    match search.run().await {
        Err(EvolveError::SeedFailed(f)) => assert_eq!(f.kind, CandidateFailureKind::Run(FailureKind::Timeout)),
        other => panic!("{other:?}"),
    }
    // The reference (CVM) on the fitness part, then the seed.
    assert_eq!(h.fake.total(), 2);
}

/// Finalists of a search whose fitness and validation disagree: `g0-init0` is the best by fitness but
/// poor on validation, `g0-init1` second by fitness and best on validation.
fn validation_script(key: &str) -> Result<Option<String>, LlmError> {
    Ok(Some(match key {
        "init/0" => source("# value 0.2\n# val 3.0"),
        "init/1" => source("# value 0.3\n# val 0.1"),
        _ => source("# value 0.9"),
    }))
}

#[tokio::test(start_paused = true)]
async fn the_final_best_is_the_finalist_best_on_validation() {
    let dir = tempfile::tempdir().unwrap();
    let h = Harness::new();
    let config = config("validation_top = 3\n");
    let search = h.search(&config, Scripted::new(validation_script), new_run(dir.path(), &config));
    let summary = search.run().await.unwrap();
    let events = events(search.run_dir());
    let validated: Vec<&str> = events
        .iter()
        .filter_map(|e| match e {
            Event::Validation { id, .. } => Some(id.as_str()),
            _ => None,
        })
        .collect();
    // The top 3 distinct codes by fitness: the two inits, then the first of the 0.9 ones by generation
    // and id; each validated once.
    assert_eq!(validated.len(), 3, "{validated:?}");
    assert!(validated.contains(&"g0-init0") && validated.contains(&"g0-init1"), "{validated:?}");
    let pick = events.iter().position(|e| matches!(e, Event::FinalPick { .. })).expect("a final pick");
    match &events[pick] {
        Event::FinalPick { id, rule, finalists, values } => {
            assert_eq!((id.as_str(), rule.as_str()), ("g0-init1", "validation"));
            assert_eq!(finalists[..2], ["g0-init0".to_string(), "g0-init1".to_string()]);
            assert!(values[1].unwrap() < values[0].unwrap());
        }
        _ => unreachable!(),
    }
    // The test part is opened only after the pick: the pick's test, then the other finalists'.
    let first_test = events.iter().position(|e| matches!(e, Event::Test { .. } | Event::FinalistTest { .. })).unwrap();
    assert!(first_test > pick);
    assert!(matches!(&events[first_test], Event::Test { id, .. } if id == "g0-init1"));
    let others = events.iter().filter(|e| matches!(e, Event::FinalistTest { .. })).count();
    assert_eq!(others, 2);
    assert_eq!(summary.best_id, "g0-init1");
    // The elitist by fitness stays g0-init0 in the generation records.
    assert!(events.iter().any(|e| matches!(e, Event::Generation { best_id: Some(b), .. } if b == "g0-init0")));
    // A resumed walk decides the same and scores nothing again.
    let path = search.run_dir().path.clone();
    drop(search);
    let again = Harness::new();
    let run =
        RunDir::open(&path, "resume", false).unwrap().continue_run(&RunManifest::sample(), &[], "resume").unwrap();
    let resumed = again.search(&config, Unreachable, run).run().await.unwrap();
    assert_eq!(resumed.best_id, "g0-init1");
    assert_eq!(again.fake.total(), 0, "evaluated again: {:?}", again.fake.runs.lock().unwrap());
    assert!(again.notices.lock().unwrap().iter().all(|n| !n.contains("decides otherwise")), "{:?}", again.notices);
}

#[tokio::test(start_paused = true)]
async fn without_validation_the_final_best_is_the_best_by_fitness() {
    let dir = tempfile::tempdir().unwrap();
    let h = Harness::new();
    let config = config("validation = \"none\"\n");
    let search = h.search(&config, Scripted::new(validation_script), new_run(dir.path(), &config));
    let summary = search.run().await.unwrap();
    let events = events(search.run_dir());
    assert!(!events.iter().any(|e| matches!(e, Event::Validation { .. } | Event::FinalistTest { .. })));
    assert!(
        events.iter().any(|e| matches!(e, Event::FinalPick { id, rule, .. } if id == "g0-init0" && rule == "fitness"))
    );
    assert_eq!(summary.best_id, "g0-init0");
}

/// A specialist (good on the big group, bad on the small one) and a generalist: `pooled` prefers
/// the first, `worst` the second, in selection and in the final pick.
#[tokio::test(start_paused = true)]
async fn the_aggregation_decides_which_candidate_is_best() {
    for (aggregation, best) in [("pooled", "g0-init0"), ("worst", "g0-init1"), ("macro", "g0-init1")] {
        let dir = tempfile::tempdir().unwrap();
        let h = Harness::new();
        let mut fitness = scenes_of("big.txt", 30, 3);
        fitness.append(scenes_of("small.txt", 22, 2));
        *h.fitness.lock().unwrap() = Some(fitness);
        let config = config(&format!("validation = \"none\"\nfitness = \"{aggregation}\"\n"));
        let script = |key: &str| {
            Ok(Some(match key {
                // J is the value × √2. Specialist: 11 big scenes at 0.3, 3 small at 1.0 (pooled 0.45,
                // macro 0.65, worst 1.0 of CVM); generalist: 0.6 everywhere.
                "init/0" => source("# value 0.3\n# small 1.0"),
                "init/1" => source("# value 0.6"),
                _ => source("# value 1.5"),
            }))
        };
        let search = h.search(&config, Scripted::new(script), new_run(dir.path(), &config));
        let summary = search.run().await.unwrap();
        assert_eq!(summary.best_id, best, "{aggregation}");
        let records = candidates(search.run_dir());
        let specialist = records.iter().find(|r| r.id == "g0-init0").unwrap();
        // Every aggregation is journaled, whichever the run uses; the groups too.
        assert_eq!(specialist.fitness.len(), Fitness::ALL.len(), "{:?}", specialist.fitness);
        assert_eq!(specialist.groups.iter().map(|g| g.group.as_str()).collect::<Vec<_>>(), ["big", "small"]);
        assert_eq!(specialist.fitness[&Fitness::Pooled], specialist.summary().unwrap().objective);
        let ev = events(search.run_dir());
        let reference = ev.iter().find_map(|e| match e {
            Event::Reference { groups, part, .. } if *part == Part::Train => Some(groups.clone()),
            _ => None,
        });
        let reference = reference.expect("the reference is journaled");
        let worst = Fitness::Worst.aggregate(&specialist.groups, &reference).unwrap();
        assert_eq!(specialist.fitness[&Fitness::Worst], worst);
    }
}
