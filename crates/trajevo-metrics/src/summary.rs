use crate::{MetricMode, SceneScore};

/// Weight of minADE in the objective J.
pub const ADE_WEIGHT: f64 = 0.6;
/// Weight of minFDE in the objective J.
pub const FDE_WEIGHT: f64 = 0.4;

/// The search objective J = 0.6·minADE + 0.4·minFDE (lower is better).
pub fn objective(min_ade: f64, min_fde: f64) -> f64 {
    ADE_WEIGHT * min_ade + FDE_WEIGHT * min_fde
}

/// A split's figures: means over scenes (over agents in the pooled `per-agent` mode), the histogram
/// of the best sample index, and figures reported beside the objective. The fields after
/// `best_index_counts` came with evaluator protocol 6: absent in older records.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    pub mode: MetricMode,
    pub scenes: usize,
    pub agents: usize,
    pub min_ade: f64,
    pub min_fde: f64,
    /// J: 0.6·minADE + 0.4·minFDE of the means (equal to the mean of per-scene J, J being linear),
    /// except in `mse` mode, where it is `min_mse`.
    pub objective: f64,
    /// `best_index_counts[k]`: scenes whose best sample was k ([`SceneScore::best_index`]: the
    /// lowest joint ADE; the lowest MSE in `mse` mode).
    pub best_index_counts: Vec<u64>,
    /// Mean over scenes of min_k ADE_k and min_k FDE_k (each minimised on its own): JADE/JFDE.
    #[serde(default)]
    pub jade: Option<f64>,
    #[serde(default)]
    pub jfde: Option<f64>,
    /// Mean over scenes of min_k MSE_k.
    #[serde(default)]
    pub min_mse: Option<f64>,
    /// Colliding (sample, agent pair) combinations over all of them, pooled over the split's scenes
    /// (`None` when no scene has two agents).
    #[serde(default)]
    pub collision_rate: Option<f64>,
    /// Colliding agent pairs at the sample the mode reports its figures at, over all pairs of the
    /// split (`None` in the per-agent modes, which select no one sample).
    #[serde(default)]
    pub collision_rate_selected: Option<f64>,
    /// The tie-aware best-index histograms, of minADE and of minFDE winners (absent in records
    /// written before them: `best_index_counts` stays, with its old meaning, for those).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub winners: Option<Winners>,
}

/// Which sample won each scene, ties left out: `ade[k]` scenes whose one sample of lowest joint ADE
/// was k ([`SceneScore::ade_winner`]); `ade_ties` scenes where several samples shared the lowest
/// ADE (counted for no index); the same for FDE.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Winners {
    pub ade: Vec<u64>,
    pub ade_ties: u64,
    pub fde: Vec<u64>,
    pub fde_ties: u64,
}

impl Winners {
    fn count(scores: &[SceneScore], k: usize) -> Winners {
        let mut w = Winners { ade: vec![0; k], ade_ties: 0, fde: vec![0; k], fde_ties: 0 };
        for s in scores {
            match s.ade_winner {
                Some(i) => w.ade[i as usize] += 1,
                None => w.ade_ties += 1,
            }
            match s.fde_winner {
                Some(i) => w.fde[i as usize] += 1,
                None => w.fde_ties += 1,
            }
        }
        w
    }
}

impl Summary {
    /// `k` is the number of samples (histogram bins); `agents` the total over the scenes.
    pub fn from_scores(scores: &[SceneScore], mode: MetricMode, k: usize, agents: usize) -> Summary {
        let n = scores.len().max(1) as f64;
        let scene_mean = |f: fn(&SceneScore) -> f64| scores.iter().map(f).sum::<f64>() / n;
        let (min_ade, min_fde) = if mode == MetricMode::PerAgent {
            // Pooled: a scene's figure is the mean over its agents, so weighing it by its agents
            // gives the mean over every agent of the split.
            let weight = scores.iter().map(|s| s.agents as f64).sum::<f64>().max(1.0);
            let pooled =
                |f: fn(&SceneScore) -> f64| scores.iter().map(|s| f(s) * s.agents as f64).sum::<f64>() / weight;
            (pooled(|s| s.min_ade), pooled(|s| s.min_fde))
        } else {
            (scene_mean(|s| s.min_ade), scene_mean(|s| s.min_fde))
        };
        let min_mse = scene_mean(|s| s.min_mse);
        let mut best_index_counts = vec![0u64; k];
        for s in scores {
            best_index_counts[s.best_index as usize] += 1;
        }
        let pairs: u64 = scores.iter().map(|s| s.pairs as u64).sum();
        let rate = |count: u64, of: u64| (of > 0).then(|| count as f64 / of as f64);
        let collision_rate = rate(scores.iter().map(|s| s.collisions as u64).sum(), pairs * k as u64);
        let selected: Option<u64> = scores.iter().map(|s| s.selected_collisions.map(u64::from)).sum();
        Summary {
            mode,
            scenes: scores.len(),
            agents,
            min_ade,
            min_fde,
            objective: if mode == MetricMode::Mse { min_mse } else { objective(min_ade, min_fde) },
            best_index_counts,
            jade: Some(scene_mean(|s| s.jade)),
            jfde: Some(scene_mean(|s| s.jfde)),
            min_mse: Some(min_mse),
            collision_rate,
            collision_rate_selected: selected.and_then(|c| rate(c, pairs)),
            winners: Some(Winners::count(scores, k)),
        }
    }

