//! The TrajEvo loop (SPEC §4): seed, initial population, then generations of selection, short-term
//! reflection, crossover, long-term reflection and CGES mutation; the held-out test part is scored
//! once, at the end, for the final best.
//!
//! Resumability is by replay: every LLM call and every candidate has a key fixed by its place in the
//! search (`g2/crossover/7`, `g2-x7`), every random decision comes from the seeded [`Rng`] in a fixed
//! order, and decisions depend only on journaled values. A resumed run re-walks the search from the
//! start, taking answers and evaluations from the journal where they exist, so nothing is repeated
//! and, with the same answers, every decision comes out the same.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use tokio::sync::OnceCell;
use trajevo_config::Config;
use trajevo_eval::{EvalTarget, Evaluator};
use trajevo_llm::{
    ChatRequest, ChatResponse, CostMeter, LlmClient, LlmError, Message, Operator, Outcome, Spent, Totals,
};
use trajevo_metrics::Summary;
use trajevo_python::{CandidateExecutor, Failure, FailureKind};

use crate::extract::{code_hash, extract_code};
use crate::journal::{CandidateRecord, Event, Origin, Replay, RunDir};
use crate::prompts::{self, Parents};
use crate::rng::Rng;
use crate::select::{cges_probabilities, select_pairs};
use crate::{EvolveError, RunSummary};

/// An evaluated (or failed) individual.
#[derive(Debug, Clone)]
pub struct Individual {
    pub record: CandidateRecord,
    pub code: Option<String>,
}

impl Individual {
    pub fn objective(&self) -> f64 {
        self.record.objective()
    }

    fn stats(&self) -> String {
        self.record.summary.as_ref().map(prompts::stats_block).unwrap_or_else(|| "failed".into())
    }
}

/// What the search reports as it goes (for a progress display).
#[derive(Debug, Clone)]
pub enum Progress {
    /// A new phase, e.g. "gen 2 CGES mutation", with the number of candidates it makes (an empty
    /// title: the search is over).
    Phase {
        title: String,
        candidates: usize,
    },
    Candidate {
        record: Box<CandidateRecord>,
        evaluations: u32,
        budget: u32,
        best: Option<f64>,
        llm: Box<Totals>,
    },
    /// Something the user should know (a torn journal line, a stop).
    Notice(String),
}

type ProgressFn = Arc<dyn Fn(Progress) + Send + Sync>;
/// An evaluation's outcome: the summary, or why it failed; and whether it came from the disk cache.
type Scored = (Option<Summary>, Option<Failure>, bool);

/// A search over one held-out split.
pub struct Search<L, E> {
    config: Config,
    llm: L,
    meter: Arc<CostMeter>,
    evaluator: Evaluator<E>,
    fitness: EvalTarget,
    /// The fixed, seeded subset scored first when early stop is on.
    early: Option<EvalTarget>,
    test: EvalTarget,
    run: RunDir,
    replay: Replay,
    progress: ProgressFn,
    seed_code: String,
    state: Mutex<State>,
    /// Evaluations shared by identical code (the sha256 of the exact source).
    cache: Mutex<HashMap<String, Arc<OnceCell<Scored>>>>,
    started: Instant,
}

#[derive(Default)]
struct State {
    evaluations: u32,
    generation: u32,
    seed_objective: Option<f64>,
    best: Option<CandidateRecord>,
    failures: BTreeMap<FailureKind, u64>,
    /// Why the search stops early (a permanent LLM error, the cost cap, a provider not answering).
    stop: Option<LlmError>,
    /// The error of the last LLM call that failed (for the summary of a run whose calls all failed).
    last_llm_error: Option<String>,
    /// Early stop: a candidate whose partial J exceeds this is stopped (set per generation).
    early_stop_above: Option<f64>,
}

