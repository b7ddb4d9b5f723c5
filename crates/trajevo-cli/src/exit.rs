use clap::Parser;

use crate::cli::Cli;
use crate::render;

pub use std::process::ExitCode;

/// Exit codes: 0 success; 1 the candidate was run and failed; 2 usage, config or data error;
/// 3 the evaluator itself could not work.
pub(crate) const CANDIDATE_FAILED: u8 = 1;
const USAGE_OR_DATA: u8 = 2;
const INTERNAL: u8 = 3;

/// An error that says which exit code it deserves.
#[derive(Debug, thiserror::Error)]
#[error("{message}")]
pub(crate) struct UsageError {
    pub message: String,
}

pub(crate) fn usage(message: impl Into<String>) -> anyhow::Error {
    UsageError { message: message.into() }.into()
}

pub fn main() -> ExitCode {
    // The worker forks: it must start before tokio (or anything else) starts a thread.
    if std::env::args_os().nth(1).is_some_and(|a| a == "__worker") {
        trajevo_python::worker_main();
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
            eprintln!("error: {}", render::escape_untrusted(&format!("{err:#}"), render::Shape::Lines));
            ExitCode::from(code_for(&err))
        }
    }
}

fn code_for(err: &anyhow::Error) -> u8 {
    if err.chain().any(|e| e.is::<UsageError>() || e.is::<trajevo_data::DataError>()) {
        USAGE_OR_DATA
    } else {
        INTERNAL
    }
}
