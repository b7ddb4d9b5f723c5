//! The search as a library, with a scripted LLM: identical code is evaluated once, answers without code
//! are failed individuals, and a permanent LLM error stops the run without a test evaluation.

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use trajevo_config::Config;
use trajevo_data::{Part, Split, load_split};
use trajevo_eval::{BASELINES, EvalTarget};
use trajevo_evolve::{Event, LlmVariation, RunDir, RunManifest, Search, SearchSetup, read_journal};
use trajevo_llm::{ChatRequest, ChatResponse, CostMeter, LlmClient, LlmError};

/// Answers by a script: `code` for code prompts (`late_code`, when set, for crossover and mutation),
/// hints for reflections; fails permanently from call `fail_from` on.
struct Scripted {
    code: String,
    late_code: Option<String>,
    calls: AtomicUsize,
    fail_from: usize,
}

impl LlmClient for Scripted {
    async fn chat(&self, request: ChatRequest) -> Result<ChatResponse, LlmError> {
        let n = self.calls.fetch_add(1, Ordering::SeqCst);
        if n >= self.fail_from {
            return Err(LlmError::Permanent { status: 401, message: "bad key".into(), hint: "fix it".into() });
        }
        let content = match request.label.as_str() {
            "reflection" => "Keep it simple.".to_string(),
            // Every other init answer has no code.
            "init" if n % 2 == 1 => "No code today, sorry.".to_string(),
            "init" => format!("```python\n{}```", self.code),
            _ => format!("```python\n{}```", self.late_code.as_ref().unwrap_or(&self.code)),
        };
        Ok(ChatResponse { content, prompt_tokens: 10, completion_tokens: 10, attempts: 1, ..ChatResponse::default() })
    }
}

async fn search(fail_from: usize, dir: &std::path::Path) -> trajevo_evolve::RunSummary {
    search_with(fail_from, None, "", dir).await
}

async fn search_with(
    fail_from: usize,
    late_code: Option<String>,
    extra: &str,
    dir: &std::path::Path,
) -> trajevo_evolve::RunSummary {
    let text = format!(
        "[run]\nsplit = \"eth\"\nbudget = 20\n[data]\nmax_scenes_per_file = 10\n[evolution]\nvalidation = \"none\"\n\
         [evaluator]\nworkers = 1\n{extra}"
    );
    let config = Config::parse(&text, std::path::Path::new("t.toml")).unwrap();
    let root = common::data_dir();
    let fitness = EvalTarget::new(Split::Eth, Part::Train, trajevo_evolve::fitness_scenes(&config, &root).unwrap());
    let test = EvalTarget::new(Split::Eth, Part::Test, load_split(&root, Split::Eth, Part::Test).unwrap());
    let cvm_s = BASELINES.iter().find(|b| b.name == "CVM-S").unwrap().source.to_string();
    let llm = Scripted { code: cvm_s, late_code, calls: AtomicUsize::new(0), fail_from };
    let meter = Arc::new(CostMeter::new(0.0, 0.0, None));
    let evaluator = common::evaluator(1, Duration::from_secs(20));
    let seed = BASELINES.iter().find(|b| b.name == "CVM").unwrap().source.to_string();
    let manifest = RunManifest::new(&config, &root, &fitness, &test, None, &seed).unwrap();
    let run = RunDir::create(dir, "t", &config.to_toml(), &manifest, "run").unwrap();
    let variation = LlmVariation::new(llm, &config);
    let search = Search::new(SearchSetup {
        config,
        variation,
        meter,
        evaluator,
        fitness,
        test,
        validation: None,
        run,
        seed_code: seed,
        progress: Arc::new(|_| {}),
    })
    .unwrap();
    search.run().await.unwrap()
}

fn journal(dir: &std::path::Path) -> Vec<Event> {
    let run = std::fs::read_dir(dir).unwrap().next().unwrap().unwrap().path();
    let text = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
    assert!(read_journal(&run.join("events.jsonl")).unwrap().skipped_lines.is_empty());
    // Lines carry their time and checksum besides the event's fields.
    text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn candidates(dir: &std::path::Path) -> Vec<trajevo_evolve::CandidateRecord> {
    journal(dir)
        .into_iter()
        .filter_map(|e| match e {
            Event::Candidate(r) => Some(r),
            _ => None,
        })
        .collect()
}

#[tokio::test]
async fn identical_code_is_evaluated_once_and_answers_without_code_fail() {
    let dir = tempfile::tempdir().unwrap();
    let summary = search(usize::MAX, dir.path()).await;
    assert_eq!(summary.status, "completed");
    let records = candidates(dir.path());
    let with_code: Vec<_> = records.iter().filter(|r| r.code_hash.is_some() && r.id != "seed").collect();
    // Every LLM-written candidate is the same CVM-S: one evaluation, the rest cached.
    assert!(with_code.len() > 5);
    assert_eq!(with_code.iter().filter(|r| !r.cached).count(), 1, "{with_code:#?}");
    assert!(with_code.iter().all(|r| r.summary() == with_code[0].summary()));
    // Init answers without code are failed individuals that count.
    assert_eq!(summary.failures_by_kind.get("no_code"), Some(&4));
    assert_eq!(summary.evaluations as usize, records.len());
    // CVM-S beats CVM.
    assert!(summary.best_objective < summary.seed_objective);
}

#[tokio::test]
async fn a_permanent_llm_error_stops_the_run_without_test_peeking() {
    let dir = tempfile::tempdir().unwrap();
    let summary = search(3, dir.path()).await;
    assert_eq!(summary.status, "llm_error");
    assert!(summary.stop_reason.as_deref().unwrap().contains("bad key"));
    let events = journal(dir.path());
    assert!(!events.iter().any(|e| matches!(e, Event::Test { .. })));
    // The failing call is not journaled (a resumed run makes it again, after the fix).
    let llm = events.iter().filter(|e| matches!(e, Event::Llm { .. })).count();
    assert_eq!(llm, 3);
}

#[tokio::test]
async fn hopeless_candidates_are_stopped_early_and_never_become_elites() {
    let dir = tempfile::tempdir().unwrap();
    // Crossover and mutation children predict the origin: hopeless.
    let zeros =
        "import numpy as np\ndef predict_trajectory(t):\n    return np.zeros((20, len(t), 12, 2))\n".to_string();
    let summary =
        search_with(usize::MAX, Some(zeros), "early_stop_scenes = 5\nearly_stop_factor = 1.5\n", dir.path()).await;
    assert_eq!(summary.status, "completed");
    let early = summary.failures_by_kind.get("early_stopped").copied().unwrap_or(0);
    assert!(early > 0, "{summary:?}");
    let records = candidates(dir.path());
    let stopped: Vec<_> =
        records.iter().filter(|r| r.failure().is_some_and(|f| f.kind.as_str() == "early_stopped")).collect();
    assert!(stopped.iter().all(|r| r.summary().is_none() && r.failure().unwrap().message.contains("partial J")));
    assert!(!stopped.iter().any(|r| r.id == summary.best_id));
}
