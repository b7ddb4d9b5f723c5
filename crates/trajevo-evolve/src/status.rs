//! How an invocation of a run ended, as `summary.json` and the journal's `run_finished` say it.

use std::fmt;

/// How a run (one invocation of it) ended. Written as the strings the run folder has always held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// The budget was spent and the best tested.
    Completed,
    /// The LLM cost cap was reached: the best so far was tested.
    CostCap,
    /// The provider kept failing (or every call failed): resume later.
    LlmUnavailable,
    /// A permanent LLM error (a bad key, an unknown model): fix the config and resume.
    LlmError,
    /// The best failed on the held-out test part; a resume tries it again.
    TestFailed,
    /// Stopped by a signal; `trajevo-rs resume` continues.
    Interrupted,
}

impl RunStatus {
    pub const ALL: [RunStatus; 6] = [
        RunStatus::Completed,
        RunStatus::CostCap,
        RunStatus::LlmUnavailable,
        RunStatus::LlmError,
        RunStatus::TestFailed,
        RunStatus::Interrupted,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            RunStatus::Completed => "completed",
            RunStatus::CostCap => "cost_cap",
            RunStatus::LlmUnavailable => "llm_unavailable",
            RunStatus::LlmError => "llm_error",
            RunStatus::TestFailed => "test_failed",
            RunStatus::Interrupted => "interrupted",
        }
    }

    /// Whether the run stopped on the LLM's account (it is to be fixed or waited for, then resumed;
    /// its best is not tested yet).
    pub fn is_llm_stop(self) -> bool {
        matches!(self, RunStatus::LlmError | RunStatus::LlmUnavailable)
    }
}

impl fmt::Display for RunStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl PartialEq<str> for RunStatus {
    fn eq(&self, other: &str) -> bool {
        self.as_str() == other
    }
}

impl PartialEq<&str> for RunStatus {
    fn eq(&self, other: &&str) -> bool {
        self.as_str() == *other
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statuses_are_written_as_the_run_folder_always_held_them() {
        for status in RunStatus::ALL {
            let json = serde_json::to_string(&status).unwrap();
            assert_eq!(json, format!("\"{}\"", status.as_str()));
            assert_eq!(serde_json::from_str::<RunStatus>(&json).unwrap(), status);
            assert_eq!(status, status.as_str());
        }
    }
}
