use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use trajevo_config::Config;
use trajevo_data::{Part, Split};
use trajevo_metrics::MetricMode;
use trajevo_python::Failure;

use crate::failure::CandidateFailure;
use crate::status::RunStatus;

use crate::journal::{CandidateRecord, Entry, Event, Extent, Shortfall, value_of};
use trajevo_types::{Fitness, GroupFigures};

/// `summary.json`: what a run achieved and what it cost, computed from its whole journal (every
/// invocation), so a resumed run's summary is the one an uninterrupted run would have written.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunSummary {
    /// `completed`, `cost_cap`, `llm_error` (a permanent error: fix the config), `llm_unavailable`
    /// (the provider kept failing: resume later; see `stop_reason` for both), `test_failed` (see
    /// `test_failure`) or `interrupted`.
    pub status: RunStatus,
    pub stop_reason: Option<String>,
    pub run_dir: String,
    pub split: Split,
    pub fitness_part: Part,
    pub fitness_scenes: usize,
    pub metric: MetricMode,
    /// `null` until the seed is scored.
    pub seed_objective: Option<f64>,
    pub best_id: String,
    /// `null` until a candidate is scored.
    pub best_objective: Option<f64>,
    pub best_min_ade: Option<f64>,
    pub best_min_fde: Option<f64>,
    pub test_min_ade: Option<f64>,
    pub test_min_fde: Option<f64>,
    pub test_objective: Option<f64>,
    /// Figures beside the objective on the test part (`docs/protocol.md`, Metrics): JADE/JFDE, the
    /// minimum MSE, the collision rates over all samples and at the selected one. Absent in runs
    /// scored before evaluator protocol 6.
    #[serde(default)]
    pub test_jade: Option<f64>,
    #[serde(default)]
    pub test_jfde: Option<f64>,
    #[serde(default)]
    pub test_min_mse: Option<f64>,
    #[serde(default)]
    pub test_collision_rate: Option<f64>,
    #[serde(default)]
    pub test_collision_rate_selected: Option<f64>,
    /// Why the best failed on the test part (status `test_failed`).
    #[serde(default)]
    pub test_failure: Option<Failure>,
    /// Individuals created (seed, failures and cached duplicates included).
    pub evaluations: u32,
    pub generations: u32,
    pub failures_by_kind: BTreeMap<String, u64>,
    pub llm_calls: u64,
    pub llm_failed_calls: u64,
    pub llm_calls_by_operator: BTreeMap<String, u64>,
    pub retries: u64,
    pub faults_by_kind: BTreeMap<String, u64>,
    pub prompt_tokens: u64,
    pub completion_tokens: u64,
    /// Calls whose tokens are estimates (the provider reported no usage): the cost is then an estimate.
    #[serde(default)]
    pub llm_calls_tokens_estimated: u64,
    pub cost_usd: f64,
    /// Wall time of every invocation of the run (a killed one: up to its last journal line).
    pub wall_seconds: f64,
    /// `run` and `resume` invocations that worked on the run.
    #[serde(default)]
    pub invocations: u32,
    /// The aggregation selection, CGES and the final pick used (`evolution.fitness`).
    #[serde(default)]
    pub fitness: Fitness,
    /// The best's fitness by that aggregation (`best_objective` is its J).
    #[serde(default)]
    pub best_fitness: Option<f64>,
    /// How the final best was chosen: `validation` or `fitness` (absent before the run ended, and in
    /// runs made before the final pick was journaled).
    #[serde(default)]
    pub final_pick: Option<String>,
    /// The best's and the reference's (CVM's) figures per scene group of the fitness part.
    #[serde(default)]
    pub best_groups: Vec<GroupFigures>,
    #[serde(default)]
    pub reference_groups: Vec<GroupFigures>,
    /// Every scored candidate's J per scene group of the fitness part, by id (groups in the order of
    /// `reference_groups`).
    #[serde(default)]
    pub candidate_groups: BTreeMap<String, Vec<f64>>,
    /// The candidates the final pick chose from, best fitness first: fitness, validation and test.
    #[serde(default)]
    pub finalists: Vec<Finalist>,
    /// `evolution.objective`: `j`, or `pareto` (selection and CGES by the front of fitness against
    /// speed).
    #[serde(default)]
    pub objective: Option<String>,
    /// The front of fitness against measured ms per fitness scene over every scored candidate,
    /// best fitness first, whatever the objective.
    #[serde(default)]
    pub front: Vec<SpeedPoint>,
    /// The fastest candidate whose fitness is within 5% of the best (`pareto::fastest_within`).
    #[serde(default)]
    pub fastest_within_5pct: Option<SpeedPoint>,
    /// How far the journal went when this summary was written (its lines, bytes and last `h`):
    /// `resume` and `RunRecord` refuse a journal shorter than that (absent in summaries before it).
    #[serde(default)]
    pub journal: Option<Extent>,
}

