//! The system calls that keep a `command` provider's processes from outliving their call or the
//! run: every `unsafe` of this crate is here.
//!
//! Invariant: nothing the command starts outlives its call, or the run, however either ends. Each
//! call is set up as
//!
//! ```text
//! trajevo-rs ──> relay (own process group; PDEATHSIG: dies with the thread that spawned it)
//!                  └──> the command, PID 1 of a new PID namespace (PDEATHSIG: dies with the relay)
//!                         └──> whatever it starts: setsid, double fork, nohup, daemons
//! ```
//!
//! A process cannot leave its PID namespace, and when its PID 1 ends the kernel kills everything
//! in it (and reaps it before PID 1 counts as ended). So: the command exits → its descendants die
//! with it; a timeout, an answer over the limit or a cancelled call kill the relay's process group
//! (relay and command) → the namespace goes; the run dies, even by SIGKILL → the relay's PDEATHSIG
//! fires → the command's → the namespace goes.
//!
//! The namespace is a PID namespace alone when this process may create one (CAP_SYS_ADMIN: the
//! command keeps its powers), else a user namespace that maps this uid and gid to themselves with a
//! PID namespace in it (no privilege needed; inside it set-user-ID programs such as `sudo` do not
//! work). Where neither is allowed (`unprivileged_userns_clone = 0`, a seccomp profile that forbids
//! `unshare`), the command runs as the relay itself would, in its own process group with PDEATHSIG,
//! and every call ends with a sweep of `/proc` that kills what carries the call's marker in its
//! environment. What escapes that fallback, and is documented as such: a descendant that clears its
//! environment and leaves the process group (`setsid env -i ...`); and, when the run is SIGKILLed,
//! whatever left the process group (there is no one left to sweep). A subreaper
//! (PR_SET_CHILD_SUBREAPER) would not close either gap by construction (it dies with the run too) and
//! would adopt every orphan of the whole process (the sandbox's, Ray's), so it is not used.
//!
//! PDEATHSIG follows the spawning *thread*: calls are spawned from async code, whose runtime
//! threads live as long as the runtime (never from `spawn_blocking`, whose threads end when idle).

use std::io;
use std::os::fd::{AsFd, AsRawFd, OwnedFd, RawFd};

use rustix::event::{PollFd, PollFlags, poll};
use rustix::fs::{Mode, OFlags};
use rustix::io::Errno;
use rustix::pipe::{PipeFlags, pipe_with};
use rustix::process::{Pid, PidfdFlags, Signal, WaitOptions};
use rustix::thread::UnshareFlags;

/// How the processes of one call are kept from outliving it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Containment {
    /// The command is PID 1 of a PID namespace of its own.
    PidNamespace,
    /// The same, inside a user namespace that maps this uid and gid to themselves.
    UserPidNamespace,
    /// No namespace allowed here: its process group, PDEATHSIG, and a sweep of `/proc` for the call's
    /// marker when the call ends.
    ProcessGroup,
}

impl Containment {
    fn code(self) -> u8 {
        match self {
            Containment::PidNamespace => b'p',
            Containment::UserPidNamespace => b'u',
            Containment::ProcessGroup => b'g',
        }
    }

    fn from_code(code: u8) -> Option<Containment> {
        [Containment::PidNamespace, Containment::UserPidNamespace, Containment::ProcessGroup]
            .into_iter()
            .find(|c| c.code() == code)
    }

    /// Whether nothing the command starts can outlive it by construction.
    pub fn is_namespace(self) -> bool {
        self != Containment::ProcessGroup
    }
}

impl std::fmt::Display for Containment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Containment::PidNamespace => {
                "each call is PID 1 of its own PID namespace: nothing it starts outlives the call or the run"
            }
            Containment::UserPidNamespace => {
                "each call is PID 1 of its own PID namespace (in a user namespace that maps this uid to itself): \
                 nothing it starts outlives the call or the run"
            }
            Containment::ProcessGroup => {
                "no PID namespace is allowed here: each call runs in its own process group, and what carries its \
                 marker in its environment is killed when it ends (a descendant that clears its environment and \
                 calls setsid escapes, and so does one that left the group when the run is SIGKILLed)"
            }
        })
    }
}

/// What the child's code needs, prepared in the parent so that the child allocates nothing.
struct Plan {
    /// This process, which the relay must still have as its parent once PDEATHSIG is set.
    parent: Pid,
    uid_map: Vec<u8>,
    gid_map: Vec<u8>,
    /// The write end of the pipe on which the relay says which containment it got.
    report: OwnedFd,
    namespace: bool,
}

