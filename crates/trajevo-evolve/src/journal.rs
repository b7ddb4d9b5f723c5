//! The run directory: `config.toml`, `manifest.json`, the append-only journal `events.jsonl`,
//! `candidates/<id>.py`, `best.py`, `summary.json`, and `lock` (see [`FolderLock`]).
//!
//! Every journal line is synced when written and carries `"at"` (when) and `"h"`: 128 bits, in hex,
//! of sha256(the previous line's `h` ‖ the line without its `h`). A chain, so a changed, removed or
//! reordered line is found and named. A crash loses at most the line being written: a last line
//! without its newline that does not verify is torn, and cut off when the run goes on; any other line
//! that does not verify stops a resume. Journals of versions without checksums are read as they were
//! (their lines are "legacy"), and chained from their last line on.

use std::collections::{BTreeMap, HashMap};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use trajevo_llm::{ChatResponse, Fault, Message, Outcome, Spent};
use trajevo_metrics::Summary;
use trajevo_types::{Fitness, GroupFigures, Part};

use crate::extract::{code_hash, extract_code};
use crate::failure::CandidateFailure;
use crate::lock::FolderLock;
use crate::manifest::{JournalRecord, RunManifest};
use crate::status::RunStatus;
use crate::variation::Operator;
use crate::{EvolveError, RunSummary};

pub const JOURNAL_FILE: &str = "events.jsonl";
pub const MANIFEST_FILE: &str = "manifest.json";
/// How far the journal goes ([`Extent`]), rewritten (synced, renamed) after every line.
pub const HIGH_WATER_FILE: &str = "high_water.json";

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
    /// An invocation (`run` or `resume`) begins.
    RunStarted {
        time: String,
        version: String,
        resumed: bool,
        /// 1 for the `run`, then one more per `resume`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        invocation: Option<u32>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        command: Option<String>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pid: Option<u32>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        host: Option<String>,
        /// The sha256 of `manifest.json` this invocation works under.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        manifest_sha256: Option<String>,
        /// This invocation keeps `high_water.json` after every line: from then on the folder must have
        /// one (absent in journals of versions before it).
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        high_water: bool,
    },
    /// A change of the config or data, accepted by `resume --allow-changed`; `manifest.json` now
    /// records the new state.
    ConfigChanged {
        time: String,
        changes: Vec<String>,
        manifest_sha256: String,
    },
    /// `resume --allow-truncated` went on from a journal shorter than the run had recorded (or with
    /// its mark missing): `lines` lines were there, and `why` says what was recorded.
    JournalTruncated {
        time: String,
        lines: usize,
        why: String,
    },
    /// A torn last line (a crash in the middle of a write) was cut off before this invocation went on.
    TornLineRemoved {
        time: String,
        line: usize,
        bytes: usize,
    },
    /// An LLM call, keyed by its place in the search (`init/3`, `g2/crossover/7`, ...). A failed
    /// call has `error`, and the attempts and faults it met.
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
    /// The reference (CVM) on a part the search scores on (the fitness part, the validation part):
    /// its figures per scene group are what the relative fitness aggregations divide by.
    Reference {
        part: Part,
        /// The reference's name (`CVM`).
        name: String,
        code_hash: String,
        /// The fingerprint of the scenes.
        scenes: String,
        summary: Summary,
        groups: Vec<GroupFigures>,
    },
    /// A finalist (one of the top `evolution.validation_top` by fitness) scored on the validation
    /// part, which no earlier decision saw.
    Validation {
        id: String,
        code_hash: Option<String>,
        /// Written as `summary` and `failure`.
        #[serde(flatten)]
        outcome: trajevo_types::Outcome<Summary>,
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        groups: Vec<GroupFigures>,
        /// Every aggregation of `groups` (the reference: CVM on the validation part).
        #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
        fitness: BTreeMap<Fitness, f64>,
        scenes: String,
    },
    /// The final best, decided before the test part is opened: `rule` `validation` (the lowest
    /// validation value of the finalists, in fitness order) or `fitness` (the elitist).
    FinalPick {
        id: String,
        rule: String,
        /// The candidates it was chosen from, best fitness first, and the value each was compared by.
        finalists: Vec<String>,
        values: Vec<Option<f64>>,
    },
    /// The final best on the held-out test part: a success, or a failure that `resume` tries again.
    Test {
        id: String,
        /// Written as `summary` and `failure`.
        #[serde(flatten)]
        outcome: trajevo_types::Outcome<Summary>,
        /// The fingerprint of the test scenes.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        scenes: Option<String>,
    },
    /// Another finalist on the held-out test part, after the final pick and its test: for the
    /// summary and the report only (no decision reads it).
    FinalistTest {
        id: String,
        #[serde(flatten)]
        outcome: trajevo_types::Outcome<Summary>,
        scenes: String,
    },
    /// An invocation ends (`completed`, `cost_cap`, `llm_error`, `test_failed`, `interrupted`).
    RunFinished {
        time: String,
        status: RunStatus,
        /// Wall time of this invocation.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        seconds: Option<f64>,
        /// The signal that stopped it.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        signal: Option<String>,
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
    /// The summary on the fitness scenes, or why there is none; written as `summary` and `failure`.
    #[serde(flatten)]
    pub outcome: trajevo_types::Outcome<Summary, CandidateFailure>,
    /// The result was taken from an earlier individual with the same code, in this run or (through the
    /// evaluation cache) another one: no evaluation ran.
    pub cached: bool,
    /// Wall time from its scoring's start to its record, the wait for a worker included.
    pub seconds: f64,
    /// The fingerprint of the fitness scenes it was scored on (absent in old journals).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenes: Option<String>,
    /// Of its evaluation, the time it waited for a worker (the longest of its shards'), seconds.
    /// Absent when no evaluation of its own ran (shared, cached, no code) and in old journals.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub queue_seconds: Option<f64>,
    /// Its evaluation's own time, the queue wait excluded, seconds (absent likewise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_seconds: Option<f64>,
    /// Of its evaluation, the CPU time of the candidate's process (every thread, its import
    /// included; with shards, all of them), seconds: what its time budget is counted in. Absent
    /// likewise, and in journals before CPU budgets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_seconds: Option<f64>,
    /// Of its evaluation, the wall time of the candidate's process (fork to end; with shards, the
    /// longest), seconds: what its wall-clock cap is counted in. Absent likewise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall_seconds: Option<f64>,
    /// Its CPU time per fitness scene (every CPU second of its process: import, calls, threads; its
    /// import once when split across workers), when it completed there: what the speed objective
    /// ranks, and the final test gives it a budget from this (see `TimeBudget::proven`). Kept for
    /// shared and cached results. Journals before CPU budgets hold the wall time of its calls here.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ms_per_scene: Option<f64>,
    /// Its figures on each scene group of the fitness part (absent in journals before groups).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub groups: Vec<GroupFigures>,
    /// Every fitness aggregation of `groups` (CVM on the fitness part as the reference), so that a
    /// finished run can be re-ranked by any of them.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub fitness: BTreeMap<Fitness, f64>,
}

impl CandidateRecord {
    /// J, or +inf for a failed individual.
    pub fn objective(&self) -> f64 {
        self.summary().map(|s| s.objective).unwrap_or(f64::INFINITY)
    }

    /// Its fitness by `aggregation`, +inf for a failed individual: `pooled` is J itself (so a run
    /// of the default selects exactly as before aggregations existed); the others come from the
    /// journaled `fitness` (+inf when absent).
    pub fn fitness_value(&self, aggregation: Fitness) -> f64 {
        value_of(self.summary(), &self.fitness, aggregation)
    }

    pub fn summary(&self) -> Option<&Summary> {
        self.outcome.summary()
    }

    pub fn failure(&self) -> Option<&CandidateFailure> {
        self.outcome.failure()
    }
}

/// The value of an aggregation for a summary and its aggregations (see
/// [`CandidateRecord::fitness_value`]).
pub fn value_of(summary: Option<&Summary>, fitness: &BTreeMap<Fitness, f64>, aggregation: Fitness) -> f64 {
    match (summary, aggregation) {
        (None, _) => f64::INFINITY,
        (Some(s), Fitness::Pooled) => s.objective,
        (Some(_), f) => fitness.get(&f).copied().unwrap_or(f64::INFINITY),
    }
}

/// Every aggregation of a scored candidate's `groups` against the reference's (`pooled`: its J).
/// An aggregation that cannot be computed (no groups, no reference) is left out.
pub fn aggregations(summary: &Summary, groups: &[GroupFigures], reference: &[GroupFigures]) -> BTreeMap<Fitness, f64> {
    let mut out = BTreeMap::new();
    out.insert(Fitness::Pooled, summary.objective);
    for f in Fitness::ALL.into_iter().filter(|f| *f != Fitness::Pooled) {
        if let Ok(v) = f.aggregate(groups, reference) {
            out.insert(f, v);
        }
    }
    out
}

/// The run's final best as journaled: the final pick, else the last generation's elitist.
pub fn final_best_id(entries: &[Entry]) -> Option<String> {
    let pick = entries.iter().rev().find_map(|e| match &e.event {
        Event::FinalPick { id, .. } => Some(id.clone()),
        _ => None,
    });
    pick.or_else(|| {
        entries.iter().rev().find_map(|e| match &e.event {
            Event::Generation { best_id, .. } => best_id.clone(),
            _ => None,
        })
    })
}

