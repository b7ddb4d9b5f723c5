//! Why a candidate of the search has no score: the executor's failure kinds, and the search's own
//! (no code in the answer, a failed LLM call, an early stop), which never reach an executor.

use std::fmt;

use trajevo_python::{Failure, FailureKind};

/// A failure kind of the search. Written as one string, the executor's kinds as the executor writes
/// them (`timeout`, `syntax_error`, ...) and the search's beside them (`no_code`, `llm_failed`,
/// `early_stopped`): journals hold the same strings as before the kinds were split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CandidateFailureKind {
    /// The candidate ran and failed: the executor's (or the scoring's) verdict.
    Run(FailureKind),
    /// The LLM's answer held no usable code.
    NoCode,
    /// The LLM call failed after every retry.
    LlmFailed,
    /// Stopped after a subset of the scenes: hopeless (when early stop is on).
    EarlyStopped,
}

impl CandidateFailureKind {
    pub fn as_str(self) -> &'static str {
        match self {
            CandidateFailureKind::Run(kind) => kind.as_str(),
            CandidateFailureKind::NoCode => "no_code",
            CandidateFailureKind::LlmFailed => "llm_failed",
            CandidateFailureKind::EarlyStopped => "early_stopped",
        }
    }

    pub fn parse(s: &str) -> Option<CandidateFailureKind> {
        match s {
            "no_code" => Some(CandidateFailureKind::NoCode),
            "llm_failed" => Some(CandidateFailureKind::LlmFailed),
            "early_stopped" => Some(CandidateFailureKind::EarlyStopped),
            _ => FailureKind::parse(s).map(CandidateFailureKind::Run),
        }
    }

    /// Whether the same candidate would fail the same way again: the executor's judgement for a
    /// run ([`FailureKind::is_deterministic`]); an answer without code is the answer's, fixed once
    /// journaled; a failed call or an early stop (which depends on the population's bar) is not.
    pub fn is_deterministic(self) -> bool {
        match self {
            CandidateFailureKind::Run(kind) => kind.is_deterministic(),
            CandidateFailureKind::NoCode => true,
            CandidateFailureKind::LlmFailed | CandidateFailureKind::EarlyStopped => false,
        }
    }
}

impl fmt::Display for CandidateFailureKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl serde::Serialize for CandidateFailureKind {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.as_str())
    }
}

impl<'de> serde::Deserialize<'de> for CandidateFailureKind {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let s = String::deserialize(deserializer)?;
        CandidateFailureKind::parse(&s).ok_or_else(|| serde::de::Error::custom(format!("unknown failure kind {s:?}")))
    }
}

/// A candidate's failure: the kind and a message that shows what was expected and what happened.
/// The message is capped when written and read, as the executor's ([`Failure`]): no journal line or
/// summary holds more than `MAX_FAILURE_CHARS` characters of it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CandidateFailure {
    pub kind: CandidateFailureKind,
    #[serde(with = "trajevo_types::capped")]
    pub message: String,
}

impl CandidateFailure {
    pub fn new(kind: CandidateFailureKind, message: impl Into<String>) -> CandidateFailure {
        CandidateFailure { kind, message: message.into() }
    }
}

impl From<Failure> for CandidateFailure {
    fn from(f: Failure) -> CandidateFailure {
        CandidateFailure { kind: CandidateFailureKind::Run(f.kind), message: f.message }
    }
}

impl fmt::Display for CandidateFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.kind, self.message)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_keep_their_journal_strings() {
        let search = [
            (CandidateFailureKind::NoCode, "no_code"),
            (CandidateFailureKind::LlmFailed, "llm_failed"),
            (CandidateFailureKind::EarlyStopped, "early_stopped"),
        ];
        let run = FailureKind::ALL.map(|k| (CandidateFailureKind::Run(k), k.as_str()));
        for (kind, s) in search.into_iter().chain(run) {
            assert_eq!(serde_json::to_string(&kind).unwrap(), format!("\"{s}\""));
            assert_eq!(serde_json::from_str::<CandidateFailureKind>(&format!("\"{s}\"")).unwrap(), kind);
        }
        assert!(serde_json::from_str::<CandidateFailureKind>("\"bored\"").is_err());
    }
}
