//! Runs untrusted candidate heuristics (Python) over benchmark observations. The only crate that
//! uses pyo3.
//!
//! [`ForkServer`] is a pool of worker processes (the `trajevo-rs` binary started as `__worker`, see
//! [`worker_main`]). Each worker embeds CPython, imports numpy once, stays single-threaded, and forks a
//! pristine *zygote* before it holds anything; the zygote forks one child per candidate. A child enters
//! its own user, mount, IPC, UTS, network and PID namespaces, drops every privilege, and runs under
//! [`Limits`], Landlock and a seccomp allow-list (what is active is [`Protections`], probed by the worker
//! and measured from inside a child as [`SandboxReport`]). The worker delivers an [`ObsBatch`]'s scenes
//! in rounds, commits each round's predictions into a sealed memfd the child never maps, and decides the
//! verdict itself. [`CandidateExecutor::execute`] returns an [`Execution`]: the [`RunOutcome`] (with a
//! typed [`Failure`] when it failed) and, on success, [`Predictions`] read in place from that buffer. The
//! ground truth never leaves the scoring process.

pub use executor::{
    CandidateExecutor, Execution, ExecutorConfig, ExecutorError, ForkServer, Limits, ObsBatch, Predictions, SAMPLES,
};
/// The child's own caps, for `doctor` to show (the numbers are written once, where they are set).
pub mod caps {
    pub use crate::child::{MAX_FILE_BYTES, MAX_OPEN_FILES, MAX_PENDING_SIGNALS, MAX_TASKS};
    pub use crate::isolate::{MemoryBudget, PIPE_BYTES, PIPES, TMPFS_BYTES, TMPFS_INODES};
}
pub use failure::{Failure, FailureKind};
pub use isolate::Namespaces;
pub use protocol::{RunOutcome, SandboxReport, TransformOp, TransformRequest, WorkerInfo};
pub use sandbox::{Protections, probe};
/// The per-scene budget `Limits::budget` holds (from trajevo-types).
pub use trajevo_types::TimeBudget;
pub use worker::worker_main;

/// The Python this crate was built against (the project's `.venv`): where out-of-process Python
/// helpers, such as the Ray bridge, run.
pub const BUILD_PYTHON: &str = env!("TRAJEVO_BUILD_PYTHON");

mod child;
mod executor;
mod failure;
mod isolate;
mod protocol;
mod sandbox;
mod schedule;
mod setup;
mod sys;
mod worker;
mod zygote;
