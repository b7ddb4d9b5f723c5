//! The TrajEvo variation: the prompt templates of `prompts/` filled in, asked of an LLM.

use trajevo_config::Config;
use trajevo_llm::{ChatRequest, LlmClient, Message};

use trajevo_eval::BASELINES;

use super::{Asked, Context, Operator, Pair, Parent, Reply, Variation};
use crate::prompts::{self, Parents, Task};

/// Prompts + an LLM client. Reflections may go to another model (`[llm.reflector]`).
pub struct LlmVariation<L> {
    client: L,
    model: String,
    temperature: f64,
    reflector_model: Option<String>,
    reflector_temperature: Option<f64>,
    reflection_max_words: usize,
    long_term_max_words: usize,
    // Boxed: it keeps `AnyVariation`'s variants of similar size.
    task: Box<Task>,
    /// The system prompt's time-budget line ([`prompts::time_budget`]).
    time_budget: Option<String>,
}

impl<L: LlmClient> LlmVariation<L> {
    /// The models, temperatures and word limits come from `config`.
    pub fn new(client: L, config: &Config) -> LlmVariation<L> {
        let llm = &config.llm;
        LlmVariation {
            client,
            model: llm.model.clone(),
            temperature: llm.temperature,
            reflector_model: llm.reflector.as_ref().and_then(|r| r.model.clone()),
            reflector_temperature: llm.reflector.as_ref().and_then(|r| r.temperature),
            reflection_max_words: config.evolution.reflection_max_words,
            long_term_max_words: config.evolution.long_term_max_words,
            task: Box::new(Task {
                rng_seed: u64::from(config.evaluator.rng_seed),
                shape: config.data.shape(),
                frame_rate: config.data.frame_rate,
                units: config.data.units.clone(),
            }),
            time_budget: None,
        }
    }

    /// States `line` ([`prompts::time_budget`]) in every system prompt.
    pub fn with_time_budget(mut self, line: String) -> LlmVariation<L> {
        self.time_budget = Some(line);
        self
    }

    async fn ask(&self, key: &str, operator: Operator, messages: Vec<Message>) -> Asked {
        let messages = prompts::with_time_budget(messages, self.time_budget.as_deref());
        let reflection = operator == Operator::Reflection;
        let model = self.reflector_model.clone().filter(|_| reflection).unwrap_or_else(|| self.model.clone());
        let temperature = self.reflector_temperature.filter(|_| reflection).unwrap_or(self.temperature);
        let request = ChatRequest {
            key: key.to_string(),
            label: operator.as_str().to_string(),
            model: model.clone(),
            temperature,
            messages: messages.clone(),
        };
        let reply = self.client.chat(request).await.map(Reply::Answer);
        Asked { model, prompt: messages, reply }
    }
}

/// A parent's figures as the prompts show them, with its J on each training scene beside CVM's.
fn stats(parent: &Parent<'_>, ctx: &Context) -> String {
    let Some(summary) = parent.summary else { return "failed".into() };
    let mut out = prompts::stats_block(summary);
    if let Some(scenes) = &ctx.scenes {
        if !parent.groups.is_empty() {
            out.push_str("; ");
            out.push_str(&prompts::groups_line(parent.groups, &scenes.reference));
        }
    }
    out
}

/// The parents of `pair` as the templates take them (their statistics blocks made by the caller).
fn parents<'a>(pair: &'a Pair<'a>, worse_stats: &'a str, better_stats: &'a str) -> Parents<'a> {
    Parents {
        worse_id: pair.worse.id,
        worse_code: pair.worse.code,
        worse_stats,
        better_id: pair.better.id,
        better_code: pair.better.code,
        better_stats,
    }
}

/// The shipped baseline init slot `slot` is shown: in turn, every baseline but the seed itself.
/// (Its source as for the run's scene `shape`.)
fn init_baseline(seed_code: &str, slot: usize, shape: trajevo_data::Shape) -> (&'static str, String) {
    let pool: Vec<_> = BASELINES.iter().filter(|b| b.source_for(shape).trim() != seed_code.trim()).collect();
    let b = pool[slot % pool.len()];
    (b.name, b.source_for(shape).into_owned())
}

impl<L: LlmClient> Variation for LlmVariation<L> {
    async fn initial(&self, key: &str, seed: &Parent<'_>, ctx: &Context) -> Asked {
        let (name, code) = init_baseline(seed.code, ctx.slot, self.task.shape);
        let messages = prompts::init(&self.task, seed.code, &stats(seed, ctx), (name, &code), ctx);
        self.ask(key, Operator::Init, messages).await
    }

    async fn reflect(&self, key: &str, pair: &Pair<'_>, ctx: &Context) -> Asked {
        let (worse_stats, better_stats) = (stats(&pair.worse, ctx), stats(&pair.better, ctx));
        let parents = parents(pair, &worse_stats, &better_stats);
        let messages = prompts::reflection(&self.task, &parents, ctx, self.reflection_max_words);
        self.ask(key, Operator::Reflection, messages).await
    }

    async fn crossover(&self, key: &str, pair: &Pair<'_>, hints: Option<&str>, ctx: &Context) -> Asked {
        let (worse_stats, better_stats) = (stats(&pair.worse, ctx), stats(&pair.better, ctx));
        let parents = parents(pair, &worse_stats, &better_stats);
        let messages = prompts::crossover(&self.task, &parents, hints.unwrap_or("(no hints available)"), ctx);
        self.ask(key, Operator::Crossover, messages).await
    }

    async fn long_term(&self, key: &str, previous: &str, short_term: &[String], ctx: &Context) -> Asked {
        let messages = prompts::long_term(previous, short_term, ctx, self.long_term_max_words);
        self.ask(key, Operator::Reflection, messages).await
    }

    async fn mutate(&self, key: &str, long_term: &str, base: &Parent<'_>, ctx: &Context) -> Asked {
        let messages = prompts::mutation(&self.task, long_term, (base.id, base.code, &stats(base, ctx)), ctx);
        self.ask(key, Operator::Mutation, messages).await
    }
}
