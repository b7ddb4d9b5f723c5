//! Scoring a child: the journal's result when it has one (a resumed run), else one evaluation per
//! distinct source (the run-once map: identical code shares it), staged when early stop is on (a
//! seeded subset first, stopped when hopeless, then every fitness scene).

use std::sync::OnceLock;
use std::time::Instant;

use trajevo_eval::{BASELINES, EvalTarget, Evaluator};
use trajevo_metrics::Summary;
use trajevo_python::CandidateExecutor;
use trajevo_types::{GroupFigures, Outcome};

use crate::EvolveError;
use crate::extract::{code_hash, is_hash_of};
use crate::failure::{CandidateFailure, CandidateFailureKind};
use crate::journal::{CandidateRecord, Event, Origin, ReferenceRecord, Replay, RunDir, aggregations};
use crate::once_map::OnceMap;
use crate::rng::Rng;

/// A child's outcome on the fitness scenes.
pub type Verdict = Outcome<Summary, CandidateFailure>;

/// Who a child is, for its record.
pub struct Birth {
    pub id: String,
    pub generation: u32,
    pub origin: Origin,
    pub parents: Vec<String>,
}

pub struct Scorer<E> {
    evaluator: Evaluator<E>,
    fitness: EvalTarget,
    /// The fixed, seeded subset scored first when early stop is on.
    early: Option<EvalTarget>,
    early_stop_factor: f64,
    /// Evaluations shared by identical code (the sha256 of the exact source).
    once: OnceMap<String, Evaluated>,
    /// CVM's figures per scene group of the fitness part: the reference of the relative
    /// aggregations, set before the first candidate is scored.
    reference: OnceLock<Vec<GroupFigures>>,
}

/// The reference every relative aggregation divides by.
pub const REFERENCE: &str = "CVM";

/// One evaluation of a source: its outcome, whether it came from the evaluation cache, and its times.
#[derive(Debug, Clone)]
struct Evaluated {
    verdict: Verdict,
    from_cache: bool,
    /// Waiting for a worker and running, summed over the stages (the subset, then every scene).
    queue_seconds: f64,
    run_seconds: f64,
    /// The candidate's own CPU time and its process's wall time, summed likewise (CPU: `None` when
    /// a stage could not measure it).
    cpu_seconds: Option<f64>,
    wall_seconds: f64,
    /// Its CPU time per fitness scene, when it completed there.
    ms_per_scene: Option<f64>,
    /// Its figures per scene group, when scored.
    groups: Vec<GroupFigures>,
}

impl Evaluated {
    fn of(report: &trajevo_eval::EvalReport, earlier: Option<&Evaluated>) -> Evaluated {
        let (queue, run, cpu, wall) = earlier
            .map_or((0.0, 0.0, Some(0.0), 0.0), |e| (e.queue_seconds, e.run_seconds, e.cpu_seconds, e.wall_seconds));
        Evaluated {
            verdict: report.outcome.clone().map_failure(CandidateFailure::from),
            from_cache: report.from_cache,
            queue_seconds: queue + report.queue_seconds,
            run_seconds: run + (report.seconds - report.queue_seconds).max(0.0),
            cpu_seconds: cpu.zip(report.cpu_seconds).map(|(a, b)| a + b),
            wall_seconds: wall + report.wall_seconds,
            ms_per_scene: report.ms_per_scene,
            groups: report.groups.clone(),
        }
    }
}

impl<E: CandidateExecutor> Scorer<E> {
    /// `early_stop_scenes`: the size of the seeded subset scored first (`None`, or not fewer than
    /// the fitness scenes: no early stop).
    pub fn new(
        evaluator: Evaluator<E>,
        fitness: EvalTarget,
        early_stop_scenes: Option<usize>,
        early_stop_factor: f64,
        seed: u64,
    ) -> Scorer<E> {
        let early = early_stop_scenes.filter(|&k| k < fitness.scenes.len()).map(|k| {
            let mut picked: Vec<usize> = (0..fitness.scenes.len()).collect();
            Rng::new(seed ^ 0xEA51).shuffle(&mut picked);
            picked.truncate(k);
            picked.sort_unstable();
            EvalTarget::new(fitness.split, fitness.part, fitness.scenes.select(&picked))
        });
        Scorer { evaluator, fitness, early, early_stop_factor, once: OnceMap::default(), reference: OnceLock::new() }
    }

    /// The reference (CVM) on `target`: journaled, or evaluated and journaled. On the fitness part
    /// it becomes this scorer's reference. A failure is fatal, as the seed's: CVM is numpy arithmetic,
    /// and a sandbox that cannot run it cannot run anything.
    pub async fn reference(
        &self,
        run: &RunDir,
        replay: &Replay,
        target: &EvalTarget,
    ) -> Result<ReferenceRecord, EvolveError> {
        let code = BASELINES.iter().find(|b| b.name == REFERENCE).expect("CVM ships").source_for(target.scenes.shape);
        let code = code.as_ref();
        let (hash, scenes) = (code_hash(code), target.fingerprint());
        let journaled =
            replay.references.get(&target.part).filter(|r| r.code_hash == hash && r.scenes == scenes).cloned();
        let record = match journaled {
            Some(r) => r,
            None => {
                let report = self.evaluator.evaluate(code, target).await?;
                let summary = match report.outcome {
                    Outcome::Scored(s) => s,
                    Outcome::Failed(failure) => {
                        return Err(EvolveError::ReferenceFailed { part: target.part, failure });
                    }
                };
                let record = ReferenceRecord { code_hash: hash, scenes, summary, groups: report.groups };
                run.append(&Event::Reference {
                    part: target.part,
                    name: REFERENCE.into(),
                    code_hash: record.code_hash.clone(),
                    scenes: record.scenes.clone(),
                    summary: record.summary.clone(),
                    groups: record.groups.clone(),
                })?;
                record
            }
        };
        if target.part == self.fitness.part {
            let _ = self.reference.set(record.groups.clone());
        }
        Ok(record)
    }