/// A journaled call that failed after its retries: its error and what it took.
#[derive(Debug, Clone, PartialEq)]
pub struct FailedCall {
    pub error: String,
    pub spent: Spent,
}

/// A journal line: the event and when it was written (absent on legacy lines).
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    pub event: Event,
    pub at: Option<chrono::DateTime<chrono::Utc>>,
}

/// A journaled test of a best: its id, the result, and the fingerprint of the test scenes.
#[derive(Debug, Clone, PartialEq)]
pub struct TestRecord {
    pub id: String,
    pub outcome: trajevo_types::Outcome<Summary>,
    pub scenes: Option<String>,
}

/// A journaled reference on a part.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceRecord {
    pub code_hash: String,
    pub scenes: String,
    pub summary: Summary,
    pub groups: Vec<GroupFigures>,
}

/// A journaled validation of a finalist.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidationRecord {
    pub code_hash: Option<String>,
    pub outcome: trajevo_types::Outcome<Summary>,
    pub groups: Vec<GroupFigures>,
    pub fitness: BTreeMap<Fitness, f64>,
    pub scenes: String,
}

/// What a journal already holds, for a resumed run (the last record of a key wins).
#[derive(Debug, Default)]
pub struct Replay {
    pub llm: HashMap<String, Result<ChatResponse, FailedCall>>,
    pub candidates: HashMap<String, CandidateRecord>,
    /// The last test of the final best.
    pub test: Option<TestRecord>,
    /// The reference's figures per part (the last record of a part wins).
    pub references: HashMap<Part, ReferenceRecord>,
    /// Finalists scored on the validation part, by id.
    pub validations: HashMap<String, ValidationRecord>,
    pub final_pick: Option<Event>,
    /// Finalists other than the final best scored on the test part, by id.
    pub finalist_tests: HashMap<String, TestRecord>,
    pub cges: HashMap<u32, Event>,
    pub generations: HashMap<u32, Event>,
    /// Legacy lines that could not be read (torn by a crash of a version without checksums).
    pub skipped_lines: Vec<usize>,
}

impl Replay {
    pub fn from_entries(entries: &[Entry]) -> Replay {
        let mut replay = Replay::default();
        for entry in entries {
            match &entry.event {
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
                            content: content.clone(),
                            prompt_tokens: *prompt_tokens,
                            completion_tokens: *completion_tokens,
                            cost_usd: *cost_usd,
                            attempts: *attempts,
                            faults: faults.clone(),
                            latency_s: *latency_s,
                            tokens_estimated: *tokens_estimated,
                            outcome: outcome.unwrap_or_default(),
                            finish_reason: finish_reason.clone(),
                            refusal: refusal.clone(),
                        }),
                        (None, error) => Err(FailedCall {
                            error: error.clone().unwrap_or_default(),
                            spent: Spent {
                                prompt_tokens: *prompt_tokens,
                                completion_tokens: *completion_tokens,
                                tokens_estimated: *tokens_estimated,
                                cost_usd: *cost_usd,
                                attempts: *attempts,
                                faults: faults.clone(),
                                latency_s: *latency_s,
                            },
                        }),
                    };
                    replay.llm.insert(key.clone(), result);
                }
                Event::Candidate(record) => {
                    replay.candidates.insert(record.id.clone(), record.clone());
                }
                Event::Test { id, outcome, scenes } => {
                    replay.test = Some(TestRecord { id: id.clone(), outcome: outcome.clone(), scenes: scenes.clone() })
                }
                Event::Reference { part, code_hash, scenes, summary, groups, .. } => {
                    let record = ReferenceRecord {
                        code_hash: code_hash.clone(),
                        scenes: scenes.clone(),
                        summary: summary.clone(),
                        groups: groups.clone(),
                    };
                    replay.references.insert(*part, record);
                }
                Event::Validation { id, code_hash, outcome, groups, fitness, scenes } => {
                    let record = ValidationRecord {
                        code_hash: code_hash.clone(),
                        outcome: outcome.clone(),
                        groups: groups.clone(),
                        fitness: fitness.clone(),
                        scenes: scenes.clone(),
                    };
                    replay.validations.insert(id.clone(), record);
                }
                e @ Event::FinalPick { .. } => replay.final_pick = Some(e.clone()),
                Event::FinalistTest { id, outcome, scenes } => {
                    let record = TestRecord { id: id.clone(), outcome: outcome.clone(), scenes: Some(scenes.clone()) };
                    replay.finalist_tests.insert(id.clone(), record);
                }
                e @ Event::Cges { generation, .. } => {
                    replay.cges.insert(*generation, e.clone());
                }
                e @ Event::Generation { generation, .. } => {
                    replay.generations.insert(*generation, e.clone());
                }
                _ => {}
            }
        }
        replay
    }
}

/// A journal as read and verified.
#[derive(Debug, Default)]
pub struct Journal {
    pub entries: Vec<Entry>,
    /// Lines without checksums (written by a version of trajevo-rs that did not checksum them).
    pub legacy_lines: usize,
    /// Unreadable legacy lines, skipped.
    pub skipped_lines: Vec<usize>,
    /// A torn last line: its number and length in bytes.
    pub torn: Option<(usize, usize)>,
    pub exists: bool,
    /// The number of the last good line (blank and skipped legacy lines count): how far the journal
    /// goes, as [`Extent::lines`] counts.
    pub lines: usize,
    /// The lines of its unchained head, as kept (a torn last line excluded).
    pub legacy_head_lines: usize,
    /// Each chained line's number and `h`, in order.
    links: Vec<(usize, String)>,
    /// The chain value the next line continues from.
    next_link: String,
    /// Bytes up to the end of the last good line.
    good_len: u64,
    /// The last line verified but lacks its newline (a crash just before it).
    missing_newline: bool,
}

/// What a run folder says about the form of its journal; [`Chain::of`] reads it from the manifest.
///
/// Invariant: a folder whose journal is chained refuses every line that is not, but for the
/// unchained head of a journal started by a version before checksums (which the manifest written at
/// its first resume counts). And no line that holds what only chained versions write (an `h` or `at`
/// field, an invocation's start with its number, pid, host, command or manifest) is ever read as
/// unchained, whatever the folder: CRLF line endings, a trailing space or a removed `h` do not turn
/// the chain off.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chain {
    /// No `manifest.json`: a folder of a version before checksums (they came with manifests). Its
    /// lines are read as written up to its first chained line.
    Unknown,
    /// A manifest that does not record the journal's form (written before it did): the journal is
    /// chained, since every version that writes manifests chains its journal; unchained lines only at
    /// its head, and at least one chained line.
    Implied,
    /// The manifest's record: every line after the first `legacy_lines` is chained.
    Recorded { legacy_lines: usize },
}

impl Chain {
    pub fn of(manifest: Option<&RunManifest>) -> Chain {
        match manifest.map(|m| m.journal) {
            None => Chain::Unknown,
            Some(None) => Chain::Implied,
            Some(Some(r)) => Chain::Recorded { legacy_lines: r.legacy_lines },
        }
    }

    /// Whether line `number` may be one without a checksum (before the first chained line).
    fn allows_unchained(self, number: usize) -> bool {
        match self {
            Chain::Unknown | Chain::Implied => true,
            Chain::Recorded { legacy_lines } => number <= legacy_lines,
        }
    }
}

/// How far a journal goes: what `high_water.json` (after every line) and `summary.json` (at every
/// end of an invocation) record, and what `resume` and [`crate::RunRecord`] hold the journal to.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Extent {
    /// The number of its last line.
    pub lines: usize,
    /// Its bytes, up to the end of that line.
    pub bytes: u64,
    /// That line's `h`; none for a journal that has no chained line yet.
    pub h: Option<String>,
}

/// `,"h":"` + 32 hex digits + `"}`.
const SUFFIX_LEN: usize = 6 + 32 + 2;

/// The chain: 128 bits of sha256(previous link ‖ "\n" ‖ the line without its `h`).
fn link(previous: &str, body: &[u8]) -> String {
    let mut hasher = Sha256::new();
    hasher.update(previous.as_bytes());
    hasher.update(b"\n");
    hasher.update(body);
    hasher.finalize()[..16].iter().map(|b| format!("{b:02x}")).collect()
}

/// Where the chain starts after `prefix`, the legacy lines of a journal that had no checksums.
fn legacy_link(prefix: &[u8]) -> String {
    if prefix.is_empty() { String::new() } else { link("legacy", prefix) }
}

fn has_checksum(line: &[u8]) -> bool {
    let n = line.len();
    n > SUFFIX_LEN && line.ends_with(b"\"}") && &line[n - SUFFIX_LEN..n - SUFFIX_LEN + 6] == b",\"h\":\""
}

fn contains(haystack: &[u8], needle: &[u8]) -> bool {
    haystack.windows(needle.len()).any(|w| w == needle)
}

/// The fields of an invocation's start that only versions that chain their journal write.
const CHAINED_START_FIELDS: [&str; 6] = ["invocation", "command", "pid", "host", "manifest_sha256", "high_water"];

