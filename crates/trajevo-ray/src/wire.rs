//! What travels between the orchestrator, the object store and a node's `trajevo-rs`: a job line,
//! a batch (a header line, then the observations as float32 LE) and a result line (then the
//! predictions). Nothing goes through text but the headers, so every float keeps its bits.

use serde::{Deserialize, Serialize};
use trajevo_python::{ObsBatch, RunOutcome};
use trajevo_types::Shape;

/// The job a node runs, as `__ray-task` reads it (its first line).
#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct NodeJob {
    pub source: String,
    /// The candidate's CPU-time limit, ms.
    pub timeout_ms: u64,
    /// Its wall-clock cap as a multiple of `timeout_ms` (the orchestrator's `Limits::wall_factor`).
    #[serde(default = "wall_factor")]
    pub wall_factor: f64,
    pub timeout_note: Option<String>,
    pub memory_bytes: u64,
    pub max_capture_bytes: usize,
    pub max_output_bytes: u64,
    pub seed: u32,
    pub entry: String,
    pub time_scenes: bool,
    /// The orchestrator's id of the batch that follows: a warm worker keeps it decoded.
    #[serde(default)]
    pub batch: Option<u64>,
}

fn wall_factor() -> f64 {
    trajevo_types::defaults::WALL_FACTOR
}

/// A batch as the object store holds it: this header line, then the observations as float32 LE.
#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct NodeBatch {
    /// Observed and predicted frames per scene (a custom dataset's, or the benchmark's 8 and 12).
    pub shape: Shape,
    pub agents: Vec<u32>,
    pub origins: Option<Vec<(u32, u32)>>,
    pub floats: usize,
}

/// What `__ray-task` prints: this line, then `floats` float32 LE (the predictions, when it completed).
#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct NodeResult {
    pub outcome: RunOutcome,
    pub floats: usize,
}

pub(crate) fn encode_batch(batch: &ObsBatch) -> Vec<u8> {
    let header = NodeBatch {
        shape: batch.shape,
        agents: batch.agents.clone(),
        origins: batch.origins.clone(),
        floats: batch.obs.len(),
    };
    let mut bytes = serde_json::to_vec(&header).expect("batch header serialises");
    bytes.push(b'\n');
    bytes.extend_from_slice(f32_bytes(&batch.obs));
    bytes
}

// The wire format is little-endian, as is every target this is built for.
const _: () = assert!(cfg!(target_endian = "little"), "the Ray wire format needs a little-endian target");

/// float32 little-endian bytes (a whole number of them) as floats: one copy (a candidate's
/// predictions on a full fitness part are tens of MB).
pub(crate) fn decode_f32(bytes: &[u8]) -> Vec<f32> {
    let n = bytes.len() / 4;
    let mut out = vec![0f32; n];
    // SAFETY: `out` holds exactly n * 4 bytes, any bit pattern is a valid f32, and on a little-endian
    // target the bytes are the floats' own representation.
    unsafe { std::ptr::copy_nonoverlapping(bytes.as_ptr(), out.as_mut_ptr().cast::<u8>(), n * 4) };
    out
}

/// Floats as float32 little-endian bytes, without a copy.
pub(crate) fn f32_bytes(v: &[f32]) -> &[u8] {
    // SAFETY: f32 has no padding, any byte is a valid u8, and the length is exact.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<u8>(), std::mem::size_of_val(v)) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A batch reaches the node as it left: its header line, then every observation's exact bits
    /// (NaN payloads and signed zeros included: nothing goes through text).
    #[test]
    fn a_batch_survives_the_object_store_encoding_bit_for_bit() {
        let agents = vec![1u32, 2];
        let mut obs: Vec<f32> = (0..3 * 16).map(|i| i as f32 * 0.1 - 2.0).collect();
        obs[0] = -0.0;
        obs[1] = f32::from_bits(0x7fc0_0001);
        obs[2] = f32::MIN_POSITIVE / 3.0;
        let batch = ObsBatch::with_origins(agents.clone(), obs.clone(), vec![(0, 0), (0, 10)]);
        let bytes = encode_batch(&batch);
        let newline = bytes.iter().position(|&b| b == b'\n').unwrap();
        let header: NodeBatch = serde_json::from_slice(&bytes[..newline]).unwrap();
        assert_eq!(header.shape, Shape::ETH_UCY);
        assert_eq!((header.agents, header.origins, header.floats), (agents, Some(vec![(0, 0), (0, 10)]), 48));
        let back = decode_f32(&bytes[newline + 1..]);
        assert_eq!(
            back.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            obs.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        );
    }

    /// A custom dataset's lengths reach the node with the batch: its predictions are sized by them.
    #[test]
    fn a_custom_shape_travels_with_its_batch() {
        let shape = Shape::new(5, 7);
        let batch = ObsBatch::shaped(shape, vec![2], vec![0.5; 2 * 5 * 2], None);
        let bytes = encode_batch(&batch);
        let newline = bytes.iter().position(|&b| b == b'\n').unwrap();
        let header: NodeBatch = serde_json::from_slice(&bytes[..newline]).unwrap();
        let back = crate::node::batch_of(header, &bytes[newline + 1..]);
        assert_eq!((back.shape, back.prediction_len()), (shape, batch.prediction_len()));
        assert_ne!(back.prediction_len(), ObsBatch::new(vec![2], vec![0.5; 2 * 8 * 2]).prediction_len());
    }
}
