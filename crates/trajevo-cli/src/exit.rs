use clap::Parser;
use trajevo_evolve::EvolveError;

use crate::cli::Cli;
use crate::render;

pub use std::process::ExitCode;

/// Exit codes (the README has the table): 0 success; 1 the candidate was run and failed (`eval`), or
/// a run's best failed on the test part; 2 usage, config or data error, or a run folder that cannot be
/// resumed as it is; 3 an I/O or internal error (the run folder cannot be written, the evaluator
/// cannot work); 4 try again later, nothing to fix: the folder is in use by another process, or the LLM
/// provider kept failing (status `llm_unavailable`); 128 + n: stopped by signal n.
pub(crate) const CANDIDATE_FAILED: u8 = 1;
const USAGE_OR_DATA: u8 = 2;
const INTERNAL: u8 = 3;
const BUSY: u8 = 4;
/// The LLM provider kept failing (calls failing in a row, a wait past `llm.max_retry_after_s`, every
/// call failed): nothing to fix in the config; resume once it answers. Shares 4 with [`BUSY`]: both
/// say "try again later".
pub(crate) const LLM_UNAVAILABLE: u8 = BUSY;

/// An error that says which exit code it deserves.
#[derive(Debug, thiserror::Error)]
#[error("{message}")]
pub(crate) struct UsageError {
    pub message: String,
}

/// An I/O or internal error whose message was written for the user (exit 3).
#[derive(Debug, thiserror::Error)]
#[error("{message}")]
pub(crate) struct InternalError {
    pub message: String,
}

pub(crate) fn usage(message: impl Into<String>) -> anyhow::Error {
    UsageError { message: message.into() }.into()
}

pub(crate) fn internal(message: impl Into<String>) -> anyhow::Error {
    InternalError { message: message.into() }.into()
}

pub fn main() -> ExitCode {
    // The worker forks: it must start before tokio (or anything else) starts a thread.
    if std::env::args_os().nth(1).is_some_and(|a| a == "__worker") {
        trajevo_python::worker_main();
    }
    // A Ray task on a node (see trajevo-ray): one evaluation through the local sandboxed worker.
    match std::env::args_os().nth(1) {
        Some(a) if a == "__ray-task" => trajevo_ray::task_main(),
        Some(a) if a == "__ray-probe" => trajevo_ray::probe_main(),
        Some(a) if a == "__ray-serve" => trajevo_ray::serve_main(),
        _ => {}
    }
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::from(INTERNAL);
        }
    };
    match runtime.block_on(crate::commands::run(cli)) {
        Ok(code) => code,
        Err(err) => {
            // Errors quote what they met (an endpoint's message, a file's line): never obeyed as
            // control characters. A quoted text on one line is escaped where it is quoted.
            eprintln!("error: {}", render::escape_untrusted(&message(&err), render::Shape::Lines));
            ExitCode::from(code_for(&err))
        }
    }
}

/// The error and its causes, each said once: a cause whose text its error already shows (an OS
/// error quoted in its message) is not repeated.
fn message(err: &anyhow::Error) -> String {
    let mut text = err.to_string();
    for cause in err.chain().skip(1) {
        let cause = cause.to_string();
        if !text.contains(&cause) {
            text.push_str(": ");
            text.push_str(&cause);
        }
    }
    text
}

fn code_for(err: &anyhow::Error) -> u8 {
    let evolve = err.chain().find_map(|e| e.downcast_ref::<EvolveError>());
    match evolve {
        Some(EvolveError::Busy { .. }) => return BUSY,
        Some(EvolveError::Io { .. } | EvolveError::Eval(_)) => return INTERNAL,
        Some(_) => return USAGE_OR_DATA,
        None => {}
    }
    if err.chain().any(|e| e.is::<InternalError>()) {
        INTERNAL
    } else if err.chain().any(|e| e.is::<UsageError>() || e.is::<trajevo_data::DataError>()) {
        USAGE_OR_DATA
    } else {
        INTERNAL
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 16, 8: an OS error is said once, however many layers carry it.
    #[test]
    fn a_cause_already_in_the_message_is_not_repeated() {
        let os = std::io::Error::from_raw_os_error(libc::ENOSPC);
        let err = anyhow::Error::new(EvolveError::Io { path: "/r/events.jsonl".into(), error: os });
        let text = message(&err);
        assert_eq!(text.matches("No space left on device").count(), 1, "{text}");
        assert_eq!(code_for(&err), INTERNAL);
        let err = anyhow::Error::new(std::io::Error::other("inner")).context("outer");
        assert_eq!(message(&err), "outer: inner");
    }
}
