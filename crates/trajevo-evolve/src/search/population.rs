//! What the search keeps between generations: the population, the archive of each generation's best
//! (for CGES), and the elitist.

use trajevo_types::Fitness;

use crate::journal::CandidateRecord;
use crate::rng::Rng;
use crate::select::cges_probabilities;
use crate::variation::Parent;

/// An evaluated (or failed) individual.
#[derive(Debug, Clone)]
pub struct Individual {
    pub record: CandidateRecord,
    pub code: Option<String>,
    /// Its fitness by the run's aggregation (`evolution.fitness`), +inf when it failed: what
    /// selection, CGES and the elitist compare.
    fitness: f64,
}

impl Individual {
    pub fn new(record: CandidateRecord, code: Option<String>, aggregation: Fitness) -> Individual {
        let fitness = record.fitness_value(aggregation);
        Individual { record, code, fitness }
    }

    /// The run's fitness (lower is better).
    pub fn fitness(&self) -> f64 {
        self.fitness
    }

    pub fn is_valid(&self) -> bool {
        self.record.summary().is_some()
    }

    /// As a variation sees it.
    pub fn as_parent(&self) -> Parent<'_> {
        Parent {
            id: &self.record.id,
            code: self.code.as_deref().unwrap_or_default(),
            summary: self.record.summary(),
            groups: &self.record.groups,
        }
    }
}

/// The valid individual of lowest fitness (the first of equals).
pub fn best_of<'a>(individuals: impl IntoIterator<Item = &'a Individual>) -> Option<&'a Individual> {
    individuals.into_iter().filter(|i| i.is_valid()).min_by(|a, b| a.fitness().total_cmp(&b.fitness()))
}

/// The CGES draw of a generation: the archive's objectives, their probabilities, the bases drawn.
pub struct CgesDraw {
    /// The entries drawn from: the archive's (one per generation), then the extra ones.
    pub ids: Vec<Option<String>>,
    pub objectives: Vec<Option<f64>>,
    pub probabilities: Vec<f64>,
    pub bases: Vec<Individual>,
}

pub struct Population {
    /// The current population (a generation's crossover children replace it; its mutants join it).
    members: Vec<Individual>,
    /// The best individual so far.
    elitist: Individual,
    /// One entry per generation: the best individual it produced (`None` if none was valid).
    archive: Vec<Option<Individual>>,
}

impl Population {
    /// Generation 0: the valid members of the initial population (the seed alone when none is), the
    /// best of them and the seed as the elitist.
    pub fn start(seed: &Individual, init: &[Individual]) -> Population {
        let mut members: Vec<Individual> = init.iter().filter(|i| i.is_valid()).cloned().collect();
        if members.is_empty() {
            members.push(seed.clone());
        }
        let elitist = best_of(std::iter::once(seed).chain(init)).cloned().expect("the seed scored");
        Population { archive: vec![Some(elitist.clone())], members, elitist }
    }

    pub fn elitist(&self) -> &Individual {
        &self.elitist
    }

    /// The parents to select from: the valid members, and the elitist.
    pub fn pool(&self) -> Vec<&Individual> {
        let mut pool: Vec<&Individual> = self.members.iter().filter(|i| i.is_valid()).collect();
        if !pool.iter().any(|i| i.record.id == self.elitist.record.id) {
            pool.push(&self.elitist);
        }
        pool
    }

    /// The crossover children of generation `g` replace the population (unless there are none), and
    /// `g` gets its archive entry.
    pub fn crossed(&mut self, g: u32, children: Vec<Individual>) {
        if !children.is_empty() {
            self.members = children;
        }
        self.archive.push(self.best_of_generation(g));
    }

    /// The CGES bases for `mutants` mutants: drawn by their probabilities from the archive and then
    /// `extra` (the speed front under `pareto`; those already in the archive are not added twice),
    /// or the elitist each time when no entry can be drawn.
    pub fn draw_bases(&self, extra: &[Individual], mutants: usize, temperature: f64, rng: &mut Rng) -> CgesDraw {
        let mut entries: Vec<Option<Individual>> = self.archive.clone();
        for e in extra {
            if !entries.iter().flatten().any(|a| a.record.id == e.record.id) {
                entries.push(Some(e.clone()));
            }
        }
        let objectives: Vec<Option<f64>> = entries.iter().map(|a| a.as_ref().map(|i| i.fitness())).collect();
        let probabilities = cges_probabilities(&objectives, temperature);
        let bases = (0..mutants)
            .map(|_| {
                if probabilities.iter().any(|&p| p > 0.0) {
                    entries[rng.weighted(&probabilities)].clone().expect("positive probability means present")
                } else {
                    self.elitist.clone()
                }
            })
            .collect();
        let ids = entries.iter().map(|a| a.as_ref().map(|i| i.record.id.clone())).collect();
        CgesDraw { ids, objectives, probabilities, bases }
    }

    pub fn add_mutants(&mut self, mutants: impl IntoIterator<Item = Individual>) {
        self.members.extend(mutants);
    }

    /// The end of generation `g`: its archive entry is its best, which becomes the elitist if it is
    /// better.
    pub fn close(&mut self, g: u32) {
        let best = self.best_of_generation(g);
        self.archive[g as usize] = best.clone();
        if let Some(best) = best.filter(|b| b.fitness() < self.elitist.fitness()) {
            self.elitist = best;
        }
    }

    fn best_of_generation(&self, g: u32) -> Option<Individual> {
        best_of(self.members.iter().filter(|i| i.record.generation == g)).cloned()
    }
}

/// The early-stop bar of a generation: `factor` times the worst finite J among the parents, fixed
/// before any child is evaluated, so that it does not depend on which child finishes first. It is J
/// whatever the aggregation: it is compared with a partial J on a subset.
pub fn early_stop_bar(pool: &[&Individual], factor: f64) -> Option<f64> {
    let worst = pool.iter().map(|i| i.record.objective()).filter(|j| j.is_finite()).fold(f64::NEG_INFINITY, f64::max);
    worst.is_finite().then_some(worst * factor)
}
