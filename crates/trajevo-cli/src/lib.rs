//! The `trajevo-rs` command line.
//!
//! [`main`] dispatches the hidden `__worker` subcommand (the evaluator's fork-server, which must start
//! before any thread exists) and otherwise parses [`cli::Cli`], builds the tokio runtime and runs one
//! of the `commands`: `run` / `resume` (the evolution, with `mock-llm` for demos), `sweep` (the
//! leave-one-out tables), `report`, `export` and `time` (results), `analyze` (a post-hoc study of a finished run), `eval` (score a heuristic file),
//! `baselines` (the published table), `doctor`, `data fetch` and `data check`. Errors map to
//! exit codes in one place ([`exit`]).

pub use exit::{ExitCode, main};

mod cli;
mod commands;
#[cfg(test)]
mod docs_check;
mod exit;
mod render;