/// Sets `cmd` up to run contained (see the module's comment); `namespace = false` forces the
/// fallback. Returns the read end on which [`reported`] learns, after the spawn, what was applied.
pub(crate) fn contain(cmd: &mut tokio::process::Command, namespace: bool) -> io::Result<OwnedFd> {
    let (read, report) = pipe_with(PipeFlags::CLOEXEC | PipeFlags::NONBLOCK)?;
    let (uid, gid) = (rustix::process::getuid().as_raw(), rustix::process::getgid().as_raw());
    let plan = Plan {
        parent: rustix::process::getpid(),
        uid_map: format!("{uid} {uid} 1\n").into_bytes(),
        gid_map: format!("{gid} {gid} 1\n").into_bytes(),
        report,
        namespace,
    };
    // SAFETY: the closure runs in the child between fork and exec, where only async-signal-safe work
    // is allowed: it makes raw system calls (rustix's, and fork/_exit/close_range below), allocates
    // nothing and takes no lock; everything it reads was prepared here.
    unsafe {
        cmd.pre_exec(move || in_child(&plan));
    }
    Ok(read)
}

/// What the relay of a spawned call reported.
pub(crate) fn reported(read: &OwnedFd) -> Option<Containment> {
    let mut byte = [0u8; 1];
    match rustix::io::read(read, &mut byte) {
        Ok(1) => Containment::from_code(byte[0]),
        _ => None,
    }
}

/// The relay's code, in the child of the spawn: returns to let the command be exec'ed, or never
/// (the relay itself waits for the command and ends as it ended).
fn in_child(plan: &Plan) -> io::Result<()> {
    rustix::process::set_parent_process_death_signal(Some(Signal::KILL))?;
    // The parent may have died before PDEATHSIG was set: then it never fires.
    if rustix::process::getppid() != Some(plan.parent) {
        exit(137);
    }
    let containment = if plan.namespace { enter_namespace(plan) } else { Containment::ProcessGroup };
    let _ = rustix::io::write(&plan.report, &[containment.code()]);
    if containment == Containment::ProcessGroup {
        return Ok(());
    }
    // Closed (both ends) by the relay's death: how the command finds out that it died before its own
    // PDEATHSIG was set.
    let (alive_read, alive_write) = pipe_with(PipeFlags::CLOEXEC)?;
    // SAFETY: this process is single-threaded (the child of a fork), so a fork here duplicates no
    // other thread's state; glibc's fork resets its own locks in the new child.
    match unsafe { libc::fork() } {
        -1 => Err(io::Error::last_os_error()),
        0 => {
            // PID 1 of the new namespace: it dies with the relay.
            rustix::process::set_parent_process_death_signal(Some(Signal::KILL))?;
            drop(alive_write);
            let mut fds = [PollFd::new(&alive_read, PollFlags::IN)];
            let _ = poll(&mut fds, Some(&rustix::event::Timespec { tv_sec: 0, tv_nsec: 0 }));
            if fds[0].revents().contains(PollFlags::HUP) {
                exit(137);
            }
            Ok(())
        }
        command => relay(command, alive_write),
    }
}

/// A PID namespace for the children of this process: alone if allowed, else in a user namespace.
fn enter_namespace(plan: &Plan) -> Containment {
    // SAFETY: no CLONE_FILES, so no file descriptor table is split (the only hazard unshare_unsafe
    // names); this process is single-threaded.
    if unsafe { rustix::thread::unshare_unsafe(UnshareFlags::NEWPID) }.is_ok() {
        return Containment::PidNamespace;
    }
    // SAFETY: as above.
    if unsafe { rustix::thread::unshare_unsafe(UnshareFlags::NEWUSER | UnshareFlags::NEWPID) }.is_err() {
        return Containment::ProcessGroup;
    }
    // This uid and gid as themselves (an unprivileged process may map its own ids once it denies
    // setgroups). Should the kernel refuse, the command still runs, contained, as the overflow ids.
    let _ = write_file(c"/proc/self/setgroups", b"deny");
    let _ = write_file(c"/proc/self/uid_map", &plan.uid_map);
    let _ = write_file(c"/proc/self/gid_map", &plan.gid_map);
    Containment::UserPidNamespace
}

