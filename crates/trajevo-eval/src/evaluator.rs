use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Instant;

use trajevo_data::{Part, SceneGroup, SceneSet, Split};
use trajevo_metrics::{MetricMode, MetricsError, SceneScore, Summary, score_batch_len};
use trajevo_python::{CandidateExecutor, ExecutorError, Failure, FailureKind, Limits, ObsBatch, RunOutcome, SAMPLES};
use trajevo_types::{GroupFigures, Outcome};

use crate::EvalCache;

/// A split's scenes, ready to score candidates on: built once, shared by every evaluation.
pub struct EvalTarget {
    pub split: Split,
    pub part: Part,
    pub scenes: Arc<SceneSet>,
    batch: Arc<ObsBatch>,
    agents: Vec<u32>,
    /// The scenes by scene group (`SceneSet::groups`): every report has its figures per group.
    groups: Vec<SceneGroup>,
    fingerprint: OnceLock<String>,
    /// The scenes cut into n contiguous shards, per n, made when first asked for.
    shards: Mutex<HashMap<usize, Arc<Vec<Shard>>>>,
}

/// A contiguous run of a target's scenes, evaluated by a worker of its own.
struct Shard {
    first: usize,
    batch: Arc<ObsBatch>,
    scenes: Arc<SceneSet>,
}

/// A shard has at least this many scenes: below, a second worker costs more than it saves.
const MIN_SHARD_SCENES: usize = 50;

impl EvalTarget {
    pub fn new(split: Split, part: Part, scenes: SceneSet) -> EvalTarget {
        let agents = scenes.agent_counts();
        let batch =
            Arc::new(ObsBatch::shaped(scenes.shape, agents.clone(), scenes.obs.clone(), Some(scenes.origins())));
        let groups = scenes.groups();
        EvalTarget {
            split,
            part,
            scenes: Arc::new(scenes),
            batch,
            agents,
            groups,
            fingerprint: OnceLock::new(),
            shards: Mutex::new(HashMap::new()),
        }
    }

    /// The scenes in `n` contiguous shards of (nearly) equal scene counts.
    fn shards(&self, n: usize) -> Arc<Vec<Shard>> {
        let mut cache = self.shards.lock().expect("shard cache");
        cache
            .entry(n)
            .or_insert_with(|| {
                let total = self.scenes.len();
                let per = total.div_ceil(n);
                let shards = (0..total)
                    .step_by(per.max(1))
                    .map(|first| {
                        let indices: Vec<usize> = (first..(first + per).min(total)).collect();
                        let scenes = self.scenes.select(&indices);
                        let batch = ObsBatch::shaped(
                            scenes.shape,
                            scenes.agent_counts(),
                            scenes.obs.clone(),
                            Some(scenes.origins()),
                        );
                        Shard { first, batch: Arc::new(batch), scenes: Arc::new(scenes) }
                    })
                    .collect();
                Arc::new(shards)
            })
            .clone()
    }

    /// The scenes by scene group, in `SceneSet::groups`' order.
    pub fn groups(&self) -> &[SceneGroup] {
        &self.groups
    }

    /// A report's groups are this target's (same names, same scene counts, same order).
    fn same_groups(&self, figures: &[GroupFigures]) -> bool {
        figures.len() == self.groups.len()
            && figures.iter().zip(&self.groups).all(|(f, g)| f.group == g.name && f.scenes == g.scenes.len())
    }

    /// A hash of exactly these scenes (observations, futures, agents), for cache keys.
    pub fn fingerprint(&self) -> String {
        crate::cache::fingerprint(&self.fingerprint, &self.scenes.obs, &self.scenes.fut, &self.agents)
    }
}

/// Whether a report's candidate was scored, as its JSON says it (`"status"`, beside the summary and
/// the failure).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Ok,
    Failed,
}