/// A candidate's fitness and measured speed.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SpeedPoint {
    pub id: String,
    pub fitness: f64,
    pub ms_per_scene: Option<f64>,
}

/// A finalist's figures in the summary.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Finalist {
    pub id: String,
    /// Whether it is the final best.
    pub picked: bool,
    /// J on the fitness part, and its fitness by the run's aggregation.
    pub fitness_objective: Option<f64>,
    pub fitness: Option<f64>,
    /// J on the validation part, and the value the pick compared (the run's aggregation there).
    pub validation_objective: Option<f64>,
    pub validation: Option<f64>,
    pub validation_failure: Option<String>,
    pub test_min_ade: Option<f64>,
    pub test_min_fde: Option<f64>,
    pub test_objective: Option<f64>,
}

/// What the journal does not say, for [`RunSummary::from_entries`].
pub struct SummaryInput<'a> {
    pub status: RunStatus,
    pub stop_reason: Option<String>,
    pub run_dir: &'a Path,
    pub config: &'a Config,
    pub fitness_scenes: usize,
    /// The run's best, when the caller knows it; else the last generation's elitist, else the
    /// candidate of lowest J.
    pub best_id: Option<&'a str>,
    /// How far the journal goes ([`crate::RunDir::extent`]).
    pub journal: Option<Extent>,
}