/// Why a line without a valid checksum was written by a version that chains its lines (so it is not a
/// legacy line whatever it looks like now), or `None`. Inside a JSON string every `"` is escaped, so
/// the bytes `"h":"` or `"at":"` are a field, never text.
fn chained_trace(line: &[u8]) -> Option<&'static str> {
    if has_checksum(line.trim_ascii_end()) {
        return Some("its checksum");
    }
    match serde_json::from_slice::<serde_json::Value>(line) {
        Ok(serde_json::Value::Object(o)) => {
            if o.contains_key("h") {
                Some("an \"h\" field")
            } else if o.contains_key("at") {
                Some("an \"at\" field")
            } else if o.get("event").and_then(|e| e.as_str()) == Some("run_started")
                && CHAINED_START_FIELDS.iter().any(|k| o.contains_key(*k))
            {
                Some("an invocation's start with its number, pid, host or manifest")
            } else {
                None
            }
        }
        _ if contains(line, b"\"h\":\"") => Some("an \"h\" field"),
        _ if contains(line, b"\"at\":\"") => Some("an \"at\" field"),
        _ => None,
    }
}

/// Why `line` (which does not verify) is not the line that was written, in words that say what to do
/// where the cause is a known one.
fn diagnose(line: &[u8], fallback: String) -> String {
    let trimmed = line.trim_ascii_end();
    if trimmed.len() < line.len() && has_checksum(trimmed) {
        let tail = &line[trimmed.len()..];
        return if tail.contains(&b'\r') {
            "ends in a carriage return after its checksum: the file was given CRLF line endings (an editor, a copy \
             in text mode, git's autocrlf). Undo it (`sed -i 's/\\r$//' events.jsonl`: the chain verifies again if \
             nothing else changed) or restore events.jsonl from a backup"
                .into()
        } else {
            "ends in whitespace after its checksum (an editor?). Remove it (`sed -i 's/[[:space:]]*$//' \
             events.jsonl`: the chain verifies again if nothing else changed) or restore events.jsonl from a backup"
                .into()
        };
    }
    if std::str::from_utf8(line).is_err() {
        return "is not UTF-8".into();
    }
    if !has_checksum(line) {
        if let Some(trace) = chained_trace(line) {
            return format!(
                "has no checksum (\"h\"), though it was written by a version that chains its lines (it has {trace}): \
                 its checksum was removed or its end changed. Restore events.jsonl from a backup"
            );
        }
    }
    fallback
}

/// A checked line's event, time and link; `Err` says why it does not verify.
fn verify(line: &[u8], previous: &str) -> Result<(Entry, String), String> {
    if !has_checksum(line) {
        return Err(if line.is_empty() { "is empty".into() } else { "has no checksum (\"h\")".into() });
    }
    let n = line.len();
    let h = std::str::from_utf8(&line[n - 34..n - 2]).map_err(|_| "has a damaged checksum".to_string())?;
    let mut body = line[..n - SUFFIX_LEN].to_vec();
    body.push(b'}');
    if link(previous, &body) != h {
        return Err("fails its checksum: it was changed after it was written, or a line before it was removed \
                    or changed"
            .into());
    }
    let value: serde_json::Value = serde_json::from_slice(&body).map_err(|e| format!("is not JSON ({e})"))?;
    let at = value["at"].as_str().and_then(|t| chrono::DateTime::parse_from_rfc3339(t).ok()).map(|t| t.to_utc());
    let event = serde_json::from_value(value)
        .map_err(|e| format!("holds an event this version does not know ({e}); use the trajevo-rs that wrote it"))?;
    Ok((Entry { event, at }, h.to_string()))
}

impl Journal {
    /// Reads and verifies `events.jsonl` (a missing file is an empty journal with `exists` false) as
    /// a journal of the form `chain` says (see [`Chain`]).
    pub fn read(path: &Path, chain: Chain) -> Result<Journal, EvolveError> {
        let mut journal = Journal::default();
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(journal),
            Err(e) => return Err(EvolveError::io(path, e)),
        };
        journal.exists = true;
        let damaged =
            |line: usize, reason: String| EvolveError::JournalDamaged { path: path.to_path_buf(), line, reason };
        let mut link_now: Option<String> = None;
        let (mut pos, mut number) = (0usize, 0usize);
        while pos < bytes.len() {
            number += 1;
            let newline = bytes[pos..].iter().position(|&b| b == b'\n').map(|i| pos + i);
            let line = &bytes[pos..newline.unwrap_or(bytes.len())];
            let next = newline.map_or(bytes.len(), |i| i + 1);
            let complete = newline.is_some();
            let unchained_here = link_now.is_none() && chain.allows_unchained(number);
            if unchained_here && !has_checksum(line) && chained_trace(line).is_none() {
                // A legacy line (or the torn last line of a legacy journal).
                let blank = line.iter().all(u8::is_ascii_whitespace);
                match serde_json::from_slice::<Event>(line) {
                    _ if blank => {}
                    Ok(event) => {
                        journal.entries.push(Entry { event, at: None });
                        journal.legacy_lines += 1;
                        journal.missing_newline = !complete;
                    }
                    Err(_) if !complete => journal.torn = Some((number, line.len())),
                    Err(_) => journal.skipped_lines.push(number),
                }
                if complete || journal.missing_newline {
                    journal.good_len = next as u64;
                    journal.lines = number;
                    journal.legacy_head_lines = number;
                }
                pos = next;
                continue;
            }
            let previous = link_now.clone().unwrap_or_else(|| legacy_link(&bytes[..pos]));
            match verify(line, &previous) {
                Ok((entry, h)) => {
                    journal.entries.push(entry);
                    journal.links.push((number, h.clone()));
                    link_now = Some(h);
                    journal.good_len = next as u64;
                    journal.lines = number;
                    journal.missing_newline = !complete;
                }
                Err(_) if !complete => journal.torn = Some((number, line.len())),
                Err(reason) => {
                    let reason = match chain {
                        Chain::Recorded { legacy_lines } if link_now.is_none() && !has_checksum(line) => diagnose(
                            line,
                            format!(
                                "{reason}: every line after line {legacy_lines} of this journal is chained (manifest.json says so)"
                            ),
                        ),
                        _ => diagnose(line, reason),
                    };
                    return Err(damaged(number, reason));
                }
            }
            pos = next;
        }
        if chain == Chain::Implied && link_now.is_none() && journal.lines > 0 {
            return Err(damaged(
                1,
                "has no checksum, and neither has any line after it, though manifest.json says the journal is chained \
                 (every version that writes manifests chains its journal): its checksums were removed. Restore \
                 events.jsonl from a backup (if this folder really is one of a version without checksums whose first \
                 resume was killed at once, remove its manifest.json)"
                    .into(),
            ));
        }
        journal.next_link = link_now.unwrap_or_else(|| {
            // The legacy lines as they will stand: with the newline a continued run adds.
            let mut prefix = bytes[..journal.good_len as usize].to_vec();
            if journal.missing_newline {
                prefix.push(b'\n');
            }
            legacy_link(&prefix)
        });
        Ok(journal)
    }

    pub fn replay(&self) -> Replay {
        let mut replay = Replay::from_entries(&self.entries);
        replay.skipped_lines = self.skipped_lines.clone();
        replay
    }

    /// The status the last invocation ended with, if it ended.
    pub fn last_status(&self) -> Option<RunStatus> {
        self.entries.iter().rev().find_map(|e| match &e.event {
            Event::RunStarted { .. } => Some(None),
            Event::RunFinished { status, .. } => Some(Some(*status)),
            _ => None,
        })?
    }

    /// The sha256 of `manifest.json` the journal last recorded.
    pub fn manifest_sha256(&self) -> Option<&str> {
        self.entries.iter().rev().find_map(|e| match &e.event {
            Event::RunStarted { manifest_sha256: Some(h), .. } => Some(h.as_str()),
            Event::ConfigChanged { manifest_sha256, .. } => Some(manifest_sha256.as_str()),
            _ => None,
        })
    }

    /// How far the journal goes now.
    pub fn extent(&self) -> Extent {
        Extent { lines: self.lines, bytes: self.good_len, h: self.links.last().map(|(_, h)| h.clone()) }
    }

    /// Whether a version that keeps `high_water.json` wrote any of its lines.
    fn keeps_high_water(&self) -> bool {
        self.entries.iter().any(|e| matches!(e.event, Event::RunStarted { high_water: true, .. }))
    }

    /// Why this journal does not go as far as `recorded` (read from `by`), if it does not: it is
    /// shorter, or its line there is another.
    fn short_of(&self, recorded: &Extent, by: &Path) -> Option<Shortfall> {
        if self.lines < recorded.lines {
            return Some(Shortfall::Cut { lines: self.lines, recorded: recorded.lines, by: by.to_path_buf() });
        }
        let here = self.links.iter().find(|(n, _)| *n == recorded.lines).map(|(_, h)| h);
        match &recorded.h {
            Some(h) if here != Some(h) => Some(Shortfall::Replaced { line: recorded.lines, by: by.to_path_buf() }),
            _ => None,
        }
    }
}

/// How a journal falls short of what its folder recorded of it.
#[derive(Debug, Clone, PartialEq)]
pub enum Shortfall {
    /// It has `lines` lines; `by` recorded `recorded`.
    Cut { lines: usize, recorded: usize, by: PathBuf },
    /// Its line `line` is not the one `by` recorded there.
    Replaced { line: usize, by: PathBuf },
    /// `high_water.json` is gone, though the run keeps one.
    MarkMissing { path: PathBuf },
}

