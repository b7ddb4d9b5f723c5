use crate::{MetricMode, SceneScore};

/// Weight of minADE in the objective J.
pub const ADE_WEIGHT: f64 = 0.6;
/// Weight of minFDE in the objective J.
pub const FDE_WEIGHT: f64 = 0.4;

/// The search objective J = 0.6·minADE + 0.4·minFDE (lower is better).
pub fn objective(min_ade: f64, min_fde: f64) -> f64 {
    ADE_WEIGHT * min_ade + FDE_WEIGHT * min_fde
}

/// A split's figures: plain means over scenes, and the histogram of the ADE-argmin sample index.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    pub mode: MetricMode,
    pub scenes: usize,
    pub agents: usize,
    pub min_ade: f64,
    pub min_fde: f64,
    /// J of the means (equal to the mean of per-scene J, J being linear).
    pub objective: f64,
    /// `best_index_counts[k]`: scenes whose lowest joint ADE came from sample k.
    pub best_index_counts: Vec<u64>,
}

impl Summary {
    /// `k` is the number of samples (histogram bins); `agents` the total over the scenes.
    pub fn from_scores(scores: &[SceneScore], mode: MetricMode, k: usize, agents: usize) -> Summary {
        let n = scores.len().max(1) as f64;
        let min_ade = scores.iter().map(|s| s.min_ade).sum::<f64>() / n;
        let min_fde = scores.iter().map(|s| s.min_fde).sum::<f64>() / n;
        let mut best_index_counts = vec![0u64; k];
        for s in scores {
            best_index_counts[s.best_index as usize] += 1;
        }
        Summary {
            mode,
            scenes: scores.len(),
            agents,
            min_ade,
            min_fde,
            objective: objective(min_ade, min_fde),
            best_index_counts,
        }
    }

    /// The statistics line given to the LLM: how often each sample index gave the lowest ADE.
    pub fn best_index_text(&self) -> String {
        let items: Vec<String> = self.best_index_counts.iter().enumerate().map(|(k, c)| format!("{k}: {c}")).collect();
        format!("{{{}}}", items.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn means_are_per_scene_and_histogram_counts_winners() {
        let scores = [
            SceneScore { min_ade: 1.0, min_fde: 2.0, best_index: 0 },
            SceneScore { min_ade: 3.0, min_fde: 4.0, best_index: 2 },
            SceneScore { min_ade: 2.0, min_fde: 0.0, best_index: 2 },
        ];
        let s = Summary::from_scores(&scores, MetricMode::Joint, 3, 99);
        assert_eq!(s.min_ade, 2.0);
        assert_eq!(s.min_fde, 2.0);
        assert!((s.objective - 2.0).abs() < 1e-12);
        assert_eq!(s.best_index_counts, vec![1, 0, 2]);
        assert_eq!(s.best_index_text(), "{0: 1, 1: 0, 2: 2}");
        assert_eq!(s.agents, 99);
    }
}
