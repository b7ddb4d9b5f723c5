//! Speed as a second objective: the Pareto front of fitness against measured time per scene, the
//! ranking `evolution.objective = "pareto"` selects by, and the fastest candidate within a margin of
//! the best. Both objectives are minimised; a candidate without a measured speed is taken as
//! infinitely slow (it can be on the front only by its fitness alone).

/// A scored candidate as the front sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    pub fitness: f64,
    /// Its measured time per fitness scene (ms), if measured.
    pub ms_per_scene: Option<f64>,
}

impl Point {
    fn ms(&self) -> f64 {
        self.ms_per_scene.filter(|m| m.is_finite()).unwrap_or(f64::INFINITY)
    }

    /// `self` dominates `other`: no worse in both, better in one.
    pub fn dominates(&self, other: &Point) -> bool {
        self.fitness <= other.fitness
            && self.ms() <= other.ms()
            && (self.fitness < other.fitness || self.ms() < other.ms())
    }
}

/// The front index of every point (0: not dominated by any; 1: dominated only by front 0; ...), by
/// repeated non-dominated sorting. Points with a non-finite fitness get the last index.
pub fn front_indices(points: &[Point]) -> Vec<usize> {
    let n = points.len();
    let mut index = vec![usize::MAX; n];
    let valid: Vec<usize> = (0..n).filter(|&i| points[i].fitness.is_finite()).collect();
    let mut left = valid.clone();
    let mut front = 0;
    while !left.is_empty() {
        let current: Vec<usize> = left
            .iter()
            .copied()
            .filter(|&i| !left.iter().any(|&j| j != i && points[j].dominates(&points[i])))
            .collect();
        for &i in &current {
            index[i] = front;
        }
        left.retain(|i| !current.contains(i));
        front += 1;
    }
    for i in index.iter_mut().filter(|i| **i == usize::MAX) {
        *i = front;
    }
    index
}

/// The key `pareto` ranks by (lower is better): the front index, then the fitness within a front,
/// as `front + fitness / (1 + the largest finite fitness)`, so that every key of front k lies in
/// [k, k + 1). A non-finite fitness keeps +inf.
pub fn ranking_keys(points: &[Point]) -> Vec<f64> {
    let fronts = front_indices(points);
    let top = points.iter().map(|p| p.fitness).filter(|f| f.is_finite()).fold(0.0_f64, f64::max);
    points
        .iter()
        .zip(fronts)
        .map(|(p, k)| if p.fitness.is_finite() { k as f64 + p.fitness.max(0.0) / (1.0 + top) } else { f64::INFINITY })
        .collect()
}

/// The indices of front 0, in the given order.
pub fn front(points: &[Point]) -> Vec<usize> {
    front_indices(points)
        .into_iter()
        .enumerate()
        .filter(|&(i, k)| k == 0 && points[i].fitness.is_finite())
        .map(|(i, _)| i)
        .collect()
}

/// The fastest point whose fitness is within `margin` (0.05: 5%) of the best fitness: the index of
/// the lowest measured ms per scene among those with fitness ≤ best × (1 + margin); ties go to the
/// better fitness, then the first. `None` when no fitness is finite.
pub fn fastest_within(points: &[Point], margin: f64) -> Option<usize> {
    let best = points.iter().map(|p| p.fitness).filter(|f| f.is_finite()).fold(f64::INFINITY, f64::min);
    if !best.is_finite() {
        return None;
    }
    let bound = best + best.abs() * margin;
    let mut pick: Option<usize> = None;
    for (i, p) in points.iter().enumerate() {
        if !(p.fitness.is_finite() && p.fitness <= bound) {
            continue;
        }
        let better = match pick {
            None => true,
            Some(b) => {
                let q = &points[b];
                p.ms() < q.ms() || (p.ms() == q.ms() && p.fitness < q.fitness)
            }
        };
        if better {
            pick = Some(i);
        }
    }
    pick
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(fitness: f64, ms: f64) -> Point {
        Point { fitness, ms_per_scene: Some(ms) }
    }

    /// By hand: a (0.5, 10), b (0.6, 2), c (0.55, 5), d (0.7, 3) dominated by b, e (0.6, 20)
    /// dominated by a, b and c; f failed.
    fn case() -> Vec<Point> {
        vec![p(0.5, 10.0), p(0.6, 2.0), p(0.55, 5.0), p(0.7, 3.0), p(0.6, 20.0), p(f64::INFINITY, 1.0)]
    }

    #[test]
    fn the_front_is_what_no_other_point_beats_in_both() {
        assert_eq!(front(&case()), [0, 1, 2]);
        // d is beaten only by b (front 0); e by a and c; after removing front 0, d and e are not
        // dominated by each other (d is faster, e better).
        assert_eq!(front_indices(&case()), [0, 0, 0, 1, 1, 2]);
        // A point without a measured speed is as slow as can be.
        let unmeasured = vec![p(0.5, 10.0), Point { fitness: 0.6, ms_per_scene: None }];
        assert_eq!(front(&unmeasured), [0]);
        assert_eq!(front(&[Point { fitness: 0.4, ms_per_scene: None }, p(0.5, 1.0)]), [0, 1]);
        // Equal points do not dominate each other.
        assert_eq!(front(&[p(0.5, 1.0), p(0.5, 1.0)]), [0, 1]);
    }

    #[test]
    fn ranking_keys_order_by_front_then_fitness() {
        let keys = ranking_keys(&case());
        // Largest finite fitness 0.7: keys = front + fitness / 1.7.
        let close = |a: f64, b: f64| assert!((a - b).abs() < 1e-12, "{a} != {b}");
        close(keys[0], 0.5 / 1.7);
        close(keys[2], 0.55 / 1.7);
        close(keys[3], 1.0 + 0.7 / 1.7);
        close(keys[4], 1.0 + 0.6 / 1.7);
        assert_eq!(keys[5], f64::INFINITY);
        let mut order: Vec<usize> = (0..6).collect();
        order.sort_by(|&a, &b| keys[a].total_cmp(&keys[b]));
        assert_eq!(order, [0, 2, 1, 4, 3, 5]);
    }

    #[test]
    fn the_fastest_within_a_margin_of_the_best() {
        // Best 0.5; within 5%: ≤ 0.525: only a. Within 10%: ≤ 0.55: a and c, c faster. Within 50%:
        // ≤ 0.75: b is fastest (2 ms).
        assert_eq!(fastest_within(&case(), 0.05), Some(0));
        assert_eq!(fastest_within(&case(), 0.12), Some(2));
        assert_eq!(fastest_within(&case(), 0.50), Some(1));
        assert_eq!(fastest_within(&[p(f64::INFINITY, 1.0)], 0.05), None);
        // Equal speeds: the better fitness.
        assert_eq!(fastest_within(&[p(0.52, 3.0), p(0.5, 3.0)], 0.05), Some(1));
    }
}
