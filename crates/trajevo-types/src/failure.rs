//! Why a candidate's run failed, as the executor says it, and the one shape every evaluation result
//! takes on its way from the worker to the journal: [`Outcome`].

use std::fmt;

use crate::defaults;

/// Why a candidate's run failed. Every kind is distinct so that reports and the LLM feedback can say
/// what went wrong; the string forms are stable (they appear in JSON output, the evaluation cache and
/// journals). The search adds kinds of its own (no code, a failed LLM call, an early stop) in
/// `trajevo-evolve`, around these.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureKind {
    /// The source does not compile.
    SyntaxError,
    /// No `predict_trajectory` (nor a single other top-level function).
    NoFunction,
    /// An `import` failed (module missing, e.g. torch).
    ImportError,
    /// Any other Python exception, including SystemExit and KeyboardInterrupt.
    PythonError,
    /// Output not convertible to a float array of shape `[20, N, 12, 2]`.
    BadOutput,
    /// Output contains NaN or ±inf (after conversion to float32).
    NonFinite,
    /// Wall-clock timeout: the child was killed.
    Timeout,
    /// CPU-time limit (RLIMIT_CPU) reached.
    CpuLimit,
    /// Memory cap (RLIMIT_AS) reached: MemoryError, or killed while allocating.
    MemoryLimit,
    /// The candidate wrote more to stdout/stderr than the output limit: it was killed.
    OutputLimit,
    /// The child died from a signal (segfault, abort, ...).
    Crashed,
    /// The child exited (os._exit, ...) before reporting a result.
    Exited,
    /// The worker process itself died or stopped answering while running the candidate.
    WorkerLost,
}

impl FailureKind {
    /// Every kind, in declaration order.
    pub const ALL: [FailureKind; 13] = [
        FailureKind::SyntaxError,
        FailureKind::NoFunction,
        FailureKind::ImportError,
        FailureKind::PythonError,
        FailureKind::BadOutput,
        FailureKind::NonFinite,
        FailureKind::Timeout,
        FailureKind::CpuLimit,
        FailureKind::MemoryLimit,
        FailureKind::OutputLimit,
        FailureKind::Crashed,
        FailureKind::Exited,
        FailureKind::WorkerLost,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            FailureKind::SyntaxError => "syntax_error",
            FailureKind::NoFunction => "no_function",
            FailureKind::ImportError => "import_error",
            FailureKind::PythonError => "python_error",
            FailureKind::BadOutput => "bad_output",
            FailureKind::NonFinite => "non_finite",
            FailureKind::Timeout => "timeout",
            FailureKind::CpuLimit => "cpu_limit",
            FailureKind::MemoryLimit => "memory_limit",
            FailureKind::OutputLimit => "output_limit",
            FailureKind::Crashed => "crashed",
            FailureKind::Exited => "exited",
            FailureKind::WorkerLost => "worker_lost",
        }
    }

    /// The kind of this string form, if it is one.
    pub fn parse(s: &str) -> Option<FailureKind> {
        FailureKind::ALL.into_iter().find(|k| k.as_str() == s)
    }

    /// Whether a rerun of the same source on the same scenes, seed and limits fails the same way, so
    /// that the failure may be cached and need not be retried. The candidate's own code decides these
    /// (it does not compile, raises, returns a wrong shape or non-finite values: the child reseeds
    /// numpy before every scene, so its run is a function of its inputs). The others depend on the
    /// machine as much as on the code: how loaded it is (a timeout, the CPU limit), how the allocator
    /// and the kernel place memory (the memory cap, a crash while allocating, an `os._exit` from a
    /// handler of either), or the evaluator itself (a lost worker). The output limit is counted over
    /// the whole run, which a timeout may cut short, so it is not cached either.
    pub fn is_deterministic(self) -> bool {
        match self {
            FailureKind::SyntaxError
            | FailureKind::NoFunction
            | FailureKind::ImportError
            | FailureKind::PythonError
            | FailureKind::BadOutput
            | FailureKind::NonFinite => true,
            FailureKind::Timeout
            | FailureKind::CpuLimit
            | FailureKind::MemoryLimit
            | FailureKind::OutputLimit
            | FailureKind::Crashed
            | FailureKind::Exited
            | FailureKind::WorkerLost => false,
        }
    }
}

impl fmt::Display for FailureKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A failed run: the kind and a message that shows what was expected and what happened.
///
/// The message is the candidate's to write (its exception's text, or a failure report it forged) and
/// may be of any length: it is capped ([`cap_text`]) whenever it is written or read, so that no
/// journal, summary, cache entry or worker reply holds more than [`defaults::MAX_FAILURE_CHARS`]
/// characters of it, whatever wrote it, and a file written before the cap reads back capped.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Failure {
    pub kind: FailureKind,
    #[serde(with = "capped")]
    pub message: String,
}