impl RunSummary {
    /// The summary of a journal (the last record of an LLM key or candidate id wins).
    pub fn from_entries(entries: &[Entry], input: &SummaryInput<'_>) -> RunSummary {
        let mut candidates: BTreeMap<&str, &CandidateRecord> = BTreeMap::new();
        let mut order: Vec<&str> = Vec::new();
        let mut llm = BTreeMap::new();
        let (mut last_elitist, mut picked) = (None, None);
        for e in entries {
            match &e.event {
                Event::Candidate(r) if candidates.insert(&r.id, r).is_none() => order.push(&r.id),
                Event::Llm { key, .. } => {
                    llm.insert(key.as_str(), &e.event);
                }
                Event::Generation { best_id: Some(id), .. } => last_elitist = Some(id.as_str()),
                Event::FinalPick { id, .. } => picked = Some(id.as_str()),
                _ => {}
            }
        }
        let best = input.best_id.or(picked).or(last_elitist).and_then(|id| candidates.get(id).copied()).or_else(|| {
            // Ties go to the earlier candidate, as in the search.
            order.iter().map(|id| candidates[id]).filter(|r| r.summary().is_some()).fold(
                None,
                |best: Option<&CandidateRecord>, r| match best {
                    Some(b) if b.objective() <= r.objective() => Some(b),
                    _ => Some(r),
                },
            )
        });
        let test = best.and_then(|b| {
            entries.iter().rev().find_map(|e| match &e.event {
                Event::Test { id, outcome, .. } if *id == b.id => Some(outcome),
                _ => None,
            })
        });
        let test_summary = test.and_then(|t| t.summary());
        let mut failures_by_kind = BTreeMap::new();
        for r in candidates.values() {
            if let Some(f) = r.failure() {
                *failures_by_kind.entry(f.kind.as_str().to_string()).or_default() += 1;
            }
        }
        let (mut calls, mut failed, mut retries, mut prompt_tokens, mut completion_tokens, mut cost_usd) =
            (0, 0, 0, 0, 0, 0.0);
        let mut estimated = 0;
        let (mut by_operator, mut faults_by_kind) = (BTreeMap::new(), BTreeMap::new());
        for event in llm.values() {
            let Event::Llm {
                operator,
                error,
                attempts,
                faults,
                prompt_tokens: p,
                completion_tokens: c,
                cost_usd: d,
                tokens_estimated,
                ..
            } = event
            else {
                continue;
            };
            calls += 1;
            estimated += u64::from(*tokens_estimated);
            failed += u64::from(error.is_some());
            // Every attempt but the first is a retry (a call that gave up retried all but its last fault).
            retries += u64::from(attempts.saturating_sub(1));
            prompt_tokens += p;
            completion_tokens += c;
            cost_usd += d;
            *by_operator.entry(operator.as_str().to_string()).or_default() += 1;
            for f in faults {
                *faults_by_kind.entry(f.as_str().to_string()).or_default() += 1;
            }
        }
        let best_summary = best.and_then(|b| b.summary());
        let aggregation = input.config.evolution.fitness;
        let (mut reference_groups, mut final_pick, mut finalist_ids) = (Vec::new(), None, Vec::new());
        let (mut validations, mut tests) = (BTreeMap::new(), BTreeMap::new());
        for e in entries {
            match &e.event {
                Event::Reference { part, groups, .. } if *part == input.config.data.fitness_part => {
                    reference_groups = groups.clone()
                }
                Event::Validation { id, outcome, fitness, .. } => {
                    validations.insert(id.as_str(), (outcome, value_of(outcome.summary(), fitness, aggregation)));
                }
                Event::FinalPick { rule, finalists, .. } => {
                    final_pick = Some(rule.clone());
                    finalist_ids = finalists.clone();
                }
                Event::Test { id, outcome, .. } | Event::FinalistTest { id, outcome, .. } => {
                    tests.insert(id.as_str(), outcome);
                }
                _ => {}
            }
        }
        let finalists = finalist_ids
            .iter()
            .map(|id| {
                let record = candidates.get(id.as_str());
                let val = validations.get(id.as_str());
                let test = tests.get(id.as_str()).and_then(|t| t.summary());
                Finalist {
                    id: id.clone(),
                    picked: best.is_some_and(|b| b.id == *id),
                    fitness_objective: record.and_then(|r| r.summary()).map(|s| s.objective),
                    fitness: record.map(|r| r.fitness_value(aggregation)).filter(|v| v.is_finite()),
                    validation_objective: val.and_then(|v| v.0.summary()).map(|s| s.objective),
                    validation: val.map(|v| v.1).filter(|v| v.is_finite()),
                    validation_failure: val
                        .and_then(|v| v.0.failure())
                        .map(|f| trajevo_types::cap_text(&f.to_string()).into_owned()),
                    test_min_ade: test.map(|t| t.min_ade),
                    test_min_fde: test.map(|t| t.min_fde),
                    test_objective: test.map(|t| t.objective),
                }
            })
            .collect();
        // Scored candidates in journal order, for the front (ties in the front keep that order).
        let scored: Vec<&CandidateRecord> =
            order.iter().map(|id| candidates[id]).filter(|r| r.summary().is_some()).collect();
        let points: Vec<crate::pareto::Point> = scored
            .iter()
            .map(|r| crate::pareto::Point { fitness: r.fitness_value(aggregation), ms_per_scene: r.ms_per_scene })
            .collect();
        let speed = |i: usize| SpeedPoint {
            id: scored[i].id.clone(),
            fitness: points[i].fitness,
            ms_per_scene: points[i].ms_per_scene,
        };
        let mut front: Vec<SpeedPoint> = crate::pareto::front(&points).into_iter().map(speed).collect();
        front.sort_by(|a, b| a.fitness.total_cmp(&b.fitness).then_with(|| a.id.cmp(&b.id)));
        let fastest_within_5pct = crate::pareto::fastest_within(&points, 0.05).map(speed);
        RunSummary {
            status: input.status,
            stop_reason: input.stop_reason.clone(),
            run_dir: input.run_dir.display().to_string(),
            split: input.config.split(),
            fitness_part: input.config.data.fitness_part,
            fitness_scenes: input.fitness_scenes,
            metric: input.config.evaluator.metric,
            seed_objective: candidates.get("seed").and_then(|s| s.summary()).map(|s| s.objective),
            best_id: best.map(|b| b.id.clone()).unwrap_or_default(),
            best_objective: best_summary.map(|s| s.objective),
            best_min_ade: best_summary.map(|s| s.min_ade),
            best_min_fde: best_summary.map(|s| s.min_fde),
            test_min_ade: test_summary.map(|t| t.min_ade),
            test_min_fde: test_summary.map(|t| t.min_fde),
            test_objective: test_summary.map(|t| t.objective),
            test_jade: test_summary.and_then(|t| t.jade),
            test_jfde: test_summary.and_then(|t| t.jfde),
            test_min_mse: test_summary.and_then(|t| t.min_mse),
            test_collision_rate: test_summary.and_then(|t| t.collision_rate),
            test_collision_rate_selected: test_summary.and_then(|t| t.collision_rate_selected),
            test_failure: test.and_then(|t| t.failure().cloned()),
            evaluations: candidates.len() as u32,
            generations: candidates.values().map(|r| r.generation).max().unwrap_or(0),
            failures_by_kind,
            llm_calls: calls,
            llm_failed_calls: failed,
            llm_calls_by_operator: by_operator,
            retries,
            faults_by_kind,
            prompt_tokens,
            completion_tokens,
            llm_calls_tokens_estimated: estimated,
            cost_usd,
            wall_seconds: wall_seconds(entries),
            invocations: entries.iter().filter(|e| matches!(e.event, Event::RunStarted { .. })).count() as u32,
            fitness: aggregation,
            best_fitness: best.map(|b| b.fitness_value(aggregation)).filter(|v| v.is_finite()),
            final_pick,
            best_groups: best.map(|b| b.groups.clone()).unwrap_or_default(),
            candidate_groups: candidates
                .values()
                .filter(|r| r.summary().is_some() && !r.groups.is_empty())
                .map(|r| (r.id.clone(), r.groups.iter().map(|g| g.objective).collect()))
                .collect(),
            reference_groups,
            finalists,
            objective: Some(match input.config.evolution.objective {
                trajevo_config::Objective::J => "j".into(),
                trajevo_config::Objective::Pareto => "pareto".into(),
            }),
            front,
            fastest_within_5pct,
            journal: input.journal.clone(),
        }
    }

