//! Runs untrusted candidate heuristics (Python) over benchmark observations. The only crate that
//! uses pyo3.
//!
//! [`ForkServer`] is a pool of worker processes (the `trajevo-rs` binary started as `__worker`, see
//! [`worker_main`]). Each worker embeds CPython, imports numpy once, stays single-threaded, and forks
//! one child per candidate: the child gets only the observations of an [`ObsBatch`], runs under
//! [`Limits`] (wall-clock timeout with SIGKILL, RLIMIT_AS/CPU/FSIZE/NOFILE, scrubbed environment,
//! empty temp dir, captured output, and the Landlock + seccomp sandbox of `sandbox.rs`, whose
//! availability [`probe`] reports as [`Protections`]), and writes its predictions straight into a sealed memfd shared
//! with the scoring process. [`CandidateExecutor::execute`] returns an [`Execution`]: the
//! [`RunOutcome`] (with a typed [`Failure`] when it failed) and, on success, [`Predictions`] read in
//! place from that buffer. The ground truth never leaves the scoring process.

pub use executor::{
    CandidateExecutor, Execution, ExecutorConfig, ExecutorError, ForkServer, Limits, ObsBatch, Predictions, SAMPLES,
};
pub use failure::{Failure, FailureKind};
pub use isolate::Namespaces;
pub use protocol::{RunOutcome, SandboxReport, WorkerInfo};
pub use sandbox::{Protections, probe};
pub use worker::worker_main;

mod child;
mod executor;
mod failure;
mod isolate;
mod protocol;
mod sandbox;
mod schedule;
mod sys;
mod worker;
mod zygote;