    /// The statistics line given to the LLM: how often each sample index gave the lowest ADE.
    pub fn best_index_text(&self) -> String {
        histogram_text(&self.best_index_counts)
    }
}

/// `{0: 3, 1: 0, ...}`: a histogram over the sample indices.
pub fn histogram_text(counts: &[u64]) -> String {
    let items: Vec<String> = counts.iter().enumerate().map(|(k, c)| format!("{k}: {c}")).collect();
    format!("{{{}}}", items.join(", "))
}

#[cfg(test)]
mod tests {
    use ndarray::{Array3, Array4};

    use super::*;
    use crate::{FUT_LEN, score_batch};

    fn scene(min_ade: f64, min_fde: f64, best_index: u32) -> SceneScore {
        SceneScore {
            min_ade,
            min_fde,
            best_index,
            ade_winner: Some(best_index),
            fde_winner: None,
            agents: 2,
            jade: min_ade,
            jfde: min_fde,
            min_mse: 0.0,
            pairs: 1,
            collisions: 0,
            selected_collisions: Some(0),
        }
    }

    #[test]
    fn means_are_per_scene_and_histogram_counts_winners() {
        let scores = [scene(1.0, 2.0, 0), scene(3.0, 4.0, 2), scene(2.0, 0.0, 2)];
        let s = Summary::from_scores(&scores, MetricMode::Joint, 3, 99);
        assert_eq!(s.min_ade, 2.0);
        assert_eq!(s.min_fde, 2.0);
        assert!((s.objective - 2.0).abs() < 1e-12);
        assert_eq!(s.best_index_counts, vec![1, 0, 2]);
        assert_eq!(s.best_index_text(), "{0: 1, 1: 0, 2: 2}");
        assert_eq!(s.agents, 99);
        // The helper's scenes have an ADE winner and tie for FDE.
        assert_eq!(s.winners, Some(Winners { ade: vec![1, 0, 2], ade_ties: 0, fde: vec![0, 0, 0], fde_ties: 3 }));
    }

    /// Two scenes, K = 2, errors along y only (constant over the steps unless said), agent i of a
    /// scene standing at (i, 0):
    ///
    /// - scene A, 1 agent: sample 0 off by 4, sample 1 by 6 → the agent's best ADE 4, FDE 4;
    /// - scene B, 3 agents (its means of the per-agent minima: ADE 6/3 = 2, FDE 7.5/3 = 2.5):
    ///   - agent 0: sample 0 off by 1 except 7 at the last step (ADE 18/12 = 1.5, FDE 7), sample 1
    ///     by 3 → best ADE 1.5 (sample 0), best FDE 3 (sample 1);
    ///   - agent 1: samples 2 and 1 → best 1 / 1;
    ///   - agent 2: samples 3.5 and 5 → best 3.5 / 3.5.
    ///
    /// Scene-weighted: ADE (4 + 2)/2 = 3, FDE (4 + 2.5)/2 = 3.25.
    /// Pooled over the 4 agents: ADE (4 + 1.5 + 1 + 3.5)/4 = 2.5, FDE (4 + 3 + 1 + 3.5)/4 = 2.875.
    fn two_scenes() -> (Vec<f32>, Vec<f32>) {
        let gt = |n: usize| Array3::from_shape_fn((n, FUT_LEN, 2), |(i, _, c)| if c == 0 { i as f32 } else { 0.0 });
        let off = |gt: &Array3<f32>, e: &dyn Fn(usize, usize, usize) -> f32| {
            Array4::from_shape_fn((2, gt.shape()[0], FUT_LEN, 2), |(k, i, t, c)| {
                gt[[i, t, c]] + if c == 1 { e(k, i, t) } else { 0.0 }
            })
        };
        let (gt_a, gt_b) = (gt(1), gt(3));
        let pred_a = off(&gt_a, &|k, _, _| [4.0, 6.0][k]);
        let pred_b = off(&gt_b, &|k, i, t| match (k, i) {
            (0, 0) if t == FUT_LEN - 1 => 7.0,
            (0, 0) => 1.0,
            (1, 0) => 3.0,
            (0, 1) => 2.0,
            (1, 1) => 1.0,
            (0, _) => 3.5,
            _ => 5.0,
        });
        let pred = pred_a.iter().chain(pred_b.iter()).copied().collect();
        let gt = gt_a.iter().chain(gt_b.iter()).copied().collect();
        (pred, gt)
    }