    pub fn to_json(&self) -> Vec<u8> {
        serde_json::to_vec_pretty(self).expect("a summary serialises")
    }
}

/// The sum over invocations: the time each recorded at its end, or, for one that was killed, from
/// its start to its last journal line.
fn wall_seconds(entries: &[Entry]) -> f64 {
    type Time = Option<chrono::DateTime<chrono::Utc>>;
    let mut total = 0.0;
    // The open invocation: the times of its first and last lines.
    let mut open: Option<(Time, Time)> = None;
    let span = |(start, last): (Time, Time)| match (start, last) {
        (Some(s), Some(l)) => (l - s).num_milliseconds().max(0) as f64 / 1e3,
        _ => 0.0,
    };
    for e in entries {
        match &e.event {
            Event::RunStarted { .. } => {
                if let Some(o) = open.take() {
                    total += span(o);
                }
                open = Some((e.at, e.at));
            }
            Event::RunFinished { seconds, .. } => {
                let o = open.take();
                total += seconds.unwrap_or_else(|| o.map_or(0.0, span));
            }
            _ => {
                if let Some(o) = open.as_mut() {
                    o.1 = e.at.or(o.1);
                }
            }
        }
    }
    total + open.map_or(0.0, span)
}

#[cfg(test)]
mod tests {
    use trajevo_llm::Fault;

    use super::*;
    use crate::{Operator, Origin};

    fn at(ms: i64) -> Option<chrono::DateTime<chrono::Utc>> {
        chrono::DateTime::from_timestamp_millis(1_800_000_000_000 + ms)
    }

    fn entry(event: Event, ms: i64) -> Entry {
        Entry { event, at: at(ms) }
    }

