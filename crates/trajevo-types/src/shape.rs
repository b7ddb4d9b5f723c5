//! The shape of a scene, written once: every buffer size, offset and Python array shape of
//! trajevo-rs is computed from these (the Python runner gets them in its start call).
//!
//! The constants are the ETH-UCY protocol's; a dataset of one's own (`[data] dataset = "custom"`)
//! has its own observed and predicted lengths, carried as a [`Shape`] from the data to the worker,
//! the metrics, the prompts and the report.

/// Observed frames per scene (3.2 s at 2.5 fps).
pub const OBS_LEN: usize = 8;
/// Predicted (future) frames per scene (4.8 s).
pub const FUT_LEN: usize = 12;
/// Frames per window: scenes whose start frames differ by less than this share frames.
pub const SEQ_LEN: usize = OBS_LEN + FUT_LEN;
/// Coordinates per position (x, y).
pub const COORDS: usize = 2;
/// Futures a candidate predicts for each scene; the metrics take the best of them.
pub const SAMPLES: usize = 20;
/// Floats of one agent's observation, `[OBS_LEN, COORDS]`.
pub const OBS_FLOATS: usize = OBS_LEN * COORDS;
/// Floats of one agent's future (one "track"), `[FUT_LEN, COORDS]`.
pub const FUT_FLOATS: usize = FUT_LEN * COORDS;

/// The frame rate of the ETH-UCY protocol (frames per second after Social-GAN's subsampling).
pub const FRAME_RATE: f64 = 2.5;

/// A scene's observed and predicted lengths, in frames. [`Shape::ETH_UCY`] (8, 12) is the default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct Shape {
    pub obs_len: usize,
    pub fut_len: usize,
}

impl Shape {
    /// The benchmark's: 8 observed, 12 predicted.
    pub const ETH_UCY: Shape = Shape { obs_len: OBS_LEN, fut_len: FUT_LEN };

    pub const fn new(obs_len: usize, fut_len: usize) -> Shape {
        Shape { obs_len, fut_len }
    }

    /// Frames per window.
    pub const fn seq_len(self) -> usize {
        self.obs_len + self.fut_len
    }

    /// Floats of one agent's observation, `[obs_len, COORDS]`.
    pub const fn obs_floats(self) -> usize {
        self.obs_len * COORDS
    }

    /// Floats of one agent's future, `[fut_len, COORDS]`.
    pub const fn fut_floats(self) -> usize {
        self.fut_len * COORDS
    }
}

impl Default for Shape {
    fn default() -> Shape {
        Shape::ETH_UCY
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_derived_sizes_follow_the_shape() {
        // The published protocol: 8 observed, 12 predicted, 20 samples; the sizes are what the
        // buffers and the runner's reshapes use.
        assert_eq!((OBS_LEN, FUT_LEN, COORDS, SAMPLES), (8, 12, 2, 20));
        assert_eq!((SEQ_LEN, OBS_FLOATS, FUT_FLOATS), (20, 16, 24));
        let eth = Shape::default();
        assert_eq!((eth.seq_len(), eth.obs_floats(), eth.fut_floats()), (SEQ_LEN, OBS_FLOATS, FUT_FLOATS));
        let own = Shape::new(5, 7);
        assert_eq!((own.seq_len(), own.obs_floats(), own.fut_floats()), (12, 10, 14));
    }
}
