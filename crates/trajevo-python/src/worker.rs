//! The worker process: a warm embedded CPython (numpy imported, BLAS on one thread) that forks one
//! child per candidate. It stays single-threaded and never runs candidate code itself.

use std::collections::VecDeque;
use std::ffi::CString;
use std::fs::File;
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use pyo3::prelude::*;
use pyo3::types::PyModule;

use crate::protocol::{self, RunOutcome, RunRequest, WorkerInfo};
use crate::sandbox::{self, Policy, Protections};
use crate::sys::{self, ExitStatus, OUTPUT_FD};
use crate::{Failure, FailureKind, child};

const RUNNER_SOURCE: &str = include_str!("../../../python/trajevo_runner.py");
const OFFLINE_SOURCE: &str = include_str!("../../../python/trajevo_offline.py");
/// Splits a worker keeps loaded; the parent mirrors this rule to know what is loaded.
pub(crate) const MAX_DATASETS: usize = 8;
/// Status JSON larger than this is not read further (a candidate may write to the status pipe).
const MAX_STATUS_BYTES: usize = 4 << 20;

pub(crate) struct Dataset {
    pub id: u64,
    pub agents: Vec<u32>,
    pub obs: Vec<f32>,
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
        let (runner, confinement) = match start_python(py) {
            Ok((runner, info, confinement)) => {
                protocol::write_frame(&mut output, protocol::READY, &[&serde_json::to_vec(&info)?])?;
                (runner, confinement)
            }
            Err(message) => {
                protocol::write_frame(&mut output, protocol::ERROR, &[message.as_bytes()])?;
                return Ok(());
            }
        };
        let mut datasets: VecDeque<Dataset> = VecDeque::new();
        let mut counter = 0u64;
        while let Some((kind, payload)) = protocol::read_frame(&mut input)? {
            match kind {
                protocol::LOAD => {
                    let (id, agents, obs) = protocol::decode_load(&payload)?;
                    if datasets.len() == MAX_DATASETS {
                        datasets.pop_front();
                    }
                    datasets.push_back(Dataset { id, agents, obs });
                    protocol::write_frame(&mut output, protocol::LOADED, &[&id.to_le_bytes()])?;
                }
                protocol::RUN => {
                    let request: RunRequest = serde_json::from_slice(&payload)?;
                    counter += 1;
                    let none = Dataset { id: 0, agents: Vec::new(), obs: Vec::new() };
                    let dataset = if request.transform.is_some() {
                        Some(&none)
                    } else {
                        datasets.iter().find(|d| d.id == request.dataset)
                    };
                    let reply = match dataset {
                        None => Err(format!("dataset {} is not loaded in this worker", request.dataset)),
                        Some(dataset) => {
                            run_candidate(py, &runner, &confinement, dataset, &request, capacity, &tmp_base, counter)
                        }
                    };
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

/// What every child of this worker gets: the sandbox on offer and the paths it may read.
pub(crate) struct Confinement {
    pub offer: Protections,
    pub policy: Policy,
}

fn start_python(py: Python<'_>) -> Result<(Bound<'_, PyModule>, WorkerInfo, Confinement), String> {
    let describe = |e: PyErr| {
        let path = std::env::var("PYTHONPATH").unwrap_or_default();
        format!(
            "{e} (the worker's Python needs numpy; PYTHONPATH={path:?}; run scripts/bootstrap or set TRAJEVO_PYTHONPATH)"
        )
    };
    let numpy = py.import("numpy").map_err(describe)?;
    let numpy_version: String = numpy.getattr("__version__").and_then(|v| v.extract()).map_err(describe)?;
    let source = CString::new(RUNNER_SOURCE).expect("runner source has no NUL");
    let runner = PyModule::from_code(py, &source, c"trajevo_runner.py", c"trajevo_runner").map_err(describe)?;
    let offline = CString::new(OFFLINE_SOURCE).expect("offline source has no NUL");
    PyModule::from_code(py, &offline, c"trajevo_offline.py", c"trajevo_offline").map_err(describe)?;
    // The interpreter's own paths are what a sandboxed child may read.
    let paths: Vec<String> = py
        .eval(c"[__import__('sys').prefix, __import__('sys').base_prefix, __import__('sys').exec_prefix, *__import__('sys').path]", None, None)
        .and_then(|v| v.extract())
        .map_err(describe)?;
    let offer = sandbox::probe();
    let confinement =
        Confinement { offer: offer.clone(), policy: Policy::new(&paths.iter().map(PathBuf::from).collect::<Vec<_>>()) };
    let info = WorkerInfo {
        python: Python::version_str().to_string(),
        numpy: numpy_version,
        pid: std::process::id(),
        protections: offer,
    };
    Ok((runner, info, confinement))
}

/// Forks a child for the candidate, supervises it (timeout, output capture) and reaps it. `Err` is an
/// evaluator-side problem (not the candidate's), sent back as an ERROR frame.
#[allow(clippy::too_many_arguments)]
fn run_candidate(
    py: Python<'_>,
    runner: &Bound<'_, PyModule>,
    confinement: &Confinement,
    dataset: &Dataset,
    request: &RunRequest,
    capacity: u64,
    tmp_base: &Path,
    counter: u64,
) -> Result<RunOutcome, String> {
    let total_agents: u64 = dataset.agents.iter().map(|&a| a as u64).sum();
    let needed = request.samples as u64 * total_agents * 24 * 4;
    if needed > capacity {
        return Err(format!(
            "the predictions need {needed} bytes but the output buffer holds {capacity}; raise the evaluator's output capacity"
        ));
    }
    let dir = tmp_base.join(format!("candidate-{counter}"));
    std::fs::create_dir(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let pipes = sys::pipe().and_then(|status| Ok((status, sys::pipe()?)));
    let ((status_r, status_w), (capture_r, capture_w)) = pipes.map_err(|e| format!("pipe: {e}"))?;
    let zygote = std::process::id() as libc::pid_t;
    let started = Instant::now();

    // SAFETY: this process is single-threaded and holds the GIL; PyOS_BeforeFork/AfterFork_* keep the
    // interpreter's locks consistent on both sides. The child never returns from child::main.
    let pid = unsafe {
        pyo3::ffi::PyOS_BeforeFork();
        let pid = libc::fork();
        if pid == 0 {
            pyo3::ffi::PyOS_AfterFork_Child();
            let fds = child::Fds { status: &status_w, capture: &capture_w };
            child::main(py, runner, confinement, dataset, request, needed as usize, fds, &dir, zygote);
        }
        pyo3::ffi::PyOS_AfterFork_Parent();
        pid
    };
    if pid < 0 {
        let _ = std::fs::remove_dir_all(&dir);
        return Err(format!("fork: {}", io::Error::last_os_error()));
    }
    // Also set the group from this side, so killpg works even before the child ran a single instruction.
    // SAFETY: setpgid on our own child.
    unsafe { libc::setpgid(pid, pid) };
    drop((status_w, capture_w));

    let supervised = supervise(pid, status_r, capture_r, request, started);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(supervised)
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

fn supervise(
    pid: libc::pid_t,
    status_r: OwnedFd,
    capture_r: OwnedFd,
    request: &RunRequest,
    started: Instant,
) -> RunOutcome {
    let deadline = started + Duration::from_millis(request.timeout_ms);
    let (mut status, mut capture) =
        match (Stream::new(status_r, MAX_STATUS_BYTES), Stream::new(capture_r, request.max_capture_bytes)) {
            (Ok(s), Ok(c)) => (s, c),
            (Err(e), _) | (_, Err(e)) => {
                kill_group(pid);
                let _ = sys::wait(pid, true);
                return failed(FailureKind::WorkerLost, format!("cannot watch the child: {e}"), started);
            }
        };
    let mut reaped = None;
    let mut timed_out = false;
    let mut too_loud = false;
    while status.open || capture.open {
        let now = Instant::now();
        if now >= deadline {
            timed_out = true;
            break;
        }
        if capture.total > request.max_output_bytes {
            too_loud = true;
            break;
        }
        // The child normally closes both pipes by exiting; a grandchild may keep them open, so look
        // at the child itself every 100 ms too.
        let wait_ms = (deadline - now).as_millis().min(100) as libc::c_int;
        let mut fds = [
            libc::pollfd { fd: if status.open { status.fd.as_raw_fd() } else { -1 }, events: libc::POLLIN, revents: 0 },
            libc::pollfd {
                fd: if capture.open { capture.fd.as_raw_fd() } else { -1 },
                events: libc::POLLIN,
                revents: 0,
            },
        ];
        // SAFETY: poll on a valid array of two pollfds.
        unsafe { libc::poll(fds.as_mut_ptr(), 2, wait_ms.max(1)) };
        status.drain();
        capture.drain();
        if reaped.is_none() {
            reaped = sys::wait(pid, false).ok().flatten();
        }
        if reaped.is_some() {
            status.drain();
            capture.drain();
            break;
        }
    }
    // Kill the child (on timeout) and anything it left in its process group.
    kill_group(pid);
    let (exit, max_rss_kb) =
        match reaped.map(Ok).unwrap_or_else(|| sys::wait(pid, true).map(|r| r.expect("blocking wait"))) {
            Ok(r) => r,
            Err(e) => return failed(FailureKind::WorkerLost, format!("wait: {e}"), started),
        };
    let wall_seconds = started.elapsed().as_secs_f64();
    let mut outcome = RunOutcome {
        output: String::from_utf8_lossy(&capture.kept).into_owned(),
        output_bytes: capture.total,
        wall_seconds,
        max_rss_kb,
        ..RunOutcome::default()
    };
    let report: Option<ChildStatus> = serde_json::from_slice(&status.kept).ok();
    if let Some(r) = &report {
        outcome.scenes_done = r.scenes_done;
        outcome.scene = r.scene;
        outcome.source = r.source.clone();
        outcome.scene_seconds = r.scene_seconds.clone().unwrap_or_default();
    }
    outcome.failure = if timed_out {
        Some(Failure {
            kind: FailureKind::Timeout,
            message: format!(
                "no result within the {:.1} s timeout; the process was killed",
                request.timeout_ms as f64 / 1000.0
            ),
        })
    } else if too_loud {
        Some(Failure {
            kind: FailureKind::OutputLimit,
            message: format!(
                "wrote more than {} bytes to stdout/stderr; the process was killed (print less)",
                request.max_output_bytes
            ),
        })
    } else if let Some(r) = report {
        if r.ok {
            outcome.call_seconds = r.call_seconds;
            None
        } else {
            let kind = r.kind.unwrap_or(FailureKind::PythonError);
            Some(Failure { kind, message: r.message.unwrap_or_default() })
        }
    } else {
        Some(match exit {
            ExitStatus::Signaled(libc::SIGXCPU) => Failure {
                kind: FailureKind::CpuLimit,
                message: "CPU-time limit reached (SIGXCPU); the candidate computes too long".into(),
            },
            ExitStatus::Signaled(sig) => Failure {
                kind: FailureKind::Crashed,
                message: format!("the candidate's process was killed by {}", sys::signal_name(sig)),
            },
            ExitStatus::Exited(115) => Failure {
                kind: FailureKind::WorkerLost,
                message: "the sandbox (Landlock or seccomp) could not be applied; the candidate was not run".into(),
            },
            ExitStatus::Exited(code @ 111..=114) => Failure {
                kind: FailureKind::WorkerLost,
                message: format!(
                    "the candidate's process could not be set up (step {code}); this is an evaluator problem"
                ),
            },
            ExitStatus::Exited(code) => Failure {
                kind: FailureKind::Exited,
                message: format!(
                    "the candidate's process exited with status {code} before reporting a result (os._exit?)"
                ),
            },
        })
    };
    outcome
}

fn failed(kind: FailureKind, message: String, started: Instant) -> RunOutcome {
    RunOutcome {
        failure: Some(Failure { kind, message }),
        wall_seconds: started.elapsed().as_secs_f64(),
        ..RunOutcome::default()
    }
}

fn kill_group(pid: libc::pid_t) {
    // SAFETY: signals our own child's process group (ESRCH when it is already gone).
    unsafe { libc::kill(-pid, libc::SIGKILL) };
}

/// The JSON the runner writes (python/trajevo_runner.py, `run`).
#[derive(serde::Deserialize)]
struct ChildStatus {
    ok: bool,
    #[serde(default)]
    scenes_done: usize,
    scene: Option<usize>,
    kind: Option<FailureKind>,
    message: Option<String>,
    call_seconds: Option<f64>,
    source: Option<String>,
    scene_seconds: Option<Vec<f64>>,
}
