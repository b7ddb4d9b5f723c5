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

/// What a forked child does.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) enum Job {
    /// Run a candidate over a loaded split, round by round.
    Candidate {
        dataset: u64,
        source: String,
        entry: String,
        seed: u32,
        samples: u32,
        /// One scene per round, each timed on its own (for `trajevo-rs time`).
        one_scene_per_round: bool,
    },
    /// Run an offline-control operator (`trajevo_offline.transform`): no scenes, no dataset.
    Transform(TransformRequest),
    /// Report what the confined process is (uid, capabilities, namespaces) and which of `paths` it
    /// can open for reading: for `doctor`.
    Probe { paths: Vec<String> },
}

/// What the offline control asks of `python/trajevo_offline.py`: a new source made from `sources`
/// (tokenized, never executed), seeded. Handed to Python as this JSON (`{"op", "sources", "seed"}`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TransformRequest {
    pub op: TransformOp,
    /// One source for a mutation; the worse then the better parent for a crossover.
    pub sources: Vec<String>,
    pub seed: u64,
    /// Observed and predicted frames of a custom dataset: the integers that are lengths stay
    /// structural (not perturbed). `None`: the benchmark's 8 and 12.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lengths: Option<(usize, usize)>,
}

/// The offline control's operators.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TransformOp {
    /// Perturb a random subset of the source's numeric constants.
    Mutate,
    /// Mix the constants of two sources of the same token skeleton (else mutate the better one).
    Crossover,
}

/// One job with the limits it runs under.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct RunRequest {
    pub job: Job,
    /// The CPU time the candidate's process may use (every thread of it, its import included), ms.
    pub timeout_ms: u64,
    /// The wall-clock cap, ms: stops a candidate that does not compute (sleeps, waits, hangs).
    pub wall_timeout_ms: u64,
    /// How the timeout was computed, for its message (`25 ms/scene × 2322 scenes, floor 10 s`).
    #[serde(default)]
    pub timeout_note: Option<String>,
    pub memory_bytes: u64,
    pub max_capture_bytes: usize,
    pub max_output_bytes: u64,
}

/// What a confined child is, measured from inside it after every layer was applied.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SandboxReport {
    pub uid: u32,
    pub gid: u32,
    pub euid: u32,
    pub groups: Vec<u32>,
    /// Capability sets as bit masks.
    pub effective: u64,
    pub permitted: u64,
    pub inheritable: u64,
    pub bounding: u64,
    pub securebits: i32,
    pub no_new_privs: bool,
    /// 2 = a seccomp filter is installed.
    pub seccomp_mode: i32,
    /// Its own pid as it sees it (1 in a PID namespace of its own).
    pub pid: i32,
    pub hostname: String,
    pub workdir: String,
    /// The probed paths it could open for reading.
    pub readable: Vec<String>,
}

impl SandboxReport {
    /// Measures the calling process (only calls the seccomp allow-list permits).
    pub(crate) fn measure(workdir: &str, paths: &[String]) -> SandboxReport {
        let (effective, permitted, inheritable) = crate::isolate::capabilities();
        // SAFETY: id, prctl and uname queries on the calling process.
        unsafe {
            let mut groups = vec![0 as libc::gid_t; 64];
            let n = libc::getgroups(groups.len() as libc::c_int, groups.as_mut_ptr());
            groups.truncate(n.max(0) as usize);
            let mut uts: libc::utsname = std::mem::zeroed();
            libc::uname(&mut uts);
            let hostname = std::ffi::CStr::from_ptr(uts.nodename.as_ptr()).to_string_lossy().into_owned();
            SandboxReport {
                uid: libc::getuid(),
                gid: libc::getgid(),
                euid: libc::geteuid(),
                groups,
                effective,
                permitted,
                inheritable,
                bounding: crate::isolate::bounding_set(),
                securebits: libc::prctl(libc::PR_GET_SECUREBITS),
                no_new_privs: libc::prctl(libc::PR_GET_NO_NEW_PRIVS, 0, 0, 0, 0) == 1,
                seccomp_mode: libc::prctl(libc::PR_GET_SECCOMP),
                pid: libc::getpid(),
                hostname,
                workdir: workdir.to_string(),
                readable: paths.iter().filter(|p| std::fs::File::open(p).is_ok()).cloned().collect(),
            }
        }
    }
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
    /// The CPU time of the candidate's process from its fork to its end: user + system, every thread
    /// of it, its import, its calls and anything it did between or after them. The worker reads it
    /// from the process's CPU-time clock and its supervisor's `wait4`, never from the candidate.
    /// `None` when it could not be measured (a worker lost, or a worker of a version before it).
    #[serde(default)]
    pub cpu_seconds: Option<f64>,
    /// Of `cpu_seconds`, what the process had used when the candidate was ready (its module compiled
    /// and its top level run, the sandbox's set-up before): its import.
    #[serde(default)]
    pub import_cpu_seconds: Option<f64>,
    /// Wall time from delivering the first round to the last commit, summed over rounds (the
    /// candidate's calls, reseeding and output checks), measured by the worker; set when it completed.
    pub call_seconds: Option<f64>,
    /// Peak resident memory of the child, KiB.
    pub max_rss_kb: u64,
    /// The result of a transform request.
    #[serde(default)]
    pub source: Option<String>,
    /// Duration of each round (one scene per round when timed scene by scene), measured by the
    /// worker from delivering the round to its commit.
    #[serde(default)]
    pub scene_seconds: Vec<f64>,
    /// The CPU time the candidate's process used during each of those rounds (its threads' included).
    #[serde(default)]
    pub scene_cpu_seconds: Vec<f64>,
    /// The probe's report.
    #[serde(default)]
    pub sandbox: Option<SandboxReport>,
    /// Rounds the scenes were delivered in (see `schedule.rs`).
    #[serde(default)]
    pub rounds: usize,
    /// Seconds the job waited for a worker slot before it ran (set by the executor, not the worker).
    #[serde(default)]
    pub queue_seconds: f64,
}

