//! The vocabulary at the bottom of the crate graph: the words that more than one trajevo-rs crate
//! uses, defined once. Nothing here does work; it names things.

pub use rng::SplitMix64;
pub mod rng;