/// `text` cut to at most [`defaults::MAX_FAILURE_CHARS`] characters, its start and its end kept with
/// `… N characters cut …` between (N: how many were left out). A text within the cap is returned as
/// is, and a capped text is within it, so capping twice changes nothing (a record read and written
/// again stays the same).
pub fn cap_text(text: &str) -> std::borrow::Cow<'_, str> {
    cap_text_at(text, defaults::MAX_FAILURE_CHARS)
}

/// [`cap_text`] at `max` characters (at least 64, the marker's room).
pub fn cap_text_at(text: &str, max: usize) -> std::borrow::Cow<'_, str> {
    let max = max.max(64);
    // Bytes bound characters from above: most texts are short and need no counting.
    if text.len() <= max || text.chars().count() <= max {
        return std::borrow::Cow::Borrowed(text);
    }
    let total = text.chars().count();
    // Room for the marker: "\n… " + up to 20 digits + " characters cut …\n" is under 48 characters.
    let keep = max - 48;
    let (head, tail) = (keep / 2, keep - keep / 2);
    let head_end = text.char_indices().nth(head).map_or(text.len(), |(i, _)| i);
    let tail_start = text.char_indices().nth(total - tail).map_or(text.len(), |(i, _)| i);
    let cut = total - head - tail;
    std::borrow::Cow::Owned(format!("{}\n… {cut} characters cut …\n{}", &text[..head_end], &text[tail_start..]))
}

/// Serde for a failure's message: capped both ways (see [`Failure`]).
pub mod capped {
    pub fn serialize<S: serde::Serializer>(text: &str, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(&super::cap_text(text))
    }

    pub fn deserialize<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<String, D::Error> {
        let text = <String as serde::Deserialize>::deserialize(deserializer)?;
        Ok(match super::cap_text(&text) {
            std::borrow::Cow::Borrowed(_) => text,
            std::borrow::Cow::Owned(capped) => capped,
        })
    }
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.kind, self.message)
    }
}

/// How an evaluation ended: scored (`S`, the metrics' summary), or failed (`F`: the executor's
/// [`Failure`], or the search's, which wraps it). One value, never both nor neither.
///
/// It is written as the two fields JSON readers know, `"summary"` and `"failure"`, one of them
/// `null`, so that it can be flattened into a record and read back from files written before it
/// existed.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome<S, F = Failure> {
    Scored(S),
    Failed(F),
}

impl<S, F> Outcome<S, F> {
    pub fn summary(&self) -> Option<&S> {
        match self {
            Outcome::Scored(s) => Some(s),
            Outcome::Failed(_) => None,
        }
    }

    pub fn failure(&self) -> Option<&F> {
        match self {
            Outcome::Scored(_) => None,
            Outcome::Failed(f) => Some(f),
        }
    }

    pub fn is_scored(&self) -> bool {
        matches!(self, Outcome::Scored(_))
    }

    pub fn into_summary(self) -> Option<S> {
        match self {
            Outcome::Scored(s) => Some(s),
            Outcome::Failed(_) => None,
        }
    }

    pub fn into_failure(self) -> Option<F> {
        match self {
            Outcome::Scored(_) => None,
            Outcome::Failed(f) => Some(f),
        }
    }

    pub fn map_failure<G>(self, f: impl FnOnce(F) -> G) -> Outcome<S, G> {
        match self {
            Outcome::Scored(s) => Outcome::Scored(s),
            Outcome::Failed(e) => Outcome::Failed(f(e)),
        }
    }

    pub fn as_ref(&self) -> Outcome<&S, &F> {
        match self {
            Outcome::Scored(s) => Outcome::Scored(s),
            Outcome::Failed(f) => Outcome::Failed(f),
        }
    }
}

#[derive(serde::Serialize)]
struct Fields<S, F> {
    summary: Option<S>,
    failure: Option<F>,
}

#[derive(serde::Deserialize)]
struct OwnedFields<S, F> {
    #[serde(default = "none")]
    summary: Option<S>,
    #[serde(default = "none")]
    failure: Option<F>,
}

fn none<T>() -> Option<T> {
    None
}

impl<S: serde::Serialize, F: serde::Serialize> serde::Serialize for Outcome<S, F> {
    fn serialize<Z: serde::Serializer>(&self, serializer: Z) -> Result<Z::Ok, Z::Error> {
        Fields { summary: self.summary(), failure: self.failure() }.serialize(serializer)
    }
}