/// The worker's versions, sent once when it is ready.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WorkerInfo {
    pub python: String,
    pub numpy: String,
    pub pid: u32,
    /// The sandbox every candidate of this worker runs under.
    pub protections: crate::Protections,
    /// What a candidate child measured of itself at the worker's start.
    pub candidate: SandboxReport,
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

/// A frame's kind and payload length; `Ok(None)` on a clean end of stream before a frame starts.
pub(crate) fn read_header(r: &mut impl Read) -> io::Result<Option<(u8, usize)>> {
    let mut h = [0u8; 5];
    match r.read_exact(&mut h) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e),
    }
    Ok(Some((h[4], payload_len(&h)?)))
}

/// `Ok(None)` on a clean end of stream before a frame starts.
#[cfg(test)]
pub(crate) fn read_frame(r: &mut impl Read) -> io::Result<Option<(u8, Vec<u8>)>> {
    let Some((kind, len)) = read_header(r)? else { return Ok(None) };
    let mut payload = vec![0u8; len];
    r.read_exact(&mut payload)?;
    Ok(Some((kind, payload)))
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

/// LOAD payload: dataset id, the scene shape (observed and predicted frames, u32 each), scene count
/// n, agents per scene (n × u32), whether origins follow (u32 0/1), the origins (n × (file, start
/// index)), then the observations as float32. Every field is 4-byte aligned, so the observations can
/// be read in place.
pub(crate) fn encode_load_header(
    id: u64,
    shape: trajevo_types::Shape,
    agents: &[u32],
    origins: Option<&[(u32, u32)]>,
) -> Vec<u8> {
    let mut out = Vec::with_capacity(24 + 12 * agents.len());
    out.extend_from_slice(&id.to_le_bytes());
    out.extend_from_slice(&(shape.obs_len as u32).to_le_bytes());
    out.extend_from_slice(&(shape.fut_len as u32).to_le_bytes());
    out.extend_from_slice(&(agents.len() as u32).to_le_bytes());
    for a in agents {
        out.extend_from_slice(&a.to_le_bytes());
    }
    out.extend_from_slice(&u32::from(origins.is_some()).to_le_bytes());
    for &(file, start) in origins.unwrap_or(&[]) {
        out.extend_from_slice(&file.to_le_bytes());
        out.extend_from_slice(&start.to_le_bytes());
    }
    out
}

/// A decoded LOAD header; the observations are `payload[obs_offset..]`.
#[derive(Debug, PartialEq)]
pub(crate) struct LoadHeader {
    pub id: u64,
    pub shape: trajevo_types::Shape,
    pub agents: Vec<u32>,
    pub origins: Option<Vec<(u32, u32)>>,
    pub obs_offset: usize,
}

pub(crate) fn decode_load(payload: &[u8]) -> io::Result<LoadHeader> {
    let bad = || io::Error::new(io::ErrorKind::InvalidData, "malformed LOAD frame");
    let word = |at: usize| -> io::Result<u32> {
        Ok(u32::from_le_bytes(payload.get(at..at + 4).ok_or_else(bad)?.try_into().expect("4 bytes")))
    };
    let id = u64::from_le_bytes(payload.get(..8).ok_or_else(bad)?.try_into().expect("8 bytes"));
    let shape = trajevo_types::Shape::new(word(8)? as usize, word(12)? as usize);
    if shape.obs_len < 2 || shape.fut_len < 1 {
        return Err(bad());
    }
    let n = word(16)? as usize;
    if n > payload.len() / 4 {
        return Err(bad());
    }
    let agents: Vec<u32> = (0..n).map(|i| word(20 + 4 * i)).collect::<io::Result<_>>()?;
    let mut at = 20 + 4 * n;
    let has_origins = word(at)? == 1;
    at += 4;
    let origins = if has_origins {
        let o = (0..n).map(|i| Ok((word(at + 8 * i)?, word(at + 8 * i + 4)?))).collect::<io::Result<Vec<_>>>()?;
        at += 8 * n;
        Some(o)
    } else {
        None
    };
    let total: usize = agents.iter().map(|&a| a as usize).sum();
    if payload.len().checked_sub(at) != Some(total * shape.obs_floats() * 4) {
        return Err(bad());
    }
    Ok(LoadHeader { id, shape, agents, origins, obs_offset: at })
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
        for origins in [None, Some(&[(0u32, 3u32), (1, 0)][..])] {
            let mut payload = encode_load_header(7, trajevo_types::Shape::ETH_UCY, &[1, 2], origins);
            payload.extend_from_slice(f32_bytes(&obs));
            let header = decode_load(&payload).unwrap();
            assert_eq!(
                (header.id, header.shape, header.agents.clone()),
                (7, trajevo_types::Shape::ETH_UCY, vec![1, 2])
            );
            assert_eq!(header.origins.as_deref(), origins);
            assert_eq!(&payload[header.obs_offset..], f32_bytes(&obs));
            payload.pop();
            assert!(decode_load(&payload).is_err());
        }
    }

    #[test]
    fn oversized_frames_are_refused() {
        let mut h = Vec::new();
        h.extend_from_slice(&u32::MAX.to_le_bytes());
        h.push(RUN);
        assert!(read_frame(&mut &h[..]).is_err());
    }
}
