//! The worker process: a warm embedded CPython (numpy imported, BLAS on one thread) that forks one
//! child per candidate. It stays single-threaded and never runs candidate code itself.
//!
//! The worker, not the child, decides a candidate's verdict: it delivers the split's scenes round by
//! round (see `schedule.rs`), copies each round's predictions out of the child's reach into the
//! output buffer when the child commits them, checks them (every value finite), and times each round
//! with its own clock. A candidate is scored only when every scene was committed; nothing the child
//! writes can turn a failure into a success.
//!
//! Time is the candidate's CPU time: the worker reads the candidate process's CPU-time clock (every
//! thread of it, those that ended included) while it runs, stops it when it has used its limit, and
//! takes its final figure from its supervisor's `wait4`. The candidate can neither reset nor hide it:
//! the clock belongs to the kernel, the seccomp filter lets the candidate start threads only (no
//! process, no exec), and `RLIMIT_CPU` (which it cannot raise) stops it should the worker fall
//! behind. A wall-clock cap, `WALL_FACTOR` times the CPU limit, stops what does not compute.

use std::collections::VecDeque;
use std::ffi::CString;
use std::fs::File;
use std::io::{self, Read};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use pyo3::prelude::*;
use pyo3::types::PyModule;

use crate::child;
use crate::isolate::{self, Ids, Namespaces, View};
use crate::protocol::{self, Job, RunOutcome, RunRequest, SandboxReport, WorkerInfo};
use crate::sandbox::{self, Policy, Protections};
use crate::schedule;
use crate::setup::{SETUP_CODES, SetupStep};
use crate::sys::{self, ExitStatus, OUTPUT_FD};
use crate::zygote::{self, ScratchLayout};
use crate::{Failure, FailureKind};
// Floats per agent come from each dataset's shape: observations `[obs_len, COORDS]` and one
// sample's prediction `[fut_len, COORDS]`.
use trajevo_types::{COORDS, Shape};

const RUNNER_SOURCE: &str = include_str!("../../../python/trajevo_runner.py");
const OFFLINE_SOURCE: &str = include_str!("../../../python/trajevo_offline.py");
/// Splits a worker keeps loaded; the parent mirrors this rule to know what is loaded.
pub(crate) const MAX_DATASETS: usize = 8;
/// A message from the child larger than this is a protocol violation (a failure report is a few KB).
const MAX_MESSAGE_BYTES: usize = 1 << 20;
/// After the last commit (or a reported failure), time the child gets to flush its output and exit.
const EXIT_GRACE: Duration = Duration::from_secs(2);
/// End of the run, on the round channel.
const END: u32 = u32::MAX;
/// What the prediction area holds before the child writes a round (a quiet NaN with a payload of its
/// own): a scene committed without a prediction is then told apart from one predicted as NaN.
const UNWRITTEN: u32 = 0x7fc0_dead;

/// A split loaded in the worker: the LOAD payload kept in a mapping of its own (never in the heap),
/// so that a child can unmap it whole before any candidate code runs.
pub(crate) struct Dataset {
    id: u64,
    shape: Shape,
    region: memmap2::MmapMut,
    obs_offset: usize,
    agents: Vec<u32>,
    /// Float offsets of each scene's observations (in the region's float array) and predictions.
    obs_start: Vec<usize>,
    pred_start: Vec<usize>,
    origins: Option<Vec<(u32, u32)>>,
}

impl Dataset {
    fn obs(&self) -> &[f32] {
        let bytes = &self.region[self.obs_offset..];
        // SAFETY: the region is page-aligned and obs_offset a multiple of 4; any bits are a valid f32.
        unsafe { std::slice::from_raw_parts(bytes.as_ptr().cast::<f32>(), bytes.len() / 4) }
    }
}

/// Entry point of the hidden `__worker` subcommand. Call it before any thread is started.
pub fn worker_main() -> ! {
    let code = match serve() {
        Ok(()) => 0,
        Err(err) => {
            eprintln!("trajevo-rs worker: {err}");
            70
        }
    };
    std::process::exit(code)
}

fn serve() -> io::Result<()> {
    // Move the control channel off fds 0 and 1 so that nothing printed in this process (or
    // inherited by a child) can corrupt it; fd 1 then goes to stderr, fd 0 to /dev/null.
    // SAFETY: fcntl/dup2 on the standard fds, which this process owns.
    let (mut input, mut output) = unsafe {
        let input = File::from_raw_fd(sys::check(libc::fcntl(0, libc::F_DUPFD_CLOEXEC, 10))?);
        let output = File::from_raw_fd(sys::check(libc::fcntl(1, libc::F_DUPFD_CLOEXEC, 10))?);
        let null = sys::check(libc::open(c"/dev/null".as_ptr(), libc::O_RDWR))?;
        sys::check(libc::dup2(null, 0))?;
        sys::check(libc::dup2(2, 1))?;
        libc::close(null);
        (input, output)
    };
    let capacity = sys::fd_size(OUTPUT_FD)?;
    let tmp_base = PathBuf::from(std::env::var_os("TRAJEVO_WORKER_TMP").unwrap_or_else(|| "/tmp".into()));

    Python::attach(|py| -> io::Result<()> {
        let (runner, confinement) = match start_python(py, &tmp_base) {
            Ok((runner, confinement)) => (runner, confinement),
            Err(message) => {
                protocol::write_frame(&mut output, protocol::ERROR, &[message.as_bytes()])?;
                return Ok(());
            }
        };
        // The zygote is forked now, before this process holds any observation, prediction or
        // candidate output: every child is forked from it.
        let zygote = start_zygote(py, &runner, &confinement)?;
        // SAFETY: the output memfd is sealed against shrinking; this mapping lives as long as the worker.
        let mut predictions = unsafe { memmap2::MmapOptions::new().len(capacity as usize).map_mut(OUTPUT_FD)? };
        let mut env = Env { confinement, tmp_base, counter: 0, zygote };
        let mut datasets: VecDeque<Dataset> = VecDeque::new();
        let info = match env.probe_namespaces(py, &mut predictions) {
            Ok(info) => info,
            Err(message) => {
                protocol::write_frame(&mut output, protocol::ERROR, &[message.as_bytes()])?;
                return Ok(());
            }
        };
        protocol::write_frame(&mut output, protocol::READY, &[&serde_json::to_vec(&info)?])?;
        while let Some((kind, len)) = protocol::read_header(&mut input)? {
            match kind {
                protocol::LOAD => {
                    let dataset = load(&mut input, len)?;
                    if datasets.len() == MAX_DATASETS {
                        datasets.pop_front();
                    }
                    let id = dataset.id;
                    datasets.push_back(dataset);
                    protocol::write_frame(&mut output, protocol::LOADED, &[&id.to_le_bytes()])?;
                }
                protocol::RUN => {
                    let mut payload = vec![0u8; len];
                    input.read_exact(&mut payload)?;
                    let request: RunRequest = serde_json::from_slice(&payload)?;
                    let reply = env.run(&datasets, &request, &mut predictions);
                    match reply {
                        Ok(outcome) => {
                            protocol::write_frame(&mut output, protocol::RESULT, &[&serde_json::to_vec(&outcome)?])?
                        }
                        Err(message) => protocol::write_frame(&mut output, protocol::ERROR, &[message.as_bytes()])?,
                    }
                }
                other => return Err(io::Error::new(io::ErrorKind::InvalidData, format!("unknown frame kind {other}"))),
            }
        }
        Ok(())
    })
}