impl<L: LlmClient, E: CandidateExecutor> Search<L, E> {
    /// `fitness` and `test` are the held-out split's fitness part and test part.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        config: Config,
        llm: L,
        meter: Arc<CostMeter>,
        evaluator: Evaluator<E>,
        fitness: EvalTarget,
        test: EvalTarget,
        run: RunDir,
        seed_code: String,
        progress: ProgressFn,
    ) -> Result<Search<L, E>, EvolveError> {
        let replay = run.replay()?;
        let early = config.evaluator.early_stop_scenes.filter(|&k| k < fitness.scenes.len()).map(|k| {
            let mut picked: Vec<usize> = (0..fitness.scenes.len()).collect();
            Rng::new(config.run.seed ^ 0xEA51).shuffle(&mut picked);
            picked.truncate(k);
            picked.sort_unstable();
            EvalTarget::new(fitness.split, fitness.part, fitness.scenes.select(&picked))
        });
        Ok(Search {
            config,
            llm,
            meter,
            evaluator,
            fitness,
            early,
            test,
            run,
            replay,
            progress,
            seed_code,
            state: Mutex::new(State::default()),
            cache: Mutex::new(HashMap::new()),
            started: Instant::now(),
        })
    }

    pub fn run_dir(&self) -> &RunDir {
        &self.run
    }

    /// Runs (or resumes) the search to the end and writes `best.py` and `summary.json`.
    pub async fn run(&self) -> Result<RunSummary, EvolveError> {
        let resumed = !self.replay.llm.is_empty() || !self.replay.candidates.is_empty();
        if let Some(last) = self.replay.skipped_lines.last() {
            (self.progress)(Progress::Notice(format!(
                "warning: skipped {} unreadable journal line(s) (last: {last}); a crash tore the line being written",
                self.replay.skipped_lines.len()
            )));
        }
        self.run.append(&Event::RunStarted { time: now(), version: env!("CARGO_PKG_VERSION").into(), resumed })?;
        let mut rng = Rng::new(self.config.run.seed);
        let evo = &self.config.evolution;

        // Seed: a failure here is fatal.
        (self.progress)(Progress::Phase { title: "gen 0 seed".into(), candidates: 1 });
        let seed = self.evaluate("seed".into(), 0, Origin::Seed, vec![], Ok(self.seed_code.clone())).await?;
        if let Some(failure) = &seed.record.failure {
            return Err(EvolveError::SeedFailed(failure.clone()));
        }

        // Initial population, all asked at once; each evaluated as its code arrives.
        (self.progress)(Progress::Phase { title: "gen 0 initial population".into(), candidates: evo.init_pop_size });
        let init = futures_util::future::join_all((0..evo.init_pop_size).map(|i| {
            let messages = prompts::init(&self.seed_code);
            async move {
                let answer = self.ask(format!("init/{i}"), Operator::Init, messages).await;
                self.child(format!("g0-init{i}"), 0, Origin::Init, vec!["seed".into()], answer).await
            }
        }))
        .await;
        let init: Vec<Individual> = init.into_iter().collect::<Result<Vec<_>, _>>()?.into_iter().flatten().collect();
        let mut population: Vec<Individual> = init.iter().filter(|i| i.record.summary.is_some()).cloned().collect();
        if population.is_empty() {
            population.push(seed.clone());
        }
        let mut elitist = best_of(std::iter::once(&seed).chain(&init)).cloned().expect("the seed scored");
        // One entry per generation: the best individual it produced (None if none was valid).
        let mut archive: Vec<Option<Individual>> = vec![Some(elitist.clone())];
        let mut long_term = String::new();
        self.generation_done(0, &elitist)?;

        let mut generation = 0u32;
        while self.state().evaluations < self.config.run.budget && self.state().stop.is_none() {
            generation += 1;
            self.state().generation = generation;
            let g = generation;
            // Selection: from the valid individuals and the elitist.
            let mut pool: Vec<&Individual> = population.iter().filter(|i| i.record.summary.is_some()).collect();
            if !pool.iter().any(|i| i.record.id == elitist.record.id) {
                pool.push(&elitist);
            }
            let ranked: Vec<(usize, f64)> = pool.iter().enumerate().map(|(k, i)| (k, i.objective())).collect();
            // The early-stop bar of this generation: fixed now, so it does not depend on which child
            // finishes first.
            if self.early.is_some() {
                let worst = ranked.iter().map(|r| r.1).filter(|j| j.is_finite()).fold(f64::NEG_INFINITY, f64::max);
                self.state().early_stop_above =
                    worst.is_finite().then_some(worst * self.config.evaluator.early_stop_factor);
            }
            let pairs = select_pairs(&ranked, evo.pop_size, evo.random_selection_prob, &mut rng);

            let mut short_term = Vec::new();
            if let Some(pairs) = pairs {
                (self.progress)(Progress::Phase {
                    title: format!("gen {g} reflection + crossover"),
                    candidates: pairs.len(),
                });
                let results = futures_util::future::join_all(pairs.iter().enumerate().map(|(p, &(w, b))| {
                    let (worse, better) = (pool[w].clone(), pool[b].clone());
                    async move { self.crossover(g, p, &worse, &better).await }
                }))
                .await;
                let mut children = Vec::new();
                for result in results {
                    let (reflection, child) = result?;
                    short_term.extend(reflection);
                    children.extend(child);
                }
                if !children.is_empty() {
                    population = children;
                }
            } else {
                (self.progress)(Progress::Notice(format!(
                    "generation {g}: fewer than two distinct valid objectives, so no crossover; mutation only"
                )));
            }
            archive.push(best_of(population.iter().filter(|i| i.record.generation == g)).cloned());

            // Long-term reflection over this generation's short-term ones.
            if !short_term.is_empty() && self.state().stop.is_none() {
                (self.progress)(Progress::Phase { title: format!("gen {g} long-term reflection"), candidates: 0 });
                let messages = prompts::long_term(&long_term, &short_term, evo.long_term_max_words);
                if let Ok(text) = self.ask(format!("g{g}/long_term"), Operator::Reflection, messages).await {
                    long_term = text.content;
                }
            }

            // Elitist mutation, bases drawn by CGES from every generation's best.
            if self.state().stop.is_none() {
                let objectives: Vec<Option<f64>> = archive.iter().map(|a| a.as_ref().map(|i| i.objective())).collect();
                let probabilities = cges_probabilities(&objectives, evo.cges_temperature);
                let bases: Vec<Individual> = (0..self.config.mutants())
                    .map(|_| {
                        if probabilities.iter().any(|&p| p > 0.0) {
                            archive[rng.weighted(&probabilities)].clone().expect("positive probability means present")
                        } else {
                            elitist.clone()
                        }
                    })
                    .collect();
                self.run.append(&Event::Cges {
                    generation: g,
                    archive: archive.iter().map(|a| a.as_ref().map(|i| i.record.id.clone())).collect(),
                    objectives,
                    probabilities,
                    picks: bases.iter().map(|b| b.record.id.clone()).collect(),
                })?;
                (self.progress)(Progress::Phase { title: format!("gen {g} CGES mutation"), candidates: bases.len() });
                let mutants = futures_util::future::join_all(bases.iter().enumerate().map(|(m, base)| {
                    let messages =
                        prompts::mutation(&long_term, base.code.as_deref().unwrap_or_default(), &base.stats());
                    async move {
                        let answer = self.ask(format!("g{g}/mutate/{m}"), Operator::Mutation, messages).await;
                        self.child(format!("g{g}-m{m}"), g, Origin::Mutation, vec![base.record.id.clone()], answer)
                            .await
                    }
                }))
                .await;
                for mutant in mutants {
                    population.extend(mutant?);
                }
            }
            let generation_best = best_of(population.iter().filter(|i| i.record.generation == g)).cloned();
            archive[g as usize] = generation_best.clone();
            if let Some(best) = generation_best.filter(|b| b.objective() < elitist.objective()) {
                elitist = best;
            }
            self.generation_done(g, &elitist)?;
        }

        // A run whose every LLM call failed did not evolve anything: it does not end "completed".
        let llm = self.meter.totals();
        if llm.calls > 0 && llm.failed_calls == llm.calls {
            let mut state = self.state();
            if state.stop.is_none() {
                let last = state.last_llm_error.clone().unwrap_or_default();
                state.stop = Some(LlmError::Unavailable {
                    message: format!("every LLM call of the run failed ({} calls); the last: {last}", llm.calls),
                    hint: "Nothing was evolved: check the provider (or the command), then resume the run or start a new one"
                        .into(),
                });
            }
        }
        let status = match &self.state().stop {
            None => "completed",
            Some(LlmError::CostCap { .. }) => "cost_cap",
            Some(LlmError::Unavailable { .. }) => "llm_unavailable",
            Some(_) => "llm_error",
        };
        // The held-out test part, once, for the final best; not after an LLM error (the run is to be
        // fixed, or waited for, and resumed, and will be tested then).
        let test =
            if matches!(status, "llm_error" | "llm_unavailable") { None } else { self.test_best(&elitist).await? };
        let summary = self.summary(status, Some(&elitist.record), generation, test);
        if let Some(code) = &elitist.code {
            self.run.write_file("best.py", code.as_bytes())?;
        }
        self.run.write_file("summary.json", &serde_json::to_vec_pretty(&summary).expect("summary serialises"))?;
        self.run.append(&Event::RunFinished { time: now(), status: status.into() })?;
        Ok(summary)
    }

    /// For a run stopped from outside (Ctrl-C): writes `summary.json` with status `interrupted` and
    /// the best so far. `trajevo-rs resume` continues the run.
    pub fn write_interrupted(&self) -> Result<RunSummary, EvolveError> {
        let (best, generation) = {
            let s = self.state();
            (s.best.clone(), s.generation)
        };
        let summary = self.summary("interrupted", best.as_ref(), generation, None);
        self.run.write_file("summary.json", &serde_json::to_vec_pretty(&summary).expect("summary serialises"))?;
        self.run.append(&Event::RunFinished { time: now(), status: "interrupted".into() })?;
        Ok(summary)
    }

    /// Reflection then crossover for pair `p`; returns the reflection text (if any) and the child.
    async fn crossover(
        &self,
        g: u32,
        p: usize,
        worse: &Individual,
        better: &Individual,
    ) -> Result<(Option<String>, Option<Individual>), EvolveError> {
        let (worse_stats, better_stats) = (worse.stats(), better.stats());
        let parents = Parents {
            worse_code: worse.code.as_deref().unwrap_or_default(),
            worse_stats: &worse_stats,
            better_code: better.code.as_deref().unwrap_or_default(),
            better_stats: &better_stats,
        };
        let words = self.config.evolution.reflection_max_words;
        let reflection = self
            .ask(format!("g{g}/reflect/{p}"), Operator::Reflection, prompts::reflection(&parents, words))
            .await
            .ok()
            .map(|r| r.content);
        if self.state().stop.is_some() {
            return Ok((reflection, None));
        }
        let messages = prompts::crossover(&parents, reflection.as_deref().unwrap_or("(no hints available)"));
        let answer = self.ask(format!("g{g}/crossover/{p}"), Operator::Crossover, messages).await;
        let ids = vec![worse.record.id.clone(), better.record.id.clone()];
        let child = self.child(format!("g{g}-x{p}"), g, Origin::Crossover, ids, answer).await?;
        Ok((reflection, child))
    }

    /// Turns an LLM answer into an evaluated individual. `None` when the call never happened (the run
    /// is stopping); a failed call or an answer without code is a failed individual.
    async fn child(
        &self,
        id: String,
        generation: u32,
        origin: Origin,
        parents: Vec<String>,
        answer: Result<ChatResponse, AskError>,
    ) -> Result<Option<Individual>, EvolveError> {
        let code = match answer {
            Ok(response) => code_of(&response),
            Err(AskError::Stopped) => return Ok(None),
            Err(AskError::Failed(message)) => Err(Failure { kind: FailureKind::LlmFailed, message }),
        };
        self.evaluate(id, generation, origin, parents, code).await.map(Some)
    }

    /// Evaluates `code` on the fitness scenes (or takes the journaled result) and journals it.
    async fn evaluate(
        &self,
        id: String,
        generation: u32,
        origin: Origin,
        parents: Vec<String>,
        code: Result<String, Failure>,
    ) -> Result<Individual, EvolveError> {
        let hash = code.as_ref().ok().map(|c| code_hash(c));
        if let Some(record) = self.replay.candidates.get(&id).filter(|r| r.code_hash == hash) {
            self.count(record);
            return Ok(Individual { record: record.clone(), code: code.ok() });
        }
        let started = Instant::now();
        let (summary, failure, cached) = match &code {
            Err(failure) => (None, Some(failure.clone()), false),
            Ok(code) => {
                self.run.write_candidate(&id, code)?;
                let hash = hash.clone().expect("code has a hash");
                let cell = self.cache.lock().expect("cache lock").entry(hash).or_default().clone();
                let mut evaluated_here = false;
                let bar = self.state().early_stop_above.filter(|_| origin != Origin::Seed);
                let result = cell
                    .get_or_try_init(|| async {
                        evaluated_here = true;
                        if let (Some(bar), Some(early)) = (bar, &self.early) {
                            let partial = self.evaluator.evaluate(code, early).await?;
                            if let Some(j) = partial.summary.as_ref().map(|s| s.objective).filter(|&j| j > bar) {
                                let message = format!(
                                    "partial J {j:.4} on {} scenes exceeds {bar:.4} ({} × the population's worst J); stopped early",
                                    early.scenes.len(),
                                    self.config.evaluator.early_stop_factor
                                );
                                return Ok((None, Some(Failure { kind: FailureKind::EarlyStopped, message }), false));
                            }
                            if partial.failure.is_some() {
                                return Ok((None, partial.failure, partial.from_cache));
                            }
                        }
                        let report = self.evaluator.evaluate(code, &self.fitness).await?;
                        Ok::<_, EvolveError>((report.summary, report.failure, report.from_cache))
                    })
                    .await?
                    .clone();
                (result.0, result.1, !evaluated_here || result.2)
            }
        };
        let record = CandidateRecord {
            id,
            generation,
            origin,
            parents,
            code_hash: hash,
            summary,
            failure,
            cached,
            seconds: started.elapsed().as_secs_f64(),
        };
        self.run.append(&Event::Candidate(record.clone()))?;
        self.count(&record);
        Ok(Individual { record, code: code.ok() })
    }

    /// Books an individual in the counters and reports it.
    fn count(&self, record: &CandidateRecord) {
        let (evaluations, best) = {
            let mut s = self.state();
            s.evaluations += 1;
            if let Some(f) = &record.failure {
                *s.failures.entry(f.kind).or_default() += 1;
            }
            if record.origin == Origin::Seed {
                s.seed_objective = Some(record.objective());
            }
            if record.summary.is_some() && s.best.as_ref().is_none_or(|b| record.objective() < b.objective()) {
                s.best = Some(record.clone());
            }
            (s.evaluations, s.best.as_ref().map(|b| b.objective()))
        };
        (self.progress)(Progress::Candidate {
            record: Box::new(record.clone()),
            evaluations,
            budget: self.config.run.budget,
            best,
            llm: Box::new(self.meter.totals()),
        });
    }

    /// One LLM call, answered from the journal when it was made before.
    async fn ask(&self, key: String, operator: Operator, messages: Vec<Message>) -> Result<ChatResponse, AskError> {
        if let Some(previous) = self.replay.llm.get(&key) {
            return match previous {
                Ok(response) => {
                    self.meter.replay(operator, response);
                    Ok(response.clone())
                }
                Err(failed) => {
                    self.meter.replay_failure(operator, &failed.spent);
                    self.state().last_llm_error = Some(failed.error.clone());
                    Err(AskError::Failed(failed.error.clone()))
                }
            };
        }
        if self.state().stop.is_some() {
            return Err(AskError::Stopped);
        }
        let llm = &self.config.llm;
        let reflector = llm.reflector.as_ref().filter(|_| operator == Operator::Reflection);
        let model = reflector.and_then(|r| r.model.clone()).unwrap_or_else(|| llm.model.clone());
        let temperature = reflector.and_then(|r| r.temperature).unwrap_or(llm.temperature);
        let request = ChatRequest { operator, model: model.clone(), temperature, messages: messages.clone() };
        let result = self.llm.chat(request).await;
        // A failed call is journaled with what it took too (attempts, faults, latency, billed tokens),
        // so that a resumed run's summary counts it as this session does.
        let event =
            |answer: Option<String>, error: Option<String>, spent: Spent, r: Option<&ChatResponse>| Event::Llm {
                key: key.clone(),
                operator,
                model: model.clone(),
                prompt: messages.clone(),
                answer,
                error,
                prompt_tokens: spent.prompt_tokens,
                completion_tokens: spent.completion_tokens,
                cost_usd: spent.cost_usd,
                attempts: spent.attempts,
                faults: spent.faults,
                latency_s: spent.latency_s,
                tokens_estimated: spent.tokens_estimated,
                outcome: r.map(|r| r.outcome),
                finish_reason: r.and_then(|r| r.finish_reason.clone()),
                refusal: r.and_then(|r| r.refusal.clone()),
            };
        match result {
            Ok(response) => {
                // Journaled before use: a crash after this line never repeats the call.
                let line = event(Some(response.content.clone()), None, response.spent(), Some(&response));
                if self.run.append(&line).is_err() {
                    return Err(AskError::Failed("cannot write the journal".into()));
                }
                Ok(response)
            }
            Err(err) if err.is_fatal() => {
                // Not journaled: after a fix (key, cap) a resumed run makes this call.
                let mut state = self.state();
                if state.stop.is_none() {
                    (self.progress)(Progress::Notice(format!("stopping: {err}")));
                    state.stop = Some(err);
                }
                Err(AskError::Stopped)
            }
            Err(err) => {
                let message = err.to_string();
                let _ = self.run.append(&event(None, Some(message.clone()), err.spent(), None));
                self.state().last_llm_error = Some(message.clone());
                Err(AskError::Failed(message))
            }
        }
    }

    fn generation_done(&self, generation: u32, elitist: &Individual) -> Result<(), EvolveError> {
        let evaluations = self.state().evaluations;
        self.run.append(&Event::Generation {
            generation,
            best_id: Some(elitist.record.id.clone()),
            best_objective: Some(elitist.objective()),
            evaluations,
        })
    }

    async fn test_best(&self, best: &Individual) -> Result<Option<Summary>, EvolveError> {
        if let Some((id, summary, _)) = &self.replay.test {
            if *id == best.record.id {
                return Ok(summary.clone());
            }
        }
        let Some(code) = &best.code else { return Ok(None) };
        (self.progress)(Progress::Phase { title: "final: held-out test (once)".into(), candidates: 1 });
        let report = self.evaluator.evaluate(code, &self.test).await?;
        self.run.append(&Event::Test {
            id: best.record.id.clone(),
            summary: report.summary.clone(),
            failure: report.failure,
        })?;
        Ok(report.summary)
    }

    fn summary(
        &self,
        status: &str,
        best: Option<&CandidateRecord>,
        generations: u32,
        test: Option<Summary>,
    ) -> RunSummary {
        let s = self.state();
        let llm = self.meter.totals();
        let best_summary = best.and_then(|b| b.summary.clone());
        RunSummary {
            status: status.to_string(),
            stop_reason: s.stop.as_ref().map(|e| e.to_string()),
            run_dir: self.run.path.display().to_string(),
            split: self.config.split(),
            fitness_part: self.config.data.fitness_part,
            fitness_scenes: self.fitness.scenes.len(),
            metric: self.config.evaluator.metric,
            seed_objective: s.seed_objective.unwrap_or(f64::INFINITY),
            best_id: best.map(|b| b.id.clone()).unwrap_or_default(),
            best_objective: best.map_or(f64::INFINITY, |b| b.objective()),
            best_min_ade: best_summary.as_ref().map(|s| s.min_ade),
            best_min_fde: best_summary.as_ref().map(|s| s.min_fde),
            test_min_ade: test.as_ref().map(|t| t.min_ade),
            test_min_fde: test.as_ref().map(|t| t.min_fde),
            test_objective: test.as_ref().map(|t| t.objective),
            evaluations: s.evaluations,
            generations,
            failures_by_kind: s.failures.iter().map(|(k, v)| (k.as_str().to_string(), *v)).collect(),
            llm_calls: llm.calls,
            llm_failed_calls: llm.failed_calls,
            llm_calls_by_operator: llm.calls_by_operator.iter().map(|(k, v)| (k.as_str().to_string(), *v)).collect(),
            retries: llm.retries,
            faults_by_kind: llm.faults.iter().map(|(k, v)| (k.as_str().to_string(), *v)).collect(),
            prompt_tokens: llm.prompt_tokens,
            completion_tokens: llm.completion_tokens,
            llm_calls_tokens_estimated: llm.estimated_calls,
            cost_usd: llm.cost_usd,
            wall_seconds: self.started.elapsed().as_secs_f64(),
        }
    }

    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().expect("state lock")
    }
}

