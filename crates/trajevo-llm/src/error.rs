/// A transient fault, retried and counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fault {
    RateLimited,
    ServerError,
    Timeout,
    Connection,
    MalformedJson,
    /// No choice, or a choice with neither text nor a refusal.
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

/// What a call took, answered or not: tokens (measured from `usage`, or estimated when no response
/// carried any), their cost, the requests sent, the transient faults met and the wall time.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Spent {
    pub prompt_tokens: u64,
    pub completion_tokens: u64,
    /// The tokens are estimates (characters / 4): the provider reported no usage.
    pub tokens_estimated: bool,
    pub cost_usd: f64,
    /// Requests sent (1 + retries).
    pub attempts: u32,
    pub faults: Vec<Fault>,
    pub latency_s: f64,
}

#[derive(Debug, Clone, thiserror::Error)]
pub enum LlmError {
    /// The provider refused in a way retrying cannot fix (status 0: it could not be reached at all);
    /// the run must stop.
    #[error("{}", permanent_text(*status, message, hint))]
    Permanent { status: u16, message: String, hint: String },
    /// The cost cap is reached: no new calls.
    #[error("the cost cap of ${cap:.2} is reached (${spent:.4} spent); no new LLM calls are made")]
    CostCap { spent: f64, cap: f64 },
    /// Every attempt met a transient fault.
    #[error("the LLM call failed after {} attempt{}; last fault: {last}", spent.attempts, if spent.attempts == 1 { "" } else { "s" })]
    Exhausted { last: String, spent: Spent },
    /// The provider is not answering for now (calls failing in a row, a `Retry-After` past the
    /// ceiling): nothing is wrong with the config, the run can be resumed later.
    #[error("{}", sentences(&[message, hint]))]
    Unavailable { message: String, hint: String },
    #[error("LLM client setup failed: {0}")]
    Setup(String),
}

impl LlmError {
    /// Errors that end the run (as opposed to one failed call).
    pub fn is_fatal(&self) -> bool {
        !matches!(self, LlmError::Exhausted { .. })
    }

    /// Faults and attempts of a failed call (empty for errors that stop the run).
    pub fn spent(&self) -> Spent {
        match self {
            LlmError::Exhausted { spent, .. } => spent.clone(),
            _ => Spent::default(),
        }
    }
}

fn permanent_text(status: u16, message: &str, hint: &str) -> String {
    let what = match status {
        0 => "the LLM API cannot be reached".to_string(),
        200..=299 => format!("the LLM API's answer cannot be used (HTTP {status})"),
        300..=399 => format!("the LLM API redirected the request (HTTP {status})"),
        _ => format!("the LLM API refused the request (HTTP {status})"),
    };
    sentences(&[&format!("{what}: {message}"), hint])
}

/// Joins sentences with ". ", whatever punctuation each already ends with (a provider's message
/// usually has its own period): never "..", never ". .".
pub(crate) fn sentences(parts: &[&str]) -> String {
    let mut out = String::new();
    for part in parts.iter().map(|p| p.trim()).filter(|p| !p.is_empty()) {
        if !out.is_empty() {
            if !out.ends_with(['.', '!', '?']) {
                out.push('.');
            }
            out.push(' ');
        }
        out.push_str(part);
    }
    if !out.is_empty() && !out.ends_with(['.', '!', '?']) {
        out.push('.');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sentences_never_double_their_periods() {
        assert_eq!(
            sentences(&["Incorrect API key provided.", "Check the key."]),
            "Incorrect API key provided. Check the key."
        );
        assert_eq!(sentences(&["no period", "hint"]), "no period. hint.");
        assert_eq!(sentences(&["asked?", ""]), "asked?");
        let e = LlmError::Permanent { status: 401, message: "Bad key.".into(), hint: "Check it.".into() };
        assert_eq!(e.to_string(), "the LLM API refused the request (HTTP 401): Bad key. Check it.");
    }
}
