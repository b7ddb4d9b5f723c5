//! The TrajEvo loop (`docs/method.md`): seed, initial population, then generations of selection, short-term
//! reflection, crossover, long-term reflection and CGES mutation; the held-out test part is scored
//! once, at the end, for the final best.
//!
//! Resumability is by replay: every variation call and every candidate has a key fixed by its place in
//! the search (`g2/crossover/7`, `g2-x7`), every random decision comes from the seeded [`Rng`] in a fixed
//! order, and decisions depend only on journaled values. A resumed run re-walks the search from the
//! start, taking answers and evaluations from the journal where they exist, so nothing is repeated
//! and, with the same answers, every decision comes out the same.
//!
//! This file is the loop. `population.rs` keeps the population, the archive and the elitist; `ask.rs`
//! makes the journaled, replayable calls of the [`Variation`] and holds the stop flag; `score.rs` takes
//! a child from the journal or evaluates it once per distinct source, staged by the early-stop bar it
//! is given.

use std::sync::{Arc, Mutex};

use trajevo_config::Config;
use trajevo_eval::{EvalTarget, Evaluator};
use trajevo_llm::{CostMeter, LlmError, Totals};
use trajevo_python::{CandidateExecutor, Failure};
use trajevo_types::GroupFigures;

use crate::failure::{CandidateFailure, CandidateFailureKind};
use crate::journal::{CandidateRecord, Event, Origin, Replay, RunDir, ValidationRecord, aggregations, value_of};
use crate::rng::Rng;
use crate::select::select_pairs;
use crate::status::RunStatus;
use crate::summary::SummaryInput;
use crate::variation::{Context, FailureNote, Mark, Operator, Pair, Scenes, Standing, Variation};
use crate::{EvolveError, RunSummary};
use crate::{fitness, pareto};
use trajevo_config::Objective;

pub use population::Individual;

use ask::{Answer, AskError, Asker};
use population::{Population, early_stop_bar};
use score::{Birth, Scorer};

mod ask;
mod population;
mod score;
#[cfg(test)]
mod tests;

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

pub type ProgressFn = Arc<dyn Fn(Progress) + Send + Sync>;

/// Everything a search is made of.
pub struct SearchSetup<V, E> {
    pub config: Config,
    /// Where children come from.
    pub variation: V,
    /// The LLM figures of the run (shared with the clients).
    pub meter: Arc<CostMeter>,
    pub evaluator: Evaluator<E>,
    /// The held-out split's fitness part.
    pub fitness: EvalTarget,
    /// The held-out split's test part.
    pub test: EvalTarget,
    /// The validation part (the training scenes' `val` files) when `evolution.validation` is `val`.
    pub validation: Option<EvalTarget>,
    pub run: RunDir,
    pub seed_code: String,
    pub progress: ProgressFn,
}

/// A search over one held-out split.
pub struct Search<V, E> {
    config: Config,
    meter: Arc<CostMeter>,
    asker: Asker<V>,
    scorer: Scorer<E>,
    test: EvalTarget,
    validation: Option<EvalTarget>,
    run: RunDir,
    replay: Replay,
    progress: ProgressFn,
    seed_code: String,
    tally: Mutex<Tally>,
}

/// What the search counts as it goes (the summary is computed from the journal instead).
#[derive(Default)]
struct Tally {
    evaluations: u32,
    /// The best so far, for the progress display.
    best: Option<CandidateRecord>,
    /// Every individual, in the order they were scored (which varies: sort before deciding).
    all: Vec<Individual>,
}

impl<V: Variation, E: CandidateExecutor> Search<V, E> {
    pub fn new(setup: SearchSetup<V, E>) -> Result<Search<V, E>, EvolveError> {
        let SearchSetup { config, variation, meter, evaluator, fitness, test, validation, run, seed_code, progress } =
            setup;
        if config.evolution.validation == trajevo_config::Validation::Val && validation.is_none() {
            return Err(EvolveError::ValidationMissing);
        }
        let mut replay = run.replay();
        let journaled = std::mem::take(&mut replay.llm);
        let ev = &config.evaluator;
        let scorer = Scorer::new(evaluator, fitness, ev.early_stop_scenes, ev.early_stop_factor, config.run.seed);
        Ok(Search {
            asker: Asker::new(variation, meter.clone(), journaled, progress.clone()),
            scorer,
            config,
            meter,
            test,
            validation,
            run,
            replay,
            progress,
            seed_code,
            tally: Mutex::new(Tally::default()),
        })
    }

