use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use trajevo_data::{Part, Split};
use trajevo_metrics::MetricMode;
use trajevo_python::Failure;

/// `summary.json`: what a run achieved and what it cost.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunSummary {
    /// `completed`, `cost_cap`, `llm_error` (a permanent error: fix the config) or `llm_unavailable`
    /// (the provider kept failing: resume later); see `stop_reason`.
    pub status: String,
    pub stop_reason: Option<String>,
    pub run_dir: String,
    pub split: Split,
    pub fitness_part: Part,
    pub fitness_scenes: usize,
    pub metric: MetricMode,
    pub seed_objective: f64,
    pub best_id: String,
    pub best_objective: f64,
    pub best_min_ade: Option<f64>,
    pub best_min_fde: Option<f64>,
    pub test_min_ade: Option<f64>,
    pub test_min_fde: Option<f64>,
    pub test_objective: Option<f64>,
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
    /// Wall time of the last (or only) session of the run.
    pub wall_seconds: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum EvolveError {
    #[error("the seed heuristic failed, so there is nothing to evolve from: {0}")]
    SeedFailed(Failure),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{0} is not a run directory (no config.toml); pass the folder a `trajevo-rs run` created")]
    NotARun(PathBuf),
    #[error(transparent)]
    Eval(#[from] trajevo_eval::EvalError),
    #[error(transparent)]
    Data(#[from] trajevo_data::DataError),
}

impl EvolveError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> EvolveError {
        EvolveError::Io { path: path.to_path_buf(), source }
    }
}