    pub fn evaluator(&self) -> &Evaluator<E> {
        &self.evaluator
    }

    pub fn fitness(&self) -> &EvalTarget {
        &self.fitness
    }

    /// Whether a generation needs an early-stop bar.
    pub fn stops_early(&self) -> bool {
        self.early.is_some()
    }

    /// Scores `code` (or records why there is none) and journals the record, unless the journal has
    /// this child scored on these scenes already. `bar`: stop the child early when its partial J on
    /// the subset exceeds it.
    pub async fn score(
        &self,
        run: &RunDir,
        replay: &Replay,
        birth: Birth,
        code: &Result<String, CandidateFailure>,
        bar: Option<f64>,
    ) -> Result<CandidateRecord, EvolveError> {
        let hash = code.as_ref().ok().map(|c| code_hash(c));
        let scenes = self.fitness.fingerprint();
        // A journaled evaluation of this code on these scenes (old journals did not name the scenes).
        // (A journal of protocol 1 names the code by its legacy hash.)
        let same_code = |r: &CandidateRecord| match (&r.code_hash, code) {
            (Some(recorded), Ok(code)) => is_hash_of(recorded, code),
            (None, Err(_)) => true,
            _ => false,
        };
        let journaled =
            replay.candidates.get(&birth.id).filter(|r| same_code(r) && r.scenes.as_ref().is_none_or(|s| *s == scenes));
        if let Some(record) = journaled {
            if let Ok(code) = code {
                run.restore_candidate(&birth.id, code)?;
            }
            return Ok(record.clone());
        }
        let started = Instant::now();
        let (outcome, cached, times, groups) = match code {
            Err(failure) => (Outcome::Failed(failure.clone()), false, None, None),
            Ok(code) => {
                run.write_candidate(&birth.id, code)?;
                let hash = hash.clone().expect("code has a hash");
                let (e, here) = self.once.get_or_try_init(hash, || self.evaluate(code, bar)).await?;
                let cached = !here || e.from_cache;
                // The queue, run, CPU and wall times are of an evaluation this child ran; its speed is
                // its code's.
                let own = (!cached).then_some((e.queue_seconds, e.run_seconds, e.cpu_seconds, e.wall_seconds));
                (e.verdict, cached, Some((own, e.ms_per_scene)), Some(e.groups))
            }
        };
        let (own, ms_per_scene) = times.unwrap_or((None, None));
        let groups = groups.unwrap_or_default();
        let reference = self.reference.get().map_or(&[][..], Vec::as_slice);
        let fitness = outcome.summary().map(|s| aggregations(s, &groups, reference)).unwrap_or_default();
        let record = CandidateRecord {
            id: birth.id,
            generation: birth.generation,
            origin: birth.origin,
            parents: birth.parents,
            code_hash: hash,
            outcome,
            cached,
            seconds: started.elapsed().as_secs_f64(),
            scenes: Some(scenes),
            queue_seconds: own.map(|o| o.0),
            run_seconds: own.map(|o| o.1),
            cpu_seconds: own.and_then(|o| o.2),
            wall_seconds: own.map(|o| o.3),
            ms_per_scene,
            groups,
            fitness,
        };
        run.append(&Event::Candidate(record.clone()))?;
        Ok(record)
    }

    /// The staged evaluation: the subset first when there is a bar, then the fitness scenes.
    async fn evaluate(&self, code: &str, bar: Option<f64>) -> Result<Evaluated, EvolveError> {
        let mut earlier = None;
        if let (Some(bar), Some(early)) = (bar, &self.early) {
            let partial = self.evaluator.evaluate(code, early).await?;
            let staged = Evaluated { ms_per_scene: None, groups: Vec::new(), ..Evaluated::of(&partial, None) };
            if let Some(j) = partial.summary().map(|s| s.objective).filter(|&j| j > bar) {
                let message = format!(
                    "partial J {j:.4} on {} scenes exceeds {bar:.4} ({} × the population's worst J); stopped early",
                    early.scenes.len(),
                    self.early_stop_factor
                );
                let verdict = Outcome::Failed(CandidateFailure::new(CandidateFailureKind::EarlyStopped, message));
                return Ok(Evaluated { verdict, from_cache: false, ..staged });
            }
            if !partial.outcome.is_scored() {
                return Ok(staged);
            }
            earlier = Some(staged);
        }
        let report = self.evaluator.evaluate(code, &self.fitness).await?;
        Ok(Evaluated::of(&report, earlier.as_ref()))
    }
}