    fn started() -> Event {
        Event::RunStarted {
            time: "t".into(),
            version: "v".into(),
            resumed: false,
            invocation: None,
            command: None,
            pid: None,
            host: None,
            manifest_sha256: None,
            high_water: false,
        }
    }

    fn candidate(id: &str, j: Option<f64>) -> Event {
        let summary = j.map(|j| {
            serde_json::from_value(serde_json::json!({"mode": "joint", "scenes": 1, "agents": 2, "min_ade": j,
                "min_fde": j, "objective": j, "best_index_counts": vec![0; 20]}))
            .unwrap()
        });
        Event::Candidate(CandidateRecord {
            id: id.into(),
            generation: 0,
            origin: if id == "seed" { Origin::Seed } else { Origin::Init },
            parents: vec![],
            code_hash: None,
            outcome: match summary {
                Some(s) => trajevo_types::Outcome::Scored(s),
                None => trajevo_types::Outcome::Failed(CandidateFailure::new(
                    crate::CandidateFailureKind::Run(trajevo_python::FailureKind::PythonError),
                    "failed",
                )),
            },
            cached: false,
            seconds: 0.0,
            scenes: None,
            queue_seconds: None,
            run_seconds: None,
            cpu_seconds: None,
            wall_seconds: None,
            ms_per_scene: None,
            groups: Vec::new(),
            fitness: Default::default(),
        })
    }

    fn llm(key: &str, error: bool, attempts: u32, faults: Vec<Fault>) -> Event {
        Event::Llm {
            key: key.into(),
            operator: Operator::Init,
            model: "m".into(),
            prompt: vec![],
            answer: (!error).then(|| "a".into()),
            error: error.then(|| "gave up".into()),
            prompt_tokens: 10,
            completion_tokens: 5,
            cost_usd: 0.5,
            attempts,
            faults,
            latency_s: 0.0,
            tokens_estimated: false,
            outcome: (!error).then_some(trajevo_llm::Outcome::Answer),
            finish_reason: None,
            refusal: None,
        }
    }