/// Reads a LOAD payload straight into a mapping of its own.
fn load(input: &mut File, len: usize) -> io::Result<Dataset> {
    let mut region = memmap2::MmapMut::map_anon(len.max(1))?;
    input.read_exact(&mut region[..len])?;
    let header = protocol::decode_load(&region[..len])?;
    let (mut obs_start, mut pred_start) = (Vec::with_capacity(header.agents.len()), Vec::new());
    let (mut o, mut p) = (0, 0);
    for &a in &header.agents {
        obs_start.push(o);
        pred_start.push(p);
        o += a as usize * header.shape.obs_floats();
        p += a as usize * header.shape.fut_floats();
    }
    Ok(Dataset {
        id: header.id,
        shape: header.shape,
        region,
        obs_offset: header.obs_offset,
        agents: header.agents,
        obs_start,
        pred_start,
        origins: header.origins,
    })
}

/// What every child of this worker gets: the sandbox on offer, the paths it may read, its view of
/// the filesystem and the ids it runs as.
#[derive(Clone)]
pub(crate) struct Confinement {
    pub offer: Protections,
    pub policy: Policy,
    pub view: View,
    pub ids: Ids,
}

struct Env {
    confinement: Confinement,
    tmp_base: PathBuf,
    counter: u64,
    zygote: OwnedFd,
}

/// Forks the zygote (see `zygote.rs`) and returns the worker's end of its socket.
fn start_zygote(py: Python<'_>, runner: &Bound<'_, PyModule>, confinement: &Confinement) -> io::Result<OwnedFd> {
    let (ours, theirs) = zygote::socketpair()?;
    // SAFETY: this process is single-threaded and holds the GIL; PyOS_BeforeFork/AfterFork_* keep the
    // interpreter's locks consistent. The zygote never returns from zygote::serve.
    let pid = unsafe {
        pyo3::ffi::PyOS_BeforeFork();
        let pid = libc::fork();
        if pid == 0 {
            pyo3::ffi::PyOS_AfterFork_Child();
            // Dies with the worker; keeps only its socket (as fd 3) and the standard fds.
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong);
            if libc::dup2(theirs.as_raw_fd(), 3) < 0 {
                SetupStep::Fds.exit();
            }
            sys::close_from(4);
            let sock = OwnedFd::from_raw_fd(3);
            zygote::serve(py, runner, confinement, sock);
        }
        pyo3::ffi::PyOS_AfterFork_Parent();
        pid
    };
    if pid < 0 {
        return Err(io::Error::last_os_error());
    }
    drop(theirs);
    Ok(ours)
}

fn start_python<'py>(py: Python<'py>, tmp_base: &Path) -> Result<(Bound<'py, PyModule>, Confinement), String> {
    let describe = |e: PyErr| {
        let path = std::env::var("PYTHONPATH").unwrap_or_default();
        format!(
            "{e} (the worker's Python needs numpy; PYTHONPATH={path:?}; run scripts/bootstrap or set TRAJEVO_PYTHONPATH)"
        )
    };
    py.import("numpy").map_err(describe)?;
    let source = CString::new(RUNNER_SOURCE).expect("runner source has no NUL");
    let runner = PyModule::from_code(py, &source, c"trajevo_runner.py", c"trajevo_runner").map_err(describe)?;
    let offline = CString::new(OFFLINE_SOURCE).expect("offline source has no NUL");
    PyModule::from_code(py, &offline, c"trajevo_offline.py", c"trajevo_offline").map_err(describe)?;
    // The interpreter's own paths are what a sandboxed child may read.
    let paths: Vec<String> = py
        .eval(c"[__import__('sys').prefix, __import__('sys').base_prefix, __import__('sys').exec_prefix, *__import__('sys').path]", None, None)
        .and_then(|v| v.extract())
        .map_err(describe)?;
    let mut read: Vec<PathBuf> = ["/usr", "/lib", "/lib64", "/lib32", "/libx32"].iter().map(PathBuf::from).collect();
    read.extend(paths.iter().map(PathBuf::from));
    let view = View::prepare(&tmp_base.join("view"), &read)
        .map_err(|e| format!("cannot lay out the candidates' filesystem view in {}: {e}", tmp_base.display()))?;
    let policy = Policy::new(&paths.iter().map(PathBuf::from).collect::<Vec<_>>());
    let ids = Ids::choose(false, false);
    Ok((runner, Confinement { offer: sandbox::probe(), policy, view, ids }))
}

