//! The run directory: `config.toml`, the append-only journal `events.jsonl`, `candidates/<id>.py`,
//! `best.py`, `summary.json`. Every journal line is flushed and synced when written, so a crash loses
//! at most the line being written; reading tolerates a torn last line.

use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};
use trajevo_llm::{ChatResponse, Fault, Message, Operator, Outcome, Spent};
use trajevo_metrics::Summary;
use trajevo_python::Failure;

use crate::EvolveError;

/// How an individual came to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Origin {
    Seed,
    Init,
    Crossover,
    Mutation,
}

/// One line of `events.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    RunStarted {
        time: String,
        version: String,
        resumed: bool,
    },
    /// An LLM call, keyed by its place in the search (`init/3`, `g2/crossover/7`, ...).
    Llm {
        key: String,
        operator: Operator,
        model: String,
        prompt: Vec<Message>,
        answer: Option<String>,
        error: Option<String>,
        prompt_tokens: u64,
        completion_tokens: u64,
        cost_usd: f64,
        attempts: u32,
        faults: Vec<Fault>,
        latency_s: f64,
        /// The tokens are estimates: the provider reported no usage.
        #[serde(default)]
        tokens_estimated: bool,
        /// How the answer came out (`answer`, `refusal`, `truncated`); none for a failed call.
        #[serde(default)]
        outcome: Option<Outcome>,
        /// The provider's finish reason, as sent (`stop`, `length`, `end_turn`, ...).
        #[serde(default)]
        finish_reason: Option<String>,
        /// What the model said when it declined.
        #[serde(default)]
        refusal: Option<String>,
    },
    /// An individual and its evaluation on the fitness scenes.
    Candidate(CandidateRecord),
    /// The CGES draw of a generation: the archive (one best per generation), its probabilities, the picks.
    Cges {
        generation: u32,
        archive: Vec<Option<String>>,
        objectives: Vec<Option<f64>>,
        probabilities: Vec<f64>,
        picks: Vec<String>,
    },
    Generation {
        generation: u32,
        best_id: Option<String>,
        best_objective: Option<f64>,
        evaluations: u32,
    },
    /// The final best on the held-out test part (once per run).
    Test {
        id: String,
        summary: Option<Summary>,
        failure: Option<Failure>,
    },
    RunFinished {
        time: String,
        status: String,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateRecord {
    pub id: String,
    pub generation: u32,
    pub origin: Origin,
    pub parents: Vec<String>,
    /// `None` when the answer held no usable code.
    pub code_hash: Option<String>,
    pub summary: Option<Summary>,
    pub failure: Option<Failure>,
    /// The result was taken from an earlier individual with the same code, in this run or (through the
    /// evaluation cache) another one: no evaluation ran.
    pub cached: bool,
    pub seconds: f64,
}

impl CandidateRecord {
    /// J, or +inf for a failed individual.
    pub fn objective(&self) -> f64 {
        self.summary.as_ref().map(|s| s.objective).unwrap_or(f64::INFINITY)
    }
}

/// A journaled call that failed after its retries: its error and what it took.
#[derive(Debug, Clone, PartialEq)]
pub struct FailedCall {
    pub error: String,
    pub spent: Spent,
}

/// What a journal already holds, for a resumed run.
#[derive(Debug, Default)]
pub struct Replay {
    pub llm: HashMap<String, Result<ChatResponse, FailedCall>>,
    pub candidates: HashMap<String, CandidateRecord>,
    pub test: Option<(String, Option<Summary>, Option<Failure>)>,
    /// Lines that could not be read (a torn last line after a crash).
    pub skipped_lines: Vec<usize>,
}

/// An open run directory.
pub struct RunDir {
    pub path: PathBuf,
    events: Mutex<File>,
}

impl RunDir {
    /// Creates `<output_dir>/<name>-<timestamp>/` with the resolved config.
    pub fn create(output_dir: &Path, name: &str, config_toml: &str) -> Result<RunDir, EvolveError> {
        let stamp = chrono::Utc::now().format("%Y%m%d-%H%M%S");
        let mut path = output_dir.join(format!("{name}-{stamp}"));
        let mut n = 1;
        while path.exists() {
            n += 1;
            path = output_dir.join(format!("{name}-{stamp}-{n}"));
        }
        std::fs::create_dir_all(path.join("candidates")).map_err(|e| EvolveError::io(&path, e))?;
        write_atomic(&path.join("config.toml"), config_toml.as_bytes())?;
        RunDir::open_events(path)
    }

    /// Opens an existing run directory for appending (resume).
    pub fn open(path: &Path) -> Result<RunDir, EvolveError> {
        if !path.join("config.toml").is_file() {
            return Err(EvolveError::NotARun(path.to_path_buf()));
        }
        std::fs::create_dir_all(path.join("candidates")).map_err(|e| EvolveError::io(path, e))?;
        RunDir::open_events(path.to_path_buf())
    }

    fn open_events(path: PathBuf) -> Result<RunDir, EvolveError> {
        let file = path.join("events.jsonl");
        // A torn last line (no newline) must not glue onto the next event.
        if let Ok(bytes) = std::fs::read(&file) {
            if bytes.last().is_some_and(|&b| b != b'\n') {
                let mut f = OpenOptions::new().append(true).open(&file).map_err(|e| EvolveError::io(&file, e))?;
                f.write_all(b"\n").map_err(|e| EvolveError::io(&file, e))?;
            }
        }
        let events = OpenOptions::new().create(true).append(true).open(&file).map_err(|e| EvolveError::io(&file, e))?;
        Ok(RunDir { path, events: Mutex::new(events) })
    }

    /// Appends one event, flushed and synced.
    pub fn append(&self, event: &Event) -> Result<(), EvolveError> {
        let mut line = serde_json::to_vec(event).expect("events serialise");
        line.push(b'\n');
        let file = self.path.join("events.jsonl");
        let mut events = self.events.lock().expect("journal lock");
        events.write_all(&line).map_err(|e| EvolveError::io(&file, e))?;
        events.sync_data().map_err(|e| EvolveError::io(&file, e))
    }

    pub fn write_candidate(&self, id: &str, code: &str) -> Result<(), EvolveError> {
        write_atomic(&self.path.join("candidates").join(format!("{id}.py")), code.as_bytes())
    }

    pub fn read_candidate(&self, id: &str) -> Option<String> {
        std::fs::read_to_string(self.path.join("candidates").join(format!("{id}.py"))).ok()
    }

    pub fn write_file(&self, name: &str, bytes: &[u8]) -> Result<(), EvolveError> {
        write_atomic(&self.path.join(name), bytes)
    }

    /// Reads the journal of this directory.
    pub fn replay(&self) -> Result<Replay, EvolveError> {
        read_journal(&self.path.join("events.jsonl"))
    }
}

/// Reads `events.jsonl`; unreadable lines are skipped and reported (only a torn last line is expected).
pub fn read_journal(path: &Path) -> Result<Replay, EvolveError> {
    let mut replay = Replay::default();
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(replay),
        Err(e) => return Err(EvolveError::io(path, e)),
    };
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let Ok(event) = serde_json::from_str::<Event>(line) else {
            replay.skipped_lines.push(i + 1);
            continue;
        };
        match event {
            Event::Llm {
                key,
                answer,
                error,
                prompt_tokens,
                completion_tokens,
                cost_usd,
                attempts,
                faults,
                latency_s,
                tokens_estimated,
                outcome,
                finish_reason,
                refusal,
                ..
            } => {
                let result = match (answer, error) {
                    (Some(content), _) => Ok(ChatResponse {
                        content,
                        prompt_tokens,
                        completion_tokens,
                        cost_usd,
                        attempts,
                        faults,
                        latency_s,
                        tokens_estimated,
                        outcome: outcome.unwrap_or_default(),
                        finish_reason,
                        refusal,
                    }),
                    (None, error) => Err(FailedCall {
                        error: error.unwrap_or_default(),
                        spent: Spent {
                            prompt_tokens,
                            completion_tokens,
                            tokens_estimated,
                            cost_usd,
                            attempts,
                            faults,
                            latency_s,
                        },
                    }),
                };
                replay.llm.insert(key, result);
            }
            Event::Candidate(record) => {
                replay.candidates.insert(record.id.clone(), record);
            }
            Event::Test { id, summary, failure } => replay.test = Some((id, summary, failure)),
            _ => {}
        }
    }
    Ok(replay)
}

