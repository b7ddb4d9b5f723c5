//! What runs in the forked child: lock the process down, then hand the candidate to the runner.

use std::os::fd::{AsRawFd, OwnedFd};
use std::os::unix::ffi::OsStrExt;
use std::path::Path;

use pyo3::prelude::*;
use pyo3::types::{PyList, PyModule};

use crate::protocol::RunRequest;
use crate::sandbox;
use crate::sys::{self, OUTPUT_FD, STATUS_FD};
use crate::worker::{Confinement, Dataset};

/// The pipes a child reports through.
pub(crate) struct Fds<'a> {
    pub status: &'a OwnedFd,
    pub capture: &'a OwnedFd,
}

/// Output file size cap (a candidate writing files fills its temp dir at most this far per file).
const MAX_FILE_BYTES: u64 = 64 << 20;
/// Open-file cap.
const MAX_OPEN_FILES: u64 = 256;

/// Runs in the child right after `fork`: never returns. Set-up failures exit with 111-115, which the
/// worker reports as an evaluator problem, not the candidate's.
///
/// # Safety
/// Must be called only in a freshly forked child of the single-threaded worker, after
/// `PyOS_AfterFork_Child`, with the GIL held (as inherited from the worker).
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn main(
    py: Python<'_>,
    runner: &Bound<'_, PyModule>,
    confinement: &Confinement,
    dataset: &Dataset,
    request: &RunRequest,
    out_len: usize,
    fds: Fds<'_>,
    dir: &Path,
    zygote: libc::pid_t,
) -> ! {
    let (status_w, capture_w) = (fds.status, fds.capture);
    // SAFETY (whole block): only async-signal-safe-in-practice libc calls on fds this child owns;
    // the process is single-threaded.
    unsafe {
        libc::setpgid(0, 0);
        // Die with the worker; if it is already gone, do not run at all.
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong);
        if libc::getppid() != zygote {
            libc::_exit(111);
        }
        let out = if out_len == 0 {
            std::ptr::null_mut()
        } else {
            libc::mmap(
                std::ptr::null_mut(),
                out_len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                OUTPUT_FD,
                0,
            )
        };
        if out == libc::MAP_FAILED {
            libc::_exit(112);
        }
        // Fault the output pages in with one call rather than one fault per page while the
        // candidate runs (Linux 5.14+; ignored where unsupported).
        const MADV_POPULATE_WRITE: libc::c_int = 23;
        if out_len > 0 {
            libc::madvise(out, out_len, MADV_POPULATE_WRITE);
        }
        // fds: 0 = /dev/null, 1 and 2 = capture pipe, 4 = status; everything else is closed, so the
        // candidate cannot reach the worker's control channel or the output buffer's fd.
        let status_hi = libc::fcntl(status_w.as_raw_fd(), libc::F_DUPFD_CLOEXEC, 100);
        let capture_hi = libc::fcntl(capture_w.as_raw_fd(), libc::F_DUPFD_CLOEXEC, 100);
        let null = libc::open(c"/dev/null".as_ptr(), libc::O_RDWR);
        if status_hi < 0 || capture_hi < 0 || null < 0 {
            libc::_exit(113);
        }
        libc::dup2(null, 0);
        libc::dup2(capture_hi, 1);
        libc::dup2(capture_hi, 2);
        libc::dup2(status_hi, STATUS_FD);
        libc::fcntl(STATUS_FD, libc::F_SETFD, libc::FD_CLOEXEC);
        libc::close(OUTPUT_FD);
        sys::close_from(STATUS_FD + 1);

        let mut dir_c = dir.as_os_str().as_bytes().to_vec();
        dir_c.push(0);
        libc::chdir(dir_c.as_ptr().cast());

        let cpu = request.timeout_ms.div_ceil(1000) + 1;
        let limits = [
            (libc::RLIMIT_AS, request.memory_bytes, request.memory_bytes),
            (libc::RLIMIT_CPU, cpu, cpu + 1),
            (libc::RLIMIT_CORE, 0, 0),
            (libc::RLIMIT_FSIZE, MAX_FILE_BYTES, MAX_FILE_BYTES),
            (libc::RLIMIT_NOFILE, MAX_OPEN_FILES, MAX_OPEN_FILES),
        ];
        for (resource, soft, hard) in limits {
            if sys::set_rlimit(resource, soft, hard).is_err() {
                libc::_exit(114);
            }
        }
        // Landlock and seccomp last (the filter forbids changing rlimits). Whatever the worker
        // offered must take effect, or the candidate does not run.
        let applied = sandbox::apply(&confinement.policy, dir, &confinement.offer);
        if applied != confinement.offer {
            libc::_exit(115);
        }

        let status = run(py, runner, dataset, request, out.cast(), out_len);
        write_all(STATUS_FD, status.as_bytes());
        libc::_exit(0)
    }
}

/// Calls `trajevo_runner.run`; returns its JSON status (or one describing why the call itself failed).
fn run(
    py: Python<'_>,
    runner: &Bound<'_, PyModule>,
    dataset: &Dataset,
    request: &RunRequest,
    out: *mut u8,
    out_len: usize,
) -> String {
    if let Some(transform) = &request.transform {
        let call = || -> PyResult<String> {
            py.import("trajevo_offline")?.getattr("transform")?.call1((transform,))?.extract()
        };
        return call().unwrap_or_else(|err| {
            serde_json::json!({"ok": false, "kind": "python_error", "message": format!("transform failed: {err}")})
                .to_string()
        });
    }
    let call = || -> PyResult<String> {
        // SAFETY: both regions stay mapped and unchanged (by us) until this process exits.
        let obs = unsafe { memoryview(py, dataset.obs.as_ptr() as *mut u8, dataset.obs.len() * 4, false)? };
        let out = unsafe { memoryview(py, out, out_len, true)? };
        let agents = PyList::new(py, &dataset.agents)?;
        runner
            .getattr("run")?
            .call1((
                &request.source,
                &request.entry,
                obs,
                agents,
                request.seed,
                out,
                request.samples,
                request.time_scenes,
            ))?
            .extract()
    };
    call().unwrap_or_else(|err| {
        serde_json::json!({"ok": false, "kind": "python_error", "message": format!("evaluator runner failed: {err}")})
            .to_string()
    })
}

/// A memoryview over raw memory, without copying.
///
/// # Safety
/// `ptr..ptr+len` must stay valid (and writable when `writable`) for the view's lifetime.
unsafe fn memoryview<'py>(py: Python<'py>, ptr: *mut u8, len: usize, writable: bool) -> PyResult<Bound<'py, PyAny>> {
    let flags = if writable { pyo3::ffi::PyBUF_WRITE } else { pyo3::ffi::PyBUF_READ };
    // An empty view still needs a non-null pointer.
    let mut empty = 0u8;
    let ptr = if len == 0 { &mut empty as *mut u8 } else { ptr };
    // SAFETY: upheld by the caller; from_owned_ptr_or_err checks for NULL (a raised error).
    unsafe {
        let view = pyo3::ffi::PyMemoryView_FromMemory(ptr.cast(), len as pyo3::ffi::Py_ssize_t, flags);
        Bound::from_owned_ptr_or_err(py, view)
    }
}

fn write_all(fd: libc::c_int, mut bytes: &[u8]) {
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
