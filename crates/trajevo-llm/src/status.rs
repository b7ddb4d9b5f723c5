//! What a provider's error means, whatever the provider: transient (retried), or permanent with what
//! to fix. Each provider's module extracts an [`ErrorInfo`] from its own error shape.

use std::time::Duration;

use crate::retry::{AttemptError, Usage};
use crate::{Fault, LlmError};

/// A provider's error, as its module read it.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct ErrorInfo {
    pub(crate) message: String,
    /// `error.code` (a string such as `insufficient_quota`, or a number such as OpenRouter's 403).
    pub(crate) code: Option<String>,
    /// `error.type` (`invalid_request_error`, `overloaded_error`) or Google's `status`.
    pub(crate) kind: Option<String>,
    /// Google's `ErrorInfo.reason` in the error's `details` (`API_KEY_INVALID`).
    pub(crate) reason: Option<String>,
}

impl ErrorInfo {
    /// The HTTP status the error stands for when it came with a 200 (OpenRouter, some proxies): its
    /// numeric code, else what its code or type names; 0 when it says nothing of the kind.
    pub(crate) fn implied_status(&self) -> u16 {
        if let Some(n) =
            self.code.as_deref().and_then(|c| c.trim().parse::<u16>().ok()).filter(|n| (100..600).contains(n))
        {
            return n;
        }
        let names = [self.code.as_deref(), self.kind.as_deref()];
        for name in names.into_iter().flatten().map(str::to_ascii_lowercase) {
            let status = match name.as_str() {
                "rate_limit_error"
                | "rate_limit_exceeded"
                | "resource_exhausted"
                | "throttling_error"
                | "insufficient_quota"
                | "requests"
                | "tokens" => 429,
                "authentication_error" | "invalid_api_key" | "unauthenticated" => 401,
                "permission_error" | "permission_denied" => 403,
                "not_found_error" | "model_not_found" | "not_found" => 404,
                "invalid_request_error" | "invalid_argument" | "badrequesterror" | "context_length_exceeded" => 400,
                "request_too_large" => 413,
                "overloaded_error" | "unavailable" => 503,
                "api_error" | "server_error" | "internal" | "internal_server_error" => 500,
                "timeout" | "deadline_exceeded" => 408,
                _ => continue,
            };
            return status;
        }
        0
    }

    fn says(&self, needle: &str) -> bool {
        [self.code.as_deref(), self.kind.as_deref(), self.reason.as_deref()]
            .into_iter()
            .flatten()
            .any(|c| c.eq_ignore_ascii_case(needle))
    }

    /// What the error calls itself (`overloaded_error`, `rate_limit_exceeded`), for a message about an
    /// error that came without an HTTP status of its own.
    pub(crate) fn name(&self) -> String {
        self.kind.clone().or_else(|| self.code.clone()).unwrap_or_else(|| "an error".into())
    }

    /// The prompt does not fit the model's context window (each provider words it its own way).
    fn context_too_long(&self) -> bool {
        if self.says("context_length_exceeded") || self.says("request_too_large") {
            return true;
        }
        let m = self.message.to_ascii_lowercase();
        [
            "maximum context length",
            "context length",
            "context window",
            "prompt is too long",
            "too many tokens",
            "reduce the length",
            "input is too long",
        ]
        .iter()
        .any(|p| m.contains(p))
    }
}

/// What an error with HTTP `status` means; `key_hint` says what to check when the key is refused.
pub(crate) fn failure(
    status: u16,
    info: &ErrorInfo,
    retry_after: Option<Duration>,
    usage: Option<Usage>,
    key_hint: &str,
) -> AttemptError {
    let what = if status == 0 { "an error".to_string() } else { format!("HTTP {status}") };
    failure_as(&what, status, info, retry_after, usage, key_hint)
}

/// What an error means that came without a status of its own (in a 200 body, mid-stream), taken as
/// the `status` it implies; `what` says where it came from in the transient fault's message ("an
/// overloaded_error event in the stream"), never an HTTP status that was not sent.
pub(crate) fn failure_as(
    what: &str,
    status: u16,
    info: &ErrorInfo,
    retry_after: Option<Duration>,
    usage: Option<Usage>,
    key_hint: &str,
) -> AttemptError {
    let message = info.message.clone();
    let permanent = |hint: String| AttemptError::Fatal(LlmError::Permanent { status, message: message.clone(), hint });
    if info.says("insufficient_quota") || info.says("billing_error") || status == 402 {
        return permanent("The account has no quota or credit left: add credit, or use another key or provider".into());
    }
    if info.context_too_long() {
        return permanent(
            "The prompt is longer than the model's context window: use a model with a longer context, or shorten the \
             prompts (evolution.reflection_max_words, evolution.long_term_max_words, a shorter seed heuristic)"
                .into(),
        );
    }
    // Gemini refuses a bad key with a 400 INVALID_ARGUMENT whose details say so.
    if info.says("API_KEY_INVALID") {
        return permanent(key_hint.to_string());
    }
    if matches!(status, 0 | 408 | 409 | 425 | 429 | 500..=599) {
        let fault = match status {
            429 => Fault::RateLimited,
            408 => Fault::Timeout,
            _ => Fault::ServerError,
        };
        return AttemptError::Transient { fault, retry_after, message: format!("{what}: {message}"), usage };
    }
    permanent(match status {
        401 => key_hint.to_string(),
        403 => "The key has no access to this model or endpoint (or the provider refuses it from here)".into(),
        404 => "Model or URL not found: check llm.model and llm.base_url (it should end in /v1 or the provider's equivalent)"
            .into(),
        400 | 422 => "The request was rejected: check llm.model, llm.temperature, llm.max_tokens and that the endpoint \
                      speaks this provider's API"
            .into(),
        _ => "Check the [llm] section of the config".into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(code: Option<&str>, kind: Option<&str>, message: &str) -> ErrorInfo {
        ErrorInfo {
            message: message.into(),
            code: code.map(str::to_string),
            kind: kind.map(str::to_string),
            reason: None,
        }
    }

    #[test]
    fn a_200s_error_body_implies_its_status() {
        assert_eq!(info(Some("403"), None, "x").implied_status(), 403);
        assert_eq!(info(None, Some("overloaded_error"), "x").implied_status(), 503);
        assert_eq!(info(None, Some("RESOURCE_EXHAUSTED"), "x").implied_status(), 429);
        assert_eq!(info(Some("weird"), None, "x").implied_status(), 0);
    }

    #[test]
    fn errors_are_transient_or_permanent_with_a_hint() {
        let t = failure(503, &info(None, None, "busy"), None, None, "K");
        assert!(matches!(t, AttemptError::Transient { fault: Fault::ServerError, .. }));
        let q = failure(429, &info(Some("insufficient_quota"), None, "quota"), None, None, "K");
        assert!(matches!(&q, AttemptError::Fatal(e) if e.to_string().contains("credit")));
        let c = failure(400, &info(None, None, "prompt is too long: 210000 tokens > 200000 maximum"), None, None, "K");
        assert!(matches!(&c, AttemptError::Fatal(e) if e.to_string().contains("context window")));
        let k = failure(401, &info(None, None, "no key"), None, None, "Check the key");
        assert!(matches!(&k, AttemptError::Fatal(e) if e.to_string().ends_with("no key. Check the key.")), "{k:?}");
    }
}
