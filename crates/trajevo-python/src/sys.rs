//! Thin, checked wrappers over the libc calls the worker and its children need.

use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};

/// The fd on which a worker finds the shared output buffer (a sealed memfd).
pub(crate) const OUTPUT_FD: RawFd = 3;

pub(crate) fn check(ret: libc::c_int) -> io::Result<libc::c_int> {
    if ret < 0 { Err(io::Error::last_os_error()) } else { Ok(ret) }
}

/// A pipe whose both ends are close-on-exec.
pub(crate) fn pipe() -> io::Result<(OwnedFd, OwnedFd)> {
    let mut fds = [0; 2];
    // SAFETY: fds is a valid 2-element array.
    check(unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) })?;
    // SAFETY: pipe2 returned two fresh fds that nothing else owns.
    Ok(unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) })
}

pub(crate) fn set_nonblocking(fd: &OwnedFd) -> io::Result<()> {
    // SAFETY: fcntl on an fd we own.
    unsafe {
        let flags = check(libc::fcntl(fd.as_raw_fd(), libc::F_GETFL))?;
        check(libc::fcntl(fd.as_raw_fd(), libc::F_SETFL, flags | libc::O_NONBLOCK))?;
    }
    Ok(())
}

/// A memfd of `capacity` bytes that nobody (a candidate included) can shrink or grow: the scoring
/// process maps it and must never see it truncated under its feet (that would be SIGBUS).
pub(crate) fn sealed_memfd(capacity: u64) -> io::Result<OwnedFd> {
    // SAFETY: plain syscalls on a fresh fd that we wrap at once.
    unsafe {
        let fd = check(libc::memfd_create(c"trajevo-output".as_ptr(), libc::MFD_CLOEXEC | libc::MFD_ALLOW_SEALING))?;
        let fd = OwnedFd::from_raw_fd(fd);
        check(libc::ftruncate(fd.as_raw_fd(), capacity as libc::off_t))?;
        check(libc::fcntl(
            fd.as_raw_fd(),
            libc::F_ADD_SEALS,
            libc::F_SEAL_SHRINK | libc::F_SEAL_GROW | libc::F_SEAL_SEAL,
        ))?;
        Ok(fd)
    }
}

/// A plain (unsealed) memfd of `len` bytes, zero-filled.
pub(crate) fn memfd(name: &str, len: u64) -> io::Result<OwnedFd> {
    let name = std::ffi::CString::new(name).map_err(io::Error::other)?;
    // SAFETY: plain syscalls on a fresh fd that we wrap at once.
    unsafe {
        let fd = OwnedFd::from_raw_fd(check(libc::memfd_create(name.as_ptr(), libc::MFD_CLOEXEC))?);
        check(libc::ftruncate(fd.as_raw_fd(), len as libc::off_t))?;
        Ok(fd)
    }
}

/// A memfd holding `bytes` (a job for a child), sealed against any change: the zygote passes it on,
/// the child reads it.
pub(crate) fn job_memfd(bytes: &[u8]) -> io::Result<OwnedFd> {
    // SAFETY: plain syscalls on a fresh fd that we wrap at once, writing from a valid slice.
    unsafe {
        let fd = check(libc::memfd_create(c"trajevo-job".as_ptr(), libc::MFD_CLOEXEC | libc::MFD_ALLOW_SEALING))?;
        let fd = OwnedFd::from_raw_fd(fd);
        let mut at = 0;
        while at < bytes.len() {
            let n = libc::write(fd.as_raw_fd(), bytes[at..].as_ptr().cast(), bytes.len() - at);
            if n < 0 {
                let err = io::Error::last_os_error();
                if err.kind() == io::ErrorKind::Interrupted {
                    continue;
                }
                return Err(err);
            }
            at += n as usize;
        }
        check(libc::fcntl(
            fd.as_raw_fd(),
            libc::F_ADD_SEALS,
            libc::F_SEAL_SHRINK | libc::F_SEAL_GROW | libc::F_SEAL_WRITE | libc::F_SEAL_SEAL,
        ))?;
        Ok(fd)
    }
}