    pub fn run_dir(&self) -> &RunDir {
        &self.run
    }

    fn stopping(&self) -> bool {
        self.asker.stop.is_raised()
    }

    /// Runs (or resumes) the search to the end and writes `best.py` and `summary.json`.
    pub async fn run(&self) -> Result<RunSummary, EvolveError> {
        let mut rng = Rng::new(self.config.run.seed);
        let evo = &self.config.evolution;

        // The reference (CVM) on the fitness part first: every candidate's record holds its
        // aggregations relative to it. Then the seed: a failure of either is fatal (the seed's said
        // first, being the user's code).
        (self.progress)(Progress::Phase { title: "gen 0 seed".into(), candidates: 1 });
        let reference = self.scorer.reference(&self.run, &self.replay, self.scorer.fitness()).await;
        let seed_birth = Birth { id: "seed".into(), generation: 0, origin: Origin::Seed, parents: vec![] };
        let seed = self.evaluate(seed_birth, Ok(self.seed_code.clone()), None).await?;
        if let Some(failure) = seed.record.failure() {
            return Err(EvolveError::SeedFailed(failure.clone()));
        }
        let scenes = Arc::new(Scenes {
            fitness: evo.fitness,
            reference: reference?.groups,
            held_out: self.config.split().to_string(),
        });

        // Initial population, all asked at once; each evaluated as its code arrives.
        (self.progress)(Progress::Phase { title: "gen 0 initial population".into(), candidates: evo.init_pop_size });
        let seed_mark = Mark::of(&seed);
        let mut known = Known { seed: seed_mark.clone(), best: seed_mark, failed: Vec::new(), scenes: scenes.clone() };
        let init = futures_util::future::join_all((0..evo.init_pop_size).map(|i| {
            let seed = seed.as_parent();
            let ctx = known.context(i);
            async move {
                let key = format!("init/{i}");
                let call = self.asker.variation.initial(&key, &seed, &ctx);
                let answer = self.asker.ask(&self.run, &key, Operator::Init, call).await;
                let birth = Birth {
                    id: format!("g0-init{i}"),
                    generation: 0,
                    origin: Origin::Init,
                    parents: vec!["seed".into()],
                };
                self.child(birth, answer, None).await
            }
        }))
        .await;
        let init: Vec<Individual> = init.into_iter().collect::<Result<Vec<_>, _>>()?.into_iter().flatten().collect();
        known.saw(&init);
        let mut population = Population::start(&seed, &init);
        let mut long_term = String::new();
        self.generation_done(0, population.elitist())?;

        let mut generation = 0u32;
        while self.tally().evaluations < self.config.run.budget && !self.stopping() {
            generation += 1;
            let g = generation;
            // Selection: from the valid individuals and the elitist.
            let pool: Vec<Individual> = population.pool().into_iter().cloned().collect();
            let pool_refs: Vec<&Individual> = pool.iter().collect();
            // The early-stop bar of this generation: fixed now, so it does not depend on which child
            // finishes first.
            let bar = if self.scorer.stops_early() {
                early_stop_bar(&pool_refs, self.config.evaluator.early_stop_factor)
            } else {
                None
            };
            let ranked: Vec<(usize, f64)> = match evo.objective {
                Objective::J => pool.iter().enumerate().map(|(k, i)| (k, i.fitness())).collect(),
                // The front of fitness against speed first, then fitness (`pareto::ranking_keys`).
                Objective::Pareto => pareto::ranking_keys(&points(&pool)).into_iter().enumerate().collect(),
            };
            let pairs = select_pairs(&ranked, evo.pop_size, evo.random_selection_prob, &mut rng);

            let mut short_term = Vec::new();
            let mut children = Vec::new();
            if let Some(pairs) = pairs {
                (self.progress)(Progress::Phase {
                    title: format!("gen {g} reflection + crossover"),
                    candidates: pairs.len(),
                });
                let (known, pool) = (&known, &pool);
                let results = futures_util::future::join_all(pairs.iter().enumerate().map(|(p, &(w, b))| {
                    let mut ctx = known.context(p);
                    ctx.failures = known.children_failures(&[&pool[w].record.id, &pool[b].record.id]);
                    async move { self.crossover(g, p, &pool[w], &pool[b], bar, &ctx).await }
                }))
                .await;
                for result in results {
                    let (reflection, child) = result?;
                    short_term.extend(reflection);
                    children.extend(child);
                }
            } else {
                (self.progress)(Progress::Notice(format!(
                    "generation {g}: fewer than two distinct valid objectives, so no crossover; mutation only"
                )));
            }
            known.saw(&children);
            population.crossed(g, children);

            // Long-term reflection over this generation's short-term ones.
            if !short_term.is_empty() && !self.stopping() {
                (self.progress)(Progress::Phase { title: format!("gen {g} long-term reflection"), candidates: 0 });
                let key = format!("g{g}/long_term");
                let mut ctx = known.context(0);
                ctx.failures = known.recent_failures(g);
                ctx.ranked = ranked_population(&population.pool());
                let call = self.asker.variation.long_term(&key, &long_term, &short_term, &ctx);
                match self.asker.ask(&self.run, &key, Operator::Reflection, call).await {
                    Ok(answer) => long_term = answer.into_text(),
                    Err(AskError::Journal(e)) => return Err(e),
                    Err(_) => {}
                }
            }

            // Elitist mutation, bases drawn by CGES from every generation's best.
            if !self.stopping() {
                // Under `pareto`, the speed front of everything scored so far joins the archive.
                let front = match evo.objective {
                    Objective::J => Vec::new(),
                    Objective::Pareto => self.front(),
                };
                let draw = population.draw_bases(&front, self.config.mutants(), evo.cges_temperature, &mut rng);
                self.journal_walk(&Event::Cges {
                    generation: g,
                    archive: draw.ids.clone(),
                    objectives: draw.objectives,
                    probabilities: draw.probabilities,
                    picks: draw.bases.iter().map(|b| b.record.id.clone()).collect(),
                })?;
                (self.progress)(Progress::Phase {
                    title: format!("gen {g} CGES mutation"),
                    candidates: draw.bases.len(),
                });
                let long_term = &long_term;
                let seen = &known;
                let mutants = futures_util::future::join_all(draw.bases.iter().enumerate().map(|(m, base)| {
                    // A different direction per slot: two mutants of one base get different prompts.
                    let mut ctx = seen.context(m);
                    ctx.failures = seen.children_failures(&[&base.record.id]);
                    for f in seen.recent_failures(g) {
                        if !ctx.failures.iter().any(|c| c.id == f.id) {
                            ctx.failures.push(f);
                        }
                    }
                    async move {
                        let key = format!("g{g}/mutate/{m}");
                        let base_parent = base.as_parent();
                        let call = self.asker.variation.mutate(&key, long_term, &base_parent, &ctx);
                        let answer = self.asker.ask(&self.run, &key, Operator::Mutation, call).await;
                        let birth = Birth {
                            id: format!("g{g}-m{m}"),
                            generation: g,
                            origin: Origin::Mutation,
                            parents: vec![base.record.id.clone()],
                        };
                        self.child(birth, answer, bar).await
                    }
                }))
                .await;
                let mut made = Vec::new();
                for mutant in mutants {
                    made.extend(mutant?);
                }
                known.saw(&made);
                population.add_mutants(made);
            }
            population.close(g);
            self.generation_done(g, population.elitist())?;
        }
        let elitist = population.elitist().clone();

        // A run whose every LLM call failed did not evolve anything: it does not end "completed".
        let llm = self.meter.totals();
        if llm.calls > 0 && llm.failed_calls == llm.calls {
            let last = self.asker.stop.last_llm_error().unwrap_or_default();
            self.asker.stop.raise(LlmError::Unavailable {
                message: format!("every LLM call of the run failed ({} calls); the last: {last}", llm.calls),
                hint:
                    "Nothing was evolved: check the provider (or the command), then resume the run or start a new one"
                        .into(),
            });
        }
        let mut status = self.asker.stop.with_reason(|stop| match stop {
            None => RunStatus::Completed,
            Some(LlmError::CostCap { .. }) => RunStatus::CostCap,
            Some(LlmError::Unavailable { .. }) => RunStatus::LlmUnavailable,
            Some(_) => RunStatus::LlmError,
        });
        // The held-out test part, once, for the final best; not after an LLM error (the run is to be
        // fixed, or waited for, and resumed, and will be tested then). A failed test is the run's
        // failure, and a resume tries it again.
        let (best, others) =
            if status.is_llm_stop() { (elitist, Vec::new()) } else { self.final_pick(elitist).await? };
        if !status.is_llm_stop() {
            if self.test_best(&best).await?.is_some() {
                status = RunStatus::TestFailed;
            }
            self.test_finalists(&others).await?;
        }
        if let Some(code) = &best.code {
            self.run.write_file("best.py", code.as_bytes())?;
        }
        self.finish(status, None, Some(&best.record.id))
    }

