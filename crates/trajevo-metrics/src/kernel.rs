use ndarray::{ArrayView3, ArrayView4};

use crate::{MetricMode, objective};

/// Predicted steps per agent (re-exported: the crate's own name for it).
pub use trajevo_types::FUT_LEN;
use trajevo_types::{COORDS, FUT_FLOATS as TRACK};

/// One scene's figures under a [`MetricMode`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneScore {
    pub min_ade: f64,
    pub min_fde: f64,
    /// The sample with the lowest joint ADE (ties go to the lowest index), whatever the mode.
    pub best_index: u32,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    #[error("prediction has shape {found:?}, expected {expected:?}")]
    Shape { expected: Vec<usize>, found: Vec<usize> },
    #[error("prediction is not finite at scene {scene}, sample {sample}, agent {agent}, step {step}: {value}")]
    NonFinite { scene: usize, sample: usize, agent: usize, step: usize, value: f32 },
    #[error("no samples (K = 0)")]
    NoSamples,
}

/// Scores one scene: `pred` `[K, N, 12, 2]` against `gt` `[N, 12, 2]`.
pub fn score_scene(pred: ArrayView4<f32>, gt: ArrayView3<f32>, mode: MetricMode) -> Result<SceneScore, MetricsError> {
    let (k, n) = (pred.shape()[0], gt.shape()[0]);
    if gt.shape() != [n, FUT_LEN, COORDS] {
        return Err(MetricsError::Shape { expected: vec![n, FUT_LEN, COORDS], found: gt.shape().to_vec() });
    }
    if pred.shape() != [k, n, FUT_LEN, COORDS] {
        return Err(MetricsError::Shape { expected: vec![k, n, FUT_LEN, COORDS], found: pred.shape().to_vec() });
    }
    let pred = pred.as_standard_layout();
    let gt = gt.as_standard_layout();
    let (pred, gt) = (pred.as_slice().expect("standard layout"), gt.as_slice().expect("standard layout"));
    SceneKernel::new(k).score(pred, gt, n, mode).map_err(|e| e.at_scene(0))
}

/// Scores a batch in the flat layout: scene `s` has `agents[s]` agents; its prediction is the next
/// `k * agents[s] * 24` floats of `pred` and its truth the next `agents[s] * 24` floats of `gt`.
pub fn score_batch(
    pred: &[f32],
    gt: &[f32],
    agents: &[u32],
    k: usize,
    mode: MetricMode,
) -> Result<Vec<SceneScore>, MetricsError> {
    let total: usize = agents.iter().map(|&a| a as usize).sum();
    if gt.len() != total * TRACK {
        return Err(MetricsError::Shape { expected: vec![total, FUT_LEN, COORDS], found: vec![gt.len()] });
    }
    if pred.len() != k * total * TRACK {
        return Err(MetricsError::Shape { expected: vec![k, total, FUT_LEN, COORDS], found: vec![pred.len()] });
    }
    let mut kernel = SceneKernel::new(k);
    let (mut p, mut g) = (0, 0);
    let mut out = Vec::with_capacity(agents.len());
    for (scene, &n) in agents.iter().enumerate() {
        let n = n as usize;
        let score =
            kernel.score(&pred[p..p + k * n * TRACK], &gt[g..g + n * TRACK], n, mode).map_err(|e| e.at_scene(scene))?;
        out.push(score);
        p += k * n * TRACK;
        g += n * TRACK;
    }
    Ok(out)
}

impl MetricsError {
    fn at_scene(self, s: usize) -> MetricsError {
        match self {
            MetricsError::NonFinite { sample, agent, step, value, .. } => {
                MetricsError::NonFinite { scene: s, sample, agent, step, value }
            }
            other => other,
        }
    }
}

/// Scratch space reused across the scenes of a batch.
struct SceneKernel {
    k: usize,
    /// `[K, N]`: ADE and FDE of each sample for each agent.
    ade: Vec<f64>,
    fde: Vec<f64>,
}

impl SceneKernel {
    fn new(k: usize) -> SceneKernel {
        SceneKernel { k, ade: Vec::new(), fde: Vec::new() }
    }

