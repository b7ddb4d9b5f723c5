use std::sync::{Arc, OnceLock};
use std::time::Instant;

use trajevo_data::{Part, SceneSet, Split};
use trajevo_metrics::{MetricMode, MetricsError, Summary, score_batch};
use trajevo_python::{CandidateExecutor, ExecutorError, Failure, FailureKind, Limits, ObsBatch, SAMPLES};

use crate::EvalCache;

/// A split's scenes, ready to score candidates on: built once, shared by every evaluation.
pub struct EvalTarget {
    pub split: Split,
    pub part: Part,
    pub scenes: Arc<SceneSet>,
    batch: Arc<ObsBatch>,
    agents: Vec<u32>,
    fingerprint: OnceLock<String>,
}

impl EvalTarget {
    pub fn new(split: Split, part: Part, scenes: SceneSet) -> EvalTarget {
        let agents = scenes.agent_counts();
        let batch = Arc::new(ObsBatch::with_origins(agents.clone(), scenes.obs.clone(), scenes.origins()));
        EvalTarget { split, part, scenes: Arc::new(scenes), batch, agents, fingerprint: OnceLock::new() }
    }

    /// A hash of exactly these scenes (observations, futures, agents), for cache keys.
    pub fn fingerprint(&self) -> String {
        crate::cache::fingerprint(&self.fingerprint, &self.scenes.obs, &self.scenes.fut, &self.agents)
    }
}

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
    pub status: Status,
    /// Present when `status` is ok.
    pub summary: Option<Summary>,
    pub failure: Option<Failure>,
    /// Wall time of the whole evaluation (fork to scored).
    pub seconds: f64,
    /// Candidate time per scene (its calls, the reseeding and output checks), when it completed.
    pub ms_per_scene: Option<f64>,
    /// The candidate's stdout/stderr (cut at the capture limit) and how many bytes it wrote.
    pub output: String,
    pub output_bytes: u64,
    pub max_rss_kb: u64,
    /// Taken from the evaluation cache (no evaluation ran).
    #[serde(default)]
    pub from_cache: bool,
    /// Duration of each scene's call, when the limits asked for it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub scene_seconds: Vec<f64>,
    /// Rounds the scenes were delivered in (overlapping scenes of one file wait for each other's commit).
    #[serde(default)]
    pub rounds: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Executor(#[from] ExecutorError),
    #[error("scoring task failed: {0}")]
    Join(String),
}

/// Runs candidates through an executor and scores them.
pub struct Evaluator<E> {
    executor: E,
    limits: Limits,
    mode: MetricMode,
    cache: Option<EvalCache>,
}

impl<E: CandidateExecutor> Evaluator<E> {
    pub fn new(executor: E, limits: Limits, mode: MetricMode) -> Evaluator<E> {
        Evaluator { executor, limits, mode, cache: None }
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
        let Some(cache) = &self.cache else { return self.run(source, target).await };
        let key = EvalCache::key(source, target, self.mode, self.limits.seed);
        if let Some(report) = cache.get(&key) {
            return Ok(EvalReport { from_cache: true, ..report });
        }
        let report = self.run(source, target).await?;
        cache.put(&key, &report);
        Ok(report)
    }

    async fn run(&self, source: &str, target: &EvalTarget) -> Result<EvalReport, EvalError> {
        let started = Instant::now();
        let execution = self.executor.execute(source, &target.batch, &self.limits).await?;
        let outcome = execution.outcome;
        let mut failure = outcome.failure.clone();
        let mut summary = None;
        if let Some(predictions) = execution.predictions {
            let scenes = target.scenes.clone();
            let agents = target.agents.clone();
            let mode = self.mode;
            // Scoring is CPU work: off the async threads. The lease moves along and is dropped there,
            // which hands the worker back.
            let scored = tokio::task::spawn_blocking(move || {
                let result = score_batch(predictions.as_slice(), &scenes.fut, &agents, SAMPLES, mode);
                drop(predictions);
                result.map(|scores| Summary::from_scores(&scores, mode, SAMPLES, scenes.total_agents()))
            })
            .await
            .map_err(|e| EvalError::Join(e.to_string()))?;
            match scored {
                Ok(s) => summary = Some(s),
                // The child checks finiteness too; this catches a tampered buffer.
                Err(e @ MetricsError::NonFinite { .. }) => {
                    failure = Some(Failure { kind: FailureKind::NonFinite, message: e.to_string() })
                }
                Err(e) => failure = Some(Failure { kind: FailureKind::BadOutput, message: e.to_string() }),
            }
        }
        let scenes = target.scenes.len();
        Ok(EvalReport {
            split: target.split,
            part: target.part,
            metric: self.mode,
            seed: self.limits.seed,
            scenes,
            agents: target.scenes.total_agents(),
            status: if failure.is_none() { Status::Ok } else { Status::Failed },
            summary: if failure.is_none() { summary } else { None },
            failure,
            seconds: started.elapsed().as_secs_f64(),
            ms_per_scene: outcome.call_seconds.map(|s| s * 1000.0 / scenes.max(1) as f64),
            output: outcome.output,
            output_bytes: outcome.output_bytes,
            max_rss_kb: outcome.max_rss_kb,
            from_cache: false,
            scene_seconds: outcome.scene_seconds,
            rounds: outcome.rounds,
        })
    }
}