impl<'de, S: serde::Deserialize<'de>, F: serde::Deserialize<'de>> serde::Deserialize<'de> for Outcome<S, F> {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        match OwnedFields::<S, F>::deserialize(deserializer)? {
            OwnedFields { summary: Some(s), failure: None } => Ok(Outcome::Scored(s)),
            OwnedFields { summary: None, failure: Some(f) } => Ok(Outcome::Failed(f)),
            OwnedFields { summary: Some(_), failure: Some(_) } => {
                Err(D::Error::custom("an outcome holds both a summary and a failure; one of them must be null"))
            }
            OwnedFields { summary: None, failure: None } => {
                Err(D::Error::custom("an outcome holds neither a summary nor a failure"))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_round_trip_through_their_strings() {
        for kind in FailureKind::ALL {
            let json = serde_json::to_string(&kind).unwrap();
            assert_eq!(json, format!("\"{}\"", kind.as_str()));
            assert_eq!(FailureKind::parse(kind.as_str()), Some(kind));
        }
        assert_eq!(FailureKind::parse("no_code"), None);
    }

    #[test]
    fn only_failures_of_the_code_itself_are_deterministic() {
        let deterministic: Vec<_> = FailureKind::ALL.into_iter().filter(|k| k.is_deterministic()).collect();
        assert_eq!(
            deterministic,
            [
                FailureKind::SyntaxError,
                FailureKind::NoFunction,
                FailureKind::ImportError,
                FailureKind::PythonError,
                FailureKind::BadOutput,
                FailureKind::NonFinite
            ]
        );
    }

    #[test]
    fn an_outcome_is_written_as_summary_and_failure_and_read_back() {
        let scored: Outcome<u32> = Outcome::Scored(7);
        assert_eq!(serde_json::to_string(&scored).unwrap(), r#"{"summary":7,"failure":null}"#);
        let failed: Outcome<u32> = Outcome::Failed(Failure { kind: FailureKind::Timeout, message: "slow".into() });
        let json = serde_json::to_string(&failed).unwrap();
        assert_eq!(json, r#"{"summary":null,"failure":{"kind":"timeout","message":"slow"}}"#);
        assert_eq!(serde_json::from_str::<Outcome<u32>>(&json).unwrap(), failed);
        // A missing field reads as null.
        assert_eq!(serde_json::from_str::<Outcome<u32>>(r#"{"summary":7}"#).unwrap(), scored);
        for bad in [r#"{"summary":null,"failure":null}"#, r#"{"summary":7,"failure":{"kind":"timeout","message":""}}"#]
        {
            assert!(serde_json::from_str::<Outcome<u32>>(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_long_text_keeps_its_ends_within_the_cap_and_capping_twice_changes_nothing() {
        let text = format!("HEAD{}TAIL", "é".repeat(900_000));
        let capped = cap_text_at(&text, 1000);
        assert!(capped.chars().count() <= 1000, "{}", capped.chars().count());
        assert!(capped.starts_with("HEAD") && capped.ends_with("TAIL"));
        assert!(capped.contains("\n… 899056 characters cut …\n"), "{capped}");
        assert_eq!(cap_text_at(&capped, 1000), capped);
        let short = "a short text";
        assert!(matches!(cap_text_at(short, 1000), std::borrow::Cow::Borrowed(_)));
        // Exactly at the cap: kept whole.
        let exact = "x".repeat(1000);
        assert_eq!(cap_text_at(&exact, 1000), exact);
    }

    #[test]
    fn a_failure_is_capped_when_written_and_when_read() {
        let huge = format!("start {} end", "x".repeat(2 * defaults::MAX_FAILURE_CHARS));
        let failure = Failure { kind: FailureKind::PythonError, message: huge.clone() };
        let json = serde_json::to_string(&failure).unwrap();
        assert!(json.len() < defaults::MAX_FAILURE_CHARS + 100, "{}", json.len());
        let read: Failure = serde_json::from_str(&json).unwrap();
        assert!(read.message.starts_with("start ") && read.message.ends_with(" end"));
        // A file written before the cap reads back capped.
        let old = serde_json::json!({"kind": "python_error", "message": huge}).to_string();
        let read_old: Failure = serde_json::from_str(&old).unwrap();
        assert_eq!(read_old, read);
        assert_eq!(serde_json::to_string(&read_old).unwrap(), json, "stable once capped");
    }

    #[test]
    fn a_flattened_outcome_keeps_the_fields_of_its_record() {
        #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
        struct Record {
            id: String,
            #[serde(flatten)]
            outcome: Outcome<u32>,
            cached: bool,
        }
        let r = Record { id: "a".into(), outcome: Outcome::Scored(3), cached: true };
        let json = serde_json::to_string(&r).unwrap();
        assert_eq!(json, r#"{"id":"a","summary":3,"failure":null,"cached":true}"#);
        assert_eq!(serde_json::from_str::<Record>(&json).unwrap(), r);
    }
}