impl std::fmt::Display for Shortfall {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Shortfall::Cut { lines, recorded, by } => write!(
                f,
                "has {lines} lines, but the run recorded {recorded} ({}): its last {} line(s) were cut (a partial copy, \
                 an older backup, an edit), and their work would be done again",
                by.display(),
                recorded - lines
            ),
            Shortfall::Replaced { line, by } => write!(
                f,
                "is not the journal the run wrote: its line {line} is not the one {} recorded there (another run's \
                 journal copied over it, or one rewritten)",
                by.display()
            ),
            Shortfall::MarkMissing { path } => write!(
                f,
                "cannot be checked for cut lines: {} is missing, though the run keeps it (manifest.json, or the \
                 journal's own invocations, say so)",
                path.display()
            ),
        }
    }
}

/// A run folder's journal, read and checked against what the folder records of it: the manifest
/// (the journal's form; its own sha256 is in the journal), `high_water.json` and the summary's
/// [`Extent`] (how far the journal went). The mark is read before the journal (and the caller reads
/// the summary before that): a live writer only makes the journal grow after them, so a reader
/// beside a running invocation is never refused.
pub(crate) struct Folder {
    pub journal: Journal,
    pub manifest: Option<RunManifest>,
    /// How the journal falls short of what was recorded, when the caller accepts that.
    pub shortfall: Option<Shortfall>,
}

pub(crate) fn read_folder(dir: &Path, summary: Option<Extent>, accept_short: bool) -> Result<Folder, EvolveError> {
    let mark_path = dir.join(HIGH_WATER_FILE);
    let mark = match std::fs::read(&mark_path) {
        Ok(bytes) => match serde_json::from_slice::<Extent>(&bytes) {
            Ok(extent) => Some(extent),
            // Written whole (synced, renamed): an unreadable mark was written by someone else.
            Err(_) if accept_short => None,
            Err(e) => {
                return Err(EvolveError::Unreadable {
                    path: mark_path,
                    message: format!("{e}; {}", RESTORE_OR_ACCEPT),
                });
            }
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(EvolveError::io(&mark_path, e)),
    };
    let manifest_path = dir.join(MANIFEST_FILE);
    let manifest_bytes = match std::fs::read(&manifest_path) {
        Ok(bytes) => Some(bytes),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(EvolveError::io(&manifest_path, e)),
    };
    let parsed = manifest_bytes.as_deref().map(serde_json::from_slice::<RunManifest>);
    // An unreadable manifest still says the journal is chained.
    let chain = match &parsed {
        None => Chain::Unknown,
        Some(Ok(m)) => Chain::of(Some(m)),
        Some(Err(_)) => Chain::Implied,
    };
    let journal = Journal::read(&dir.join(JOURNAL_FILE), chain)?;
    let manifest =
        match (manifest_bytes, parsed) {
            (Some(bytes), Some(parsed)) => {
                if journal.manifest_sha256().is_some_and(|h| h != sha256_hex(&bytes)) {
                    return Err(EvolveError::ManifestChanged { path: manifest_path });
                }
                Some(parsed.map_err(|e| EvolveError::ManifestUnreadable {
                    path: manifest_path.clone(),
                    message: e.to_string(),
                })?)
            }
            _ => {
                // A mark is written only in a folder that has its manifest.
                if journal.manifest_sha256().is_some() || mark.is_some() {
                    return Err(EvolveError::ManifestMissing { path: manifest_path });
                }
                None
            }
        };
    // An empty or missing journal is the caller's to name (it knows whether the run had started).
    if journal.entries.is_empty() {
        return Ok(Folder { journal, manifest, shortfall: None });
    }
    let keeps_mark =
        manifest.as_ref().and_then(|m| m.journal).is_some_and(|r| r.high_water) || journal.keeps_high_water();
    let summary_path = dir.join(crate::SUMMARY_FILE);
    let shortfall = match &mark {
        Some(m) => journal.short_of(m, &mark_path),
        None if keeps_mark => Some(Shortfall::MarkMissing { path: mark_path }),
        None => None,
    }
    .or_else(|| summary.and_then(|s| journal.short_of(&s, &summary_path)));
    match shortfall {
        Some(s) if !accept_short => Err(EvolveError::JournalShort { path: dir.join(JOURNAL_FILE), shortfall: s }),
        shortfall => Ok(Folder { journal, manifest, shortfall }),
    }
}

const RESTORE_OR_ACCEPT: &str =
    "restore it from a backup, or go on with the journal as it is: `trajevo-rs resume RUN_DIR --allow-truncated`";

/// Reads the replay of the journal `path` of a run folder, verified and checked against the folder
/// (see [`RunRecord`](crate::RunRecord)).
pub fn read_journal(path: &Path) -> Result<Replay, EvolveError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    Ok(read_folder(dir, None, false)?.journal.replay())
}

/// The open journal of a run folder.
struct Writer {
    file: File,
    link: String,
    len: u64,
    /// The number of the last line.
    lines: usize,
    entries: Vec<Entry>,
    /// A write failed (its error): nothing more is appended, the journal ends at its last good line.
    failed: Option<(Option<i32>, String)>,
}

/// A run folder this process writes, under its lock.
pub struct RunDir {
    pub path: PathBuf,
    _lock: FolderLock,
    journal: Mutex<Writer>,
    started: Instant,
    removed: Vec<PathBuf>,
}

/// A run folder opened to resume: locked, its journal verified, not yet written to.
pub struct ExistingRun {
    pub path: PathBuf,
    lock: FolderLock,
    pub journal: Journal,
    /// `manifest.json`, absent in folders of versions before it.
    pub manifest: Option<RunManifest>,
    /// How the journal falls short of what the run recorded, accepted (`--allow-truncated`): the run
    /// goes on from the journal as it is, and journals that it did.
    pub shortfall: Option<Shortfall>,
}

impl RunDir {
    /// Creates `<output_dir>/<name>-<timestamp>/` with the resolved config, the manifest and the
    /// journal's first line, all in a hidden folder renamed into place when complete: a run folder
    /// never exists half-made. Half-made folders that killed runs left in `output_dir` are removed
    /// first (see [`remove_abandoned`]).
    pub fn create(
        output_dir: &Path,
        name: &str,
        config_toml: &str,
        manifest: &RunManifest,
        command: &str,
    ) -> Result<RunDir, EvolveError> {
        make_output_dir(output_dir)?;
        let removed = remove_abandoned(output_dir);
        let stamp = chrono::Utc::now().format("%Y%m%d-%H%M%S");
        let mut n = 1;
        let (path, temp) = loop {
            let base = if n == 1 { format!("{name}-{stamp}") } else { format!("{name}-{stamp}-{n}") };
            n += 1;
            let (path, temp) = (output_dir.join(&base), output_dir.join(format!(".{base}.new")));
            if path.exists() {
                continue;
            }
            match std::fs::create_dir(&temp) {
                Ok(()) => break (path, temp),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(EvolveError::io(&temp, e)),
            }
        };
        let made = (|| {
            let lock = FolderLock::acquire(&temp, command)?;
            std::fs::create_dir(temp.join("candidates")).map_err(|e| EvolveError::io(&temp, e))?;
            write_atomic(&temp.join("config.toml"), config_toml.as_bytes())?;
            let manifest = RunManifest { journal: Some(JournalRecord::chained_after(0)), ..manifest.clone() };
            let manifest_sha256 = write_manifest(&temp, &manifest)?;
            let file = temp.join(JOURNAL_FILE);
            let events =
                OpenOptions::new().create_new(true).append(true).open(&file).map_err(|e| EvolveError::io(&file, e))?;
            let run = RunDir::with_writer(temp.clone(), lock, events, Journal::default());
            run.append(&run.started_event(1, command, false, manifest_sha256))?;
            std::fs::rename(&temp, &path).map_err(|e| EvolveError::io(&path, e))?;
            Ok(RunDir { path: path.clone(), removed, ..run })
        })();
        if made.is_err() {
            let _ = std::fs::remove_dir_all(&temp);
        }
        made
    }

    /// Opens an existing run folder to resume it: takes its lock, verifies its journal and checks
    /// that nothing the journal stands on is missing, and that the journal goes as far as the run
    /// recorded (`high_water.json`, `summary.json`; with `accept_short`, a shortfall is kept in
    /// [`ExistingRun::shortfall`] instead of refused). Nothing is written yet.
    pub fn open(path: &Path, command: &str, accept_short: bool) -> Result<ExistingRun, EvolveError> {
        if !path.join("config.toml").is_file() {
            return Err(EvolveError::NotARun(path.to_path_buf()));
        }
        let lock = FolderLock::acquire(path, command)?;
        // The summary's extent, read before the journal; a summary that does not read is left to
        // `restore_files` and the end of the run to replace.
        #[derive(Deserialize)]
        struct Recorded {
            #[serde(default)]
            journal: Option<Extent>,
        }
        let summary = std::fs::read(path.join(crate::SUMMARY_FILE))
            .ok()
            .and_then(|b| serde_json::from_slice::<Recorded>(&b).ok())
            .and_then(|r| r.journal);
        let Folder { journal, manifest, shortfall } = read_folder(path, summary, accept_short)?;
        // Work was done (a manifest is written with the journal's first line, candidates and the
        // summary after it): without its journal, the run cannot go on, nor start again unseen.
        let worked = manifest.is_some()
            || path.join("summary.json").exists()
            || std::fs::read_dir(path.join("candidates")).is_ok_and(|mut d| d.next().is_some());
        if journal.entries.is_empty() && worked {
            return Err(EvolveError::JournalMissing { path: path.join(JOURNAL_FILE), exists: journal.exists });
        }
        Ok(ExistingRun { path: path.to_path_buf(), lock, journal, manifest, shortfall })
    }

