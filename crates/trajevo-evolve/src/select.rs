//! Parent selection and Cross-Generation Elite Sampling, as pure functions of the objectives and the RNG.

use crate::rng::Rng;

/// Draws `n_pairs` parent pairs from `pool` (index, objective J; lower is better). Each pair is drawn
/// uniformly with probability `random_prob`, otherwise rank-biased towards the best (weight
/// 1/(rank + 1 + len), as in ReEvo); the two parents of a pair differ in objective. Returns the pairs
/// as (worse, better) indices, or `None` when the pool has fewer than two distinct objectives.
pub fn select_pairs(
    pool: &[(usize, f64)],
    n_pairs: usize,
    random_prob: f64,
    rng: &mut Rng,
) -> Option<Vec<(usize, usize)>> {
    let mut ranked: Vec<(usize, f64)> = pool.iter().copied().filter(|(_, j)| j.is_finite()).collect();
    ranked.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    let distinct = ranked.windows(2).any(|w| w[0].1 != w[1].1);
    if ranked.len() < 2 || !distinct {
        return None;
    }
    let n = ranked.len();
    let rank_weights: Vec<f64> = (0..n).map(|r| 1.0 / (r + 1 + n) as f64).collect();
    // Pairs of parents that differ in objective: while some is not drawn yet, a drawn pair is drawn
    // again (from the same stream, so the redraws are as seeded as the draws).
    let possible = (0..n).map(|a| (a + 1..n).filter(|&b| ranked[a].1 != ranked[b].1).count()).sum::<usize>();
    let mut pairs: Vec<(usize, usize)> = Vec::with_capacity(n_pairs);
    for _ in 0..n_pairs {
        let fresh = pairs.len() < possible;
        let mut redraws = 0;
        loop {
            let pair = draw_pair(&ranked, &rank_weights, random_prob, rng);
            if !fresh || !pairs.contains(&pair) || redraws >= 1000 {
                pairs.push(pair);
                break;
            }
            redraws += 1;
        }
    }
    Some(pairs)
}

/// One (worse, better) pair of pool indices from `ranked` (sorted, at least two distinct objectives).
fn draw_pair(ranked: &[(usize, f64)], rank_weights: &[f64], random_prob: f64, rng: &mut Rng) -> (usize, usize) {
    let n = ranked.len();
    {
        let uniform = rng.unit() < random_prob;
        let draw = |rng: &mut Rng| if uniform { rng.below(n) } else { rng.weighted(rank_weights) };
        let a = draw(rng);
        let mut b = draw(rng);
        let mut tries = 0;
        while ranked[b].1 == ranked[a].1 && tries < 100 {
            b = draw(rng);
            tries += 1;
        }
        if ranked[b].1 == ranked[a].1 {
            // Deterministic fallback: the nearest rank with another objective.
            b = (0..n).find(|&i| ranked[i].1 != ranked[a].1).expect("two distinct objectives exist");
        }
        let (worse, better) = if ranked[a].1 > ranked[b].1 { (a, b) } else { (b, a) };
        (ranked[worse].0, ranked[better].0)
    }
}

