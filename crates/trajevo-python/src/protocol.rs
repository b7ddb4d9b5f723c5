//! Frames between the scoring process and a worker: `u32` little-endian payload length, `u8` kind,
//! payload. Control messages are JSON; the observations of a split travel once as raw float32.

use std::io::{self, Read, Write};

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

use crate::Failure;

pub(crate) const LOAD: u8 = 1;
pub(crate) const RUN: u8 = 2;
pub(crate) const READY: u8 = 10;
pub(crate) const LOADED: u8 = 11;
pub(crate) const RESULT: u8 = 12;
pub(crate) const ERROR: u8 = 13;

/// Largest frame accepted (a split's observations are a few MB).
const MAX_FRAME: usize = 1 << 30;

/// What the worker needs to run one candidate on a loaded split.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct RunRequest {
    pub dataset: u64,
    pub source: String,
    pub entry: String,
    pub seed: u32,
    pub samples: u32,
    pub timeout_ms: u64,
    pub memory_bytes: u64,
    pub max_capture_bytes: usize,
    pub max_output_bytes: u64,
    /// When set, the child runs `trajevo_offline.transform` on this JSON instead of a candidate.
    #[serde(default)]
    pub transform: Option<String>,
    /// Time every scene's call.
    #[serde(default)]
    pub time_scenes: bool,
}

/// What happened to one candidate run, as the worker saw it.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunOutcome {
    /// `None` when every scene produced a valid prediction.
    pub failure: Option<Failure>,
    pub scenes_done: usize,
    /// The scene being run when the candidate failed, if known.
    pub scene: Option<usize>,
    /// The candidate's stdout and stderr, interleaved, cut at the capture limit.
    pub output: String,
    /// Bytes the candidate wrote to stdout/stderr in all (more than `output` holds when cut).
    pub output_bytes: u64,
    /// Fork to reaped, as measured by the worker.
    pub wall_seconds: f64,
    /// Time inside the candidate's scene loop (calls, reseeding, validation), when it completed.
    pub call_seconds: Option<f64>,
    /// Peak resident memory of the child, KiB.
    pub max_rss_kb: u64,
    /// The result of a transform request.
    #[serde(default)]
    pub source: Option<String>,
    /// Duration of each scene's call, when timed.
    #[serde(default)]
    pub scene_seconds: Vec<f64>,
}

/// The worker's versions, sent once when it is ready.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WorkerInfo {
    pub python: String,
    pub numpy: String,
    pub pid: u32,
    /// The sandbox every candidate of this worker runs under.
    pub protections: crate::Protections,
}

fn header(kind: u8, len: usize) -> io::Result<[u8; 5]> {
    if len > MAX_FRAME {
        return Err(io::Error::new(io::ErrorKind::InvalidInput, format!("frame of {len} bytes is too large")));
    }
    let mut h = [0u8; 5];
    h[..4].copy_from_slice(&(len as u32).to_le_bytes());
    h[4] = kind;
    Ok(h)
}

fn payload_len(h: &[u8; 5]) -> io::Result<usize> {
    let len = u32::from_le_bytes(h[..4].try_into().expect("4 bytes")) as usize;
    if len > MAX_FRAME {
        return Err(io::Error::new(io::ErrorKind::InvalidData, format!("frame of {len} bytes is too large")));
    }
    Ok(len)
}

pub(crate) fn write_frame(w: &mut impl Write, kind: u8, parts: &[&[u8]]) -> io::Result<()> {
    let len = parts.iter().map(|p| p.len()).sum();
    w.write_all(&header(kind, len)?)?;
    for part in parts {
        w.write_all(part)?;
    }
    w.flush()
}

/// `Ok(None)` on a clean end of stream before a frame starts.
pub(crate) fn read_frame(r: &mut impl Read) -> io::Result<Option<(u8, Vec<u8>)>> {
    let mut h = [0u8; 5];
    match r.read_exact(&mut h) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e),
    }
    let mut payload = vec![0u8; payload_len(&h)?];
    r.read_exact(&mut payload)?;
    Ok(Some((h[4], payload)))
}

pub(crate) async fn write_frame_async(w: &mut (impl AsyncWrite + Unpin), kind: u8, parts: &[&[u8]]) -> io::Result<()> {
    let len = parts.iter().map(|p| p.len()).sum();
    w.write_all(&header(kind, len)?).await?;
    for part in parts {
        w.write_all(part).await?;
    }
    w.flush().await
}

pub(crate) async fn read_frame_async(r: &mut (impl AsyncRead + Unpin)) -> io::Result<(u8, Vec<u8>)> {
    let mut h = [0u8; 5];
    r.read_exact(&mut h).await?;
    let mut payload = vec![0u8; payload_len(&h)?];
    r.read_exact(&mut payload).await?;
    Ok((h[4], payload))
}

/// LOAD payload: dataset id, scene count, agents per scene, then the observations as float32.
pub(crate) fn encode_load_header(id: u64, agents: &[u32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(12 + 4 * agents.len());
    out.extend_from_slice(&id.to_le_bytes());
    out.extend_from_slice(&(agents.len() as u32).to_le_bytes());
    for a in agents {
        out.extend_from_slice(&a.to_le_bytes());
    }
    out
}

pub(crate) fn decode_load(payload: &[u8]) -> io::Result<(u64, Vec<u32>, Vec<f32>)> {
    let bad = || io::Error::new(io::ErrorKind::InvalidData, "malformed LOAD frame");
    let id = u64::from_le_bytes(payload.get(..8).ok_or_else(bad)?.try_into().expect("8 bytes"));
    let n = u32::from_le_bytes(payload.get(8..12).ok_or_else(bad)?.try_into().expect("4 bytes")) as usize;
    let agents_end = 12 + 4 * n;
    let agents: Vec<u32> = payload
        .get(12..agents_end)
        .ok_or_else(bad)?
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect();
    let obs_bytes = payload.get(agents_end..).ok_or_else(bad)?;
    let total: usize = agents.iter().map(|&a| a as usize).sum();
    if obs_bytes.len() != total * 16 * 4 {
        return Err(bad());
    }
    let obs = obs_bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect();
    Ok((id, agents, obs))
}

pub(crate) fn f32_bytes(v: &[f32]) -> &[u8] {
    // SAFETY: f32 has no padding and any byte pattern is a valid u8; the length is exact.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<u8>(), std::mem::size_of_val(v)) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip() {
        let mut buf = Vec::new();
        write_frame(&mut buf, RUN, &[b"ab", b"cd"]).unwrap();
        write_frame(&mut buf, READY, &[]).unwrap();
        let mut r = &buf[..];
        assert_eq!(read_frame(&mut r).unwrap(), Some((RUN, b"abcd".to_vec())));
        assert_eq!(read_frame(&mut r).unwrap(), Some((READY, vec![])));
        assert_eq!(read_frame(&mut r).unwrap(), None);
    }

    #[test]
    fn load_round_trips_and_rejects_wrong_sizes() {
        let obs: Vec<f32> = (0..48).map(|i| i as f32 * 0.5).collect();
        let mut payload = encode_load_header(7, &[1, 2]);
        payload.extend_from_slice(f32_bytes(&obs));
        assert_eq!(decode_load(&payload).unwrap(), (7, vec![1, 2], obs));
        payload.pop();
        assert!(decode_load(&payload).is_err());
    }

    #[test]
    fn oversized_frames_are_refused() {
        let mut h = Vec::new();
        h.extend_from_slice(&u32::MAX.to_le_bytes());
        h.push(RUN);
        assert!(read_frame(&mut &h[..]).is_err());
    }
}
