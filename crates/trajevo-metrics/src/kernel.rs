use ndarray::{ArrayView3, ArrayView4};

use crate::{MetricMode, objective};

use trajevo_types::COORDS;
/// Predicted steps per agent (re-exported: the crate's own name for it).
pub use trajevo_types::FUT_LEN;

/// Two predicted agents closer than this (in the data's units: metres on ETH-UCY) at some step of
/// one sample collide in that sample (`docs/protocol.md`, Collisions).
pub const COLLISION_DISTANCE: f64 = 0.1;

/// Two samples whose joint ADE (or FDE) differ by no more than this (metres) tie: the same sample
/// computed along two float paths must not make a winner.
pub const TIE_TOLERANCE: f64 = 1e-9;

/// One scene's figures under a [`MetricMode`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneScore {
    pub min_ade: f64,
    pub min_fde: f64,
    /// The sample the best-index histogram counts (ties go to the lowest index): the lowest joint
    /// ADE, except in `mse` mode, where it is the lowest MSE (that mode's k*).
    pub best_index: u32,
    /// The one sample of lowest joint ADE and the one of lowest joint FDE; `None` when several
    /// samples share the lowest value (within [`TIE_TOLERANCE`]): a static scene, or a heuristic whose
    /// samples are identical, has no winner, and the tie-aware histograms count it for no index.
    pub ade_winner: Option<u32>,
    pub fde_winner: Option<u32>,
    /// Agents of the scene: its weight in the pooled `per-agent` mode.
    pub agents: u32,
    /// min_k ADE_k and min_k FDE_k, each minimised on its own, whatever the mode: the scene's
    /// JADE/JFDE (equal to `min_ade`/`min_fde` in `joint` mode).
    pub jade: f64,
    pub jfde: f64,
    /// min_k MSE_k, MSE_k the mean of (P − G)² over agents, steps and both coordinates.
    pub min_mse: f64,
    /// Agent pairs of the scene, N(N − 1)/2.
    pub pairs: u32,
    /// (sample, pair) combinations, over all K samples, whose two predicted agents come closer than
    /// [`COLLISION_DISTANCE`] at some step.
    pub collisions: u32,
    /// Colliding pairs in the one sample the mode reports its figures at (the ADE winner in `joint`,
    /// k* in `single` and `mse`); `None` in the per-agent modes, which mix samples.
    pub selected_collisions: Option<u32>,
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

/// Scores one scene: `pred` `[K, N, T, 2]` against `gt` `[N, T, 2]` (T predicted steps: 12 on
/// the benchmark, a custom dataset's own `pred_len`).
pub fn score_scene(pred: ArrayView4<f32>, gt: ArrayView3<f32>, mode: MetricMode) -> Result<SceneScore, MetricsError> {
    let (k, n, t) = (pred.shape()[0], gt.shape()[0], gt.shape()[1]);
    if t == 0 || gt.shape() != [n, t, COORDS] {
        return Err(MetricsError::Shape { expected: vec![n, t.max(1), COORDS], found: gt.shape().to_vec() });
    }
    if pred.shape() != [k, n, t, COORDS] {
        return Err(MetricsError::Shape { expected: vec![k, n, t, COORDS], found: pred.shape().to_vec() });
    }
    let pred = pred.as_standard_layout();
    let gt = gt.as_standard_layout();
    let (pred, gt) = (pred.as_slice().expect("standard layout"), gt.as_slice().expect("standard layout"));
    SceneKernel::new(k, t).score(pred, gt, n, mode).map_err(|e| e.at_scene(0))
}

/// Scores a batch in the flat layout: scene `s` has `agents[s]` agents; its prediction is the next
/// `k * agents[s] * 24` floats of `pred` and its truth the next `agents[s] * 24` floats of `gt`.
/// (The benchmark's 12 predicted steps; [`score_batch_len`] takes any.)
pub fn score_batch(
    pred: &[f32],
    gt: &[f32],
    agents: &[u32],
    k: usize,
    mode: MetricMode,
) -> Result<Vec<SceneScore>, MetricsError> {
    score_batch_len(pred, gt, agents, k, FUT_LEN, mode)
}