    /// For a run stopped from outside (a signal): journals the stop and writes `summary.json` with
    /// status `interrupted` and the best so far. `trajevo-rs resume` continues the run.
    pub fn write_interrupted(&self, signal: Option<&str>) -> Result<RunSummary, EvolveError> {
        self.finish(RunStatus::Interrupted, signal, None)
    }

    /// Journals the end of this invocation, then writes the summary of the whole journal.
    fn finish(
        &self,
        status: RunStatus,
        signal: Option<&str>,
        best_id: Option<&str>,
    ) -> Result<RunSummary, EvolveError> {
        self.run.append(&Event::RunFinished {
            time: now(),
            status,
            seconds: Some(self.run.seconds()),
            signal: signal.map(str::to_string),
        })?;
        let summary = RunSummary::from_entries(
            &self.run.entries(),
            &SummaryInput {
                status,
                stop_reason: self.asker.stop.reason(),
                run_dir: &self.run.path,
                config: &self.config,
                fitness_scenes: self.scorer.fitness().scenes.len(),
                best_id,
                journal: Some(self.run.extent()),
            },
        );
        self.run.write_file("summary.json", &summary.to_json())?;
        Ok(summary)
    }

    /// Journals an event of the walk itself (a CGES draw, a generation's end) unless a resumed walk
    /// finds it journaled already. A walk that decides otherwise than the journal says is told (and
    /// journaled): it means the journal's answers or evaluations no longer give the same decisions.
    fn journal_walk(&self, event: &Event) -> Result<(), EvolveError> {
        let journaled = match event {
            Event::Cges { generation, .. } => self.replay.cges.get(generation),
            Event::Generation { generation, .. } => self.replay.generations.get(generation),
            Event::FinalPick { .. } => self.replay.final_pick.as_ref(),
            _ => None,
        };
        match journaled {
            Some(before) if before == event => Ok(()),
            Some(_) => {
                (self.progress)(Progress::Notice(format!(
                    "warning: the resumed search decides otherwise than the journal: {}",
                    serde_json::to_string(event).expect("events serialise")
                )));
                self.run.append(event)
            }
            None => self.run.append(event),
        }
    }