    fn score(&mut self, pred: &[f32], gt: &[f32], n: usize, mode: MetricMode) -> Result<SceneScore, MetricsError> {
        let k = self.k;
        if k == 0 {
            return Err(MetricsError::NoSamples);
        }
        self.ade.clear();
        self.fde.clear();
        for (sample, p) in pred.chunks_exact(n * TRACK).enumerate() {
            for (agent, (pa, ga)) in p.chunks_exact(TRACK).zip(gt.chunks_exact(TRACK)).enumerate() {
                let mut sum = 0.0f64;
                let mut last = 0.0f64;
                for (pt, gt) in pa.chunks_exact(COORDS).zip(ga.chunks_exact(COORDS)) {
                    let dx = pt[0] as f64 - gt[0] as f64;
                    let dy = pt[1] as f64 - gt[1] as f64;
                    last = (dx * dx + dy * dy).sqrt();
                    sum += last;
                }
                if !sum.is_finite() {
                    let step =
                        pa.chunks_exact(COORDS).position(|pt| !(pt[0].is_finite() && pt[1].is_finite())).unwrap_or(0);
                    let value = if pa[COORDS * step].is_finite() { pa[COORDS * step + 1] } else { pa[COORDS * step] };
                    return Err(MetricsError::NonFinite { scene: 0, sample, agent, step, value });
                }
                self.ade.push(sum / FUT_LEN as f64);
                self.fde.push(last);
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / n as f64;
        let ade_k: Vec<f64> = self.ade.chunks_exact(n).map(mean).collect();
        let fde_k: Vec<f64> = self.fde.chunks_exact(n).map(mean).collect();
        let best_index = argmin(&ade_k);
        let (min_ade, min_fde) = match mode {
            MetricMode::Joint => (ade_k[best_index], fde_k[argmin(&fde_k)]),
            MetricMode::Single => {
                let j: Vec<f64> = ade_k.iter().zip(&fde_k).map(|(&a, &f)| objective(a, f)).collect();
                let star = argmin(&j);
                (ade_k[star], fde_k[star])
            }
            MetricMode::PerAgent => {
                let best_per_agent = |v: &[f64]| {
                    (0..n).map(|i| (0..k).map(|s| v[s * n + i]).fold(f64::INFINITY, f64::min)).sum::<f64>() / n as f64
                };
                (best_per_agent(&self.ade), best_per_agent(&self.fde))
            }
        };
        Ok(SceneScore { min_ade, min_fde, best_index: best_index as u32 })
    }
}

/// Index of the smallest value; ties go to the lowest index.
fn argmin(v: &[f64]) -> usize {
    let mut best = 0;
    for (i, &x) in v.iter().enumerate() {
        if x < v[best] {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use ndarray::{Array3, Array4};

    use super::*;

    /// A truth where agent i stands still at (i, 0).
    fn still_gt(n: usize) -> Array3<f32> {
        Array3::from_shape_fn((n, FUT_LEN, COORDS), |(i, _, c)| if c == 0 { i as f32 } else { 0.0 })
    }

    /// Prediction = truth shifted by `offset(k, i, t)` along y.
    fn shifted(k: usize, gt: &Array3<f32>, offset: impl Fn(usize, usize, usize) -> f32) -> Array4<f32> {
        let n = gt.shape()[0];
        Array4::from_shape_fn((k, n, FUT_LEN, COORDS), |(s, i, t, c)| {
            gt[[i, t, c]] + if c == 1 { offset(s, i, t) } else { 0.0 }
        })
    }

    fn score(pred: &Array4<f32>, gt: &Array3<f32>, mode: MetricMode) -> SceneScore {
        score_scene(pred.view(), gt.view(), mode).unwrap()
    }

    #[test]
    fn one_agent_hand_computed() {
        // Error grows linearly: d_t = t+1 for sample 0, so ADE = mean(1..12) = 6.5, FDE = 12.
        // Sample 1 is a constant 5: ADE = 5, FDE = 5.
        let gt = still_gt(1);
        let pred = shifted(2, &gt, |s, _, t| if s == 0 { (t + 1) as f32 } else { 5.0 });
        let joint = score(&pred, &gt, MetricMode::Joint);
        assert_eq!((joint.min_ade, joint.min_fde, joint.best_index), (5.0, 5.0, 1));
    }

    #[test]
    fn joint_minimises_ade_and_fde_separately_single_does_not() {
        // Sample 0: ADE 1, FDE 4 (d = 1 except t=11 where d = 4 → ADE = (11 + 4)/12 = 1.25).
        // Sample 1: constant 2 → ADE 2, FDE 2.
        let gt = still_gt(1);
        let pred = shifted(2, &gt, |s, _, t| match (s, t) {
            (0, 11) => 4.0,
            (0, _) => 1.0,
            _ => 2.0,
        });
        let joint = score(&pred, &gt, MetricMode::Joint);
        assert_eq!((joint.min_ade, joint.min_fde, joint.best_index), (1.25, 2.0, 0));
        // J_0 = 0.6·1.25 + 0.4·4 = 2.35; J_1 = 2.0 → k* = 1.
        let single = score(&pred, &gt, MetricMode::Single);
        assert_eq!((single.min_ade, single.min_fde, single.best_index), (2.0, 2.0, 0));
    }

    #[test]
    fn per_agent_picks_the_best_sample_for_each_agent() {
        // Two agents, two samples: sample 0 is perfect for agent 0 and off by 4 for agent 1; sample 1
        // the other way round. Joint: every sample has ADE 2. Per-agent: 0.
        let gt = still_gt(2);
        let pred = shifted(2, &gt, |s, i, _| if s == i { 0.0 } else { 4.0 });
        let joint = score(&pred, &gt, MetricMode::Joint);
        assert_eq!((joint.min_ade, joint.min_fde, joint.best_index), (2.0, 2.0, 0));
        let per_agent = score(&pred, &gt, MetricMode::PerAgent);
        assert_eq!((per_agent.min_ade, per_agent.min_fde), (0.0, 0.0));
    }

    #[test]
    fn ties_go_to_the_lowest_index() {
        let gt = still_gt(3);
        let pred = shifted(20, &gt, |s, _, _| if s == 7 || s == 12 { 1.0 } else { 3.0 });
        assert_eq!(score(&pred, &gt, MetricMode::Joint).best_index, 7);
    }

    #[test]
    fn twenty_identical_samples_score_like_one() {
        let gt = still_gt(4);
        let one = shifted(1, &gt, |_, i, t| (i + t) as f32 * 0.1);
        let twenty = shifted(20, &gt, |_, i, t| (i + t) as f32 * 0.1);
        for mode in MetricMode::ALL {
            let (a, b) = (score(&one, &gt, mode), score(&twenty, &gt, mode));
            assert!((a.min_ade - b.min_ade).abs() < 1e-12 && (a.min_fde - b.min_fde).abs() < 1e-12, "{mode}");
            assert_eq!(b.best_index, 0);
        }
    }

    #[test]
    fn euclidean_distance_uses_both_coordinates() {
        // Offset (3, 4) at every step → d = 5.
        let gt = still_gt(1);
        let pred = Array4::from_shape_fn((1, 1, FUT_LEN, COORDS), |(_, i, t, c)| gt[[i, t, c]] + [3.0, 4.0][c]);
        let s = score(&pred, &gt, MetricMode::Joint);
        assert_eq!((s.min_ade, s.min_fde), (5.0, 5.0));
    }

    #[test]
    fn hundreds_of_agents() {
        // 300 agents; sample s is off by s+1 for every agent except agent 0, which sample 19 gets exactly.
        let n = 300;
        let gt = still_gt(n);
        let pred = shifted(20, &gt, |s, i, _| if s == 19 && i == 0 { 0.0 } else { (s + 1) as f32 });
        let joint = score(&pred, &gt, MetricMode::Joint);
        assert_eq!(joint.best_index, 0);
        assert!((joint.min_ade - 1.0).abs() < 1e-12);
        let per_agent = score(&pred, &gt, MetricMode::PerAgent);
        assert!((per_agent.min_ade - (n - 1) as f64 / n as f64).abs() < 1e-12);
    }

    #[test]
    fn batch_equals_scene_by_scene() {
        let (gt_a, gt_b) = (still_gt(2), still_gt(5));
        let pred_a = shifted(20, &gt_a, |s, i, t| ((s * 7 + i * 3 + t) % 5) as f32);
        let pred_b = shifted(20, &gt_b, |s, i, t| ((s * 3 + i + t * 2) % 7) as f32 * 0.5);
        let pred: Vec<f32> = pred_a.iter().chain(pred_b.iter()).copied().collect();
        let gt: Vec<f32> = gt_a.iter().chain(gt_b.iter()).copied().collect();
        for mode in MetricMode::ALL {
            let batch = score_batch(&pred, &gt, &[2, 5], 20, mode).unwrap();
            assert_eq!(batch, vec![score(&pred_a, &gt_a, mode), score(&pred_b, &gt_b, mode)]);
        }
    }

    #[test]
    fn non_finite_values_are_located() {
        let gt = still_gt(2);
        let clean = shifted(20, &gt, |_, _, _| 1.0);
        let mut bad = clean.clone();
        bad[[3, 1, 5, 1]] = f32::NAN;
        let pred: Vec<f32> = clean.iter().chain(bad.iter()).copied().collect();
        let gt2: Vec<f32> = gt.iter().chain(gt.iter()).copied().collect();
        let err = score_batch(&pred, &gt2, &[2, 2], 20, MetricMode::Joint).unwrap_err();
        assert!(matches!(err, MetricsError::NonFinite { scene: 1, sample: 3, agent: 1, step: 5, .. }), "{err:?}");
        bad[[3, 1, 5, 1]] = f32::INFINITY;
        assert!(matches!(score_scene(bad.view(), gt.view(), MetricMode::Joint), Err(MetricsError::NonFinite { .. })));
    }

    #[test]
    fn shape_mismatches_are_errors() {
        let gt = still_gt(2);
        let pred = Array4::<f32>::zeros((20, 3, FUT_LEN, COORDS));
        assert!(matches!(score_scene(pred.view(), gt.view(), MetricMode::Joint), Err(MetricsError::Shape { .. })));
        assert!(matches!(
            score_batch(&[0.0; 10], &[0.0; 48], &[2], 20, MetricMode::Joint),
            Err(MetricsError::Shape { .. })
        ));
    }

    #[test]
    fn non_contiguous_views_are_accepted() {
        let gt = still_gt(2);
        let pred = shifted(20, &gt, |s, _, _| s as f32);
        let reversed = pred.slice(ndarray::s![..;-1, .., .., ..]);
        assert_eq!(score_scene(reversed, gt.view(), MetricMode::Joint).unwrap().best_index, 19);
    }
}