/// [`score_batch`] for futures of `fut_len` steps (`agents[s] * fut_len * 2` floats of truth).
pub fn score_batch_len(
    pred: &[f32],
    gt: &[f32],
    agents: &[u32],
    k: usize,
    fut_len: usize,
    mode: MetricMode,
) -> Result<Vec<SceneScore>, MetricsError> {
    let track = fut_len * COORDS;
    let total: usize = agents.iter().map(|&a| a as usize).sum();
    if fut_len == 0 || gt.len() != total * track {
        return Err(MetricsError::Shape { expected: vec![total, fut_len, COORDS], found: vec![gt.len()] });
    }
    if pred.len() != k * total * track {
        return Err(MetricsError::Shape { expected: vec![k, total, fut_len, COORDS], found: vec![pred.len()] });
    }
    let mut kernel = SceneKernel::new(k, fut_len);
    let (mut p, mut g) = (0, 0);
    let mut out = Vec::with_capacity(agents.len());
    for (scene, &n) in agents.iter().enumerate() {
        let n = n as usize;
        let score =
            kernel.score(&pred[p..p + k * n * track], &gt[g..g + n * track], n, mode).map_err(|e| e.at_scene(scene))?;
        out.push(score);
        p += k * n * track;
        g += n * track;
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

/// `star` (the argmin of `values`) when no other sample comes within [`TIE_TOLERANCE`] of it.
fn sole_winner(values: &[f64], star: usize) -> Option<u32> {
    let best = values[star];
    let tied = values.iter().enumerate().any(|(i, &v)| i != star && v - best <= TIE_TOLERANCE);
    (!tied).then_some(star as u32)
}

/// Scratch space reused across the scenes of a batch.
struct SceneKernel {
    k: usize,
    /// Predicted steps per agent.
    fut_len: usize,
    /// `[K, N]`: ADE and FDE of each sample for each agent.
    ade: Vec<f64>,
    fde: Vec<f64>,
    /// `[K]`: MSE of each sample.
    mse: Vec<f64>,
    /// `[N]`: each agent's bounding box over all steps, structure of arrays.
    x0: Vec<f32>,
    x1: Vec<f32>,
    y0: Vec<f32>,
    y1: Vec<f32>,
    /// `[N]`: the agents in order of their boxes' left edge.
    order: Vec<u32>,
    /// `[K]`: colliding pairs per sample.
    collisions: Vec<u32>,
}

impl SceneKernel {
    fn new(k: usize, fut_len: usize) -> SceneKernel {
        SceneKernel {
            k,
            fut_len,
            ade: Vec::new(),
            fde: Vec::new(),
            mse: Vec::new(),
            x0: Vec::new(),
            x1: Vec::new(),
            y0: Vec::new(),
            y1: Vec::new(),
            order: Vec::new(),
            collisions: Vec::new(),
        }
    }

    fn score(&mut self, pred: &[f32], gt: &[f32], n: usize, mode: MetricMode) -> Result<SceneScore, MetricsError> {
        let (k, track) = (self.k, self.fut_len * COORDS);
        if k == 0 {
            return Err(MetricsError::NoSamples);
        }
        self.ade.clear();
        self.fde.clear();
        self.mse.clear();
        for (sample, p) in pred.chunks_exact(n * track).enumerate() {
            let mut squares = 0.0f64;
            for (agent, (pa, ga)) in p.chunks_exact(track).zip(gt.chunks_exact(track)).enumerate() {
                let mut sum = 0.0f64;
                let mut last = 0.0f64;
                for (pt, gt) in pa.chunks_exact(COORDS).zip(ga.chunks_exact(COORDS)) {
                    let dx = pt[0] as f64 - gt[0] as f64;
                    let dy = pt[1] as f64 - gt[1] as f64;
                    let square = dx * dx + dy * dy;
                    squares += square;
                    last = square.sqrt();
                    sum += last;
                }
                if !sum.is_finite() {
                    let step =
                        pa.chunks_exact(COORDS).position(|pt| !(pt[0].is_finite() && pt[1].is_finite())).unwrap_or(0);
                    let value = if pa[COORDS * step].is_finite() { pa[COORDS * step + 1] } else { pa[COORDS * step] };
                    return Err(MetricsError::NonFinite { scene: 0, sample, agent, step, value });
                }
                self.ade.push(sum / self.fut_len as f64);
                self.fde.push(last);
            }
            self.mse.push(squares / (n * track) as f64);
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / n as f64;
        let ade_k: Vec<f64> = self.ade.chunks_exact(n).map(mean).collect();
        let fde_k: Vec<f64> = self.fde.chunks_exact(n).map(mean).collect();
        let (ade_star, fde_star, mse_star) = (argmin(&ade_k), argmin(&fde_k), argmin(&self.mse));
        let (min_ade, min_fde, selected) = match mode {
            MetricMode::Joint => (ade_k[ade_star], fde_k[fde_star], Some(ade_star)),
            MetricMode::Single => {
                let j: Vec<f64> = ade_k.iter().zip(&fde_k).map(|(&a, &f)| objective(a, f)).collect();
                let star = argmin(&j);
                (ade_k[star], fde_k[star], Some(star))
            }
            MetricMode::Mse => (ade_k[mse_star], fde_k[mse_star], Some(mse_star)),
            // The scene's mean of the per-agent minima; the two modes differ in how the split
            // weighs scenes (`Summary::from_scores`).
            MetricMode::PerAgent | MetricMode::PerAgentScene => {
                let best_per_agent = |v: &[f64]| {
                    (0..n).map(|i| (0..k).map(|s| v[s * n + i]).fold(f64::INFINITY, f64::min)).sum::<f64>() / n as f64
                };
                (best_per_agent(&self.ade), best_per_agent(&self.fde), None)
            }
        };
        let best_index = if mode == MetricMode::Mse { mse_star } else { ade_star };
        self.count_collisions(pred, n);
        Ok(SceneScore {
            min_ade,
            min_fde,
            best_index: best_index as u32,
            ade_winner: sole_winner(&ade_k, ade_star),
            fde_winner: sole_winner(&fde_k, fde_star),
            agents: n as u32,
            jade: ade_k[ade_star],
            jfde: fde_k[fde_star],
            min_mse: self.mse[mse_star],
            pairs: (n * n.saturating_sub(1) / 2) as u32,
            collisions: self.collisions.iter().sum(),
            selected_collisions: selected.map(|s| self.collisions[s]),
        })
    }

    /// Fills `collisions[k]`: the pairs of sample k whose predicted agents come closer than
    /// [`COLLISION_DISTANCE`] at some step. Most pairs of a scene never come near each other (on UNIV
    /// test, 93% of a CVM-S-like prediction's pairs have bounding boxes farther apart than the
    /// distance), so each agent's bounding box over its 12 steps is computed first and the pairs are
    /// swept in order of the boxes' left edges: agent i meets only the agents whose left edge is within
    /// its grown right edge, and the step-by-step test runs only for pairs whose boxes, grown by the
    /// distance, overlap (a pair whose boxes are apart is apart at every step).
    fn count_collisions(&mut self, pred: &[f32], n: usize) {
        let limit = COLLISION_DISTANCE * COLLISION_DISTANCE;
        let track_len = self.fut_len * COORDS;
        // Grown more than the distance, so that rounding in f32 can only let a pair through to the
        // exact test (in f64), never keep one out.
        let margin = (COLLISION_DISTANCE + 1e-3) as f32;
        // Plain comparisons: the values are finite here (checked above), and these compile to single
        // min/max instructions, unlike `f32::min`, which must handle NaN.
        let (min, max) = (|a: f32, b: f32| if b < a { b } else { a }, |a: f32, b: f32| if b > a { b } else { a });
        self.collisions.clear();
        for p in pred.chunks_exact(n * track_len) {
            for v in [&mut self.x0, &mut self.x1, &mut self.y0, &mut self.y1] {
                v.clear();
            }
            for track in p.chunks_exact(track_len) {
                let (mut x0, mut x1, mut y0, mut y1) = (track[0], track[0], track[1], track[1]);
                for pt in track.chunks_exact(2) {
                    (x0, x1, y0, y1) = (min(x0, pt[0]), max(x1, pt[0]), min(y0, pt[1]), max(y1, pt[1]));
                }
                self.x0.push(x0);
                self.x1.push(x1);
                self.y0.push(y0);
                self.y1.push(y1);
            }
            // Sweep along x: agents in order of their boxes' left edge, so that agent i is tested
            // only against the agents whose left edge is within its grown right edge.
            self.order.clear();
            self.order.extend(0..n as u32);
            let x0 = &self.x0;
            self.order.sort_unstable_by(|&a, &b| x0[a as usize].total_cmp(&x0[b as usize]));
            let mut count = 0u32;
            for (at, &i) in self.order.iter().enumerate() {
                let i = i as usize;
                let (hi_x, lo_y, hi_y) = (self.x1[i] + margin, self.y0[i] - margin, self.y1[i] + margin);
                let track_i = &p[i * track_len..(i + 1) * track_len];
                for &j in &self.order[at + 1..] {
                    let j = j as usize;
                    if self.x0[j] > hi_x {
                        break;
                    }
                    if self.y0[j] > hi_y || self.y1[j] < lo_y {
                        continue;
                    }
                    let track_j = &p[j * track_len..(j + 1) * track_len];
                    let close = track_i.chunks_exact(2).zip(track_j.chunks_exact(2)).any(|(u, v)| {
                        let (dx, dy) = (v[0] as f64 - u[0] as f64, v[1] as f64 - u[1] as f64);
                        dx * dx + dy * dy < limit
                    });
                    count += close as u32;
                }
            }
            self.collisions.push(count);
        }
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
    fn mse_mode_reports_both_figures_at_the_lowest_mse() {
        // Two agents, errors along y. Sample 0: both off by 1 → ADE 1, MSE 1/2 (one coordinate of two).
        // Sample 1: agent 0 exact, agent 1 off by 1.5 → ADE 0.75, MSE 2.25/4 = 0.5625.
        // The ADE winner is sample 1; the MSE winner sample 0.
        let gt = still_gt(2);
        let pred = shifted(2, &gt, |s, i, _| match (s, i) {
            (0, _) => 1.0,
            (1, 0) => 0.0,
            _ => 1.5,
        });
        let mse = score(&pred, &gt, MetricMode::Mse);
        assert_eq!((mse.min_ade, mse.min_fde, mse.best_index, mse.min_mse), (1.0, 1.0, 0, 0.5));
        let joint = score(&pred, &gt, MetricMode::Joint);
        assert_eq!((joint.min_ade, joint.min_fde, joint.best_index, joint.min_mse), (0.75, 0.75, 1, 0.5));
        assert_eq!((mse.jade, mse.jfde), (0.75, 0.75));
        // Equal MSE at samples 2 and 5 of 8: the lowest index wins.
        let pred = shifted(8, &gt, |s, _, _| if s == 2 || s == 5 { 0.5 } else { 2.0 });
        assert_eq!(score(&pred, &gt, MetricMode::Mse).best_index, 2);
    }

    /// Three agents, two samples, positions given directly:
    /// - sample 0: agent 0 at (0, 0), agent 1 at (1, 0) but (0.06, 0.07) at step 3 (0.092 from agent 0),
    ///   agent 2 at (0, 0.3) but (0, 0.11) at step 7 (0.11 from agent 0: no collision) → 1 pair;
    /// - sample 1: agent 0 at (0, 0) but (0.92, 0) at step 0 (0.08 from agent 1, 0.058 from agent 2),
    ///   agent 1 at (1, 0), agent 2 at (0.95, 0.05) throughout (0.071 from agent 1 at every step,
    ///   counted once) → all 3 pairs.
    fn three_agents() -> Array4<f32> {
        Array4::from_shape_fn((2, 3, FUT_LEN, 2), |(s, i, t, c)| {
            let (x, y) = match (s, i, t) {
                (0, 0, _) => (0.0, 0.0),
                (0, 1, 3) => (0.06, 0.07),
                (0, 1, _) => (1.0, 0.0),
                (0, 2, 7) => (0.0, 0.11),
                (0, 2, _) => (0.0, 0.3),
                (1, 0, 0) => (0.92, 0.0),
                (1, 0, _) => (0.0, 0.0),
                (1, 1, _) => (1.0, 0.0),
                _ => (0.95, 0.05),
            };
            if c == 0 { x } else { y }
        })
    }

    #[test]
    fn collisions_hand_computed() {
        let pred = three_agents();
        // The truth is sample 0: the ADE and MSE winner, and the single-J winner.
        let gt = pred.index_axis(ndarray::Axis(0), 0).to_owned();
        for mode in [MetricMode::Joint, MetricMode::Single, MetricMode::Mse] {
            let s = score(&pred, &gt, mode);
            assert_eq!((s.pairs, s.collisions, s.selected_collisions, s.best_index), (3, 4, Some(1), 0), "{mode}");
        }
        let s = score(&pred, &gt, MetricMode::PerAgent);
        assert_eq!((s.pairs, s.collisions, s.selected_collisions), (3, 4, None));
        // With the truth at sample 1, joint selects sample 1: its 3 pairs.
        let gt = pred.index_axis(ndarray::Axis(0), 1).to_owned();
        assert_eq!(score(&pred, &gt, MetricMode::Joint).selected_collisions, Some(3));
    }

    #[test]
    fn collisions_match_a_plain_double_loop() {
        let hash = |s: usize, i: usize, t: usize, c: usize| {
            ((s * 7919 + i * 104_729 + t * 1299 + c * 31) as f32 * 0.618_034).fract()
        };
        let (k, n) = (3, 40);
        // Agents scattered over a few metres, and agents in clusters of 4 spread over 40 m (most pairs
        // far apart, which the sweep skips), so that some pairs come close and most do not.
        let scattered =
            Array4::from_shape_fn((k, n, FUT_LEN, 2), |(s, i, t, c)| hash(s, i, t, c) * 3.0 + 0.05 * t as f32);
        let clustered = Array4::from_shape_fn((k, n, FUT_LEN, 2), |(s, i, t, c)| {
            let centre = hash(0, i / 4, 0, c) * 40.0;
            centre
                + hash(s, i, 0, c) * 0.4
                + 0.03 * t as f32 * if c == 0 { 1.0 } else { -0.5 }
                + hash(s, i, t, c) * 0.02
        });
        let gt = Array3::<f32>::zeros((n, FUT_LEN, 2));
        for pred in [scattered, clustered] {
            let mut want = 0;
            for s in 0..k {
                for i in 0..n {
                    for j in i + 1..n {
                        let close = (0..FUT_LEN).any(|t| {
                            let dx = pred[[s, i, t, 0]] as f64 - pred[[s, j, t, 0]] as f64;
                            let dy = pred[[s, i, t, 1]] as f64 - pred[[s, j, t, 1]] as f64;
                            (dx * dx + dy * dy).sqrt() < COLLISION_DISTANCE
                        });
                        want += close as u32;
                    }
                }
            }
            let got = score(&pred, &gt, MetricMode::Joint);
            assert!(
                want > 0 && want < (k * n * (n - 1) / 2) as u32 / 4,
                "the case should have a few collisions: {want}"
            );
            assert_eq!((got.collisions, got.pairs), (want, (n * (n - 1) / 2) as u32));
        }
    }

    #[test]
    fn ties_go_to_the_lowest_index() {
        let gt = still_gt(3);
        let pred = shifted(20, &gt, |s, _, _| if s == 7 || s == 12 { 1.0 } else { 3.0 });
        let s = score(&pred, &gt, MetricMode::Joint);
        assert_eq!(s.best_index, 7);
        // The tie-aware winners: samples 7 and 12 share the lowest ADE and FDE, so neither wins.
        assert_eq!((s.ade_winner, s.fde_winner), (None, None));
    }

    #[test]
    fn a_sole_winner_is_named_for_ade_and_fde_separately() {
        let gt = still_gt(2);
        // Sample 4 is nearest on average (ADE), sample 9 ends nearest (FDE): off by 1 at every step but
        // 2 at the last, against 3 at every step but 0.5 at the last; the others off by 5.
        let pred = shifted(20, &gt, |s, _, t| match (s, t == FUT_LEN - 1) {
            (4, false) => 1.0,
            (4, true) => 2.0,
            (9, false) => 3.0,
            (9, true) => 0.5,
            _ => 5.0,
        });
        let s = score(&pred, &gt, MetricMode::Joint);
        assert_eq!((s.best_index, s.ade_winner, s.fde_winner), (4, Some(4), Some(9)));
        // Twenty identical samples: the histogram's index 0, and no tie-aware winner.
        let same = shifted(20, &gt, |_, _, _| 1.0);
        let s = score(&same, &gt, MetricMode::Joint);
        assert_eq!((s.best_index, s.ade_winner, s.fde_winner), (0, None, None));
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
            assert_eq!((b.ade_winner, b.fde_winner, a.ade_winner), (None, None, Some(0)), "{mode}");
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

    /// A custom dataset's own prediction length: the step count divides ADE, the last step is FDE,
    /// in the flat and the ndarray form alike.
    #[test]
    fn any_prediction_length_is_scored_with_its_own_steps() {
        // Error t + 1 along x at step t of 5: ADE = (1 + 2 + 3 + 4 + 5) / 5 = 3, FDE = 5.
        let gt = Array3::<f32>::zeros((2, 5, COORDS));
        let pred = Array4::from_shape_fn((1, 2, 5, COORDS), |(_, _, t, c)| if c == 0 { (t + 1) as f32 } else { 0.0 });
        let s = score_scene(pred.view(), gt.view(), MetricMode::Joint).unwrap();
        assert_eq!((s.min_ade, s.min_fde), (3.0, 5.0));
        let flat = score_batch_len(pred.as_slice().unwrap(), gt.as_slice().unwrap(), &[2], 1, 5, MetricMode::Joint);
        assert_eq!(flat.unwrap()[0], s);
        // The benchmark's length does not fit these buffers: a shape error, not a silent misreading.
        let err = score_batch(pred.as_slice().unwrap(), gt.as_slice().unwrap(), &[2], 1, MetricMode::Joint);
        assert!(matches!(err, Err(MetricsError::Shape { .. })), "{err:?}");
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
