/// A transient fault, retried and counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fault {
    RateLimited,
    ServerError,
    Timeout,
    Connection,
    MalformedJson,
    EmptyChoices,
    TooLarge,
    /// A `command` provider exited non-zero or printed nothing.
    CommandFailed,
}

impl Fault {
    pub fn as_str(self) -> &'static str {
        match self {
            Fault::RateLimited => "rate_limited",
            Fault::ServerError => "server_error",
            Fault::Timeout => "timeout",
            Fault::Connection => "connection",
            Fault::MalformedJson => "malformed_json",
            Fault::EmptyChoices => "empty_choices",
            Fault::TooLarge => "too_large",
            Fault::CommandFailed => "command_failed",
        }
    }
}

#[derive(Debug, Clone, thiserror::Error)]
pub enum LlmError {
    /// The provider refused in a way retrying cannot fix (status 0: it could not be reached at all);
    /// the run must stop.
    #[error("{}: {message}. {hint}", if *status == 0 { "the LLM API cannot be reached".to_string() } else { format!("the LLM API refused the request (HTTP {status})") })]
    Permanent { status: u16, message: String, hint: String },
    /// The cost cap is reached: no new calls.
    #[error("the cost cap of ${cap:.2} is reached (${spent:.4} spent); no new LLM calls are made")]
    CostCap { spent: f64, cap: f64 },
    /// Every attempt met a transient fault.
    #[error("the LLM call failed after {attempts} attempts; last fault: {last}")]
    Exhausted { attempts: u32, last: String, faults: Vec<Fault> },
    #[error("LLM client setup failed: {0}")]
    Setup(String),
}

impl LlmError {
    /// Errors that end the run (as opposed to one failed call).
    pub fn is_fatal(&self) -> bool {
        matches!(self, LlmError::Permanent { .. } | LlmError::CostCap { .. } | LlmError::Setup(_))
    }
}
