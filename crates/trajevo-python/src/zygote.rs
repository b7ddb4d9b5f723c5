//! The zygote: a pristine copy of the worker, forked once right after CPython and numpy are loaded,
//! that forks every candidate child.
//!
//! Children must start from memory that never held anything of value to a cheat: the worker keeps
//! the split's observations and reads every candidate's output and messages, and a child forked from
//! it would inherit those bytes (freed heap included).
//!
//! Invariant: *the zygote never holds anything of a candidate*, so a child inherits nothing of
//! another candidate. It receives fork orders over a `SOCK_SEQPACKET` socket: where the child's
//! folder is, the round buffer's layout, the sandbox on offer and the ids, and the child's file
//! descriptors. The job itself (a candidate's source, a transform's code, the limits) is in a memfd
//! among those descriptors, written by the worker and read only by the child, after the fork; the
//! zygote holds the descriptor, never its bytes. It answers with the child's pid and, once reaped, how
//! it ended; the worker, not the zygote, removes the child's folder (whose entries the candidate
//! named).

use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::path::PathBuf;

use pyo3::prelude::*;
use pyo3::types::PyModule;

use crate::child::{self, Scratch};
use crate::setup::SetupStep;
use crate::sys;
use crate::worker::Confinement;

/// Largest fork order (the order holds no job: a few hundred bytes).
const MAX_ORDER: usize = 64 << 10;
/// File descriptors in an order: go, done, ctl, map, capture, the job (a memfd holding the
/// `RunRequest`), and the round buffer when there is one.
const MAX_FDS: usize = 7;
/// Descriptors of every order (the round buffer's comes after them).
const ORDER_FDS: usize = 6;

/// What the worker asks the zygote for. Nothing here comes from a candidate.
#[derive(serde::Serialize, serde::Deserialize)]
pub(crate) struct Order {
    pub dir: PathBuf,
    /// The round buffer's layout (its memfd is the seventh descriptor).
    pub scratch: Option<ScratchLayout>,
    /// The sandbox the child gets and who it becomes (the worker settles them after its probe).
    pub offer: crate::Protections,
    pub ids: crate::isolate::Ids,
}

#[derive(Clone, Copy, serde::Serialize, serde::Deserialize)]
pub(crate) struct ScratchLayout {
    pub len: usize,
    pub obs_at: usize,
    pub pred_at: usize,
    /// The dataset's observed and predicted frames (the runner's reshapes).
    pub obs_len: usize,
    pub fut_len: usize,
}

/// The zygote's answers: `P` + pid (forked), `X` + wait status + peak RSS + CPU time (reaped), `E` +
/// message.
pub(crate) enum Answer {
    Forked(libc::pid_t),
    Reaped(sys::Reaped),
    Failed(String),
}

pub(crate) fn parse_answer(buf: &[u8]) -> io::Result<Answer> {
    let bad = || io::Error::new(io::ErrorKind::InvalidData, "malformed answer from the zygote");
    match buf.first() {
        Some(b'P') if buf.len() == 5 => Ok(Answer::Forked(i32::from_le_bytes(buf[1..5].try_into().expect("4")))),
        Some(b'X') if buf.len() == sys::EXIT_REPORT_LEN => {
            Ok(Answer::Reaped(sys::parse_exit_report(buf).ok_or_else(bad)?))
        }
        Some(b'E') => Ok(Answer::Failed(String::from_utf8_lossy(&buf[1..]).into_owned())),
        _ => Err(bad()),
    }
}

/// A connected `SOCK_SEQPACKET` pair (close-on-exec).
pub(crate) fn socketpair() -> io::Result<(OwnedFd, OwnedFd)> {
    let mut fds = [0; 2];
    // SAFETY: fds is a valid 2-element array.
    sys::check(unsafe {
        libc::socketpair(libc::AF_UNIX, libc::SOCK_SEQPACKET | libc::SOCK_CLOEXEC, 0, fds.as_mut_ptr())
    })?;
    // SAFETY: two fresh fds nothing else owns.
    Ok(unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) })
}