/// Write to a temp file and rename: readers never see half a file.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), EvolveError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(|e| EvolveError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| EvolveError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(id: &str) -> Event {
        Event::Candidate(CandidateRecord {
            id: id.into(),
            generation: 0,
            origin: Origin::Init,
            parents: vec![],
            code_hash: Some("h".into()),
            summary: None,
            failure: None,
            cached: false,
            seconds: 0.1,
        })
    }

    #[test]
    fn journal_round_trips_and_tolerates_a_torn_last_line() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::create(dir.path(), "t", "x = 1\n").unwrap();
        run.append(&record("a")).unwrap();
        run.append(&record("b")).unwrap();
        drop(run);
        let events = dir.path().read_dir().unwrap().next().unwrap().unwrap().path().join("events.jsonl");
        let mut text = std::fs::read_to_string(&events).unwrap();
        text.push_str("{\"event\":\"candidate\",\"id\":\"c\",\"gener");
        std::fs::write(&events, text).unwrap();
        let replay = read_journal(&events).unwrap();
        assert_eq!(replay.candidates.len(), 2);
        assert_eq!(replay.skipped_lines, vec![3]);
        // Reopening appends after the torn line, on a line of its own.
        let run = RunDir::open(events.parent().unwrap()).unwrap();
        run.append(&record("d")).unwrap();
        let replay = run.replay().unwrap();
        assert!(replay.candidates.contains_key("d") && replay.candidates.len() == 3);
        assert_eq!(replay.skipped_lines, vec![3]);
    }

    #[test]
    fn opening_a_folder_that_is_not_a_run_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(RunDir::open(dir.path()), Err(EvolveError::NotARun(_))));
    }
}
