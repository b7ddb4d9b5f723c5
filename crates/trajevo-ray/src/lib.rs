//! The Ray backend (`[evaluator] backend = "ray"`): a second [`CandidateExecutor`] beside the local
//! fork-server. Each evaluation (a candidate, or one shard of its scenes) becomes a Ray task, submitted
//! through the project's Python bridge (`python/trajevo_ray_bridge.py`, run from the venv, the line
//! protocol of `docs/ray.md`). The task runs this very binary on its node as `__ray-task`
//! ([`task_main`]): it reads the job on stdin and runs it through a local [`ForkServer`] of one
//! worker, the same sandbox as locally, and prints the [`RunOutcome`] and the predictions. The
//! predictions are scored here, against futures that never leave this process, so the figures are
//! the local backend's, bit for bit.
//!
//! [`AnyExecutor`] is what the CLI builds from the config: either backend behind one type.

pub use any::{AnyExecutor, AnyPredictions};
pub use executor::{ClusterInfo, NodeInfo, PointError, PointExit, RayError, RayExecutor, RayOptions, RayPredictions};
pub use node::{probe_main, task_main};

mod any;
mod executor;
mod node;
mod wire;