    /// Reflection then crossover for pair `p`; returns the reflection text (if any) and the child.
    async fn crossover(
        &self,
        g: u32,
        p: usize,
        worse: &Individual,
        better: &Individual,
        bar: Option<f64>,
        ctx: &Context,
    ) -> Result<(Option<String>, Option<Individual>), EvolveError> {
        let pair = Pair { worse: worse.as_parent(), better: better.as_parent() };
        let key = format!("g{g}/reflect/{p}");
        let call = self.asker.variation.reflect(&key, &pair, ctx);
        let reflection = match self.asker.ask(&self.run, &key, Operator::Reflection, call).await {
            Ok(answer) => Some(answer.into_text()),
            Err(AskError::Journal(e)) => return Err(e),
            Err(_) => None,
        };
        if self.stopping() {
            return Ok((reflection, None));
        }
        let key = format!("g{g}/crossover/{p}");
        let call = self.asker.variation.crossover(&key, &pair, reflection.as_deref(), ctx);
        let answer = self.asker.ask(&self.run, &key, Operator::Crossover, call).await;
        let parents = vec![worse.record.id.clone(), better.record.id.clone()];
        let birth = Birth { id: format!("g{g}-x{p}"), generation: g, origin: Origin::Crossover, parents };
        let child = self.child(birth, answer, bar).await?;
        Ok((reflection, child))
    }