#[derive(Debug)]
enum AskError {
    /// The run is stopping (permanent error or cost cap): the call was not made.
    Stopped,
    /// The call failed after its retries (journaled).
    Failed(String),
}

/// The code of an answer, or why there is none: a refusal, an answer cut off inside its code, or an
/// answer without code.
fn code_of(response: &ChatResponse) -> Result<String, Failure> {
    let no_code = |message: String| Failure { kind: FailureKind::NoCode, message };
    let reason = response.finish_reason.as_deref().unwrap_or("length");
    match response.outcome {
        Outcome::Refusal => {
            let said = response.refusal.as_deref().unwrap_or_default();
            return Err(no_code(format!("the model refused: {:.300}", said.trim())));
        }
        // An open fence (or code without any) at the end of a cut answer: the code is incomplete, and
        // evaluating it would only report a syntax error.
        Outcome::Truncated if cut_in_code(&response.content) => {
            return Err(no_code(format!(
                "the answer was cut off at the model's output limit (finish reason {reason:?}) before its code ended;                  raise llm.max_tokens (or the provider's limit), or ask for shorter code"
            )));
        }
        _ => {}
    }
    extract_code(&response.content).map_err(|why| {
        let cut = if response.outcome == Outcome::Truncated {
            format!(" (the answer was cut off at the model's output limit, finish reason {reason:?})")
        } else {
            String::new()
        };
        no_code(format!("{why}{cut}; the answer began: {:.200}", response.content))
    })
}

/// Whether a cut answer ends inside code: an odd number of fence lines, or no fence at all.
fn cut_in_code(answer: &str) -> bool {
    let fences = answer.lines().filter(|l| l.trim_start().starts_with("```")).count();
    fences % 2 == 1 || fences == 0
}

fn best_of<'a>(individuals: impl IntoIterator<Item = &'a Individual>) -> Option<&'a Individual> {
    individuals
        .into_iter()
        .filter(|i| i.record.summary.is_some())
        .min_by(|a, b| a.objective().total_cmp(&b.objective()))
}

fn now() -> String {
    chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true)
}