pub(crate) fn fd_size(fd: RawFd) -> io::Result<u64> {
    // SAFETY: fstat into a zeroed stat struct.
    unsafe {
        let mut st: libc::stat = std::mem::zeroed();
        check(libc::fstat(fd, &mut st))?;
        Ok(st.st_size as u64)
    }
}

pub(crate) fn set_rlimit(resource: libc::__rlimit_resource_t, soft: u64, hard: u64) -> io::Result<()> {
    let limit = libc::rlimit { rlim_cur: soft, rlim_max: hard };
    // SAFETY: setrlimit with a valid struct.
    check(unsafe { libc::setrlimit(resource, &limit) })?;
    Ok(())
}

/// Closes every fd from `first` up.
pub(crate) fn close_from(first: RawFd) {
    // SAFETY: close_range only closes fds; nothing in this process uses those fds afterwards.
    unsafe {
        libc::syscall(libc::SYS_close_range, first as libc::c_uint, libc::c_uint::MAX, 0 as libc::c_uint);
    }
}

/// How a reaped child ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ExitStatus {
    Exited(i32),
    Signaled(i32),
}

/// How a reaped process ended, from its `wait4`: the raw wait status, its peak RSS and the CPU time it
/// used (user + system, every thread of it, and the children it reaped).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct Reaped {
    pub status: i32,
    pub max_rss_kb: u64,
    pub cpu_us: u64,
}

/// Bytes of an exit report: `X`, the wait status (i32), the peak RSS in KiB (u64) and the CPU time in
/// microseconds (u64), little-endian. The candidate's supervisor sends one to the worker, the zygote
/// one per child it reaps.
pub(crate) const EXIT_REPORT_LEN: usize = 21;

pub(crate) fn exit_report(r: &Reaped) -> [u8; EXIT_REPORT_LEN] {
    let mut report = [0u8; EXIT_REPORT_LEN];
    report[0] = b'X';
    report[1..5].copy_from_slice(&r.status.to_le_bytes());
    report[5..13].copy_from_slice(&r.max_rss_kb.to_le_bytes());
    report[13..21].copy_from_slice(&r.cpu_us.to_le_bytes());
    report
}

/// The exit report at the start of `bytes`, if one is there whole.
pub(crate) fn parse_exit_report(bytes: &[u8]) -> Option<Reaped> {
    let b = bytes.get(..EXIT_REPORT_LEN).filter(|b| b[0] == b'X')?;
    Some(Reaped {
        status: i32::from_le_bytes(b[1..5].try_into().ok()?),
        max_rss_kb: u64::from_le_bytes(b[5..13].try_into().ok()?),
        cpu_us: u64::from_le_bytes(b[13..21].try_into().ok()?),
    })
}

/// Bytes of a candidate report: `G` and the candidate process's pid (i32 LE) as its supervisor, in
/// the worker's PID namespace, sees it (the supervisor sends it once, right after the fork).
pub(crate) const CANDIDATE_REPORT_LEN: usize = 5;

pub(crate) fn candidate_report(pid: libc::pid_t) -> [u8; CANDIDATE_REPORT_LEN] {
    let mut report = [b'G'; CANDIDATE_REPORT_LEN];
    report[1..5].copy_from_slice(&pid.to_le_bytes());
    report
}

pub(crate) fn parse_candidate_report(bytes: &[u8]) -> Option<libc::pid_t> {
    let b = bytes.get(..CANDIDATE_REPORT_LEN).filter(|b| b[0] == b'G')?;
    Some(i32::from_le_bytes(b[1..5].try_into().ok()?))
}

fn cpu_us(usage: &libc::rusage) -> u64 {
    let us = |t: libc::timeval| t.tv_sec.max(0) as u64 * 1_000_000 + t.tv_usec.max(0) as u64;
    us(usage.ru_utime) + us(usage.ru_stime)
}

/// Blocks until `pid` ends: how it ended (see [`Reaped`]).
pub(crate) fn wait_raw(pid: libc::pid_t) -> io::Result<Reaped> {
    let mut status = 0;
    // SAFETY: rusage is plain integers, for which all zeros is a valid value.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        // SAFETY: wait4 writes only through the two out-pointers, which point at live locals.
        let ret = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
        if ret == pid {
            return Ok(Reaped { status, max_rss_kb: usage.ru_maxrss as u64, cpu_us: cpu_us(&usage) });
        }
        let err = io::Error::last_os_error();
        if ret >= 0 || err.kind() != io::ErrorKind::Interrupted {
            return Err(err);
        }
    }
}