    /// Turns a call's answer into an evaluated individual. `None` when the call never happened (the
    /// run is stopping); a failed call or an answer without code is a failed individual.
    async fn child(
        &self,
        birth: Birth,
        answer: Result<Answer, AskError>,
        bar: Option<f64>,
    ) -> Result<Option<Individual>, EvolveError> {
        let code = match answer {
            Ok(answer) => answer.code(),
            Err(AskError::Stopped) => return Ok(None),
            Err(AskError::Journal(e)) => return Err(e),
            Err(AskError::Failed(message)) => Err(CandidateFailure::new(CandidateFailureKind::LlmFailed, message)),
        };
        self.evaluate(birth, code, bar).await.map(Some)
    }

    /// Scores `code` on the fitness scenes (or takes the journaled result), journals it and counts it.
    async fn evaluate(
        &self,
        birth: Birth,
        code: Result<String, CandidateFailure>,
        bar: Option<f64>,
    ) -> Result<Individual, EvolveError> {
        let record = self.scorer.score(&self.run, &self.replay, birth, &code, bar).await?;
        self.count(&record);
        let individual = Individual::new(record, code.ok(), self.config.evolution.fitness);
        self.tally().all.push(individual.clone());
        Ok(individual)
    }

    /// Books an individual in the counters and reports it.
    fn count(&self, record: &CandidateRecord) {
        let (evaluations, best) = {
            let mut t = self.tally();
            t.evaluations += 1;
            if record.summary().is_some() && t.best.as_ref().is_none_or(|b| record.objective() < b.objective()) {
                t.best = Some(record.clone());
            }
            (t.evaluations, t.best.as_ref().map(|b| b.objective()))
        };
        (self.progress)(Progress::Candidate {
            record: Box::new(record.clone()),
            evaluations,
            budget: self.config.run.budget,
            best,
            llm: Box::new(self.meter.totals()),
        });
    }

    fn generation_done(&self, generation: u32, elitist: &Individual) -> Result<(), EvolveError> {
        let evaluations = self.tally().evaluations;
        self.journal_walk(&Event::Generation {
            generation,
            best_id: Some(elitist.record.id.clone()),
            best_objective: Some(elitist.fitness()),
            evaluations,
        })
    }

    /// Scores the final best on the test part, unless the journal has it scored there (a failure
    /// there is tried again); returns the failure, if it failed.
    async fn test_best(&self, best: &Individual) -> Result<Option<Failure>, EvolveError> {
        let scenes = self.test.fingerprint();
        if let Some(t) = &self.replay.test {
            if t.outcome.is_scored() && t.id == best.record.id && t.scenes.as_ref().is_none_or(|s| *s == scenes) {
                return Ok(None);
            }
        }
        let Some(code) = &best.code else { return Ok(None) };
        (self.progress)(Progress::Phase { title: "final: held-out test (once)".into(), candidates: 1 });
        // Its fitness speed sets its test budget: it cannot fail for time where it passed.
        let report = self.scorer.evaluator().evaluate_proven(code, &self.test, best.record.ms_per_scene).await?;
        self.run.append(&Event::Test {
            id: best.record.id.clone(),
            outcome: report.outcome.clone(),
            scenes: Some(scenes),
        })?;
        Ok(report.outcome.into_failure())
    }

    /// The front of fitness against measured speed over every valid individual so far, best fitness
    /// first (ties by id): a set fixed by the journaled values, whatever order they arrived in.
    fn front(&self) -> Vec<Individual> {
        let mut all: Vec<Individual> = self.tally().all.iter().filter(|i| i.is_valid()).cloned().collect();
        all.sort_by(|a, b| a.fitness().total_cmp(&b.fitness()).then_with(|| a.record.id.cmp(&b.record.id)));
        pareto::front(&points(&all)).into_iter().map(|i| all[i].clone()).collect()
    }