    fn with_writer(path: PathBuf, lock: FolderLock, file: File, journal: Journal) -> RunDir {
        let writer = Writer {
            file,
            link: journal.next_link,
            len: journal.good_len,
            lines: journal.lines,
            entries: journal.entries,
            failed: None,
        };
        RunDir { path, _lock: lock, journal: Mutex::new(writer), started: Instant::now(), removed: Vec::new() }
    }

    fn started_event(&self, invocation: u32, command: &str, resumed: bool, manifest_sha256: String) -> Event {
        Event::RunStarted {
            time: now(),
            version: env!("CARGO_PKG_VERSION").into(),
            resumed,
            invocation: Some(invocation),
            command: Some(command.into()),
            pid: Some(std::process::id()),
            host: crate::lock::hostname().into(),
            manifest_sha256: Some(manifest_sha256),
            high_water: true,
        }
    }

    /// Appends one event, synced, then records how far the journal goes in `high_water.json`
    /// (synced, renamed: the mark never names a line the journal does not durably hold). After a
    /// failed write the journal is cut back to its last good line (the mark still names it) and
    /// nothing more is appended: no line is ever left torn in the middle.
    pub fn append(&self, event: &Event) -> Result<(), EvolveError> {
        let file = self.path.join(JOURNAL_FILE);
        let mut w = self.journal.lock().expect("journal lock");
        if let Some((os, message)) = &w.failed {
            // The same error again, whichever task meets it first.
            let error = os.map_or_else(|| std::io::Error::other(message.clone()), std::io::Error::from_raw_os_error);
            return Err(EvolveError::io(&file, error));
        }
        let at = chrono::Utc::now();
        let mut body = serde_json::to_vec(event).expect("events serialise");
        body.pop();
        body.extend_from_slice(b",\"at\":");
        body.extend(serde_json::to_vec(&at.to_rfc3339_opts(chrono::SecondsFormat::Millis, true)).expect("a time"));
        body.push(b'}');
        let h = link(&w.link, &body);
        body.pop();
        body.extend_from_slice(format!(",\"h\":\"{h}\"}}\n").as_bytes());
        let extent = Extent { lines: w.lines + 1, bytes: w.len + body.len() as u64, h: Some(h.clone()) };
        let written = w
            .file
            .write_all(&body)
            .and_then(|_| w.file.sync_data())
            .map_err(|e| EvolveError::io(&file, e))
            .and_then(|_| write_high_water(&self.path, &extent));
        if let Err(e) = written {
            let len = w.len;
            let _ = w.file.set_len(len);
            let os = match &e {
                EvolveError::Io { error, .. } => (error.raw_os_error(), error.to_string()),
                other => (None, other.to_string()),
            };
            w.failed = Some(os);
            return Err(e);
        }
        w.link = h;
        w.len = extent.bytes;
        w.lines = extent.lines;
        w.entries.push(Entry { event: event.clone(), at: Some(at) });
        Ok(())
    }

    /// How far the journal goes now (what `summary.json` records).
    pub fn extent(&self) -> Extent {
        let w = self.journal.lock().expect("journal lock");
        Extent { lines: w.lines, bytes: w.len, h: Some(w.link.clone()) }
    }

    /// Half-made run folders of killed runs that [`RunDir::create`] removed from `output_dir`.
    pub fn removed_abandoned(&self) -> &[PathBuf] {
        &self.removed
    }

    /// Every entry of the journal, from its first line (earlier invocations included).
    pub fn entries(&self) -> Vec<Entry> {
        self.journal.lock().expect("journal lock").entries.clone()
    }

    pub fn replay(&self) -> Replay {
        Replay::from_entries(&self.journal.lock().expect("journal lock").entries)
    }

    /// Wall time of this invocation so far.
    pub fn seconds(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    pub fn write_candidate(&self, id: &str, code: &str) -> Result<(), EvolveError> {
        write_atomic(&self.path.join("candidates").join(format!("{id}.py")), code.as_bytes())
    }

    /// Writes a candidate's file if it is missing or not the journaled code.
    pub fn restore_candidate(&self, id: &str, code: &str) -> Result<bool, EvolveError> {
        restore(&self.path.join("candidates").join(format!("{id}.py")), code)
    }

    pub fn read_candidate(&self, id: &str) -> Option<String> {
        std::fs::read_to_string(self.path.join("candidates").join(format!("{id}.py"))).ok()
    }

    pub fn write_file(&self, name: &str, bytes: &[u8]) -> Result<(), EvolveError> {
        write_atomic(&self.path.join(name), bytes)
    }
}

impl ExistingRun {
    /// Whether the run is over: its last invocation completed it. `resume` leaves it as it is. A run
    /// whose journal falls short of what it recorded (accepted) is not: it goes on from the journal.
    pub fn is_complete(&self) -> bool {
        self.shortfall.is_none() && self.journal.last_status() == Some(RunStatus::Completed)
    }

    /// What the reader of the journal should be told (once each).
    pub fn notices(&self) -> Vec<String> {
        let j = &self.journal;
        let mut out = Vec::new();
        if j.legacy_lines > 0 {
            out.push(format!(
                "{}: the first {} line(s) were written without checksums (by an earlier trajevo-rs) and are taken as \
                 they are; new lines are checksummed",
                self.path.join(JOURNAL_FILE).display(),
                j.legacy_lines + j.skipped_lines.len()
            ));
        }
        if let Some(last) = j.skipped_lines.last() {
            out.push(format!(
                "{}: skipped {} unreadable line(s) without checksums (last: {last}), torn by crashes of an earlier version",
                self.path.join(JOURNAL_FILE).display(),
                j.skipped_lines.len()
            ));
        }
        if let Some(shortfall) = &self.shortfall {
            out.push(format!(
                "{} {shortfall}; going on from it as it is (--allow-truncated), journaled",
                self.path.join(JOURNAL_FILE).display()
            ));
        }
        if let Some((line, bytes)) = j.torn {
            out.push(format!(
                "{}:{line}: a torn last line ({bytes} bytes: a crash in the middle of a write) is skipped{}",
                self.path.join(JOURNAL_FILE).display(),
                if self.is_complete() { "" } else { " and removed when the run goes on" }
            ));
        }
        out
    }

    /// The run's best so far: the final pick, else the last generation's elitist.
    fn best_id(&self) -> Option<String> {
        final_best_id(&self.journal.entries)
    }

    /// Puts back what can be derived from the journal and the manifest and is missing or differs:
    /// candidate files, `best.py`, and `summary.json` (only when missing). Returns what it wrote.
    pub fn restore_files(&self) -> Result<Vec<PathBuf>, EvolveError> {
        let replay = self.journal.replay();
        let seed = self.manifest.as_ref().map(|m| m.seed_heuristic.code.as_str());
        let code_of = |record: &CandidateRecord| -> Option<String> {
            let code = match record.id.as_str() {
                "seed" => seed.map(str::to_string)?,
                id => match replay.llm.get(&llm_key(id)?)? {
                    Ok(answer) => extract_code(&answer.content).ok()?,
                    Err(_) => return None,
                },
            };
            (Some(code_hash(&code)) == record.code_hash).then_some(code)
        };
        let mut restored = Vec::new();
        let mut ids: Vec<&String> = replay.candidates.keys().collect();
        ids.sort();
        for id in ids {
            if let Some(code) = code_of(&replay.candidates[id]) {
                let path = self.path.join("candidates").join(format!("{id}.py"));
                if restore(&path, &code)? {
                    restored.push(path);
                }
            }
        }
        if let Some(code) = self.best_id().and_then(|id| replay.candidates.get(&id)).and_then(code_of) {
            if restore(&self.path.join("best.py"), &code)? {
                restored.push(self.path.join("best.py"));
            }
        }
        let summary = self.path.join("summary.json");
        if !summary.exists() {
            if let (Some(manifest), Some(status)) = (&self.manifest, self.journal.last_status()) {
                let s = RunSummary::from_entries(
                    &self.journal.entries,
                    &crate::summary::SummaryInput {
                        status,
                        stop_reason: None,
                        run_dir: &self.path,
                        config: &manifest.config,
                        fitness_scenes: manifest.fitness.scenes,
                        best_id: self.best_id().as_deref(),
                        journal: Some(self.journal.extent()),
                    },
                );
                write_atomic(&summary, &s.to_json())?;
                restored.push(summary);
            }
        }
        Ok(restored)
    }

