//! Where children come from. The search asks a [`Variation`] in typed calls (an initial individual,
//! a reflection on a pair, a crossover, a long-term reflection, a mutation) and journals what each
//! call took ([`Asked`]); it never reads or writes a prompt itself. [`LlmVariation`] renders the
//! prompts of `prompts/` and asks an [`trajevo_llm::LlmClient`]; [`OfflineVariation`] is the
//! LLM-free control, which edits the parents' constants in a sandboxed worker. [`AnyVariation`] is
//! the one a config picks.

use std::future::Future;

use trajevo_llm::{ChatResponse, LlmError, Message};
use trajevo_metrics::Summary;
use trajevo_types::{Fitness, GroupFigures};

pub use any::{AnyLlm, AnyVariation};
pub use llm::LlmVariation;
pub use offline::OfflineVariation;

mod any;
mod llm;
mod offline;

/// Which step of the search asks (journaled as each `llm` event's `operator`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Operator {
    Init,
    Reflection,
    Crossover,
    Mutation,
}

impl Operator {
    pub fn as_str(self) -> &'static str {
        match self {
            Operator::Init => "init",
            Operator::Reflection => "reflection",
            Operator::Crossover => "crossover",
            Operator::Mutation => "mutation",
        }
    }
}

/// An individual as a variation sees it: its code and how it scored (`None`: it failed).
#[derive(Debug, Clone, Copy)]
pub struct Parent<'a> {
    pub id: &'a str,
    pub code: &'a str,
    pub summary: Option<&'a Summary>,
    /// Its figures per training scene group (empty when failed, or journaled before groups).
    pub groups: &'a [GroupFigures],
}

/// Two parents of a crossover, the worse one first.
#[derive(Debug, Clone, Copy)]
pub struct Pair<'a> {
    pub worse: Parent<'a>,
    pub better: Parent<'a>,
}

/// A reference point of the run: an individual, its J and its fitness by the run's aggregation.
#[derive(Debug, Clone, PartialEq)]
pub struct Mark {
    pub id: String,
    pub objective: f64,
    pub fitness: f64,
}

/// What every generation prompt says of the scenes: the run's fitness aggregation, the reference's
/// (CVM's) figures per training scene group and the held-out scene the final heuristic is tested on.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Scenes {
    pub fitness: Fitness,
    pub reference: Vec<GroupFigures>,
    pub held_out: String,
}

/// A failed candidate, as the prompts show it (the message is the executor's or the search's, which
/// may quote the model's own output: the prompts escape and trim it).
#[derive(Debug, Clone, PartialEq)]
pub struct FailureNote {
    pub id: String,
    pub kind: String,
    pub message: String,
}

/// An individual of the ranked population the long-term reflection sees.
#[derive(Debug, Clone, PartialEq)]
pub struct Standing {
    pub id: String,
    pub objective: f64,
    /// By the run's aggregation (the ranking's order).
    pub fitness: f64,
    pub min_ade: f64,
    pub min_fde: f64,
    /// One line: `crossover of g0-init2 × g0-init5`, `mutation of g1-x3`, `initial`, `seed`.
    pub origin: String,
}

/// What the search tells a variation besides the parents: the call's slot in its phase (an init
/// slot, a pair, a mutant), the seed's and the best-so-far J, the failures the call concerns (failed
/// children of its parents, a generation's recent failures) and, for the long-term reflection, the
/// ranked population. All of it comes from journaled values, in a fixed order: a replayed run builds
/// the same context.
#[derive(Debug, Clone, Default)]
pub struct Context {
    pub slot: usize,
    pub seed: Option<Mark>,
    pub best: Option<Mark>,
    pub failures: Vec<FailureNote>,
    pub ranked: Vec<Standing>,
    pub scenes: Option<std::sync::Arc<Scenes>>,
}

/// What a variation made.
#[derive(Debug, Clone)]
pub enum Reply {
    /// A model's answer, as it came: its code is still to be found in it.
    Answer(ChatResponse),
    /// What a variation without a model made: the source itself (or, for a reflection, the text),
    /// and the time it took.
    Made { text: String, latency_s: f64 },
}

/// One call of a variation: what was asked (journaled) and what came of it.
#[derive(Debug)]
pub struct Asked {
    pub model: String,
    pub prompt: Vec<Message>,
    pub reply: Result<Reply, LlmError>,
}

/// A source of children for the search. `key` is the call's place in the search (`init/3`,
/// `g2/crossover/7`): a variation that draws at random seeds itself from it, so that a run is the
/// same whatever order its calls are made in.
pub trait Variation: Send + Sync {
    /// A member of the initial population, given the seed heuristic.
    fn initial(&self, key: &str, seed: &Parent<'_>, ctx: &Context) -> impl Future<Output = Asked> + Send;

    /// A short-term reflection: why the better parent of `pair` is better (text).
    fn reflect(&self, key: &str, pair: &Pair<'_>, ctx: &Context) -> impl Future<Output = Asked> + Send;

    /// A child of `pair`, guided by the reflection on it (`None` when it failed).
    fn crossover(
        &self,
        key: &str,
        pair: &Pair<'_>,
        hints: Option<&str>,
        ctx: &Context,
    ) -> impl Future<Output = Asked> + Send;

    /// The long-term reflection: `previous` updated with this generation's short-term ones (text).
    fn long_term(
        &self,
        key: &str,
        previous: &str,
        short_term: &[String],
        ctx: &Context,
    ) -> impl Future<Output = Asked> + Send;

    /// A mutant of `base`, guided by the long-term reflection.
    fn mutate(
        &self,
        key: &str,
        long_term: &str,
        base: &Parent<'_>,
        ctx: &Context,
    ) -> impl Future<Output = Asked> + Send;
}
