//! What runs in the forked child: forget what the worker holds, isolate, drop every privilege, lock
//! the process down, then hand the candidate to the runner.
//!
//! The forked process `C` is a copy of the zygote, which never held an observation, a prediction, or
//! anything of another candidate (not even its source: see `zygote.rs`), so nothing but the rounds it
//! is given will ever be within its reach. It first reads its job from the memfd the worker wrote
//! (the zygote passed the descriptor on unread), then enters its namespaces and its filesystem view and
//! drops its privileges ([`crate::isolate`]). With a PID namespace, `C` forks the candidate process
//! `G` (PID 1 there) and stays as its supervisor: it waits for `G` and reports how it ended on a
//! channel `G` does not hold. Without one, `C` runs the candidate itself.
//!
//! File descriptors of the candidate: 0 `/dev/null`, 1 and 2 the capture pipe, [`GO_FD`] (rounds
//! from the worker, read end) and [`DONE_FD`] (messages to the worker, write end); nothing else.

use std::os::fd::{AsRawFd, OwnedFd};
use std::os::unix::ffi::OsStrExt;
use std::path::Path;

use pyo3::prelude::*;
use pyo3::types::PyModule;

use crate::isolate::{self, MemoryBudget, WORKDIR};
use crate::protocol::{Job, RunRequest, SandboxReport};
use crate::sandbox;
use crate::setup::SetupStep;
use crate::sys;
use crate::worker::Confinement;

/// Rounds arrive on this fd (4-byte round numbers).
pub(crate) const GO_FD: libc::c_int = 3;
/// The candidate's messages to the worker leave on this fd.
pub(crate) const DONE_FD: libc::c_int = 4;
/// The supervisor's channel to the worker (never open in the candidate).
const CTL_FD: libc::c_int = 5;
/// The worker's answer once it has written the user namespace's id maps.
const MAP_FD: libc::c_int = 6;

/// Output file size cap (a candidate writing files fills its temp dir at most this far per file).
pub const MAX_FILE_BYTES: u64 = 64 << 20;
/// Open-file cap.
pub const MAX_OPEN_FILES: u64 = 256;
/// Tasks (threads) a candidate may have, counted in its own user namespace.
pub const MAX_TASKS: u64 = 64;
/// Signals (and POSIX timers) a candidate may have pending, counted in its own user namespace. The
/// count is also charged to the candidate's user outside (every candidate's), against the limit the
/// worker had when the namespace was made: kept this small, no candidate can fill that up and make
/// another one's signals fail.
pub const MAX_PENDING_SIGNALS: u64 = 64;

/// The pipes a child uses (the worker's ends are closed in the child by `close_from`).
pub(crate) struct Fds<'a> {
    pub go: &'a OwnedFd,
    pub done: &'a OwnedFd,
    pub ctl: &'a OwnedFd,
    pub map: &'a OwnedFd,
    pub capture: &'a OwnedFd,
}

/// The round buffer shared with the worker: the only place observations reach the child.
#[derive(Clone, Copy)]
pub(crate) struct Scratch {
    pub ptr: *mut u8,
    pub len: usize,
    /// Float offsets of the observations and the predictions in it.
    pub obs_at: usize,
    pub pred_at: usize,
    /// The scene shape of the dataset being run.
    pub obs_len: usize,
    pub fut_len: usize,
}

/// What a forked child is to do, and with what: the zygote's order, unpacked.
pub(crate) struct Child<'a> {
    /// The sandbox, but for the tmpfs size (the child sets it from its job's memory limit).
    pub confinement: &'a Confinement,
    /// A memfd holding the job (a JSON [`RunRequest`]): read here, after the fork, never by the zygote.
    pub job: &'a OwnedFd,
    /// The round buffer, mapped (a candidate job's).
    pub scratch: Option<Scratch>,
    pub fds: Fds<'a>,
    /// The candidate's own temp folder on the host.
    pub dir: &'a Path,
    /// The zygote's pid: the child's parent, as long as it lives.
    pub zygote: libc::pid_t,
}