fn write_file(path: &std::ffi::CStr, bytes: &[u8]) -> io::Result<()> {
    let fd = rustix::fs::open(path, OFlags::WRONLY | OFlags::CLOEXEC, Mode::empty())?;
    rustix::io::write(&fd, bytes)?;
    Ok(())
}

/// The relay: holds nothing open but `alive`, waits for the command, and ends as it ended, so that
/// the caller reads the command's own exit status (or signal).
fn relay(command: libc::pid_t, alive: OwnedFd) -> ! {
    close_all_but(alive.as_raw_fd());
    let Some(pid) = Pid::from_raw(command) else { exit(137) };
    let status = loop {
        match rustix::process::waitpid(Some(pid), WaitOptions::empty()) {
            Ok(Some((_, status))) => break status,
            Err(Errno::INTR) => continue,
            _ => exit(137),
        }
    };
    if let Some(code) = status.exit_status() {
        exit(code);
    }
    if let Some(signal) = status.terminating_signal() {
        // SAFETY: `signal` came from the kernel's wait status, so it is a valid signal number;
        // signal(2) with SIG_DFL and kill(2) take no pointers. The default action of a signal that
        // killed a process ends this one the same way (a core dump is refused first).
        unsafe {
            let _ = rustix::process::setrlimit(
                rustix::process::Resource::Core,
                rustix::process::Rlimit { current: Some(0), maximum: None },
            );
            libc::signal(signal, libc::SIG_DFL);
            let _ = rustix::process::kill_process(rustix::process::getpid(), Signal::from_raw_unchecked(signal));
        }
        exit(128 + signal);
    }
    exit(137)
}

/// Closes every file descriptor but `keep`: the relay must hold no end of the command's pipes (the
/// caller reads them to their end) and no copy of the spawn's exec-error pipe (the spawn waits for
/// its end).
fn close_all_but(keep: RawFd) {
    let keep = keep as libc::c_uint;
    // SAFETY: close_range(2) takes no pointers; the descriptors it closes are this process's own,
    // and nothing in it uses them afterwards.
    let ranged = unsafe {
        (keep == 0 || libc::syscall(libc::SYS_close_range, 0, keep - 1, 0) == 0)
            && libc::syscall(libc::SYS_close_range, keep + 1, libc::c_uint::MAX, 0) == 0
    };
    if !ranged {
        let limit = rustix::process::getrlimit(rustix::process::Resource::Nofile).current.unwrap_or(1024);
        for fd in (0..limit.min(1 << 16) as RawFd).filter(|&fd| fd != keep as RawFd) {
            // SAFETY: as above, one descriptor at a time; closing one that is not open is EBADF.
            unsafe { libc::close(fd) };
        }
    }
}

fn exit(code: i32) -> ! {
    // SAFETY: _exit ends the process at once, running nothing of the parent's (no atexit handler,
    // no buffered output flushed twice).
    unsafe { libc::_exit(code) }
}

/// SIGKILL to a process group (`pgid` > 0).
pub(crate) fn kill_group(pgid: u32) {
    if let Some(pid) = i32::try_from(pgid).ok().and_then(Pid::from_raw) {
        let _ = rustix::process::kill_process_group(pid, Signal::KILL);
    }
}

/// Kills every process whose environment holds `marker` (a `NAME=value` line) and that is not this
/// process, until none is left (a process found forking meanwhile is found on the next pass).
/// Each one is signalled through a pidfd opened before its environment is read, so a pid reused in
/// between is never killed. Blocking: run it off the async threads.
pub(crate) fn kill_marked(marker: &str) -> usize {
    let me = std::process::id();
    let mut killed = 0;
    for _ in 0..8 {
        let mut found = 0;
        let Ok(entries) = std::fs::read_dir("/proc") else { return killed };
        for pid in entries.flatten().filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok()) {
            if pid == me {
                continue;
            }
            let Some(fd) = i32::try_from(pid)
                .ok()
                .and_then(Pid::from_raw)
                .and_then(|p| rustix::process::pidfd_open(p, PidfdFlags::empty()).ok())
            else {
                continue;
            };
            let marked = std::fs::read(format!("/proc/{pid}/environ"))
                .is_ok_and(|env| env.split(|&b| b == 0).any(|line| line == marker.as_bytes()));
            if marked && rustix::process::pidfd_send_signal(fd.as_fd(), Signal::KILL).is_ok() {
                found += 1;
            }
        }
        killed += found;
        if found == 0 {
            break;
        }
    }
    killed
}