    #[test]
    fn per_agent_pooled_and_scene_weighted_hand_computed() {
        let (pred, gt) = two_scenes();
        let summary = |mode| Summary::from_scores(&score_batch(&pred, &gt, &[1, 3], 2, mode).unwrap(), mode, 2, 4);
        let scene = summary(MetricMode::PerAgentScene);
        assert_eq!((scene.min_ade, scene.min_fde), (3.0, 3.25));
        let pooled = summary(MetricMode::PerAgent);
        assert_eq!((pooled.min_ade, pooled.min_fde), (2.5, 2.875));
        assert!((pooled.objective - (0.6 * 2.5 + 0.4 * 2.875)).abs() < 1e-12, "{pooled:?}");
        // No one sample is selected; the all-sample collision rate is still defined (no pair is close).
        assert_eq!((pooled.collision_rate_selected, pooled.collision_rate), (None, Some(0.0)));
    }

    #[test]
    fn mse_mode_j_is_the_mean_of_the_per_scene_minimum_mse() {
        // Scene A: MSE_k = e²/2 (one coordinate of two is off): 8 and 18 → 8, at sample 0.
        // Scene B: sample 0: (11·1 + 49)/12 = 5 for agent 0, 4 and 12.25 → (5 + 4 + 12.25)/6 = 3.541666…;
        //          sample 1: (9 + 1 + 25)/6 = 35/6 → min at sample 0.
        let (pred, gt) = two_scenes();
        let scores = score_batch(&pred, &gt, &[1, 3], 2, MetricMode::Mse).unwrap();
        let s = Summary::from_scores(&scores, MetricMode::Mse, 2, 4);
        let want = (8.0 + 21.25 / 6.0) / 2.0;
        assert!((s.objective - want).abs() < 1e-12 && s.min_mse == Some(s.objective), "{s:?}");
        assert_eq!(s.best_index_counts, vec![2, 0]);
        // Both figures at sample 0: scene A 4/4; scene B ADE (1.5 + 2 + 3.5)/3, FDE (7 + 2 + 3.5)/3.
        assert!((s.min_ade - (4.0 + 7.0 / 3.0) / 2.0).abs() < 1e-12, "{s:?}");
        assert!((s.min_fde - (4.0 + 12.5 / 3.0) / 2.0).abs() < 1e-12, "{s:?}");
    }

    #[test]
    fn collision_rates_pool_pairs_and_samples() {
        let mut a = scene(1.0, 1.0, 0);
        (a.pairs, a.collisions, a.selected_collisions) = (3, 4, Some(1));
        let mut b = scene(1.0, 1.0, 0);
        (b.pairs, b.collisions, b.selected_collisions) = (1, 0, Some(0));
        let s = Summary::from_scores(&[a, b], MetricMode::Joint, 2, 5);
        // 4 colliding of (3 + 1) pairs × 2 samples; 1 of 4 pairs at the selected samples.
        assert_eq!((s.collision_rate, s.collision_rate_selected), (Some(0.5), Some(0.25)));
        let lonely = SceneScore { agents: 1, pairs: 0, ..scene(1.0, 1.0, 0) };
        let s = Summary::from_scores(&[lonely], MetricMode::Joint, 2, 1);
        assert_eq!((s.collision_rate, s.collision_rate_selected), (None, None));
    }

    #[test]
    fn records_without_the_new_figures_still_load() {
        let old = r#"{"mode":"joint","scenes":1,"agents":2,"min_ade":1.0,"min_fde":2.0,"objective":1.4,
            "best_index_counts":[1,0]}"#;
        let s: Summary = serde_json::from_str(old).unwrap();
        assert_eq!((s.jade, s.min_mse, s.collision_rate, s.winners), (None, None, None, None));
    }
}