/// Runs in the child right after `fork`: never returns.
///
/// # Safety
/// Must be called only in a freshly forked child of the single-threaded zygote, after
/// `PyOS_AfterFork_Child`, with the GIL held (as inherited).
pub(crate) unsafe fn main(py: Python<'_>, runner: &Bound<'_, PyModule>, child: Child<'_>) -> ! {
    let Child { confinement, job, scratch, fds, dir, zygote } = child;
    let offer = &confinement.offer;
    let ns = offer.namespaces;
    // The zygote is single-threaded: allocating here is safe. Its memory never held the job.
    let Some(request) = read_job(job) else {
        // SAFETY: a forked child.
        unsafe { SetupStep::Fds.exit() }
    };
    let budget = MemoryBudget::split(request.memory_bytes, ns.mount);
    let confinement = &Confinement {
        view: confinement.view.clone().for_candidate(&confinement.ids, budget.tmpfs),
        ..confinement.clone()
    };
    let request = &request;
    // SAFETY: (for the whole block) the process is single-threaded; only libc calls on memory and fds this
    // child owns, before any candidate code runs.
    unsafe {
        libc::setpgid(0, 0);
        // Die with the zygote; if it is already gone, do not run at all.
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong);
        if libc::getppid() != zygote {
            SetupStep::Parent.exit();
        }
        // Move every fd we keep above the target numbers first, so the dup2s cannot clobber each other.
        let high = |fd: &OwnedFd| libc::fcntl(fd.as_raw_fd(), libc::F_DUPFD_CLOEXEC, 100);
        let (go, done, ctl, map, capture) =
            (high(fds.go), high(fds.done), high(fds.ctl), high(fds.map), high(fds.capture));
        let null = libc::open(c"/dev/null".as_ptr(), libc::O_RDWR);
        if [go, done, ctl, map, capture, null].iter().any(|&fd| fd < 0) {
            SetupStep::Fds.exit();
        }
        for (from, to) in
            [(null, 0), (capture, 1), (capture, 2), (go, GO_FD), (done, DONE_FD), (ctl, CTL_FD), (map, MAP_FD)]
        {
            if libc::dup2(from, to) < 0 {
                SetupStep::Fds.exit();
            }
        }
        for fd in [GO_FD, DONE_FD, CTL_FD, MAP_FD] {
            libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC);
        }
        sys::close_from(MAP_FD + 1);
        if sys::set_rlimit(libc::RLIMIT_CORE, 0, 0).is_err() {
            SetupStep::Rlimits.exit();
        }

        if ns.flags() != 0 && libc::unshare(ns.flags()) != 0 {
            SetupStep::Unshare.exit();
        }
        if ns.user {
            // The worker writes our id maps (only a process outside the namespace may map `nobody`).
            let mut answer = [0u8; 1];
            if libc::write(CTL_FD, b"U".as_ptr().cast(), 1) != 1
                || libc::read(MAP_FD, answer.as_mut_ptr().cast(), 1) != 1
                || answer[0] != b'M'
            {
                SetupStep::Map.exit();
            }
        }
        libc::close(MAP_FD);
        let workdir: &[u8] = if ns.mount {
            if let Err(step) = isolate::enter_view(&confinement.view) {
                step.exit();
            }
            WORKDIR.as_bytes()
        } else {
            let mut dir_c = dir.as_os_str().as_bytes().to_vec();
            dir_c.push(0);
            libc::chdir(dir_c.as_ptr().cast());
            dir.as_os_str().as_bytes()
        };
        let workdir = String::from_utf8_lossy(workdir).into_owned();
        if offer.unprivileged {
            if let Err(step) = isolate::drop_privileges(&confinement.ids) {
                step.exit();
            }
        }
        // A change of credentials clears the parent-death signal: set it again, and look again.
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong);
        if libc::getppid() != zygote {
            SetupStep::Parent.exit();
        }

        if ns.pid {
            pyo3::ffi::PyOS_BeforeFork();
            let pid = libc::fork();
            if pid < 0 {
                SetupStep::Fork.exit();
            }
            if pid > 0 {
                supervise_candidate(pid);
            }
            pyo3::ffi::PyOS_AfterFork_Child();
            // The candidate (PID 1 of its namespace): dies with its supervisor.
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong);
        }
        libc::close(CTL_FD);

        let cpu = request.timeout_ms.div_ceil(1000) + 1;
        let mut limits = vec![
            // The address space is what memory_mb leaves after the tmpfs and the pipes.
            (libc::RLIMIT_AS, budget.address_space, budget.address_space),
            (libc::RLIMIT_CPU, cpu, cpu + 1),
            (libc::RLIMIT_FSIZE, MAX_FILE_BYTES, MAX_FILE_BYTES),
            (libc::RLIMIT_NOFILE, MAX_OPEN_FILES, MAX_OPEN_FILES),
            (libc::RLIMIT_MEMLOCK, 0, 0),
            (libc::RLIMIT_MSGQUEUE, 0, 0),
        ];
        // Counted per user namespace: only there do the caps count this candidate's tasks and signals
        // alone (without one, they would count every process of its uid).
        if ns.user {
            limits.push((libc::RLIMIT_NPROC, MAX_TASKS, MAX_TASKS));
            limits.push((libc::RLIMIT_SIGPENDING, MAX_PENDING_SIGNALS, MAX_PENDING_SIGNALS));
        }
        for (resource, soft, hard) in limits {
            if sys::set_rlimit(resource, soft, hard).is_err() {
                SetupStep::Rlimits.exit();
            }
        }
        // Landlock and seccomp last (the filter forbids changing rlimits). Whatever the worker
        // offered must take effect, or the candidate does not run.
        if !sandbox::apply(&confinement.policy, Path::new(&workdir), offer) {
            SetupStep::Sandbox.exit();
        }
        run(py, runner, request, scratch, &workdir);
        libc::_exit(0)
    }
}