/// Sends one message with `fds` attached.
pub(crate) fn send(sock: &OwnedFd, bytes: &[u8], fds: &[RawFd]) -> io::Result<()> {
    assert!(fds.len() <= MAX_FDS);
    let mut iov = libc::iovec { iov_base: bytes.as_ptr() as *mut libc::c_void, iov_len: bytes.len() };
    // SAFETY: CMSG_SPACE is a pure computation.
    let space = unsafe { libc::CMSG_SPACE(std::mem::size_of_val(fds) as u32) } as usize;
    let mut control = vec![0u8; space.max(1)];
    // SAFETY: msghdr is plain data; every pointer in it outlives the sendmsg call.
    unsafe {
        let mut msg: libc::msghdr = std::mem::zeroed();
        msg.msg_iov = &mut iov;
        msg.msg_iovlen = 1;
        if !fds.is_empty() {
            msg.msg_control = control.as_mut_ptr().cast();
            msg.msg_controllen = space;
            let cmsg = libc::CMSG_FIRSTHDR(&msg);
            (*cmsg).cmsg_level = libc::SOL_SOCKET;
            (*cmsg).cmsg_type = libc::SCM_RIGHTS;
            (*cmsg).cmsg_len = libc::CMSG_LEN(std::mem::size_of_val(fds) as u32) as usize;
            std::ptr::copy_nonoverlapping(fds.as_ptr(), libc::CMSG_DATA(cmsg).cast::<RawFd>(), fds.len());
        }
        loop {
            let n = libc::sendmsg(sock.as_raw_fd(), &msg, libc::MSG_NOSIGNAL);
            if n >= 0 {
                return Ok(());
            }
            let err = io::Error::last_os_error();
            if err.kind() != io::ErrorKind::Interrupted {
                return Err(err);
            }
        }
    }
}

/// Receives one message and the fds attached to it. `Ok(None)`: the peer is gone.
pub(crate) fn recv(sock: &OwnedFd, max: usize) -> io::Result<Option<(Vec<u8>, Vec<OwnedFd>)>> {
    let mut buf = vec![0u8; max];
    let mut iov = libc::iovec { iov_base: buf.as_mut_ptr().cast(), iov_len: buf.len() };
    // SAFETY: CMSG_SPACE is a pure computation.
    let space = unsafe { libc::CMSG_SPACE((MAX_FDS * std::mem::size_of::<RawFd>()) as u32) } as usize;
    let mut control = vec![0u8; space];
    // SAFETY: msghdr is plain data; every pointer in it outlives the recvmsg call; the fds received
    // are fresh and wrapped at once.
    unsafe {
        let mut msg: libc::msghdr = std::mem::zeroed();
        msg.msg_iov = &mut iov;
        msg.msg_iovlen = 1;
        msg.msg_control = control.as_mut_ptr().cast();
        msg.msg_controllen = space;
        let n = loop {
            let n = libc::recvmsg(sock.as_raw_fd(), &mut msg, libc::MSG_CMSG_CLOEXEC);
            if n >= 0 {
                break n as usize;
            }
            let err = io::Error::last_os_error();
            if err.kind() != io::ErrorKind::Interrupted {
                return Err(err);
            }
        };
        let mut fds = Vec::new();
        let mut cmsg = libc::CMSG_FIRSTHDR(&msg);
        while !cmsg.is_null() {
            if (*cmsg).cmsg_level == libc::SOL_SOCKET && (*cmsg).cmsg_type == libc::SCM_RIGHTS {
                let count = ((*cmsg).cmsg_len - libc::CMSG_LEN(0) as usize) / std::mem::size_of::<RawFd>();
                let data = libc::CMSG_DATA(cmsg).cast::<RawFd>();
                for i in 0..count {
                    fds.push(OwnedFd::from_raw_fd(*data.add(i)));
                }
            }
            cmsg = libc::CMSG_NXTHDR(&msg, cmsg);
        }
        if n == 0 && fds.is_empty() {
            return Ok(None);
        }
        if msg.msg_flags & libc::MSG_TRUNC != 0 {
            return Err(io::Error::new(io::ErrorKind::InvalidData, "fork order too large"));
        }
        buf.truncate(n);
        Ok(Some((buf, fds)))
    }
}

