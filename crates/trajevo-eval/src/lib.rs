//! Scores a candidate heuristic on a benchmark split, as the published protocol does.
//!
//! An [`EvalTarget`] is a split's scenes prepared once (observations for the candidates, futures kept
//! here). [`Evaluator::evaluate`] runs a source through any [`trajevo_python::CandidateExecutor`],
//! scores the predictions in place with the `trajevo-metrics` kernel, and returns an [`EvalReport`]:
//! the [`trajevo_metrics::Summary`] or a typed [`trajevo_python::Failure`], timings and captured
//! output. An [`EvalCache`] keeps results on disk, under a [`CacheKey`] of everything that changes an
//! outcome, so identical code is scored once across runs.
//! [`BASELINES`] lists the heuristics shipped in `python/baselines/`.

pub use baselines::{BASELINES, Baseline};
pub use cache::{CacheEntryError, CacheKey, CallKey, EVALUATOR_VERSION, EvalCache, LimitsKey, code_hash};
pub use evaluator::{EvalError, EvalReport, EvalTarget, Evaluator, Status};
/// A report's outcome (the shared vocabulary's), re-exported for users of [`EvalReport`].
pub use trajevo_types::Outcome;

mod baselines;
mod cache;
mod evaluator;
