//! The shape of a scene, written once: every buffer size, offset and Python array shape of
//! trajevo-rs is computed from these (the Python runner gets them in its start call).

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_derived_sizes_follow_the_shape() {
        // The published protocol: 8 observed, 12 predicted, 20 samples; the sizes are what the
        // buffers and the runner's reshapes use.
        assert_eq!((OBS_LEN, FUT_LEN, COORDS, SAMPLES), (8, 12, 2, 20));
        assert_eq!((SEQ_LEN, OBS_FLOATS, FUT_FLOATS), (20, 16, 24));
    }
}