/// The result of scoring one candidate on one split.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct EvalReport {
    pub split: Split,
    pub part: Part,
    pub metric: MetricMode,
    pub seed: u32,
    pub scenes: usize,
    pub agents: usize,
    /// The summary, or why the candidate failed; written as `status`, `summary` and `failure`.
    #[serde(flatten, serialize_with = "outcome_with_status")]
    pub outcome: Outcome<Summary>,
    /// When scored: the figures on each scene group of the target (from the same scene scores as
    /// the summary, so no second evaluation), in `SceneSet::groups`' order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub groups: Vec<GroupFigures>,
    /// Wall time of the whole evaluation (submitted to scored), the queue wait included.
    pub seconds: f64,
    /// Of `seconds`, the time spent waiting for a worker (with shards, the longest wait of one):
    /// `seconds - queue_seconds` is the candidate's own run time.
    #[serde(default)]
    pub queue_seconds: f64,
    /// The candidate's CPU time per scene, when it completed: every CPU second its process spent
    /// (its import, its calls, its threads, anything between or after), over the scenes. Split across
    /// workers, each of which imports it, its import counts once (as on one worker). What the speed
    /// objective ranks; the machine's load does not change it.
    pub ms_per_scene: Option<f64>,
    /// The CPU seconds `ms_per_scene` is computed from (also measured when the candidate failed);
    /// absent in reports of versions before it.
    #[serde(default)]
    pub cpu_seconds: Option<f64>,
    /// Of `cpu_seconds`, its import: the CPU its process had used when it was ready for its first
    /// scene (module compiled, top level run).
    #[serde(default)]
    pub import_cpu_seconds: Option<f64>,
    /// The wall time of its process (fork to reaped; with shards, the longest): what the wall-clock
    /// cap is measured against.
    #[serde(default)]
    pub wall_seconds: f64,
    /// The candidate's stdout/stderr (cut at the capture limit) and how many bytes it wrote.
    pub output: String,
    pub output_bytes: u64,
    pub max_rss_kb: u64,
    /// Taken from the evaluation cache (no evaluation ran).
    #[serde(default)]
    pub from_cache: bool,
    /// Duration of each scene's call (wall clock), when the limits asked for it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub scene_seconds: Vec<f64>,
    /// The candidate's CPU time during each scene's call, when the limits asked for it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub scene_cpu_seconds: Vec<f64>,
    /// Rounds the scenes were delivered in (overlapping scenes of one file wait for each other's commit).
    #[serde(default)]
    pub rounds: usize,
}

impl EvalReport {
    pub fn status(&self) -> Status {
        if self.outcome.is_scored() { Status::Ok } else { Status::Failed }
    }

    pub fn summary(&self) -> Option<&Summary> {
        self.outcome.summary()
    }

    pub fn failure(&self) -> Option<&Failure> {
        self.outcome.failure()
    }
}

/// A report's outcome with the `status` that readers of the JSON (the `eval` command's output, the
/// evaluation cache) find beside it. Reading ignores `status`: the outcome says it.
fn outcome_with_status<Z: serde::Serializer>(outcome: &Outcome<Summary>, serializer: Z) -> Result<Z::Ok, Z::Error> {
    #[derive(serde::Serialize)]
    struct Fields<'a> {
        status: Status,
        summary: Option<&'a Summary>,
        failure: Option<&'a Failure>,
    }
    let status = if outcome.is_scored() { Status::Ok } else { Status::Failed };
    serde::Serialize::serialize(&Fields { status, summary: outcome.summary(), failure: outcome.failure() }, serializer)
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Executor(#[from] ExecutorError),
    #[error("scoring task failed: {0}")]
    Join(String),
}

/// Runs candidates through an executor and scores them. When fewer candidates are being evaluated
/// than the executor has workers, a candidate's scenes are split across the idle workers and the
/// results merged scene by scene, in order: the same figures as one worker (every scene's call starts
/// from the same reseeded RNG), in a fraction of the time.
pub struct Evaluator<E> {
    executor: E,
    limits: Limits,
    mode: MetricMode,
    cache: Option<EvalCache>,
    /// Evaluations under way (they share the workers).
    pending: AtomicUsize,
}

impl<E: CandidateExecutor> Evaluator<E> {
    pub fn new(executor: E, limits: Limits, mode: MetricMode) -> Evaluator<E> {
        Evaluator { executor, limits, mode, cache: None, pending: AtomicUsize::new(0) }
    }