/// The zygote's loop: one order at a time, fork, report the pid, reap, report how it ended. Returns
/// when the worker closes the socket.
///
/// # Safety
/// Only in the freshly forked zygote (single-threaded, GIL held as inherited from the worker).
pub(crate) unsafe fn serve(py: Python<'_>, runner: &Bound<'_, PyModule>, base: &Confinement, sock: OwnedFd) -> ! {
    // SAFETY: our own process.
    let zygote = unsafe { libc::getpid() };
    loop {
        let (bytes, fds) = match recv(&sock, MAX_ORDER) {
            Ok(Some(m)) => m,
            // SAFETY: leaving the zygote.
            _ => unsafe { libc::_exit(0) },
        };
        let order: Order = match serde_json::from_slice(&bytes) {
            Ok(o) => o,
            Err(e) => {
                let _ = send(&sock, format!("Ebad fork order: {e}").as_bytes(), &[]);
                continue;
            }
        };
        if fds.len() != ORDER_FDS + usize::from(order.scratch.is_some()) {
            let _ = send(&sock, b"Ewrong number of descriptors in a fork order", &[]);
            continue;
        }
        std::fs::create_dir_all(&order.dir).ok();
        // The child sizes its tmpfs once it has read its job's memory limit.
        let confinement = Confinement {
            offer: order.offer.clone(),
            policy: base.policy.clone(),
            view: base.view.clone(),
            ids: order.ids,
        };
        // SAFETY: the zygote is single-threaded and holds the GIL; PyOS_BeforeFork/AfterFork_* keep
        // the interpreter's locks consistent. The child never returns from child::main.
        let pid = unsafe {
            pyo3::ffi::PyOS_BeforeFork();
            let pid = libc::fork();
            if pid == 0 {
                pyo3::ffi::PyOS_AfterFork_Child();
                let scratch = order.scratch.map(|layout| {
                    // The round buffer, shared with the worker; mapped here, its fd closed after.
                    let ptr = libc::mmap(
                        std::ptr::null_mut(),
                        layout.len,
                        libc::PROT_READ | libc::PROT_WRITE,
                        libc::MAP_SHARED,
                        fds[ORDER_FDS].as_raw_fd(),
                        0,
                    );
                    if ptr == libc::MAP_FAILED {
                        SetupStep::Fds.exit();
                    }
                    Scratch {
                        ptr: ptr.cast(),
                        len: layout.len,
                        obs_at: layout.obs_at,
                        pred_at: layout.pred_at,
                        obs_len: layout.obs_len,
                        fut_len: layout.fut_len,
                    }
                });
                let io = child::Fds { go: &fds[0], done: &fds[1], ctl: &fds[2], map: &fds[3], capture: &fds[4] };
                let order =
                    child::Child { confinement: &confinement, job: &fds[5], scratch, fds: io, dir: &order.dir, zygote };
                child::main(py, runner, order);
            }
            pyo3::ffi::PyOS_AfterFork_Parent();
            pid
        };
        drop(fds);
        if pid < 0 {
            let _ = send(&sock, format!("Efork: {}", io::Error::last_os_error()).as_bytes(), &[]);
            continue;
        }
        // Its own group from this side too, so the worker's killpg works from the first instruction.
        // SAFETY: setpgid on our own child.
        unsafe { libc::setpgid(pid, pid) };
        let mut answer = vec![b'P'];
        answer.extend_from_slice(&pid.to_le_bytes());
        if send(&sock, &answer, &[]).is_err() {
            // SAFETY: the worker is gone: so is everything of ours.
            unsafe { libc::kill(-pid, libc::SIGKILL) };
        }
        let reaped = sys::wait_raw(pid).unwrap_or_default();
        let _ = send(&sock, &sys::exit_report(&reaped), &[]);
    }
}