    /// Goes on writing the run: cuts a torn last line, records how far the journal goes, records
    /// `manifest` when it is new (a folder of a version before manifests, or a change
    /// `--allow-changed` accepted, journaled with `changes`), and journals this invocation's start
    /// (and an accepted shortfall of the journal).
    pub fn continue_run(
        self,
        manifest: &RunManifest,
        changes: &[String],
        command: &str,
    ) -> Result<RunDir, EvolveError> {
        let candidates = self.path.join("candidates");
        std::fs::create_dir_all(&candidates).map_err(|e| EvolveError::io(&candidates, e))?;
        // Under the lock, no one else writes here: a temp file is one a killed writer left.
        for dir in [&self.path, &candidates] {
            remove_temp_files(dir);
        }
        let file = self.path.join(JOURNAL_FILE);
        let io = |e| EvolveError::io(&file, e);
        let mut events = OpenOptions::new().create(true).append(true).open(&file).map_err(io)?;
        let torn = self.journal.torn;
        if torn.is_some() {
            events.set_len(self.journal.good_len).map_err(io)?;
        }
        if self.journal.missing_newline {
            events.write_all(b"\n").map_err(io)?;
        }
        let invocation =
            1 + self.journal.entries.iter().filter(|e| matches!(e.event, Event::RunStarted { .. })).count() as u32;
        let mut journal = self.journal;
        journal.good_len += u64::from(journal.missing_newline);
        // The journal as it stands, before a manifest that says the run keeps a mark is written.
        write_high_water(&self.path, &journal.extent())?;
        let found = journal.lines;
        if self.shortfall.is_some() {
            // It describes a journal that is no more; the run's end writes the new one.
            let summary = self.path.join(crate::SUMMARY_FILE);
            match std::fs::remove_file(&summary) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(EvolveError::io(&summary, e)),
                _ => {}
            }
        }
        // The recorded manifest stands unless there is none yet or a change was accepted; a new one
        // records the journal's unchained head (a folder of a version before checksums).
        let manifest_sha256 = if self.manifest.is_some() && changes.is_empty() {
            let path = self.path.join(MANIFEST_FILE);
            sha256_hex(&std::fs::read(&path).map_err(|e| EvolveError::io(&path, e))?)
        } else {
            let record = JournalRecord::chained_after(journal.legacy_head_lines);
            write_manifest(&self.path, &RunManifest { journal: Some(record), ..manifest.clone() })?
        };
        let run = RunDir::with_writer(self.path, self.lock, events, journal);
        // The invocation's start first: what it does to the journal belongs to its time.
        run.append(&run.started_event(invocation, command, true, manifest_sha256.clone()))?;
        if let Some(shortfall) = &self.shortfall {
            run.append(&Event::JournalTruncated { time: now(), lines: found, why: shortfall.to_string() })?;
        }
        if let Some((line, bytes)) = torn {
            run.append(&Event::TornLineRemoved { time: now(), line, bytes })?;
        }
        if !changes.is_empty() {
            run.append(&Event::ConfigChanged { time: now(), changes: changes.to_vec(), manifest_sha256 })?;
        }
        Ok(run)
    }
}

/// The LLM call that wrote a candidate: `g0-init3` ← `init/3`, `g2-x7` ← `g2/crossover/7`,
/// `g2-m1` ← `g2/mutate/1`.
pub fn llm_key(id: &str) -> Option<String> {
    if let Some(i) = id.strip_prefix("g0-init") {
        return Some(format!("init/{i}"));
    }
    let (g, rest) = id.strip_prefix('g')?.split_once('-')?;
    if let Some(p) = rest.strip_prefix('x') {
        Some(format!("g{g}/crossover/{p}"))
    } else {
        rest.strip_prefix('m').map(|m| format!("g{g}/mutate/{m}"))
    }
}

/// Removes the temp files of [`write_atomic`] (`.<name>.tmp`) in `dir`.
fn remove_temp_files(dir: &Path) {
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') && name.ends_with(".tmp") && entry.file_type().is_ok_and(|t| t.is_file()) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

fn write_high_water(dir: &Path, extent: &Extent) -> Result<(), EvolveError> {
    write_atomic(&dir.join(HIGH_WATER_FILE), &serde_json::to_vec(extent).expect("an extent serialises"))
}

/// Makes `output_dir` (and the folders above it) unless it is there; a file in the way is said as
/// such, with what to do, not as the OS's "File exists".
fn make_output_dir(output_dir: &Path) -> Result<(), EvolveError> {
    let Err(e) = std::fs::create_dir_all(output_dir) else { return Ok(()) };
    let in_the_way = output_dir.ancestors().find(|a| a.exists()).filter(|a| !a.is_dir());
    match in_the_way {
        Some(file) => {
            Err(EvolveError::OutputNotAFolder { output_dir: output_dir.to_path_buf(), file: file.to_path_buf() })
        }
        None => Err(EvolveError::io(output_dir, e)),
    }
}

/// A half-made run folder must have been left alone this long (its creator makes it whole, and
/// renames it, within a second) before its lock is tried.
const ABANDONED_AFTER: std::time::Duration = std::time::Duration::from_secs(60);

/// Removes the half-made run folders (`.NAME.new`) in `output_dir` that a run killed while creating
/// its folder left. Invariant: only a folder whose creator is gone is removed: untouched for a minute
/// and its lock free (the kernel releases a lock when its process dies, however it dies) or absent
/// (its creator died between making it and locking it, microseconds apart). A folder whose lock is
/// held is being made by a live process (or one stopped): left as it is. Returns what it removed.
fn remove_abandoned(output_dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(output_dir) else { return Vec::new() };
    let mut removed = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let path = entry.path();
        let half_made = name.starts_with('.') && name.ends_with(".new") && entry.file_type().is_ok_and(|t| t.is_dir());
        let idle = || {
            let modified = |p: &Path| std::fs::symlink_metadata(p).and_then(|m| m.modified()).ok();
            let last = modified(&path).max(modified(&path.join(crate::LOCK_FILE)));
            last.and_then(|t| t.elapsed().ok()).is_some_and(|age| age >= ABANDONED_AFTER)
        };
        if !half_made || !idle() {
            continue;
        }
        // Held while the folder goes, so that no one takes it meanwhile.
        match FolderLock::take_if_free(&path) {
            Ok(Some(_held)) => {}
            Ok(None) => continue,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound && path.is_dir() => {}
            Err(_) => continue,
        }
        if std::fs::remove_dir_all(&path).is_ok() {
            removed.push(path);
        }
    }
    removed
}

fn write_manifest(dir: &Path, manifest: &RunManifest) -> Result<String, EvolveError> {
    let bytes = manifest.to_json();
    write_atomic(&dir.join(MANIFEST_FILE), &bytes)?;
    Ok(sha256_hex(&bytes))
}

pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Writes `code` to `path` unless it already holds exactly that; whether it wrote.
fn restore(path: &Path, code: &str) -> Result<bool, EvolveError> {
    if std::fs::read(path).is_ok_and(|b| b == code.as_bytes()) {
        return Ok(false);
    }
    write_atomic(path, code.as_bytes())?;
    Ok(true)
}