    /// The top `evolution.validation_top` distinct codes by fitness (ties: the earlier generation,
    /// then the id), the elitist first.
    fn finalists(&self, elitist: &Individual) -> Vec<Individual> {
        let mut all: Vec<Individual> = self.tally().all.iter().filter(|i| i.is_valid()).cloned().collect();
        all.sort_by(|a, b| {
            a.fitness()
                .total_cmp(&b.fitness())
                .then(a.record.generation.cmp(&b.record.generation))
                .then_with(|| a.record.id.cmp(&b.record.id))
        });
        let mut finalists = vec![elitist.clone()];
        for i in all {
            if finalists.len() >= self.config.evolution.validation_top {
                break;
            }
            if !finalists.iter().any(|f| f.record.code_hash == i.record.code_hash) {
                finalists.push(i);
            }
        }
        finalists
    }

    /// The final best, journaled before the test part is opened: with a validation part, the
    /// finalist of lowest validation value by the run's aggregation (ties: the better by fitness;
    /// the elitist when none scored there); without, the elitist.
    /// Returns it and the other finalists.
    async fn final_pick(&self, elitist: Individual) -> Result<(Individual, Vec<Individual>), EvolveError> {
        let aggregation = self.config.evolution.fitness;
        let Some(val) = &self.validation else {
            self.journal_walk(&Event::FinalPick {
                id: elitist.record.id.clone(),
                rule: "fitness".into(),
                finalists: vec![elitist.record.id.clone()],
                values: vec![Some(elitist.fitness())],
            })?;
            return Ok((elitist, Vec::new()));
        };
        let finalists = self.finalists(&elitist);
        (self.progress)(Progress::Phase {
            title: format!("final: validation of the top {} by fitness", finalists.len()),
            candidates: finalists.len(),
        });
        let reference = self.scorer.reference(&self.run, &self.replay, val).await?;
        let scored = futures_util::future::join_all(finalists.iter().map(|f| self.validate(f, val, &reference.groups)))
            .await
            .into_iter()
            .collect::<Result<Vec<_>, _>>()?;
        let values: Vec<f64> = scored.iter().map(|v| value_of(v.outcome.summary(), &v.fitness, aggregation)).collect();
        let picked = match fitness::pick(&values) {
            Some(i) => i,
            None => {
                (self.progress)(Progress::Notice(
                    "no finalist scored on the validation part: the final best is the best by fitness".into(),
                ));
                0
            }
        };
        self.journal_walk(&Event::FinalPick {
            id: finalists[picked].record.id.clone(),
            rule: "validation".into(),
            finalists: finalists.iter().map(|f| f.record.id.clone()).collect(),
            values: values.iter().map(|v| v.is_finite().then_some(*v)).collect(),
        })?;
        let mut finalists = finalists;
        let best = finalists.remove(picked);
        Ok((best, finalists))
    }

    /// A finalist on the validation part: journaled, or scored (with the budget its fitness speed
    /// proved) and journaled.
    async fn validate(
        &self,
        finalist: &Individual,
        val: &EvalTarget,
        reference: &[GroupFigures],
    ) -> Result<ValidationRecord, EvolveError> {
        let scenes = val.fingerprint();
        let id = &finalist.record.id;
        if let Some(v) = self.replay.validations.get(id) {
            if v.scenes == scenes && v.code_hash == finalist.record.code_hash {
                return Ok(v.clone());
            }
        }
        let code = finalist.code.as_deref().unwrap_or_default();
        let report = self.scorer.evaluator().evaluate_proven(code, val, finalist.record.ms_per_scene).await?;
        let fitness = report.summary().map(|s| aggregations(s, &report.groups, reference)).unwrap_or_default();
        let record = ValidationRecord {
            code_hash: finalist.record.code_hash.clone(),
            outcome: report.outcome,
            groups: report.groups,
            fitness,
            scenes,
        };
        self.run.append(&Event::Validation {
            id: id.clone(),
            code_hash: record.code_hash.clone(),
            outcome: record.outcome.clone(),
            groups: record.groups.clone(),
            fitness: record.fitness.clone(),
            scenes: record.scenes.clone(),
        })?;
        Ok(record)
    }