impl Env {
    /// Tries the strongest isolation first and keeps the first that works in a real child; says why
    /// the stronger ones did not.
    fn probe_namespaces(&mut self, py: Python<'_>, predictions: &mut memmap2::MmapMut) -> Result<WorkerInfo, String> {
        // SAFETY: a plain id getter.
        let root = unsafe { libc::geteuid() } == 0;
        let all = Namespaces { user: true, mount: true, ipc: true, uts: true, net: true, pid: true };
        let mut attempts = vec![(all, Ids::choose(true, root))];
        if root {
            // Root of a user namespace of its own may not map `nobody`: map itself instead.
            attempts.push((all, Ids::choose(true, false)));
            attempts.push((Namespaces { user: false, ..all }, Ids::choose(false, false)));
        }
        attempts.push((Namespaces::default(), Ids::choose(false, false)));
        let base = sandbox::probe();
        let mut notes = Vec::new();
        let mut probe_paths = vec!["/proc/self/status".to_string(), "/etc/shadow".to_string()];
        if let Some(extra) = std::env::var_os("TRAJEVO_PROBE_PATHS") {
            probe_paths.extend(std::env::split_paths(&extra).map(|p| p.display().to_string()));
        }
        for (namespaces, ids) in attempts {
            self.confinement.ids = ids;
            self.confinement.offer = Protections { namespaces, unprivileged: true, ..base.clone() };
            let request = RunRequest {
                job: Job::Probe { paths: probe_paths.clone() },
                timeout_ms: 10_000,
                wall_timeout_ms: 20_000,
                timeout_note: None,
                memory_bytes: 4 << 30,
                max_capture_bytes: 4096,
                max_output_bytes: 1 << 20,
            };
            match self.run(&VecDeque::new(), &request, predictions) {
                Ok(RunOutcome { sandbox: Some(report), .. }) => {
                    let mut offer = self.confinement.offer.clone();
                    offer.notes = notes;
                    let numpy: String = py
                        .import("numpy")
                        .and_then(|m| m.getattr("__version__"))
                        .and_then(|v| v.extract())
                        .unwrap_or_default();
                    self.confinement.offer.notes = offer.notes.clone();
                    return Ok(WorkerInfo {
                        python: Python::version_str().to_string(),
                        numpy,
                        pid: std::process::id(),
                        protections: offer,
                        candidate: report,
                    });
                }
                Ok(outcome) => notes.push(format!(
                    "{} unavailable: {}",
                    describe_attempt(&namespaces, &ids),
                    outcome.failure.map(|f| f.message).unwrap_or_else(|| "no report".into())
                )),
                Err(message) => notes.push(format!("{}: {message}", describe_attempt(&namespaces, &ids))),
            }
        }
        Err(format!("no sandbox configuration could run a child here: {}", notes.join("; ")))
    }

    /// Has the zygote fork a child for the job and supervises it (rounds, timeout, output capture)
    /// until the zygote reaped it. `Err` is an evaluator-side problem (not the candidate's), sent back
    /// as an ERROR frame.
    fn run(
        &mut self,
        datasets: &VecDeque<Dataset>,
        request: &RunRequest,
        predictions: &mut memmap2::MmapMut,
    ) -> Result<RunOutcome, String> {
        let mut plan = None;
        if let Job::Candidate { dataset, samples, one_scene_per_round, .. } = &request.job {
            let dataset = datasets
                .iter()
                .find(|d| d.id == *dataset)
                .ok_or_else(|| format!("dataset {dataset} is not loaded in this worker"))?;
            let samples = *samples as usize;
            let total_agents: usize = dataset.agents.iter().map(|&a| a as usize).sum();
            let needed = samples * total_agents * dataset.shape.fut_floats() * 4;
            if needed > predictions.len() {
                return Err(format!(
                    "the predictions need {needed} bytes but the output buffer holds {}; raise the evaluator's output capacity",
                    predictions.len()
                ));
            }
            let origins = if *one_scene_per_round { None } else { dataset.origins.as_deref() };
            let rounds = schedule::rounds(dataset.agents.len(), origins, dataset.shape.seq_len() as u32);
            plan = Some(Plan::new(dataset, rounds, samples).map_err(|e| format!("round buffer: {e}"))?);
        }
        self.counter += 1;
        let dir = self.tmp_base.join(format!("candidate-{}", self.counter));
        // Removed when this returns (the child is reaped by then), by the worker, not the zygote: its
        // entries are names the candidate chose.
        let _remove = RemoveOnDrop(&dir);
        let pipe = |what: &str| sys::pipe().map_err(|e| format!("pipe ({what}): {e}"));
        let (go_r, go_w) = pipe("rounds")?;
        let (done_r, done_w) = pipe("messages")?;
        let (ctl_r, ctl_w) = pipe("control")?;
        let (map_r, map_w) = pipe("id maps")?;
        let (capture_r, capture_w) = pipe("capture")?;
        let order = zygote::Order {
            dir: dir.clone(),
            scratch: plan.as_ref().map(|p| p.layout()),
            offer: self.confinement.offer.clone(),
            ids: self.confinement.ids,
        };
        // The job goes to the child in a memfd the zygote passes on unread (see zygote.rs).
        let job = sys::job_memfd(&serde_json::to_vec(request).expect("a request serialises"))
            .map_err(|e| format!("memfd (job): {e}"))?;
        let mut fds = vec![
            go_r.as_raw_fd(),
            done_w.as_raw_fd(),
            ctl_w.as_raw_fd(),
            map_r.as_raw_fd(),
            capture_w.as_raw_fd(),
            job.as_raw_fd(),
        ];
        if let Some(p) = &plan {
            fds.push(p.memfd.as_raw_fd());
        }
        let started = Instant::now();
        let body = serde_json::to_vec(&order).expect("an order serialises");
        zygote::send(&self.zygote, &body, &fds).map_err(|e| format!("the zygote is gone ({e})"))?;
        drop((go_r, done_w, ctl_w, map_r, capture_w, job));
        let pid = match zygote::recv(&self.zygote, 4096) {
            Ok(Some((answer, _))) => match zygote::parse_answer(&answer) {
                Ok(zygote::Answer::Forked(pid)) => pid,
                Ok(zygote::Answer::Failed(message)) => return Err(message),
                Ok(zygote::Answer::Reaped(_)) | Err(_) => return Err("the zygote answered out of turn".into()),
            },
            Ok(None) => return Err("the zygote is gone".into()),
            Err(e) => return Err(format!("the zygote is gone ({e})")),
        };
        let ends = Ends { go: go_w, done: done_r, ctl: ctl_r, map: Some(map_w), capture: capture_r };
        // Without a PID namespace the child is the candidate; with one, its supervisor names the
        // candidate process right after forking it.
        let cpu = if self.confinement.offer.namespaces.pid { CpuClock::default() } else { CpuClock::of(pid) };
        Supervisor {
            pid,
            request,
            confinement: &self.confinement,
            zygote: &self.zygote,
            plan: plan.as_mut(),
            output: predictions,
            started,
            cpu,
        }
        .run(ends)
    }
}