    /// Results are looked up in, and stored to, `cache`.
    pub fn with_cache(mut self, cache: EvalCache) -> Evaluator<E> {
        self.cache = Some(cache);
        self
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    pub fn mode(&self) -> MetricMode {
        self.mode
    }

    pub fn executor(&self) -> &E {
        &self.executor
    }

    /// Scores `source` on `target`. A candidate's failure is an `Ok` report with status failed; `Err`
    /// means the evaluator itself could not work.
    pub async fn evaluate(&self, source: &str, target: &EvalTarget) -> Result<EvalReport, EvalError> {
        self.evaluate_within(source, target, &self.limits).await
    }

    /// Scores a candidate that passed its fitness evaluation at `fitness_ms_per_scene` (its measured
    /// time per scene there) on `target`, the held-out test part: its budget is
    /// [`TimeBudget::proven`](trajevo_types::TimeBudget::proven), never below the normal one and at
    /// least 5 × its fitness speed, so it cannot fail for time where it passed (a fixed timeout
    /// stays as given).
    pub async fn evaluate_proven(
        &self,
        source: &str,
        target: &EvalTarget,
        fitness_ms_per_scene: Option<f64>,
    ) -> Result<EvalReport, EvalError> {
        let budget = self.limits.budget.map(|b| b.proven(fitness_ms_per_scene, target.scenes.len()));
        let limits = Limits { budget, ..self.limits.clone() };
        self.evaluate_within(source, target, &limits).await
    }

    async fn evaluate_within(
        &self,
        source: &str,
        target: &EvalTarget,
        limits: &Limits,
    ) -> Result<EvalReport, EvalError> {
        let Some(cache) = &self.cache else { return self.run(source, target, limits).await };
        let key = EvalCache::key(source, target, self.mode, self.limits.seed);
        // An entry without this target's groups (written before reports had them) is not used.
        if let Some(report) = cache.get(&key).filter(|r| !r.outcome.is_scored() || target.same_groups(&r.groups)) {
            return Ok(EvalReport { from_cache: true, ..report });
        }
        let report = self.run(source, target, limits).await?;
        cache.put(&key, &report);
        Ok(report)
    }

    async fn run(&self, source: &str, target: &EvalTarget, limits: &Limits) -> Result<EvalReport, EvalError> {
        let started = Instant::now();
        let pending = self.pending.fetch_add(1, Ordering::SeqCst) + 1;
        let result = self.run_shards(source, target, pending, limits).await;
        self.pending.fetch_sub(1, Ordering::SeqCst);
        let (outcome, result, groups) = result?;
        let scenes = target.scenes.len();
        let ms_per_scene =
            result.is_scored().then_some(outcome.cpu_seconds).flatten().map(|s| s * 1000.0 / scenes.max(1) as f64);
        Ok(EvalReport {
            split: target.split,
            part: target.part,
            metric: self.mode,
            seed: self.limits.seed,
            scenes,
            agents: target.scenes.total_agents(),
            outcome: result,
            groups,
            seconds: started.elapsed().as_secs_f64(),
            queue_seconds: outcome.queue_seconds,
            ms_per_scene,
            cpu_seconds: outcome.cpu_seconds,
            import_cpu_seconds: outcome.import_cpu_seconds,
            wall_seconds: outcome.wall_seconds,
            output: outcome.output,
            output_bytes: outcome.output_bytes,
            max_rss_kb: outcome.max_rss_kb,
            from_cache: false,
            scene_seconds: outcome.scene_seconds,
            scene_cpu_seconds: outcome.scene_cpu_seconds,
            rounds: outcome.rounds,
        })
    }

    /// How many shards a candidate gets: the workers not taken by other evaluations under way, and
    /// no shard under `MIN_SHARD_SCENES` scenes. Timing scene by scene stays on one worker.
    fn shard_count(&self, scenes: usize, pending: usize) -> usize {
        if self.limits.time_scenes {
            return 1;
        }
        (self.executor.workers() / pending.max(1)).min(scenes / MIN_SHARD_SCENES).max(1)
    }

    async fn run_shards(
        &self,
        source: &str,
        target: &EvalTarget,
        pending: usize,
        limits: &Limits,
    ) -> Result<(RunOutcome, Outcome<Summary>, Vec<GroupFigures>), EvalError> {
        let n = self.shard_count(target.scenes.len(), pending);
        let (shards, whole);
        let parts: Vec<(usize, &Arc<ObsBatch>, &Arc<SceneSet>)> = if n == 1 {
            whole = [(0, &target.batch, &target.scenes)];
            whole.to_vec()
        } else {
            shards = target.shards(n);
            shards.iter().map(|s| (s.first, &s.batch, &s.scenes)).collect()
        };
        type ShardRun = Result<(usize, RunOutcome, Option<Vec<SceneScore>>), EvalError>;
        let runs = futures_util::future::join_all(parts.iter().map(|&(first, batch, scenes)| async move {
            // Each shard's limit from its own scene count: the one place a budget becomes a timeout.
            let limits = limits.for_scenes(scenes.len());
            let execution = self.executor.execute(source, batch, &limits).await?;
            let mut outcome = execution.outcome;
            let Some(predictions) = execution.predictions else { return ShardRun::Ok((first, outcome, None)) };
            let (scenes, mode) = (scenes.clone(), self.mode);
            // Scoring is CPU work: off the async threads. The lease moves along and is dropped there,
            // which hands the worker back.
            let scored = tokio::task::spawn_blocking(move || {
                let agents = scenes.agent_counts();
                let fut_len = scenes.shape.fut_len;
                let result = score_batch_len(predictions.as_ref(), &scenes.fut, &agents, SAMPLES, fut_len, mode);
                drop(predictions);
                result
            })
            .await
            .map_err(|e| EvalError::Join(e.to_string()))?;
            match scored {
                Ok(scores) => Ok((first, outcome, Some(scores))),
                // The worker checks finiteness too; this catches a tampered buffer.
                Err(e) => {
                    let kind = if matches!(e, MetricsError::NonFinite { .. }) {
                        FailureKind::NonFinite
                    } else {
                        FailureKind::BadOutput
                    };
                    outcome.failure = Some(Failure { kind, message: e.to_string() });
                    Ok((first, outcome, None))
                }
            }
        }))
        .await;
        let mut merged = RunOutcome::default();
        let mut scores: Vec<SceneScore> = Vec::with_capacity(target.scenes.len());
        let mut failure = None;
        let mut complete = true;
        let mut call_seconds = Some(0.0);
        // Every shard's CPU but its import, and the largest import once (see `EvalReport::ms_per_scene`).
        let (mut cpu_beyond_import, mut import, mut cpu_measured) = (0.0, 0.0f64, true);
        for run in runs {
            let (first, outcome, shard_scores) = run?;
            // The first failing shard in scene order speaks for the candidate, with its scene numbers.
            if failure.is_none() {
                failure = outcome.failure.clone().map(|f| if n > 1 { renumber(f, first) } else { f });
            }
            call_seconds = call_seconds.zip(outcome.call_seconds).map(|(a, b)| a + b);
            match outcome.cpu_seconds {
                Some(cpu) => {
                    let own_import = outcome.import_cpu_seconds.unwrap_or(0.0).min(cpu);
                    cpu_beyond_import += cpu - own_import;
                    import = import.max(own_import);
                }
                None => cpu_measured = false,
            }
            merged.wall_seconds = merged.wall_seconds.max(outcome.wall_seconds);
            merged.output.push_str(&outcome.output);
            merged.output_bytes += outcome.output_bytes;
            merged.max_rss_kb = merged.max_rss_kb.max(outcome.max_rss_kb);
            merged.rounds += outcome.rounds;
            merged.scenes_done += outcome.scenes_done;
            merged.queue_seconds = merged.queue_seconds.max(outcome.queue_seconds);
            merged.scene_seconds.extend(outcome.scene_seconds);
            merged.scene_cpu_seconds.extend(outcome.scene_cpu_seconds);
            match shard_scores {
                Some(s) => scores.extend(s),
                None => complete = false,
            }
        }
        merged.call_seconds = if failure.is_none() { call_seconds } else { None };
        merged.cpu_seconds = cpu_measured.then_some(cpu_beyond_import + import);
        merged.import_cpu_seconds = cpu_measured.then_some(import);
        let mut groups = Vec::new();
        let result = match failure {
            Some(failure) => Outcome::Failed(failure),
            None if complete => {
                groups = self.group_figures(target, &scores);
                Outcome::Scored(Summary::from_scores(&scores, self.mode, SAMPLES, target.scenes.total_agents()))
            }
            // A shard without predictions always says why; this is a broken executor.
            None => Outcome::Failed(Failure {
                kind: FailureKind::WorkerLost,
                message: "the executor returned neither predictions nor a failure".into(),
            }),
        };
        Ok((merged, result, groups))
    }

    /// The figures of each of `target`'s scene groups, from the scores of all its scenes (in order).
    fn group_figures(&self, target: &EvalTarget, scores: &[SceneScore]) -> Vec<GroupFigures> {
        target
            .groups
            .iter()
            .map(|g| {
                let picked: Vec<SceneScore> = g.scenes.iter().map(|&s| scores[s]).collect();
                let agents = g.scenes.iter().map(|&s| target.agents[s] as usize).sum();
                let summary = Summary::from_scores(&picked, self.mode, SAMPLES, agents);
                GroupFigures {
                    group: g.name.clone(),
                    scenes: g.scenes.len(),
                    min_ade: summary.min_ade,
                    min_fde: summary.min_fde,
                    objective: summary.objective,
                }
            })
            .collect()
    }
}

/// A shard's failure in the whole target's scene numbers.
fn renumber(failure: Failure, first: usize) -> Failure {
    let message = match failure.message.strip_prefix("scene ").and_then(|rest| rest.split_once(':')) {
        Some((n, rest)) if n.parse::<usize>().is_ok() => {
            format!("scene {}:{rest}", n.parse::<usize>().expect("checked") + first)
        }
        _ => failure.message,
    };
    Failure { message, ..failure }
}