/// Write to a temp file, sync, and rename: readers never see half a file, and a failed write leaves
/// no temp file behind.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), EvolveError> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    let written = (|| {
        let mut f = File::create(&tmp).map_err(|e| EvolveError::io(&tmp, e))?;
        f.write_all(bytes).and_then(|_| f.sync_data()).map_err(|e| EvolveError::io(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| EvolveError::io(path, e))
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

pub(crate) fn now() -> String {
    chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_candidate_line_without_queue_run_or_speed_loads() {
        let line = r#"{"id":"g0-i1","generation":0,"origin":"init","parents":["seed"],"code_hash":null,
            "summary":null,"failure":{"kind":"no_code","message":"none"},"cached":false,"seconds":1.5}"#;
        let r: CandidateRecord = serde_json::from_str(line).unwrap();
        assert_eq!((r.queue_seconds, r.run_seconds, r.ms_per_scene), (None, None, None));
        assert_eq!((r.cpu_seconds, r.wall_seconds), (None, None));
        assert_eq!(r.seconds, 1.5);
        // And a new one is written without the absent fields.
        let written = serde_json::to_string(&r).unwrap();
        assert!(!written.contains("queue_seconds") && !written.contains("cpu_seconds"), "{written}");
    }

    fn record(id: &str) -> Event {
        Event::Candidate(CandidateRecord {
            id: id.into(),
            generation: 0,
            origin: Origin::Init,
            parents: vec![],
            code_hash: Some("h".into()),
            outcome: trajevo_types::Outcome::Failed(CandidateFailure::new(crate::CandidateFailureKind::NoCode, "none")),
            cached: false,
            seconds: 0.1,
            scenes: None,
            queue_seconds: None,
            run_seconds: None,
            cpu_seconds: None,
            wall_seconds: None,
            ms_per_scene: None,
            groups: Vec::new(),
            fitness: Default::default(),
        })
    }

    /// A run folder with events `a`, `b`, `c` after its first line, and its journal's path.
    fn folder(dir: &Path) -> PathBuf {
        let run = RunDir::create(dir, "t", "x = 1\n", &RunManifest::sample(), "run").unwrap();
        for id in ["a", "b", "c"] {
            run.append(&record(id)).unwrap();
        }
        run.path.join(JOURNAL_FILE)
    }

    /// The journal `path` as its folder says it is written.
    fn read(path: &Path) -> Result<Journal, EvolveError> {
        read_folder(path.parent().unwrap(), None, false).map(|f| f.journal)
    }

    fn lines(path: &Path) -> Vec<Vec<u8>> {
        std::fs::read(path).unwrap().split(|&b| b == b'\n').filter(|l| !l.is_empty()).map(<[u8]>::to_vec).collect()
    }

    fn write_lines(path: &Path, lines: &[Vec<u8>]) {
        std::fs::write(path, lines.iter().flat_map(|l| l.iter().copied().chain([b'\n'])).collect::<Vec<u8>>()).unwrap();
    }

    #[test]
    fn lines_carry_a_chain_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = folder(dir.path());
        let journal = read(&path).unwrap();
        assert_eq!(journal.entries.len(), 4);
        assert!(journal.entries.iter().all(|e| e.at.is_some()));
        assert_eq!((journal.legacy_lines, journal.torn), (0, None));
        assert!(lines(&path).iter().all(|l| has_checksum(l)));
        assert!(matches!(journal.entries[0].event, Event::RunStarted { invocation: Some(1), .. }));
    }

    /// Issue 16, 4: any damage but a torn last line is named with its line.
    #[test]
    fn damage_anywhere_but_a_torn_last_line_is_named_with_its_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = folder(dir.path());
        let intact = lines(&path);
        type Damage = Box<dyn Fn(&mut Vec<Vec<u8>>)>;
        let cases: Vec<(&str, Damage, usize)> = vec![
            ("a changed character", Box::new(|l| l[1][20] ^= 1), 2),
            ("a removed line", Box::new(|l| drop(l.remove(1))), 2),
            ("two lines swapped", Box::new(|l| l.swap(1, 2)), 2),
            ("a byte that is not UTF-8", Box::new(|l| l[2][25] = 0xff), 3),
            ("a blank line", Box::new(|l| l.insert(1, vec![])), 2),
            ("a complete last line changed", Box::new(|l| l[3][20] ^= 1), 4),
        ];
        for (what, damage, at) in cases {
            let mut l = intact.clone();
            damage(&mut l);
            write_lines(&path, &l);
            match read(&path) {
                Err(EvolveError::JournalDamaged { line, reason, .. }) => assert_eq!(line, at, "{what}: {reason}"),
                other => panic!("{what}: {other:?}"),
            }
            let message = read(&path).unwrap_err().to_string();
            assert!(message.contains(&format!("events.jsonl:{at}:")) && message.contains("head -n"), "{message}");
        }
    }

    /// A torn last line (any bytes, UTF-8 or not) is skipped, then cut off and journaled when the run
    /// goes on; the journal verifies afterwards.
    #[test]
    fn a_torn_last_line_is_skipped_then_cut_off() {
        for tail in [
            &b"{\"event\":\"candidate\",\"id\":\"d\",\"gen"[..],
            "{\"event\":\"llm\",\"answer\":\"caf\u{e9}".as_bytes(),
        ] {
            let dir = tempfile::tempdir().unwrap();
            let path = folder(dir.path());
            let mut bytes = std::fs::read(&path).unwrap();
            bytes.extend_from_slice(&tail[..tail.len() - 1]);
            std::fs::write(&path, &bytes).unwrap();
            let journal = read(&path).unwrap();
            assert_eq!((journal.entries.len(), journal.torn), (4, Some((5, tail.len() - 1))));
            let existing = RunDir::open(path.parent().unwrap(), "resume", false).unwrap();
            assert!(existing.notices().iter().any(|n| n.contains(":5: a torn last line")), "{:?}", existing.notices());
            let run = existing.continue_run(&RunManifest::sample(), &[], "resume").unwrap();
            run.append(&record("d")).unwrap();
            drop(run);
            let journal = read(&path).unwrap();
            assert_eq!(journal.torn, None);
            let kinds: Vec<bool> =
                journal.entries.iter().map(|e| matches!(e.event, Event::TornLineRemoved { line: 5, .. })).collect();
            assert_eq!(kinds, [false, false, false, false, false, true, false]);
        }
    }

    /// A journal of a version without checksums: read as it is, unreadable lines skipped, then
    /// chained on from its last line (so damage to its old lines is found too from then on).
    #[test]
    fn a_legacy_journal_is_read_and_chained_on() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("old");
        std::fs::create_dir_all(run.join("candidates")).unwrap();
        std::fs::write(run.join("config.toml"), "x = 1\n").unwrap();
        let legacy = |id: &str| serde_json::to_string(&record(id)).unwrap();
        // The last line lacks its newline (an old crash right before it): it is read, and the next line
        // does not glue onto it.
        let text = format!("{}\n{{\"event\":\"candidate\",\"gen\n{}", legacy("a"), legacy("b"));
        std::fs::write(run.join(JOURNAL_FILE), &text).unwrap();
        let existing = RunDir::open(&run, "resume", false).unwrap();
        assert!(existing.manifest.is_none());
        assert_eq!((existing.journal.legacy_lines, existing.journal.skipped_lines.clone()), (2, vec![2]));
        assert_eq!(existing.notices().len(), 2, "{:?}", existing.notices());
        let continued = existing.continue_run(&RunManifest::sample(), &[], "resume").unwrap();
        continued.append(&record("c")).unwrap();
        drop(continued);
        let journal = read(&run.join(JOURNAL_FILE)).unwrap();
        assert_eq!((journal.entries.len(), journal.legacy_lines), (4, 2));
        assert!(run.join(MANIFEST_FILE).is_file());
        let changed = std::fs::read_to_string(run.join(JOURNAL_FILE)).unwrap().replacen("\"a\"", "\"z\"", 1);
        std::fs::write(run.join(JOURNAL_FILE), changed).unwrap();
        assert!(matches!(read(&run.join(JOURNAL_FILE)), Err(EvolveError::JournalDamaged { line: 4, .. })));
    }

    /// Issue 23, 8: every line given a CRLF, a trailing space, or no `h` is refused at line 1 with
    /// what to do, whatever the folder says of its journal (the lines hold what only chained versions
    /// write); a manifest without the journal's record still means a chained journal.
    #[test]
    fn unchained_copies_of_chained_lines_are_refused_in_every_kind_of_folder() {
        let dir = tempfile::tempdir().unwrap();
        let path = folder(dir.path());
        let intact = lines(&path);
        let strip_h = |l: &[u8]| {
            let n = l.len();
            [&l[..n - SUFFIX_LEN], b"}"].concat()
        };
        type Unchain = Box<dyn Fn(&[u8]) -> Vec<u8>>;
        let cases: Vec<(&str, Unchain, &str)> = vec![
            ("CRLF", Box::new(|l: &[u8]| [l, b"\r"].concat()), "carriage return"),
            ("a trailing space", Box::new(|l: &[u8]| [l, b" "].concat()), "whitespace after its checksum"),
            ("no h", Box::new(strip_h), "has no checksum"),
        ];
        for (what, unchain, says) in cases {
            write_lines(&path, &intact.iter().map(|l| unchain(l)).collect::<Vec<_>>());
            for chain in [Chain::Recorded { legacy_lines: 0 }, Chain::Implied, Chain::Unknown] {
                match Journal::read(&path, chain) {
                    Err(e @ EvolveError::JournalDamaged { line: 1, .. }) => {
                        assert!(e.to_string().contains(says), "{what}, {chain:?}: {e}")
                    }
                    other => panic!("{what}, {chain:?}: {other:?}"),
                }
            }
            assert!(matches!(read(&path), Err(EvolveError::JournalDamaged { line: 1, .. })), "{what}");
        }
        // Every trace of the chain removed (h, at, the invocation's fields): only a folder without a
        // manifest reads it as one of a version before checksums (the documented limit).
        let bare: Vec<Vec<u8>> = intact
            .iter()
            .map(|l| {
                let mut v: serde_json::Value = serde_json::from_slice(l).unwrap();
                let o = v.as_object_mut().unwrap();
                for key in ["h", "at"].iter().chain(&CHAINED_START_FIELDS) {
                    o.remove(*key);
                }
                serde_json::to_vec(&v).unwrap()
            })
            .collect();
        write_lines(&path, &bare);
        assert!(matches!(
            Journal::read(&path, Chain::Recorded { legacy_lines: 0 }),
            Err(EvolveError::JournalDamaged { line: 1, .. })
        ));
        let implied = Journal::read(&path, Chain::Implied).unwrap_err().to_string();
        assert!(implied.contains("manifest.json says the journal is chained"), "{implied}");
        assert_eq!(Journal::read(&path, Chain::Unknown).unwrap().legacy_lines, 4);
    }

    /// A journal whose manifest records an unchained head of 2 lines: those are read as they are,
    /// an unchained line after them is refused, naming the record.
    #[test]
    fn only_the_recorded_head_may_be_unchained() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("old");
        std::fs::create_dir_all(run.join("candidates")).unwrap();
        std::fs::write(run.join("config.toml"), "x = 1\n").unwrap();
        let legacy = |id: &str| serde_json::to_string(&record(id)).unwrap();
        std::fs::write(run.join(JOURNAL_FILE), format!("{}\n{}\n", legacy("a"), legacy("b"))).unwrap();
        let continued =
            RunDir::open(&run, "resume", false).unwrap().continue_run(&RunManifest::sample(), &[], "resume").unwrap();
        drop(continued);
        let manifest: RunManifest = serde_json::from_slice(&std::fs::read(run.join(MANIFEST_FILE)).unwrap()).unwrap();
        assert_eq!(manifest.journal, Some(JournalRecord::chained_after(2)));
        assert_eq!(read(&run.join(JOURNAL_FILE)).unwrap().legacy_lines, 2);
        // An unchained line after the head: before the chained lines, and after them.
        let mut l = lines(&run.join(JOURNAL_FILE));
        l.insert(2, legacy("c").into_bytes());
        write_lines(&run.join(JOURNAL_FILE), &l);
        let err = read(&run.join(JOURNAL_FILE)).unwrap_err();
        assert!(matches!(err, EvolveError::JournalDamaged { line: 3, .. }), "{err}");
        assert!(err.to_string().contains("every line after line 2"), "{err}");
        l.remove(2);
        l.push(legacy("c").into_bytes());
        write_lines(&run.join(JOURNAL_FILE), &l);
        let err = read(&run.join(JOURNAL_FILE)).unwrap_err();
        assert!(matches!(err, EvolveError::JournalDamaged { line: 4, .. }), "{err}");
    }

    /// Issue 23, 9: the mark follows every line; a journal cut short of it, one whose line there is
    /// another, or a missing mark in a folder that keeps one is refused, or kept as a shortfall when
    /// accepted, journaled when the run goes on, after which the folder reads clean.
    #[test]
    fn a_journal_short_of_its_mark_is_refused_or_accepted_and_journaled() {
        let dir = tempfile::tempdir().unwrap();
        let path = folder(dir.path());
        let run = path.parent().unwrap().to_path_buf();
        let mark = |run: &Path| -> Extent {
            serde_json::from_slice(&std::fs::read(run.join(HIGH_WATER_FILE)).unwrap()).unwrap()
        };
        let journal = read(&path).unwrap();
        assert_eq!(mark(&run), journal.extent());
        assert_eq!((journal.extent().lines, journal.extent().bytes), (4, std::fs::metadata(&path).unwrap().len()));
        let intact = lines(&path);

        write_lines(&path, &intact[..2]);
        match RunDir::open(&run, "resume", false) {
            Err(e @ EvolveError::JournalShort { shortfall: Shortfall::Cut { lines: 2, recorded: 4, .. }, .. }) => {
                let text = e.to_string();
                assert!(
                    text.contains("has 2 lines, but the run recorded 4") && text.contains("--allow-truncated"),
                    "{text}"
                )
            }
            other => panic!("{:?}", other.err()),
        }
        // Another journal of the same length: its last line is not the one recorded.
        let other = tempfile::tempdir().unwrap();
        std::fs::copy(folder(other.path()), &path).unwrap();
        assert!(matches!(
            RunDir::open(&run, "resume", false).err(),
            Some(EvolveError::JournalShort { shortfall: Shortfall::Replaced { line: 4, .. }, .. })
                | Some(EvolveError::ManifestChanged { .. })
        ));
        write_lines(&path, &intact);
        std::fs::remove_file(run.join(HIGH_WATER_FILE)).unwrap();
        assert!(matches!(
            RunDir::open(&run, "resume", false).err(),
            Some(EvolveError::JournalShort { shortfall: Shortfall::MarkMissing { .. }, .. })
        ));

        // Accepted: kept, journaled, and the mark follows the journal as it is.
        write_lines(&path, &intact[..3]);
        let existing = RunDir::open(&run, "resume", true).unwrap();
        assert!(matches!(existing.shortfall, Some(Shortfall::MarkMissing { .. })));
        assert!(!existing.is_complete());
        let continued = existing.continue_run(&RunManifest::sample(), &[], "resume").unwrap();
        drop(continued);
        let journal = read(&path).unwrap();
        assert!(matches!(journal.entries.last().unwrap().event, Event::JournalTruncated { lines: 3, .. }));
        assert_eq!(mark(&run), journal.extent());
    }

    /// Temp files a writer killed in the middle of an atomic write left are removed when the run goes on.
    #[test]
    fn temp_files_of_a_killed_writer_go_when_the_run_goes_on() {
        let dir = tempfile::tempdir().unwrap();
        let path = folder(dir.path());
        let run = path.parent().unwrap();
        for leftover in [".high_water.json.tmp", ".summary.json.tmp", "candidates/.g0-init1.py.tmp"] {
            std::fs::write(run.join(leftover), b"half").unwrap();
        }
        drop(RunDir::open(run, "resume", false).unwrap().continue_run(&RunManifest::sample(), &[], "resume").unwrap());
        for leftover in [".high_water.json.tmp", ".summary.json.tmp", "candidates/.g0-init1.py.tmp"] {
            assert!(!run.join(leftover).exists(), "{leftover}");
        }
    }

    /// A mark that cannot be written cuts its journal line back: the mark never names less than the
    /// journal durably holds, nor more.
    #[test]
    fn a_mark_that_cannot_be_written_cuts_its_line_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = folder(dir.path());
        let run = path.parent().unwrap().to_path_buf();
        let before = std::fs::read(&path).unwrap();
        let run_dir =
            RunDir::open(&run, "resume", false).unwrap().continue_run(&RunManifest::sample(), &[], "resume").unwrap();
        let len = std::fs::metadata(&path).unwrap().len();
        std::fs::remove_file(run.join(HIGH_WATER_FILE)).unwrap();
        std::fs::create_dir(run.join(HIGH_WATER_FILE)).unwrap();
        assert!(run_dir.append(&record("d")).is_err());
        assert!(run_dir.append(&record("e")).is_err(), "nothing more is appended");
        assert_eq!(std::fs::metadata(&path).unwrap().len(), len);
        assert!(std::fs::read(&path).unwrap().starts_with(&before));
    }

    fn age(path: &Path, seconds: u64) {
        let t = std::time::SystemTime::now() - std::time::Duration::from_secs(seconds);
        File::open(path).unwrap().set_modified(t).unwrap();
    }

    /// Issue 23, 10: the half-made folders of killed runs go at the next run in the folder; one
    /// whose lock is held (a live creator), or that was touched within the minute, stays.
    #[test]
    fn half_made_folders_of_dead_creators_are_removed_and_live_ones_kept() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path();
        let make = |name: &str, lock: bool| {
            let p = out.join(name);
            std::fs::create_dir(&p).unwrap();
            if lock {
                std::fs::write(p.join(crate::LOCK_FILE), b"{}").unwrap();
                age(&p.join(crate::LOCK_FILE), 7200);
            }
            std::fs::write(p.join("config.toml"), b"x").unwrap();
            p
        };
        let dead = make(".t-1.new", true);
        let no_lock = make(".t-2.new", false);
        let held = make(".t-3.new", true);
        let fresh = make(".t-4.new", true);
        let not_ours = make(".t-5.old", true);
        let _holder = FolderLock::take_if_free(&held).unwrap().unwrap();
        for p in [&dead, &no_lock, &held, &not_ours] {
            age(p, 7200);
        }
        let run = RunDir::create(out, "t", "x = 1\n", &RunManifest::sample(), "run").unwrap();
        let mut removed = run.removed_abandoned().to_vec();
        removed.sort();
        assert_eq!(removed, [dead.clone(), no_lock.clone()]);
        assert!(!dead.exists() && !no_lock.exists());
        assert!(held.is_dir() && fresh.is_dir() && not_ours.is_dir());
    }

    /// Issue 23, 15: an output_dir that is a file (or lies under one) is said as such.
    #[test]
    fn an_output_dir_that_is_a_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("runs");
        std::fs::write(&file, b"").unwrap();
        for out in [file.clone(), file.join("below")] {
            match RunDir::create(&out, "t", "x = 1\n", &RunManifest::sample(), "run") {
                Err(e @ EvolveError::OutputNotAFolder { .. }) => {
                    let text = e.to_string();
                    assert!(
                        text.contains(&format!("{} is a file", file.display())) && text.contains("--output-dir"),
                        "{text}"
                    )
                }
                other => panic!("{:?}", other.err()),
            }
        }
    }

    #[test]
    fn a_lost_journal_or_manifest_of_a_started_run_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = folder(dir.path());
        let run = path.parent().unwrap();
        std::fs::write(&path, b"").unwrap();
        assert!(matches!(RunDir::open(run, "resume", false), Err(EvolveError::JournalMissing { exists: true, .. })));
        std::fs::remove_file(&path).unwrap();
        assert!(matches!(RunDir::open(run, "resume", false), Err(EvolveError::JournalMissing { exists: false, .. })));

        let dir = tempfile::tempdir().unwrap();
        let path = folder(dir.path());
        let run = path.parent().unwrap();
        let manifest = run.join(MANIFEST_FILE);
        std::fs::write(
            &manifest,
            std::fs::read_to_string(&manifest).unwrap().replace("\"format\": 1", "\"format\": 1 "),
        )
        .unwrap();
        assert!(matches!(RunDir::open(run, "resume", false), Err(EvolveError::ManifestChanged { .. })));
        std::fs::remove_file(&manifest).unwrap();
        assert!(matches!(RunDir::open(run, "resume", false), Err(EvolveError::ManifestMissing { .. })));
    }

    #[test]
    fn opening_a_folder_that_is_not_a_run_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(RunDir::open(dir.path(), "resume", false), Err(EvolveError::NotARun(_))));
    }

    /// Issue 16, 8: a write that fails leaves no temp file behind.
    #[test]
    fn a_failed_atomic_write_leaves_no_temp_file() {
        let dir = tempfile::tempdir().unwrap();
        // A folder where the file should go: the rename fails after the temp file was written.
        std::fs::create_dir(dir.path().join("summary.json")).unwrap();
        assert!(write_atomic(&dir.path().join("summary.json"), b"{}").is_err());
        let names: Vec<String> =
            std::fs::read_dir(dir.path()).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into()).collect();
        assert_eq!(names, ["summary.json"]);
    }

    #[test]
    fn a_candidate_id_names_the_call_that_wrote_it() {
        assert_eq!(llm_key("g0-init3").as_deref(), Some("init/3"));
        assert_eq!(llm_key("g2-x7").as_deref(), Some("g2/crossover/7"));
        assert_eq!(llm_key("g12-m1").as_deref(), Some("g12/mutate/1"));
        assert_eq!(llm_key("seed"), None);
    }
}