    /// Issue 16, 6: every invocation counts: the time of a killed one up to its last line, the
    /// retries and faults of calls that gave up, each key and id once.
    #[test]
    fn the_summary_covers_every_invocation_of_the_journal() {
        let finished =
            Event::RunFinished { time: "t".into(), status: RunStatus::Interrupted, seconds: Some(2.0), signal: None };
        let entries = vec![
            entry(started(), 0),
            entry(llm("init/0", false, 3, vec![Fault::RateLimited, Fault::ServerError]), 500),
            entry(candidate("seed", Some(0.8)), 1500),
            // Killed here, 1.5 s in: then resumed.
            entry(started(), 10_000),
            entry(llm("init/1", true, 2, vec![Fault::Timeout, Fault::Timeout]), 10_100),
            entry(candidate("g0-init0", Some(0.7)), 10_200),
            entry(candidate("g0-init1", Some(0.7)), 10_300),
            entry(finished, 12_000),
        ];
        let config = Config::parse("[run]\nsplit = \"zara1\"\n", Path::new("c")).unwrap();
        let input = SummaryInput {
            status: RunStatus::Interrupted,
            stop_reason: None,
            run_dir: Path::new("/r"),
            config: &config,
            fitness_scenes: 1,
            best_id: None,
            journal: None,
        };
        let s = RunSummary::from_entries(&entries, &input);
        assert_eq!((s.wall_seconds, s.invocations), (1.5 + 2.0, 2));
        assert_eq!((s.llm_calls, s.llm_failed_calls, s.retries), (2, 1, 3));
        assert_eq!(s.faults_by_kind.values().sum::<u64>(), 4);
        assert_eq!((s.prompt_tokens, s.cost_usd), (20, 1.0));
        // The earlier of two equal bests, as in the search.
        assert_eq!((s.best_id.as_str(), s.seed_objective, s.evaluations), ("g0-init0", Some(0.8), 3));
        assert_eq!(s.test_failure, None);
        let unscored = RunSummary::from_entries(&entries[..1], &input);
        assert_eq!((unscored.seed_objective, unscored.best_objective), (None, None));
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EvolveError {
    #[error("the seed heuristic failed, so there is nothing to evolve from: {0}")]
    SeedFailed(CandidateFailure),
    #[error(
        "the reference (CVM) failed on the {part} part, so no aggregation relative to it can be computed: {failure}; \
         check the sandbox with `trajevo-rs doctor`"
    )]
    ReferenceFailed { part: trajevo_data::Part, failure: Failure },
    #[error("evolution.validation is \"val\" but the search was given no validation part; load the val part's scenes")]
    ValidationMissing,
    /// An I/O error on a file of the run folder (a full disk, a read-only folder).
    #[error("cannot write or read {path}: {error}")]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{0} is not a run directory (no config.toml); pass the folder a `trajevo-rs run` created")]
    NotARun(PathBuf),
    #[error("{path} is in use: locked by {holder}; wait until it ends (or stop it), then try again")]
    Busy { path: PathBuf, holder: String },
    #[error("{path}:{line}: the line {reason}. {}", damaged_hint(*.line))]
    JournalDamaged { path: PathBuf, line: usize, reason: String },
    #[error(
        "{path} {shortfall}. Restore events.jsonl from a copy that holds those lines; or go on from the journal as it \
         is, its work done again and journaled: trajevo-rs resume {} --allow-truncated",
        .path.parent().unwrap_or(std::path::Path::new(".")).display()
    )]
    JournalShort { path: PathBuf, shortfall: Shortfall },
    #[error(
        "run.output_dir {} cannot be a folder: {} is a file. Point run.output_dir (or --output-dir) at a folder, or \
         move the file away",
        .output_dir.display(), .file.display()
    )]
    OutputNotAFolder { output_dir: PathBuf, file: PathBuf },
    #[error(
        "{path} is {}, but the run had started (it has a manifest, candidates or a summary): resuming would \
         start it again from nothing. Restore events.jsonl from a backup, or start a new run with `trajevo-rs run`",
        empty_or_missing(.exists)
    )]
    JournalMissing { path: PathBuf, exists: bool },
    #[error(
        "{path} is not the manifest the journal recorded (it was changed after it was written); restore it \
         from a backup, or start a new run"
    )]
    ManifestChanged { path: PathBuf },
    #[error("{path} is missing, though the journal recorded one; restore it from a backup, or start a new run")]
    ManifestMissing { path: PathBuf },
    #[error("{path} is not readable: {message}; restore it from a backup, or start a new run")]
    ManifestUnreadable { path: PathBuf, message: String },
    #[error(
        "{} was started with another config or data:\n  {}\nrestore them (the folder's config.toml, the data \
         folder), or go on with the change, journaled, and the evaluations it invalidates done again: \
         trajevo-rs resume {} --allow-changed",
        .path.display(), .changes.join("\n  "), .path.display()
    )]
    Changed { path: PathBuf, changes: Vec<String> },
    /// A file of the run folder is there but does not read as what it should be.
    #[error("{path} is not readable: {message}")]
    Unreadable { path: PathBuf, message: String },
    #[error(transparent)]
    Config(#[from] trajevo_config::ConfigError),
    #[error(transparent)]
    Eval(#[from] trajevo_eval::EvalError),
    #[error(transparent)]
    Data(#[from] trajevo_data::DataError),
}

/// What to do about a damaged journal line.
fn damaged_hint(line: usize) -> String {
    if line <= 1 {
        return "The journal cannot be trusted from its first line on: restore events.jsonl from a backup".into();
    }
    format!(
        "The journal cannot be trusted from this line on: restore events.jsonl from a backup, or keep only the lines \
         before it (`head -n {} events.jsonl > kept && mv kept events.jsonl`) and resume from there with \
         `--allow-truncated`, losing what came after",
        line - 1
    )
}

fn empty_or_missing(exists: &bool) -> &'static str {
    if *exists { "empty" } else { "missing" }
}

impl EvolveError {
    pub(crate) fn io(path: &Path, error: std::io::Error) -> EvolveError {
        EvolveError::Io { path: path.to_path_buf(), error }
    }
}
