//! The evolutionary search of trajevo-rs (TrajEvo, `docs/method.md`) for one held-out split.
//!
//! A [`Search`] owns the LLM client, the evaluator, the split's fitness and test scenes and the
//! [`RunDir`]. It asks the LLM through the prompt templates of `prompts/`, pulls code out of the
//! answers ([`extract_code`]), evaluates each child as soon as it arrives, selects parents and draws
//! CGES bases with its own seeded [`Rng`], journals every call and candidate ([`Event`]), and ends
//! with a [`RunSummary`] computed from the whole journal. A run folder has one writer ([`FolderLock`]),
//! a [`RunManifest`] that a resume checks, and a journal whose lines are hash-chained ([`Journal`]).
//! Resuming is replaying the journal ([`Replay`]); [`plan`] tells what a budget
//! implies, [`fitness_scenes`] builds the (optionally subsampled) fitness set. [`AnyLlm`] is the
//! provider a config picks; [`OfflineClient`] is the LLM-free control. [`fitness`] holds the
//! aggregations of per-scene-group figures ([`Fitness`]).

pub use any::AnyLlm;
pub use data::fitness_scenes;
pub use extract::{code_hash, extract_code};
pub use fitness::{Fitness, FitnessError, GroupFigures};
pub use journal::{
    CandidateRecord, Entry, Event, ExistingRun, FailedCall, JOURNAL_FILE, Journal, MANIFEST_FILE, Origin, Replay,
    RunDir, TestRecord, llm_key, read_journal,
};
pub use lock::{FolderLock, Holder, LOCK_FILE};
pub use manifest::{Comparison, RunManifest};
pub use offline::OfflineClient;
pub use plan::{Plan, plan};
pub use rng::Rng;
pub use search::{Individual, Progress, Search};
pub use select::{cges_probabilities, select_pairs};
pub use summary::{EvolveError, RunSummary, SummaryInput};

mod any;
mod data;
mod extract;
pub mod fitness;
mod journal;
mod lock;
mod manifest;
mod offline;
mod plan;
mod prompts;
mod rng;
mod search;
mod select;
mod summary;
