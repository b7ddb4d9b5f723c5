//! The Ray backend (`[evaluator] backend = "ray"`): [`RayExecutor`], a second [`CandidateExecutor`]
//! beside the local fork-server. Each evaluation (a candidate, or one shard of its scenes) goes to
//! the cluster through the project's Python bridge (`python/trajevo_ray_bridge.py`, run from the
//! venv, the line protocol of `docs/ray.md`): to a pool of Ray actors, each keeping this very binary
//! running on its node as `__ray-serve` ([`serve_main`]) with one warm sandboxed worker, or (with
//! `warm_workers = false`) as a Ray task that runs `__ray-task` ([`task_main`]) once. Either reads
//! the job on stdin, runs it through a local [`ForkServer`] of one worker, the same sandbox as
//! locally, and prints the [`RunOutcome`] and the predictions (the format of `wire.rs`). The predictions
//! are scored here, against futures that never leave this process, so the figures are the local
//! backend's, bit for bit. [`RayExecutor::run_point`] runs a sweep point's whole run as one task.
//!
//! [`ForkServer`]: trajevo_python::ForkServer
//! [`RunOutcome`]: trajevo_python::RunOutcome
//! [`CandidateExecutor`]: trajevo_python::CandidateExecutor
//!
//! [`AnyExecutor`] is what the CLI builds from the config: either backend behind one type.

pub use any::{AnyExecutor, AnyPredictions};
pub use executor::{ClusterInfo, NodeInfo, PointError, PointExit, RayError, RayExecutor, RayOptions, RayPredictions};
pub use node::{SERVE_BUSY, SERVE_IDLE, probe_main, serve_main, task_main};

mod any;
mod executor;
mod node;
mod wire;
