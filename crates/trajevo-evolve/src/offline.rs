//! `provider = "offline"`: an LLM-free control on the same loop and budget. Mutation perturbs a random
//! subset of the parent's numeric constants (log-normal, sign kept, structural integers alone);
//! crossover mixes the constants of two parents with the same token skeleton, else mutates the better
//! one; reflections are empty. With no LLM to invent a first population, the initial population is made
//! of perturbed copies of the shipped baselines, in turn. The source work runs in a sandboxed child of an
//! evaluator worker (`python/trajevo_offline.py`, tokenize-based).

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use trajevo_eval::BASELINES;
use trajevo_llm::{ChatRequest, ChatResponse, LlmClient, LlmError, Operator};
use trajevo_python::ForkServer;

use crate::extract::python_blocks;

pub struct OfflineClient {
    executor: ForkServer,
    seed: u64,
    /// Calls without a key (outside a search) are told apart by their order.
    calls: AtomicU64,
}

impl OfflineClient {
    pub fn new(executor: ForkServer, seed: u64) -> OfflineClient {
        OfflineClient { executor, seed, calls: AtomicU64::new(0) }
    }

    /// A call's own number: from its key (`init/3`, `g2/mutate/1`), so that a run is the same whatever
    /// the order its calls are made in, and a resumed run continues it exactly.
    fn call_number(&self, key: &str) -> u64 {
        if key.is_empty() {
            return self.calls.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(i) = key.strip_prefix("init/").and_then(|i| i.parse().ok()) {
            return i;
        }
        // FNV-1a: stable across platforms and versions.
        key.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
    }

    async fn transform(&self, op: &str, sources: Vec<String>, seed: u64) -> Result<String, LlmError> {
        let request = serde_json::json!({"op": op, "sources": sources, "seed": seed}).to_string();
        self.executor.transform(request, Duration::from_secs(10)).await.map_err(|e| LlmError::Exhausted {
            last: e.to_string(),
            spent: trajevo_llm::Spent { attempts: 1, ..Default::default() },
        })
    }
}

impl LlmClient for OfflineClient {
    async fn chat(&self, request: ChatRequest) -> Result<ChatResponse, LlmError> {
        let started = Instant::now();
        let n = self.call_number(&request.key);
        let seed = self.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ n;
        let prompt = request.messages.last().map(|m| m.content.as_str()).unwrap_or_default();
        let blocks = python_blocks(prompt);
        let content = match request.operator {
            Operator::Reflection => String::new(),
            Operator::Init => {
                // CVM (the usual seed) has no constant to perturb: start from the other baselines.
                let pool: Vec<_> = BASELINES.iter().filter(|b| b.name != "CVM").collect();
                let base = pool[n as usize % pool.len()].source.to_string();
                fenced(&self.transform("mutate", vec![base], seed).await?)
            }
            Operator::Mutation => {
                let base = blocks.into_iter().next().unwrap_or_default();
                fenced(&self.transform("mutate", vec![base], seed).await?)
            }
            Operator::Crossover => {
                let mut it = blocks.into_iter();
                let (worse, better) = (it.next().unwrap_or_default(), it.next().unwrap_or_default());
                fenced(&self.transform("crossover", vec![worse, better], seed).await?)
            }
        };
        Ok(ChatResponse { content, attempts: 1, latency_s: started.elapsed().as_secs_f64(), ..ChatResponse::default() })
    }
}

fn fenced(code: &str) -> String {
    format!("```python\n{}\n```\n", code.trim_end())
}