/// CGES: the probability of drawing each archive entry (one per generation; `None` = that
/// generation produced no valid individual): p_g ∝ exp((−J_g − max_h(−J_h)) / T), failed entries 0.
pub fn cges_probabilities(archive: &[Option<f64>], temperature: f64) -> Vec<f64> {
    let best = archive.iter().flatten().filter(|j| j.is_finite()).fold(f64::INFINITY, |a, &b| a.min(b));
    if !best.is_finite() {
        return vec![0.0; archive.len()];
    }
    let weights: Vec<f64> = archive
        .iter()
        .map(|j| match j {
            Some(j) if j.is_finite() => ((-j + best) / temperature).exp(),
            _ => 0.0,
        })
        .collect();
    let total: f64 = weights.iter().sum();
    weights.iter().map(|w| w / total).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cges_is_a_softmax_over_negative_objectives() {
        let p = cges_probabilities(&[Some(1.0), None, Some(2.0), Some(1.5)], 1.0);
        let w = [1.0, 0.0, (-1.0f64).exp(), (-0.5f64).exp()];
        let total: f64 = w.iter().sum();
        for (got, want) in p.iter().zip(w.iter().map(|x| x / total)) {
            assert!((got - want).abs() < 1e-12, "{p:?}");
        }
        // A low temperature concentrates on the best; failed entries never get picked.
        let cold = cges_probabilities(&[Some(1.0), Some(1.1), Some(f64::INFINITY)], 0.01);
        assert!(cold[0] > 0.99 && cold[2] == 0.0, "{cold:?}");
        assert_eq!(cges_probabilities(&[None, None], 1.0), vec![0.0, 0.0]);
    }

    #[test]
    fn cges_sampling_matches_the_probabilities_under_a_fixed_seed() {
        let p = cges_probabilities(&[Some(0.6), Some(0.5), Some(0.9)], 0.2);
        let mut rng = Rng::new(42);
        let mut counts = [0usize; 3];
        let draws = 50_000;
        for _ in 0..draws {
            counts[rng.weighted(&p)] += 1;
        }
        for (c, p) in counts.iter().zip(&p) {
            assert!((*c as f64 / draws as f64 - p).abs() < 0.01, "{counts:?} vs {p:?}");
        }
        // Fixed seed, fixed picks.
        let mut a = Rng::new(3);
        let mut b = Rng::new(3);
        let picks_a: Vec<usize> = (0..10).map(|_| a.weighted(&p)).collect();
        let picks_b: Vec<usize> = (0..10).map(|_| b.weighted(&p)).collect();
        assert_eq!(picks_a, picks_b);
    }

    #[test]
    fn pairs_differ_in_objective_and_are_ordered_worse_better() {
        let pool = [(0, 1.0), (1, 1.0), (2, 2.0), (3, 0.5), (4, f64::INFINITY)];
        let mut rng = Rng::new(9);
        let pairs = select_pairs(&pool, 200, 0.7, &mut rng).unwrap();
        let j = |i: usize| pool.iter().find(|p| p.0 == i).unwrap().1;
        for &(worse, better) in &pairs {
            assert!(j(worse) > j(better), "{worse} {better}");
            assert_ne!(worse, 4, "failed individuals are never selected");
            assert_ne!(better, 4);
        }
    }

    #[test]
    fn rank_bias_favours_the_best_and_random_draws_do_not() {
        let pool: Vec<(usize, f64)> = (0..10).map(|i| (i, i as f64)).collect();
        let share_of_best = |random_prob: f64| {
            let mut rng = Rng::new(5);
            let pairs = select_pairs(&pool, 20_000, random_prob, &mut rng).unwrap();
            pairs.iter().filter(|p| p.1 == 0 || p.0 == 0).count() as f64 / pairs.len() as f64
        };
        let uniform = share_of_best(1.0);
        let ranked = share_of_best(0.0);
        // Uniform: P(best in pair) = 2/10 ≈ 0.2 (a bit more: ties are redrawn). Rank-biased: more.
        assert!((uniform - 0.2).abs() < 0.02, "{uniform}");
        assert!(ranked > uniform + 0.02, "{ranked} vs {uniform}");
    }

    #[test]
    fn no_pair_is_drawn_twice_while_another_is_left() {
        let pool: Vec<(usize, f64)> = (0..6).map(|i| (i, i as f64)).collect();
        for seed in 0..50 {
            let pairs = select_pairs(&pool, 10, 0.7, &mut Rng::new(seed)).unwrap();
            let distinct: std::collections::HashSet<_> = pairs.iter().collect();
            assert_eq!(distinct.len(), 10, "seed {seed}: {pairs:?}");
            assert_eq!(pairs, select_pairs(&pool, 10, 0.7, &mut Rng::new(seed)).unwrap(), "deterministic");
        }
        // Three individuals have three pairs: the fourth and fifth draws repeat one.
        let small = [(0, 1.0), (1, 2.0), (2, 3.0)];
        let pairs = select_pairs(&small, 5, 0.7, &mut Rng::new(1)).unwrap();
        let distinct: std::collections::HashSet<_> = pairs.iter().collect();
        assert_eq!((pairs.len(), distinct.len()), (5, 3), "{pairs:?}");
    }

    #[test]
    fn no_pairs_without_two_distinct_objectives() {
        let mut rng = Rng::new(1);
        assert!(select_pairs(&[(0, 1.0), (1, 1.0)], 3, 0.7, &mut rng).is_none());
        assert!(select_pairs(&[(0, 1.0), (1, f64::INFINITY)], 3, 0.7, &mut rng).is_none());
        assert!(select_pairs(&[(0, 1.0), (1, 2.0)], 3, 0.7, &mut rng).is_some());
    }
}
