//! SplitMix64, the one random generator of the project: the search's decisions, the mock LLM's answers
//! and faults, the retry jitter. Written here once, not taken from a crate, so that a seed gives the
//! same numbers on every platform and whatever dependency versions a build resolves: a run's
//! decisions, and so its journal, depend on them bit for bit.

/// The golden-ratio increment of SplitMix64 (2^64 / φ, odd): the state advances by it on every draw.
pub const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// A SplitMix64 sequence: the state advances by [`GOLDEN_GAMMA`], each draw is [`mix`] of the state.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// The sequence whose next draw is `mix(state + GOLDEN_GAMMA)`. Callers derive `state` from their
    /// seed as they always have, so that the numbers they draw stay the same.
    pub const fn from_state(state: u64) -> SplitMix64 {
        SplitMix64(state)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(GOLDEN_GAMMA);
        mix(self.0)
    }

    /// Uniform in [0, 1): the top 53 bits of a draw.
    pub fn unit(&mut self) -> f64 {
        unit(self.next_u64())
    }
}

/// SplitMix64's output function (a bijection of `u64` with good avalanche): for a counter kept
/// elsewhere, such as an atomic shared by threads.
pub const fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A draw as a uniform `f64` in [0, 1): its top 53 bits over 2^53 (exact, never 1).
pub fn unit(draw: u64) -> f64 {
    (draw >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sequence_is_splitmix64() {
        // The first outputs of SplitMix64 from state 0 (its reference implementation's test vector
        // for seed 0), and from 1234567.
        let mut r = SplitMix64::from_state(0);
        assert_eq!(
            [r.next_u64(), r.next_u64(), r.next_u64()],
            [0xE220_A839_7B1D_CDAF, 0x6E78_9E6A_A1B9_65F4, 0x06C4_5D18_8009_454F]
        );
        let mut r = SplitMix64::from_state(1_234_567);
        assert_eq!(
            [r.next_u64(), r.next_u64(), r.next_u64()],
            [6_457_827_717_110_365_317, 3_203_168_211_198_807_973, 9_817_491_932_198_370_423]
        );
    }

    #[test]
    fn unit_is_in_the_half_open_interval() {
        assert_eq!(unit(0), 0.0);
        assert!(unit(u64::MAX) < 1.0);
        let mut r = SplitMix64::from_state(7);
        assert!((0..10_000).map(|_| r.unit()).all(|u| (0.0..1.0).contains(&u)));
    }
}
