//! The evolutionary search of trajevo-rs (TrajEvo, `docs/method.md`) for one held-out split.
//!
//! A [`Search`] is made of a [`SearchSetup`]: a [`Variation`] (where children come from), the
//! evaluator, the split's fitness and test scenes and the [`RunDir`]. It asks the variation in typed
//! calls ([`LlmVariation`]: the prompt templates of `prompts/` and an LLM; [`OfflineVariation`]: the
//! LLM-free control), pulls code out of the answers ([`extract_code`]), evaluates each child as soon
//! as it arrives, selects parents and draws CGES bases with its own seeded [`Rng`], journals every
//! call and candidate ([`Event`]), and ends with a [`RunSummary`] computed from the whole journal. A
//! candidate that has no score has a [`CandidateFailure`]: the executor's kinds and the search's own;
//! a run ends with a [`RunStatus`]. A run folder has one writer ([`FolderLock`]),
//! a [`RunManifest`] that a resume checks, and a journal whose lines are hash-chained ([`Journal`]);
//! [`RunRecord`] reads a whole folder back, typed.
//! Resuming is replaying the journal ([`Replay`]); [`plan`] tells what a budget
//! implies, [`fitness_scenes`] builds the (optionally subsampled) fitness set. [`AnyVariation`] is the
//! variation a config picks. [`fitness`] (from trajevo-types) holds
//! the aggregations of per-scene-group figures ([`Fitness`]).

pub use data::{fitness_scenes, load_part, part_scenes};
pub use extract::{LEGACY_HASH_LEN, code_hash, extract_code, is_hash_of, legacy_code_hash};
pub use failure::{CandidateFailure, CandidateFailureKind};
pub use journal::{
    CandidateRecord, Chain, Entry, Event, ExistingRun, Extent, FailedCall, HIGH_WATER_FILE, JOURNAL_FILE, Journal,
    MANIFEST_FILE, Origin, ReferenceRecord, Replay, RunDir, Shortfall, TestRecord, ValidationRecord, aggregations,
    final_best_id, llm_key, read_journal, value_of,
};
pub use lock::{FolderLock, Holder, LOCK_FILE};
pub use manifest::{Comparison, JournalRecord, RunManifest};
pub use plan::{Plan, plan};
pub use record::{BEST_FILE, CONFIG_FILE, RunRecord, SUMMARY_FILE};
pub use rng::Rng;
pub use search::{Individual, Progress, ProgressFn, Search, SearchSetup};
pub use select::{cges_probabilities, select_pairs};
pub use status::RunStatus;
pub use summary::{EvolveError, Finalist, RunSummary, SpeedPoint, SummaryInput};
pub use trajevo_types::fitness::{self, Fitness, FitnessError, GroupFigures};
pub use variation::{
    AnyLlm, AnyVariation, Asked, LlmVariation, OfflineVariation, Operator, Pair, Parent, Reply, Variation,
};

mod data;
mod extract;
mod failure;
mod journal;
mod lock;
mod manifest;
mod once_map;
pub mod pareto;
mod plan;
mod prompts;
pub use prompts::time_budget;
mod record;
mod rng;
mod search;
mod select;
mod status;
mod summary;
mod variation;