/// The job the worker wrote into `fd` (a memfd): read whole from offset 0, then closed by the caller's
/// `close_from`. `None` when it cannot be read or parsed (an evaluator problem).
fn read_job(fd: &OwnedFd) -> Option<RunRequest> {
    let len = sys::fd_size(fd.as_raw_fd()).ok()? as usize;
    let mut bytes = vec![0u8; len];
    let mut at = 0;
    while at < len {
        // SAFETY: pread into the unfilled part of a buffer we own, from an fd we own.
        let n = unsafe { libc::pread(fd.as_raw_fd(), bytes[at..].as_mut_ptr().cast(), len - at, at as libc::off_t) };
        if n <= 0 {
            if n < 0 && std::io::Error::last_os_error().kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            return None;
        }
        at += n as usize;
    }
    serde_json::from_slice(&bytes).ok()
}

/// The supervisor `C` of a candidate in its own PID namespace: tells the worker the candidate's pid
/// (in the worker's PID namespace: the worker reads its CPU-time clock while it runs), waits for it
/// and reports how it ended (wait status, peak RSS, CPU time) on the control channel, which the
/// candidate does not hold.
unsafe fn supervise_candidate(pid: libc::pid_t) -> ! {
    // SAFETY: (for the whole block) plain syscalls of a single-threaded process on its own fds and child.
    unsafe {
        // Keep only the control channel: the pipes must close when the candidate exits.
        for fd in [0, 1, 2, GO_FD, DONE_FD] {
            libc::close(fd);
        }
        write_all(CTL_FD, &sys::candidate_report(pid));
        let Ok(reaped) = sys::wait_raw(pid) else { SetupStep::Fork.exit() };
        write_all(CTL_FD, &sys::exit_report(&reaped));
        libc::_exit(0)
    }
}

/// Runs the job in the fully confined candidate process.
fn run(py: Python<'_>, runner: &Bound<'_, PyModule>, request: &RunRequest, scratch: Option<Scratch>, workdir: &str) {
    let result = match &request.job {
        Job::Candidate { source, entry, seed, samples, .. } => (|| -> PyResult<()> {
            let scratch = scratch.expect("a candidate job has a round buffer");
            // SAFETY: the round buffer stays mapped (and is written by the worker only between
            // rounds) until this process exits.
            let io = unsafe { memoryview(py, scratch.ptr, scratch.len)? };
            runner.getattr("run")?.call1((
                source,
                entry,
                *seed,
                *samples,
                // The scene shape, from the dataset the worker loaded (the runner has no copy).
                (scratch.obs_len, scratch.fut_len, trajevo_types::COORDS),
                io,
                scratch.obs_at,
                scratch.pred_at,
                GO_FD,
                DONE_FD,
                workdir,
            ))?;
            Ok(())
        })(),
        Job::Transform(request) => {
            let json = serde_json::to_string(request).expect("a transform request serialises");
            runner.getattr("transform").and_then(|f| f.call1((json, DONE_FD))).map(|_| ())
        }
        Job::Probe { paths } => {
            let report = serde_json::to_vec(&SandboxReport::measure(workdir, paths)).expect("serialises");
            let mut frame = vec![b'T'];
            frame.extend_from_slice(&(report.len() as u32).to_le_bytes());
            frame.extend_from_slice(&report);
            write_all(DONE_FD, &frame);
            Ok(())
        }
    };
    if let Err(err) = result {
        let body = serde_json::json!({"kind": "python_error", "message": format!("evaluator runner failed: {err}")})
            .to_string();
        let mut frame = vec![b'F'];
        frame.extend_from_slice(&(body.len() as u32).to_le_bytes());
        frame.extend_from_slice(body.as_bytes());
        write_all(DONE_FD, &frame);
    }
}

/// A writable memoryview over raw memory, without copying.
///
/// # Safety
/// `ptr..ptr+len` must stay valid and writable for the view's lifetime.
unsafe fn memoryview<'py>(py: Python<'py>, ptr: *mut u8, len: usize) -> PyResult<Bound<'py, PyAny>> {
    // SAFETY: upheld by the caller; from_owned_ptr_or_err checks for NULL (a raised error).
    unsafe {
        let view = pyo3::ffi::PyMemoryView_FromMemory(ptr.cast(), len as pyo3::ffi::Py_ssize_t, pyo3::ffi::PyBUF_WRITE);
        Bound::from_owned_ptr_or_err(py, view)
    }
}

pub(crate) fn write_all(fd: libc::c_int, mut bytes: &[u8]) {
    while !bytes.is_empty() {
        // SAFETY: write from a valid slice.
        let n = unsafe { libc::write(fd, bytes.as_ptr().cast(), bytes.len()) };
        if n <= 0 {
            if n < 0 && std::io::Error::last_os_error().kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            return;
        }
        bytes = &bytes[n as usize..];
    }
}
