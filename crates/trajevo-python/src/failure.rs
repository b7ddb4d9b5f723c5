use std::fmt;

/// Why a candidate failed. Every kind is distinct so that reports and the LLM feedback can say what
/// went wrong; the string forms are stable (they appear in JSON output and journals).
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
    /// The LLM's answer held no usable code (set by the search, not the executor).
    NoCode,
    /// The LLM call failed after every retry (set by the search).
    LlmFailed,
    /// Stopped after a subset of the scenes: hopeless (set by the search, when early stop is on).
    EarlyStopped,
}

impl FailureKind {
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
            FailureKind::NoCode => "no_code",
            FailureKind::LlmFailed => "llm_failed",
            FailureKind::EarlyStopped => "early_stopped",
        }
    }
}

impl fmt::Display for FailureKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A failed candidate: the kind and a message that shows what was expected and what happened.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Failure {
    pub kind: FailureKind,
    pub message: String,
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.kind, self.message)
    }
}