    /// The other finalists (as `final_pick` returned them) on the test part, for the summary and the
    /// report, after the final pick and its test (no decision reads them); each once.
    async fn test_finalists(&self, finalists: &[Individual]) -> Result<(), EvolveError> {
        let scenes = self.test.fingerprint();
        let others: Vec<&Individual> = finalists
            .iter()
            .filter(|i| {
                self.replay.finalist_tests.get(&i.record.id).is_none_or(|t| t.scenes.as_deref() != Some(&scenes))
            })
            .collect();
        if others.is_empty() {
            return Ok(());
        }
        (self.progress)(Progress::Phase {
            title: format!("final: the other {} finalist(s) on test (report only)", others.len()),
            candidates: others.len(),
        });
        let reports = futures_util::future::join_all(others.iter().map(|i| {
            let code = i.code.as_deref().unwrap_or_default();
            self.scorer.evaluator().evaluate_proven(code, &self.test, i.record.ms_per_scene)
        }))
        .await;
        for (i, report) in others.iter().zip(reports) {
            let report = report?;
            self.run.append(&Event::FinalistTest {
                id: i.record.id.clone(),
                outcome: report.outcome,
                scenes: scenes.clone(),
            })?;
        }
        Ok(())
    }

    fn tally(&self) -> std::sync::MutexGuard<'_, Tally> {
        self.tally.lock().expect("tally lock")
    }
}

/// What the prompts are told of the run so far: the seed, the best so far and every failed
/// candidate, each taken in at the end of a phase in slot order (so a replay builds the same).
struct Known {
    seed: Mark,
    best: Mark,
    /// Failed candidates, oldest first: (generation, parents, note).
    failed: Vec<(u32, Vec<String>, FailureNote)>,
    scenes: Arc<Scenes>,
}

impl Mark {
    fn of(i: &Individual) -> Mark {
        Mark { id: i.record.id.clone(), objective: i.record.objective(), fitness: i.fitness() }
    }
}

impl Known {
    fn context(&self, slot: usize) -> Context {
        Context {
            slot,
            seed: Some(self.seed.clone()),
            best: Some(self.best.clone()),
            scenes: Some(self.scenes.clone()),
            ..Context::default()
        }
    }

    /// Takes in a phase's individuals (in slot order).
    fn saw(&mut self, individuals: &[Individual]) {
        for i in individuals {
            match i.record.failure() {
                Some(f) => self.failed.push((
                    i.record.generation,
                    i.record.parents.clone(),
                    FailureNote { id: i.record.id.clone(), kind: f.kind.to_string(), message: f.message.clone() },
                )),
                None if i.fitness() < self.best.fitness => self.best = Mark::of(i),
                None => {}
            }
        }
    }

    /// Failed children of any of `parents`, most recent first.
    fn children_failures(&self, parents: &[&String]) -> Vec<FailureNote> {
        let of = |ps: &Vec<String>| ps.iter().any(|p| parents.contains(&p));
        self.failed.iter().rev().filter(|(_, ps, _)| of(ps)).map(|(_, _, n)| n.clone()).collect()
    }

    /// Failures of generation `g` and the one before, most recent first.
    fn recent_failures(&self, g: u32) -> Vec<FailureNote> {
        self.failed.iter().rev().filter(|(born, _, _)| born + 1 >= g).map(|(_, _, n)| n.clone()).collect()
    }
}

/// The population the long-term reflection sees: best first (ties by id), with a line on where each
/// came from.
fn ranked_population(pool: &[&Individual]) -> Vec<Standing> {
    let mut ranked: Vec<Standing> = pool
        .iter()
        .filter_map(|i| {
            let s = i.record.summary()?;
            let parents = i.record.parents.join(" × ");
            let origin = match i.record.origin {
                Origin::Seed => "the seed".to_string(),
                Origin::Init => "initial population".to_string(),
                Origin::Crossover => format!("crossover of {parents}"),
                Origin::Mutation => format!("mutation of {parents}"),
            };
            Some(Standing {
                id: i.record.id.clone(),
                objective: s.objective,
                fitness: i.fitness(),
                min_ade: s.min_ade,
                min_fde: s.min_fde,
                origin,
            })
        })
        .collect();
    ranked.sort_by(|a, b| a.fitness.total_cmp(&b.fitness).then_with(|| a.id.cmp(&b.id)));
    ranked
}

/// The pareto points of individuals: fitness and measured ms per fitness scene.
fn points(individuals: &[Individual]) -> Vec<pareto::Point> {
    individuals.iter().map(|i| pareto::Point { fitness: i.fitness(), ms_per_scene: i.record.ms_per_scene }).collect()
}

fn now() -> String {
    chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true)
}
