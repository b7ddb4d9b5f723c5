//! The metrics kernel of trajevo-rs: pure Rust, no Python.
//!
//! A prediction is `[K, N, 12, 2]` (K candidate futures for the whole scene), the truth `[N, 12, 2]`.
//! [`score_scene`] works on ndarray views, [`score_batch`] on a whole split in the flat layout the
//! evaluator produces (scene after scene, each `[K, N, 12, 2]` row-major) without copying. Each scene
//! gives a [`SceneScore`] under a [`MetricMode`]; [`Summary::from_scores`] averages them (every scene
//! weighs the same) and counts which sample index won (the statistics fed back to the LLM).

pub use kernel::{
    COLLISION_DISTANCE, FUT_LEN, MetricsError, SceneScore, TIE_TOLERANCE, score_batch, score_batch_len, score_scene,
};
pub use summary::{ADE_WEIGHT, FDE_WEIGHT, Summary, Winners, histogram_text, objective};
pub use trajevo_types::MetricMode;

mod kernel;
mod summary;