/// Removes a candidate's folder when dropped.
struct RemoveOnDrop<'p>(&'p Path);

impl Drop for RemoveOnDrop<'_> {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(self.0);
    }
}

fn describe_attempt(ns: &Namespaces, ids: &Ids) -> String {
    match (ns.user, ns.mount) {
        (true, _) if ids.privileged_map => {
            "user namespace (uid mapped onto nobody) with mount, IPC, UTS, network and PID namespaces".into()
        }
        (true, _) => {
            "user namespace (uid mapped onto the worker's own) with mount, IPC, UTS, network and PID namespaces".into()
        }
        (false, true) => "mount, IPC, UTS, network and PID namespaces without a user namespace".into(),
        (false, false) => "no namespaces".into(),
    }
}

/// A candidate's rounds and the buffer they travel through.
struct Plan<'d> {
    dataset: &'d Dataset,
    rounds: Vec<Vec<u32>>,
    samples: usize,
    /// A fresh memfd per candidate (a reused one would hold the last candidate's last round).
    memfd: OwnedFd,
    map: memmap2::MmapMut,
    obs_at: usize,
    pred_at: usize,
}

impl<'d> Plan<'d> {
    fn new(dataset: &'d Dataset, rounds: Vec<Vec<u32>>, samples: usize) -> io::Result<Plan<'d>> {
        let agents = |r: &Vec<u32>| r.iter().map(|&s| dataset.agents[s as usize] as usize).sum::<usize>();
        let max_scenes = rounds.iter().map(Vec::len).max().unwrap_or(0);
        let max_agents = rounds.iter().map(agents).max().unwrap_or(0);
        // Header: the round's scene count and agents (u32 each), padded to 64 bytes.
        let obs_at = (1 + max_scenes).div_ceil(16) * 16;
        let pred_at = obs_at + max_agents * dataset.shape.obs_floats();
        let floats = pred_at + max_agents * samples * dataset.shape.fut_floats();
        let memfd = sys::memfd("trajevo-round", (floats * 4).max(4096) as u64)?;
        // SAFETY: a shared mapping of a memfd this worker created and sized.
        let map = unsafe { memmap2::MmapOptions::new().len((floats * 4).max(4096)).map_mut(&memfd)? };
        Ok(Plan { dataset, rounds, samples, memfd, map, obs_at, pred_at })
    }

    fn layout(&self) -> ScratchLayout {
        let shape = self.dataset.shape;
        ScratchLayout {
            len: self.map.len(),
            obs_at: self.obs_at,
            pred_at: self.pred_at,
            obs_len: shape.obs_len,
            fut_len: shape.fut_len,
        }
    }

    fn floats(&mut self) -> &mut [f32] {
        let len = self.map.len() / 4;
        // SAFETY: page-aligned mapping; any bits are a valid f32.
        unsafe { std::slice::from_raw_parts_mut(self.map.as_mut_ptr().cast::<f32>(), len) }
    }

    fn scenes(&self) -> usize {
        self.dataset.agents.len()
    }

    /// Puts round `r`'s observations (and its header) into the buffer, and marks its predictions
    /// unwritten.
    fn deliver(&mut self, r: usize) {
        let dataset = self.dataset;
        let (obs_at, pred_at, samples, round) = (self.obs_at, self.pred_at, self.samples, self.rounds[r].clone());
        let (obs_floats, track_floats) = (dataset.shape.obs_floats(), dataset.shape.fut_floats());
        let floats = self.floats();
        let agents: usize = round.iter().map(|&s| dataset.agents[s as usize] as usize).sum();
        floats[pred_at..pred_at + agents * samples * track_floats].fill(f32::from_bits(UNWRITTEN));
        floats[0] = f32::from_bits(round.len() as u32);
        let mut at = obs_at;
        for (i, &s) in round.iter().enumerate() {
            let a = dataset.agents[s as usize];
            floats[1 + i] = f32::from_bits(a);
            let start = dataset.obs_start[s as usize];
            let n = a as usize * obs_floats;
            floats[at..at + n].copy_from_slice(&dataset.obs()[start..start + n]);
            at += n;
        }
    }

    /// Copies round `r`'s predictions into the output buffer (out of the child's reach) and checks
    /// them: `Err` names the first non-finite value.
    fn commit(&mut self, r: usize, output: &mut [f32]) -> Result<(), Failure> {
        let (dataset, samples, pred_at, round) = (self.dataset, self.samples, self.pred_at, self.rounds[r].clone());
        let (fut_len, track_floats) = (dataset.shape.fut_len, dataset.shape.fut_floats());
        let floats = self.floats();
        let mut at = pred_at;
        for &s in &round {
            let a = dataset.agents[s as usize] as usize;
            let n = samples * a * track_floats;
            let dst_start = dataset.pred_start[s as usize] * samples;
            let dst = &mut output[dst_start..dst_start + n];
            dst.copy_from_slice(&floats[at..at + n]);
            at += n;
            if let Some(i) = dst.iter().position(|v| !v.is_finite()) {
                let (sample, agent, step, coord) =
                    (i / (a * track_floats), (i / track_floats) % a, (i / COORDS) % fut_len, i % COORDS);
                if dst[i].to_bits() == UNWRITTEN {
                    return Err(Failure {
                        kind: FailureKind::BadOutput,
                        message: format!(
                            "scene {s}: committed without a prediction (nothing was written at [sample, agent, step, coord] = [{sample}, {agent}, {step}, {coord}])"
                        ),
                    });
                }
                return Err(Failure {
                    kind: FailureKind::NonFinite,
                    message: format!(
                        "scene {s}: prediction is not finite (as float32) at [sample, agent, step, coord] = [{sample}, {agent}, {step}, {coord}]: {}",
                        dst[i]
                    ),
                });
            }
        }
        Ok(())
    }
}

/// The worker's ends of a child's pipes.
struct Ends {
    go: OwnedFd,
    done: OwnedFd,
    ctl: OwnedFd,
    map: Option<OwnedFd>,
    capture: OwnedFd,
}

struct Stream {
    fd: OwnedFd,
    open: bool,
    kept: Vec<u8>,
    total: u64,
    limit: usize,
}

impl Stream {
    fn new(fd: OwnedFd, limit: usize) -> io::Result<Stream> {
        sys::set_nonblocking(&fd)?;
        Ok(Stream { fd, open: true, kept: Vec::new(), total: 0, limit })
    }

