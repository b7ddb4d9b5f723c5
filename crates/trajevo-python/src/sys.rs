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

/// Bytes of an exit report: `X`, the wait status (i32) and the peak RSS in KiB (u64), little-endian.
/// The candidate's supervisor sends one to the worker, the zygote one per child it reaps.
pub(crate) const EXIT_REPORT_LEN: usize = 13;

pub(crate) fn exit_report(status: i32, max_rss_kb: u64) -> [u8; EXIT_REPORT_LEN] {
    let mut report = [0u8; EXIT_REPORT_LEN];
    report[0] = b'X';
    report[1..5].copy_from_slice(&status.to_le_bytes());
    report[5..13].copy_from_slice(&max_rss_kb.to_le_bytes());
    report
}

/// The (wait status, peak RSS) of an exit report at the start of `bytes`, if one is there whole.
pub(crate) fn parse_exit_report(bytes: &[u8]) -> Option<(i32, u64)> {
    let b = bytes.get(..EXIT_REPORT_LEN).filter(|b| b[0] == b'X')?;
    Some((i32::from_le_bytes(b[1..5].try_into().ok()?), u64::from_le_bytes(b[5..13].try_into().ok()?)))
}

/// Blocks until `pid` ends: its raw wait status and peak RSS (KiB).
pub(crate) fn wait_raw(pid: libc::pid_t) -> io::Result<(i32, u64)> {
    let mut status = 0;
    // SAFETY: rusage is plain integers, for which all zeros is a valid value.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        // SAFETY: wait4 writes only through the two out-pointers, which point at live locals.
        let ret = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
        if ret == pid {
            return Ok((status, usage.ru_maxrss as u64));
        }
        let err = io::Error::last_os_error();
        if ret >= 0 || err.kind() != io::ErrorKind::Interrupted {
            return Err(err);
        }
    }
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
        let report = exit_report(-9, 1 << 40);
        assert_eq!(parse_exit_report(&report), Some((-9, 1 << 40)));
        assert_eq!(parse_exit_report(&report[..12]), None);
        assert_eq!(parse_exit_report(b"U"), None);
    }
}
