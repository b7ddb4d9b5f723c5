//! `provider = "offline"`: an LLM-free control on the same loop and budget. Mutation perturbs a random
//! subset of the parent's numeric constants (log-normal, sign kept, structural integers alone);
//! crossover mixes the constants of two parents with the same token skeleton, else mutates the better
//! one; reflections are empty. With no LLM to invent a first population, the initial population is made
//! of perturbed copies of the shipped baselines, in turn. The source work runs in a sandboxed child of an
//! evaluator worker (`python/trajevo_offline.py`, tokenize-based), asked by a typed transform request.

use std::time::{Duration, Instant};

use trajevo_eval::BASELINES;
use trajevo_llm::{LlmError, Message, Spent};
use trajevo_python::{ForkServer, TransformOp, TransformRequest};

use super::{Asked, Context, Pair, Parent, Reply, Variation};

pub struct OfflineVariation {
    executor: ForkServer,
    seed: u64,
    /// The configured model's name, journaled with each call as an LLM's would be.
    model: String,
    /// A custom dataset's (observed, predicted) frames, kept from perturbation.
    lengths: Option<(usize, usize)>,
}

impl OfflineVariation {
    pub fn new(executor: ForkServer, seed: u64, model: impl Into<String>) -> OfflineVariation {
        OfflineVariation { executor, seed, model: model.into(), lengths: None }
    }

    /// Scenes of `shape` (a custom dataset's lengths): its lengths are structural constants too.
    pub fn with_shape(mut self, shape: trajevo_data::Shape) -> OfflineVariation {
        self.lengths = (shape != trajevo_data::Shape::ETH_UCY).then_some((shape.obs_len, shape.fut_len));
        self
    }

    /// A call's own number: from its key (`init/3`, `g2/mutate/1`), so that a run is the same whatever
    /// the order its calls are made in, and a resumed run continues it exactly.
    fn call_number(key: &str) -> u64 {
        if let Some(i) = key.strip_prefix("init/").and_then(|i| i.parse().ok()) {
            return i;
        }
        // FNV-1a: stable across platforms and versions.
        key.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
    }

    /// Runs one transform and says what it did (the journal's prompt).
    async fn transform(&self, key: &str, op: TransformOp, sources: Vec<String>, what: String) -> Asked {
        let started = Instant::now();
        let seed = self.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ OfflineVariation::call_number(key);
        let request = TransformRequest { op, sources, seed, lengths: self.lengths };
        let reply = match self.executor.transform(&request, Duration::from_secs(10)).await {
            Ok(text) => Ok(Reply::Made { text, latency_s: started.elapsed().as_secs_f64() }),
            Err(e) => Err(LlmError::Exhausted {
                last: e.to_string(),
                spent: Spent { attempts: 1, latency_s: started.elapsed().as_secs_f64(), ..Spent::default() },
            }),
        };
        Asked {
            model: self.model.clone(),
            prompt: vec![Message::user(format!("offline control: {what} (seed {seed})"))],
            reply,
        }
    }

    fn empty(&self, what: &str) -> Asked {
        Asked {
            model: self.model.clone(),
            prompt: vec![Message::user(format!("offline control: {what} (none without an LLM)"))],
            reply: Ok(Reply::Made { text: String::new(), latency_s: 0.0 }),
        }
    }
}

impl Variation for OfflineVariation {
    async fn initial(&self, key: &str, _seed: &Parent<'_>, _ctx: &Context) -> Asked {
        // CVM (the usual seed) has no constant to perturb: start from the other baselines.
        let pool: Vec<_> = BASELINES.iter().filter(|b| b.name != "CVM").collect();
        let base = pool[OfflineVariation::call_number(key) as usize % pool.len()];
        let what = format!("mutate the {} baseline", base.name);
        let shape = self.lengths.map_or(trajevo_data::Shape::ETH_UCY, |(o, p)| trajevo_data::Shape::new(o, p));
        self.transform(key, TransformOp::Mutate, vec![base.source_for(shape).into_owned()], what).await
    }

    async fn reflect(&self, _key: &str, pair: &Pair<'_>, _ctx: &Context) -> Asked {
        self.empty(&format!("reflect on {} and {}", pair.worse.id, pair.better.id))
    }

    async fn crossover(&self, key: &str, pair: &Pair<'_>, _hints: Option<&str>, _ctx: &Context) -> Asked {
        let sources = vec![pair.worse.code.to_string(), pair.better.code.to_string()];
        let what = format!("cross {} with {}", pair.worse.id, pair.better.id);
        self.transform(key, TransformOp::Crossover, sources, what).await
    }

    async fn long_term(&self, _key: &str, _previous: &str, _short_term: &[String], _ctx: &Context) -> Asked {
        self.empty("long-term reflection")
    }

    async fn mutate(&self, key: &str, _long_term: &str, base: &Parent<'_>, _ctx: &Context) -> Asked {
        let what = format!("mutate {}", base.id);
        self.transform(key, TransformOp::Mutate, vec![base.code.to_string()], what).await
    }
}
