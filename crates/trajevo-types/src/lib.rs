//! The vocabulary at the bottom of the crate graph: the words that more than one trajevo-rs crate
//! uses, defined once. Nothing here does work; it names things: the benchmark's [`Split`]s and
//! [`Part`]s, the [`MetricMode`]s, the executor's [`FailureKind`]s and a candidate's [`Outcome`], the fitness aggregations over scene groups ([`Fitness`], [`GroupFigures`]), the scene shape ([`shape`]: 8 observed and 12 predicted frames, 2 coordinates, 20
//! samples) the defaults that crates below the config share ([`defaults`]) and the one
//! seeded generator ([`SplitMix64`]).

pub use budget::{Limit, PROVEN_HEADROOM, TimeBudget};
pub use failure::{Failure, FailureKind, Outcome, cap_text, cap_text_at, capped};
pub use fitness::{Fitness, FitnessError, GroupFigures};
pub use format::{DataFormat, UnknownFormat};
pub use metric::MetricMode;
pub use rng::SplitMix64;
pub use shape::{COORDS, FRAME_RATE, FUT_FLOATS, FUT_LEN, OBS_FLOATS, OBS_LEN, SAMPLES, SEQ_LEN, Shape};
pub use split::{Part, Split, UnknownName};

pub mod budget;
pub mod defaults;
mod failure;
pub mod fitness;
mod format;
mod metric;
pub mod rng;
pub mod shape;
mod split;