/// The CPU-time clock of process `pid`: the scheduler's runtime of every thread of it, those that
/// ended included, to the nanosecond. Any process may read the clock of any process it can see by
/// pid (no permission is checked), and nothing the process does can set, stop or reset it.
pub(crate) fn process_cpu_clock(pid: libc::pid_t) -> Option<libc::clockid_t> {
    let mut clock: libc::clockid_t = 0;
    // SAFETY: writes one clockid_t through a pointer to a live local.
    (unsafe { libc::clock_getcpuclockid(pid, &mut clock) } == 0).then_some(clock)
}

/// What a CPU-time clock of [`process_cpu_clock`] reads (`None`: the process is gone).
pub(crate) fn cpu_time(clock: libc::clockid_t) -> Option<std::time::Duration> {
    // SAFETY: timespec is plain integers; clock_gettime writes it only.
    let mut ts: libc::timespec = unsafe { std::mem::zeroed() };
    // SAFETY: as above, through a pointer to a live local.
    if unsafe { libc::clock_gettime(clock, &mut ts) } != 0 {
        return None;
    }
    Some(std::time::Duration::new(ts.tv_sec.max(0) as u64, ts.tv_nsec.clamp(0, 999_999_999) as u32))
}

pub(crate) fn signal_name(sig: i32) -> String {
    let name = match sig {
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGBUS => "SIGBUS",
        libc::SIGABRT => "SIGABRT",
        libc::SIGFPE => "SIGFPE",
        libc::SIGILL => "SIGILL",
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGXCPU => "SIGXCPU",
        libc::SIGXFSZ => "SIGXFSZ",
        libc::SIGPIPE => "SIGPIPE",
        _ => return format!("signal {sig}"),
    };
    format!("{name} (signal {sig})")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_reports_round_trip_and_need_all_their_bytes() {
        let reaped = Reaped { status: -9, max_rss_kb: 1 << 40, cpu_us: 12_345_678 };
        let report = exit_report(&reaped);
        assert_eq!(parse_exit_report(&report), Some(reaped));
        assert_eq!(parse_exit_report(&report[..EXIT_REPORT_LEN - 1]), None);
        assert_eq!(parse_exit_report(b"U"), None);
        assert_eq!(parse_candidate_report(&candidate_report(4242)), Some(4242));
        assert_eq!(parse_candidate_report(&candidate_report(4242)[..4]), None);
    }

    #[test]
    fn a_process_cpu_clock_counts_every_thread_and_only_cpu() {
        // SAFETY: a plain getter.
        let me = unsafe { libc::getpid() };
        let clock = process_cpu_clock(me).expect("our own clock");
        let before = cpu_time(clock).unwrap();
        // Two threads busy for 150 ms of their own CPU each, then a sleep that costs none.
        let spin = || {
            std::thread::spawn(|| {
                // SAFETY: timespec is plain integers.
                let mut ts: libc::timespec = unsafe { std::mem::zeroed() };
                let thread_cpu = |ts: &mut libc::timespec| {
                    // SAFETY: writes the timespec only.
                    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, ts) };
                    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
                };
                let start = thread_cpu(&mut ts);
                while thread_cpu(&mut ts) - start < 0.15 {}
            })
        };
        let (a, b) = (spin(), spin());
        a.join().unwrap();
        b.join().unwrap();
        let spent = cpu_time(clock).unwrap() - before;
        assert!(spent.as_secs_f64() >= 0.3, "both ended threads count: {spent:?}");
        let slept = cpu_time(clock).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(200));
        assert!((cpu_time(clock).unwrap() - slept).as_secs_f64() < 0.1, "a sleep is not CPU");
        // A pid with no process has no clock (pids are below pid_max).
        let pid_max: libc::pid_t = std::fs::read_to_string("/proc/sys/kernel/pid_max").unwrap().trim().parse().unwrap();
        assert_eq!(process_cpu_clock(pid_max), None);
    }
}