    /// Reads what is available; keeps up to `limit` bytes and counts the rest.
    fn drain(&mut self) {
        let mut buf = [0u8; 65536];
        while self.open {
            // SAFETY: read into a stack buffer from an fd we own.
            let n = unsafe { libc::read(self.fd.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len()) };
            if n == 0 {
                self.open = false;
            } else if n < 0 {
                let err = io::Error::last_os_error();
                match err.kind() {
                    io::ErrorKind::WouldBlock => return,
                    io::ErrorKind::Interrupted => continue,
                    _ => self.open = false,
                }
            } else {
                let n = n as usize;
                self.total += n as u64;
                let room = self.limit.saturating_sub(self.kept.len());
                self.kept.extend_from_slice(&buf[..n.min(room)]);
            }
        }
    }
}

/// A message from the child, parsed off the front of `buf`.
enum Message {
    Ready,
    Commit,
    Failed(Vec<u8>),
    Result(Vec<u8>),
}

/// `Ok(None)`: incomplete, wait for more bytes. `Err`: not our protocol.
fn parse_message(buf: &mut Vec<u8>) -> Result<Option<Message>, String> {
    let Some(&tag) = buf.first() else { return Ok(None) };
    match tag {
        b'R' | b'C' => {
            buf.remove(0);
            Ok(Some(if tag == b'R' { Message::Ready } else { Message::Commit }))
        }
        b'F' | b'T' => {
            if buf.len() < 5 {
                return Ok(None);
            }
            let len = u32::from_le_bytes(buf[1..5].try_into().expect("4 bytes")) as usize;
            if len > MAX_MESSAGE_BYTES {
                return Err(format!("a message of {len} bytes"));
            }
            if buf.len() < 5 + len {
                return Ok(None);
            }
            let body = buf[5..5 + len].to_vec();
            buf.drain(..5 + len);
            Ok(Some(if tag == b'F' { Message::Failed(body) } else { Message::Result(body) }))
        }
        other => Err(format!("an unknown message byte {other:#04x}")),
    }
}

/// The failure report the runner writes (python/trajevo_runner.py).
#[derive(serde::Deserialize)]
struct Reported {
    /// A string, not a [`FailureKind`]: a kind the executor does not know is still a report (of a
    /// Python error), not a broken protocol.
    kind: Option<String>,
    #[serde(default)]
    message: String,
    scene: Option<usize>,
}

/// The transform result (python/trajevo_offline.py).
#[derive(serde::Deserialize)]
struct Transformed {
    ok: bool,
    source: Option<String>,
    kind: Option<FailureKind>,
    message: Option<String>,
}

/// Which bound stopped a candidate that was still working.
#[derive(Debug, Clone, Copy, PartialEq)]
enum TimeBound {
    /// Its CPU time reached the limit.
    Cpu,
    /// The wall clock reached the cap (`WALL_FACTOR` × the CPU limit): it was not computing.
    Wall,
}

/// A timeout's message: which bound, the CPU and wall time used, the limit and how it was computed,
/// how far the candidate got and its CPU time per scene on the rounds it committed (the worker reads
/// the candidate's CPU clock at each round's delivery and commit), e.g. `timeout: CPU limit reached
/// (58.1 s of CPU in 61.2 s; limit 58.0 s of CPU = 25 ms/scene × 2322 scenes): 1204 of 2322 scenes
/// done, 48.2 ms/scene of CPU; the process was killed`.
fn timeout_message(
    request: &RunRequest,
    p: &Progress,
    scenes: usize,
    bound: TimeBound,
    cpu_s: f64,
    wall_s: f64,
) -> String {
    let limit = request.timeout_ms as f64 / 1000.0;
    let how = request.timeout_note.as_ref().map(|note| format!(" = {note}")).unwrap_or_default();
    let done = p.committed_scenes;
    let speed = if done > 0 {
        format!(", {:.1} ms/scene of CPU", p.round_cpu.iter().sum::<f64>() * 1000.0 / done as f64)
    } else {
        match p.in_flight {
            Some((round, since, _)) => {
                format!(" (round {} in flight for {:.1} s)", round + 1, since.elapsed().as_secs_f64())
            }
            None => " (no round delivered)".to_string(),
        }
    };
    let what = match bound {
        TimeBound::Cpu => {
            format!("CPU limit reached ({cpu_s:.1} s of CPU in {wall_s:.1} s; limit {limit:.1} s of CPU{how})")
        }
        TimeBound::Wall => {
            let factor = request.wall_timeout_ms as f64 / request.timeout_ms.max(1) as f64;
            format!(
                "wall-clock cap reached ({wall_s:.1} s with {cpu_s:.1} s of CPU; cap {:.1} s = {} × the CPU limit of \
                 {limit:.1} s{how}; it was sleeping, waiting or starved of CPU)",
                request.wall_timeout_ms as f64 / 1000.0,
                trim_factor(factor)
            )
        }
    };
    format!("timeout: {what}: {done} of {scenes} scenes done{speed}; the process was killed")
}

/// A factor as it was configured (`10`, `2.5`), not as the division of two rounded limits gives it.
fn trim_factor(factor: f64) -> String {
    let s = format!("{factor:.2}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// The candidate process's CPU-time clock, as the worker reads it ([`sys::process_cpu_clock`]):
/// never less than it read before (the last reading stands once the process is gone).
#[derive(Default)]
struct CpuClock {
    clock: Option<libc::clockid_t>,
    last: Duration,
}

impl CpuClock {
    fn of(pid: libc::pid_t) -> CpuClock {
        // Pid 0 would name this worker's own clock.
        CpuClock { clock: (pid > 0).then(|| sys::process_cpu_clock(pid)).flatten(), last: Duration::ZERO }
    }

    fn read(&mut self) -> Duration {
        if let Some(now) = self.clock.and_then(sys::cpu_time) {
            self.last = self.last.max(now);
        }
        self.last
    }
}

/// Kinds a candidate may report about itself; anything else it claims (a timeout, a lost worker) is
/// the worker's to say, and becomes `python_error`.
fn reportable(kind: FailureKind) -> bool {
    use FailureKind::*;
    matches!(kind, SyntaxError | NoFunction | ImportError | PythonError | BadOutput | NonFinite | MemoryLimit)
}

struct Supervisor<'a, 'd> {
    pid: libc::pid_t,
    request: &'a RunRequest,
    confinement: &'a Confinement,
    /// Says when the child was reaped (it is the zygote's child, not ours).
    zygote: &'a OwnedFd,
    plan: Option<&'a mut Plan<'d>>,
    output: &'a mut memmap2::MmapMut,
    started: Instant,
    /// The candidate process's CPU-time clock (known once its supervisor named it).
    cpu: CpuClock,
}

/// Where a candidate's run stands.
#[derive(Default)]
struct Progress {
    ready: bool,
    /// The round delivered and not yet committed, with when it was delivered and the candidate's CPU
    /// time then.
    in_flight: Option<(usize, Instant, Duration)>,
    committed_scenes: usize,
    round_seconds: Vec<f64>,
    /// The CPU time the candidate used during each committed round.
    round_cpu: Vec<f64>,
    /// Its CPU time when it said it was ready (its import done).
    import_cpu: Option<Duration>,
    /// Every round committed and checked.
    finished: bool,
    failure: Option<Failure>,
    result: Option<Vec<u8>>,
    /// How the candidate ended, as its supervisor reported it (PID namespace).
    reported_exit: Option<sys::Reaped>,
    /// When the child must be gone by (set once its work is over).
    exit_by: Option<Instant>,
}

impl Supervisor<'_, '_> {
    fn run(mut self, ends: Ends) -> Result<RunOutcome, String> {
        let request = self.request;
        let cpu_limit = Duration::from_millis(request.timeout_ms);
        let deadline = self.started + Duration::from_millis(request.wall_timeout_ms.max(request.timeout_ms));
        let streams = (|| {
            Ok::<_, io::Error>((
                Stream::new(ends.done, MAX_MESSAGE_BYTES + 64)?,
                Stream::new(ends.ctl, 64)?,
                Stream::new(ends.capture, request.max_capture_bytes)?,
                sys::set_nonblocking(&ends.go),
            ))
        })();
        let (mut done, mut ctl, mut capture) = match streams {
            Ok((d, c, k, Ok(()))) => (d, c, k),
            Ok((_, _, _, Err(e))) | Err(e) => {
                kill_group(self.pid);
                let _ = self.reaped(true);
                return Ok(self.failed(FailureKind::WorkerLost, format!("cannot watch the child: {e}")));
            }
        };
        let go = ends.go;
        let mut map = ends.map;
        let mut p = Progress::default();
        let mut inbox: Vec<u8> = Vec::new();
        let mut ctl_seen = 0usize;
        let mut reaped = None;
        let mut timed_out = None;
        let mut too_loud = false;
        loop {
            let now = Instant::now();
            let cpu = self.cpu.read();
            // A failure or result already reported stands. The CPU limit covers the whole process, its
            // exit after the last commit included; the wall cap only a candidate still working.
            if cpu >= cpu_limit && p.failure.is_none() && p.result.is_none() {
                timed_out = Some(TimeBound::Cpu);
                break;
            }
            if now >= deadline {
                if !p.finished && p.failure.is_none() && p.result.is_none() {
                    timed_out = Some(TimeBound::Wall);
                }
                break;
            }
            if p.exit_by.is_some_and(|t| now >= t) {
                break;
            }
            if capture.total > request.max_output_bytes {
                too_loud = true;
                break;
            }
            let until = p.exit_by.map_or(deadline, |t| t.min(deadline.max(now)));
            // Wake in time to see the CPU limit reached: a candidate uses at most one second of CPU
            // per second per core, so half the CPU left (in wall time) is early enough on two cores.
            let cpu_left = cpu_limit.saturating_sub(cpu) / 2;
            let wait = until.saturating_duration_since(now).min(cpu_left).min(Duration::from_millis(100));
            let wait_ms = wait.as_millis() as libc::c_int;
            let fd = |s: &Stream| if s.open { s.fd.as_raw_fd() } else { -1 };
            let mut fds = [
                libc::pollfd { fd: fd(&done), events: libc::POLLIN, revents: 0 },
                libc::pollfd { fd: fd(&ctl), events: libc::POLLIN, revents: 0 },
                libc::pollfd { fd: fd(&capture), events: libc::POLLIN, revents: 0 },
                libc::pollfd { fd: self.zygote.as_raw_fd(), events: libc::POLLIN, revents: 0 },
            ];
            // SAFETY: poll on a valid array of pollfds.
            unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, wait_ms.max(1)) };
            // Read only what poll said is ready: a round trip costs few system calls.
            let ready = |i: usize| fds[i].revents != 0;
            if ready(2) {
                capture.drain();
            }
            if ready(1) {
                ctl.drain();
            }
            // The supervisor's channel: 'U' (ids to map), 'G' + pid (the candidate process), 'X' +
            // status + peak RSS + CPU time (how the candidate ended).
            while ctl_seen < ctl.kept.len() {
                match ctl.kept[ctl_seen] {
                    b'U' => {
                        ctl_seen += 1;
                        if let Some(m) = map.take() {
                            if isolate::write_id_maps(self.pid, &self.confinement.ids).is_ok() {
                                child::write_all(m.as_raw_fd(), b"M");
                            }
                        }
                    }
                    b'G' => match sys::parse_candidate_report(&ctl.kept[ctl_seen..]) {
                        Some(pid) => {
                            if self.cpu.clock.is_none() {
                                self.cpu = CpuClock::of(pid);
                            }
                            ctl_seen += sys::CANDIDATE_REPORT_LEN;
                        }
                        None => break,
                    },
                    b'X' => match sys::parse_exit_report(&ctl.kept[ctl_seen..]) {
                        Some(exit) => {
                            p.reported_exit = Some(exit);
                            ctl_seen += sys::EXIT_REPORT_LEN;
                        }
                        None => break,
                    },
                    _ => break,
                }
            }
            if ready(0) {
                done.drain();
            }
            inbox.append(&mut done.kept);
            if p.failure.is_none() && !p.finished && p.result.is_none() {
                if let Err(violation) = self.handle_messages(&mut inbox, &mut p, &go) {
                    p.failure = Some(Failure {
                        kind: FailureKind::PythonError,
                        message: format!("the candidate broke the evaluator's protocol ({violation})"),
                    });
                }
                if (p.failure.is_some() || p.finished || p.result.is_some()) && p.exit_by.is_none() {
                    p.exit_by = Some(Instant::now() + EXIT_GRACE);
                }
            }
            if reaped.is_none() && ready(3) {
                reaped = self.reaped(true)?;
            }
            if reaped.is_some() {
                capture.drain();
                done.drain();
                ctl.drain();
                if let Some(exit) = ctl.kept.get(ctl_seen..).and_then(find_exit_report) {
                    p.reported_exit = Some(exit);
                }
                inbox.append(&mut done.kept);
                if p.failure.is_none() && !p.finished && p.result.is_none() {
                    let _ = self.handle_messages(&mut inbox, &mut p, &go);
                }
                break;
            }
        }
        // The last reading before the kill, for a candidate whose supervisor cannot report any more.
        let live_cpu = self.cpu.read();
        // Kill the child (and, through its PID namespace or group, everything it started).
        kill_group(self.pid);
        let child_exit = match reaped {
            Some(r) => r,
            None => self.reaped(true)?.ok_or("the zygote did not say how the child ended")?,
        };
        // With a PID namespace the child is the candidate's supervisor, and the candidate's own
        // figures are in the supervisor's report (absent when it was killed first).
        let ended = match (self.confinement.offer.namespaces.pid, p.reported_exit) {
            (true, Some(r)) => sys::Reaped { max_rss_kb: r.max_rss_kb.max(child_exit.max_rss_kb), ..r },
            (true, None) => sys::Reaped { cpu_us: 0, ..child_exit },
            (false, _) => child_exit,
        };
        let (exit, max_rss_kb) = (decode_status(ended.status), ended.max_rss_kb);
        let cpu = live_cpu.max(Duration::from_micros(ended.cpu_us));
        let measured = self.cpu.clock.is_some() || ended.cpu_us > 0;
        // The CPU limit is the whole process's: a candidate that went over it after its last commit
        // (between two readings, or in its exit) did not pass either.
        if timed_out.is_none() && cpu >= cpu_limit && p.failure.is_none() && p.result.is_none() && !too_loud {
            timed_out = Some(TimeBound::Cpu);
        }
        let wall_seconds = self.started.elapsed().as_secs_f64();
        let mut outcome = RunOutcome {
            output: String::from_utf8_lossy(&capture.kept).into_owned(),
            output_bytes: capture.total,
            wall_seconds,
            cpu_seconds: measured.then_some(cpu.as_secs_f64()),
            import_cpu_seconds: p.import_cpu.map(|d| d.as_secs_f64()),
            max_rss_kb,
            scenes_done: p.committed_scenes,
            rounds: self.plan.as_ref().map_or(0, |plan| plan.rounds.len()),
            ..RunOutcome::default()
        };
        let scenes = self.plan.as_ref().map_or(0, |plan| plan.scenes());
        outcome.failure = if too_loud {
            Some(Failure {
                kind: FailureKind::OutputLimit,
                message: format!(
                    "wrote more than {} bytes to stdout/stderr; the process was killed (print less)",
                    request.max_output_bytes
                ),
            })
        } else if let Some(bound) = timed_out {
            Some(Failure {
                kind: FailureKind::Timeout,
                message: timeout_message(request, &p, scenes, bound, cpu.as_secs_f64(), wall_seconds),
            })
        } else if p.finished {
            outcome.call_seconds = Some(p.round_seconds.iter().sum());
            if matches!(request.job, Job::Candidate { one_scene_per_round: true, .. }) {
                outcome.scene_seconds = p.round_seconds.clone();
                outcome.scene_cpu_seconds = p.round_cpu.clone();
            }
            None
        } else if let Some(failure) = p.failure.take() {
            Some(failure)
        } else if let Some(body) = p.result.take() {
            match &request.job {
                Job::Probe { .. } => match serde_json::from_slice::<SandboxReport>(&body) {
                    Ok(report) => {
                        outcome.sandbox = Some(report);
                        None
                    }
                    Err(e) => {
                        Some(Failure { kind: FailureKind::WorkerLost, message: format!("bad probe report: {e}") })
                    }
                },
                _ => match serde_json::from_slice::<Transformed>(&body) {
                    Ok(Transformed { ok: true, source: Some(source), .. }) => {
                        outcome.source = Some(source);
                        None
                    }
                    Ok(t) => Some(Failure {
                        kind: t.kind.unwrap_or(FailureKind::PythonError),
                        message: t.message.unwrap_or_default(),
                    }),
                    Err(e) => {
                        Some(Failure { kind: FailureKind::PythonError, message: format!("bad transform result: {e}") })
                    }
                },
            }
        } else {
            Some(exit_failure(exit, p.committed_scenes, scenes))
        };
        if outcome.failure.is_some() {
            outcome.scene = p.in_flight.map(|(r, _, _)| r).and_then(|r| {
                let plan = self.plan.as_ref()?;
                plan.rounds.get(r).and_then(|round| round.first()).map(|&s| s as usize)
            });
        }
        Ok(outcome)
    }

    /// Acts on every complete message in `inbox`. `Err`: the child broke the protocol.
    fn handle_messages(&mut self, inbox: &mut Vec<u8>, p: &mut Progress, go: &OwnedFd) -> Result<(), String> {
        while let Some(message) = parse_message(inbox)? {
            match message {
                Message::Ready => {
                    let Some(plan) = self.plan.as_deref_mut() else { return Err("ready without a job".into()) };
                    if p.ready {
                        return Err("ready twice".into());
                    }
                    p.ready = true;
                    let cpu = self.cpu.read();
                    p.import_cpu = Some(cpu);
                    if plan.rounds.is_empty() {
                        p.finished = true;
                        send(go, END)?;
                        return Ok(());
                    }
                    plan.deliver(0);
                    p.in_flight = Some((0, Instant::now(), cpu));
                    send(go, 0)?;
                }
                Message::Commit => {
                    let Some(plan) = self.plan.as_deref_mut() else { return Err("commit without a job".into()) };
                    let Some((r, since, cpu_since)) = p.in_flight.take() else {
                        return Err("commit before a round".into());
                    };
                    let cpu = self.cpu.read();
                    p.round_seconds.push(since.elapsed().as_secs_f64());
                    p.round_cpu.push(cpu.saturating_sub(cpu_since).as_secs_f64());
                    // SAFETY: the output mapping is page-aligned; only this worker writes it.
                    let output = unsafe {
                        std::slice::from_raw_parts_mut(self.output.as_mut_ptr().cast::<f32>(), self.output.len() / 4)
                    };
                    if let Err(failure) = plan.commit(r, output) {
                        p.in_flight = Some((r, since, cpu_since));
                        p.failure = Some(failure);
                        return Ok(());
                    }
                    p.committed_scenes += plan.rounds[r].len();
                    if r + 1 == plan.rounds.len() {
                        p.finished = true;
                        send(go, END)?;
                        return Ok(());
                    }
                    plan.deliver(r + 1);
                    p.in_flight = Some((r + 1, Instant::now(), self.cpu.read()));
                    send(go, (r + 1) as u32)?;
                }
                Message::Failed(body) => {
                    let reported: Reported =
                        serde_json::from_slice(&body).map_err(|e| format!("a bad failure report: {e}"))?;
                    let global = match (p.in_flight, reported.scene, self.plan.as_deref()) {
                        (Some((r, _, _)), Some(pos), Some(plan)) => plan.rounds[r].get(pos).copied(),
                        _ => None,
                    };
                    let message = match global {
                        Some(s) => format!("scene {s}: {}", reported.message),
                        None => reported.message,
                    };
                    let claimed = reported.kind.unwrap_or_else(|| FailureKind::PythonError.as_str().into());
                    p.failure = Some(match FailureKind::parse(&claimed).filter(|&k| reportable(k)) {
                        Some(kind) => Failure { kind, message },
                        None => Failure {
                            kind: FailureKind::PythonError,
                            message: format!("(reported as {claimed}) {message}"),
                        },
                    });
                    return Ok(());
                }
                Message::Result(body) => {
                    if self.plan.is_some() {
                        return Err("a result message from a candidate".into());
                    }
                    p.result = Some(body);
                    return Ok(());
                }
            }
        }
        Ok(())
    }

    /// The zygote's word that the child was reaped: `Ok(None)` while it runs (`block = false`).
    fn reaped(&self, block: bool) -> Result<Option<sys::Reaped>, String> {
        if !block {
            let mut fd = libc::pollfd { fd: self.zygote.as_raw_fd(), events: libc::POLLIN, revents: 0 };
            // SAFETY: poll on one valid pollfd, without waiting.
            if unsafe { libc::poll(&mut fd, 1, 0) } <= 0 {
                return Ok(None);
            }
        }
        match zygote::recv(self.zygote, 64) {
            Ok(Some((answer, _))) => match zygote::parse_answer(&answer) {
                Ok(zygote::Answer::Reaped(reaped)) => Ok(Some(reaped)),
                _ => Err("the zygote answered out of turn".into()),
            },
            Ok(None) => Err("the zygote is gone".into()),
            Err(e) => Err(format!("the zygote is gone ({e})")),
        }
    }

    fn failed(&self, kind: FailureKind, message: String) -> RunOutcome {
        RunOutcome {
            failure: Some(Failure { kind, message }),
            wall_seconds: self.started.elapsed().as_secs_f64(),
            ..RunOutcome::default()
        }
    }
}

/// The exit report among the supervisor's messages in `bytes` (read after the child was reaped: the
/// candidate report and the id-map request before it no longer matter).
fn find_exit_report(mut bytes: &[u8]) -> Option<sys::Reaped> {
    loop {
        match bytes.first()? {
            b'U' => bytes = &bytes[1..],
            b'G' => bytes = bytes.get(sys::CANDIDATE_REPORT_LEN..)?,
            b'X' => return sys::parse_exit_report(bytes),
            _ => return None,
        }
    }
}

/// Tells the child which round to run (or [`END`]). The pipe is non-blocking: a child that does not
/// read its rounds while committing breaks the protocol (it must never block the worker).
fn send(go: &OwnedFd, round: u32) -> Result<(), String> {
    let bytes = round.to_le_bytes();
    // SAFETY: write from a valid 4-byte buffer to an fd we own.
    let n = unsafe { libc::write(go.as_raw_fd(), bytes.as_ptr().cast(), 4) };
    if n == 4 { Ok(()) } else { Err("it does not read its rounds".into()) }
}

fn decode_status(status: i32) -> ExitStatus {
    if libc::WIFSIGNALED(status) {
        ExitStatus::Signaled(libc::WTERMSIG(status))
    } else {
        ExitStatus::Exited(libc::WEXITSTATUS(status))
    }
}

fn exit_failure(exit: ExitStatus, done: usize, scenes: usize) -> Failure {
    let progress = if scenes > 0 { format!(" after {done} of {scenes} scenes") } else { String::new() };
    match exit {
        ExitStatus::Signaled(libc::SIGXCPU) => Failure {
            kind: FailureKind::CpuLimit,
            message: format!("CPU-time limit reached (SIGXCPU){progress}; the candidate computes too long"),
        },
        ExitStatus::Signaled(sig) => Failure {
            kind: FailureKind::Crashed,
            message: format!("the candidate's process was killed by {}{progress}", sys::signal_name(sig)),
        },
        ExitStatus::Exited(code) if code == SetupStep::Sandbox.code() => Failure {
            kind: FailureKind::WorkerLost,
            message: "the sandbox (Landlock or seccomp) could not be applied; the candidate was not run".into(),
        },
        ExitStatus::Exited(code) if SETUP_CODES.contains(&code) => Failure {
            kind: FailureKind::WorkerLost,
            message: format!(
                "the candidate's process could not be set up (step {code}: {}); this is an evaluator problem",
                SetupStep::from_code(code).map_or("set-up", SetupStep::describe)
            ),
        },
        ExitStatus::Exited(code) => Failure {
            kind: FailureKind::Exited,
            message: format!(
                "the candidate's process exited with status {code}{progress} before reporting a result (os._exit?)"
            ),
        },
    }
}

fn kill_group(pid: libc::pid_t) {
    // SAFETY: signals our own child's process group (ESRCH when it is already gone).
    unsafe { libc::kill(-pid, libc::SIGKILL) };
}
