//! The last two layers of a candidate child's confinement, after its namespaces and privilege drop
//! (`isolate.rs`) and its rlimits:
//!
//! - **Landlock** (filesystem and, from ABI 4, TCP): reads only below the interpreter's own paths,
//!   writes only in its temp folder, no TCP bind or connect, and (ABI 6+) no signals to processes
//!   outside its sandbox. A second fence behind the mount namespace's view.
//! - **seccomp** (a BPF allow-list): only the system calls CPython and numpy need; `ioctl`, `prctl`,
//!   `prlimit64`, `clone`, `fcntl`, `futex`, `madvise` and `mmap` only with harmless arguments;
//!   everything else EPERM; foreign architectures and the x32 ABI kill the process.
//!
//! Invariant (with the namespaces of `isolate.rs`): *two evaluations that run at the same time (two
//! candidates, or two shards of one) cannot exchange a single bit through the kernel objects they
//! share.* Their read-only view is the host's own inodes, so the filter refuses every call that
//! leaves or reads state on a shared inode or in a per-user count: byte-range locks (POSIX and OFD,
//! `F_GETLK` included) and `flock`; leases, `F_NOTIFY`, `F_SETOWN`/`F_SETSIG`, `F_SETPIPE_SZ` (every
//! `fcntl` command but the fd-flag and dup ones); `futex` without `FUTEX_PRIVATE_FLAG` (a shared
//! futex on a mapped view file is keyed by its inode: a wait is answered EAGAIN without queueing,
//! anything else EPERM) and the futex2 calls; `pipe`/`pipe2` (pipe buffers count against a per-user
//! quota another sandbox can see fill up, and new pipe inodes show a global counter); `epoll` (a
//! per-user watch count); `mincore`, `fadvise64` and `madvise` advice that reclaims, merges (KSM) or
//! poisons pages (page-cache residency of shared files); `mmap` with `MAP_HUGETLB` (a host-wide
//! pool); `sysinfo` (host uptime, load, free memory and process count) and `statfs` (free blocks of
//! the host's disks). What stays shared and why it carries nothing useful is in docs/sandbox.md.
//!
//! [`probe`] says what this kernel offers of both; [`apply`] installs them in the calling (child) process.

use std::ffi::CString;
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};

use crate::isolate::Namespaces;

/// What the sandbox does on this machine (reported by the worker and by `trajevo-rs doctor`). Every
/// layer on offer must take effect in each child, or the candidate does not run.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Protections {
    /// The Landlock ABI version, when Landlock is enabled in this kernel.
    pub landlock_abi: Option<u32>,
    /// The seccomp allow-list can be installed (x86_64 only for now).
    pub seccomp: bool,
    /// The namespaces every candidate gets.
    #[serde(default)]
    pub namespaces: Namespaces,
    /// Candidates run with a non-root uid and every capability set empty.
    #[serde(default)]
    pub unprivileged: bool,
    /// Why a layer is off, when one is.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub notes: Vec<String>,
}

impl Protections {
    /// (layer, active, what it does), in the order `doctor` prints them.
    pub fn describe(&self) -> Vec<(String, bool, String)> {
        let abi = self.landlock_abi.unwrap_or(0);
        let ns = &self.namespaces;
        vec![
            (
                "unprivileged".into(),
                self.unprivileged,
                "non-root uid/gid, no supplementary groups, every capability set empty, locked securebits, no_new_privs".into(),
            ),
            ("user namespace".into(), ns.user, "its uid is mapped onto nobody (or onto you, when you are not root)".into()),
            (
                "mount namespace".into(),
                ns.mount,
                "a read-only view of the interpreter's files only, a 64 MiB private tmpfs as the only writable place; no /proc, no data".into(),
            ),
            ("IPC namespace".into(), ns.ipc, "no SysV IPC or POSIX message queues shared with the host".into()),
            ("UTS namespace".into(), ns.uts, "its own hostname and domain name".into()),
            ("network namespace".into(), ns.net, "no network interfaces at all".into()),
            ("PID namespace".into(), ns.pid, "sees no other process; everything it starts dies with it".into()),
            (
                "seccomp allow-list".into(),
                self.seccomp,
                "only the system calls CPython and numpy need; no sockets, exec, fork, mounts, IPC, device nodes, clock or hostname changes".into(),
            ),
            (
                "Landlock filesystem".into(),
                abi >= 1,
                "reads limited to the interpreter's paths, writes to the candidate's temp folder".into(),
            ),
            ("Landlock TCP".into(), abi >= 4, "no TCP bind or connect".into()),
            (
                "Landlock signal scoping".into(),
                abi >= 6,
                "cannot signal its worker or any process outside the sandbox".into(),
            ),
        ]
    }
}

// Landlock UAPI (linux/landlock.h).
const CREATE_RULESET_VERSION: u32 = 1;
const RULE_PATH_BENEATH: libc::c_int = 1;
const FS_EXECUTE: u64 = 1 << 0;
const FS_WRITE_FILE: u64 = 1 << 1;
const FS_READ_FILE: u64 = 1 << 2;
const FS_READ_DIR: u64 = 1 << 3;
const NET_BIND_TCP: u64 = 1 << 0;
const NET_CONNECT_TCP: u64 = 1 << 1;
const SCOPE_ABSTRACT_UNIX_SOCKET: u64 = 1 << 0;
const SCOPE_SIGNAL: u64 = 1 << 1;

#[repr(C)]
struct RulesetAttr {
    handled_access_fs: u64,
    handled_access_net: u64,
    scoped: u64,
}

#[repr(C, packed)]
struct PathBeneathAttr {
    allowed_access: u64,
    parent_fd: i32,
}

/// Every filesystem right the given ABI knows (13 in ABI 1, REFER in 2, TRUNCATE in 3, IOCTL_DEV in 5).
fn fs_rights(abi: u32) -> u64 {
    let mut bits = (1u64 << 13) - 1;
    if abi >= 2 {
        bits |= 1 << 13;
    }
    if abi >= 3 {
        bits |= 1 << 14;
    }
    if abi >= 5 {
        bits |= 1 << 15;
    }
    bits
}

fn landlock_abi() -> Option<u32> {
    // SAFETY: the version query takes no pointer and creates nothing.
    let v = unsafe {
        libc::syscall(
            libc::SYS_landlock_create_ruleset,
            std::ptr::null::<RulesetAttr>(),
            0usize,
            CREATE_RULESET_VERSION,
        )
    };
    (v > 0).then_some(v as u32)
}

/// What this kernel offers of Landlock and seccomp (the worker probes the namespaces itself, by
/// trying them in a child).
pub fn probe() -> Protections {
    // SAFETY: PR_GET_SECCOMP only reads the calling thread's mode.
    let seccomp_mode = unsafe { libc::prctl(libc::PR_GET_SECCOMP) };
    Protections {
        landlock_abi: landlock_abi(),
        seccomp: cfg!(target_arch = "x86_64") && seccomp_mode == 0,
        ..Protections::default()
    }
}

/// Paths a candidate may read, prepared in the worker (allocation is not for after fork).
#[derive(Debug, Clone)]
pub(crate) struct Policy {
    read: Vec<CString>,
}

impl Policy {
    /// `python_paths`: the interpreter's prefix and `sys.path` entries. Relative or missing paths are
    /// dropped; so is anything at or above the filesystem root.
    pub(crate) fn new(python_paths: &[PathBuf]) -> Policy {
        // Not /proc (as root, other processes' environments, API keys included) and not /dev as a
        // whole (raw disks).
        let mut read: Vec<PathBuf> =
            ["/usr", "/lib", "/lib64", "/etc", "/dev/urandom", "/dev/zero"].iter().map(PathBuf::from).collect();
        read.extend(python_paths.iter().filter(|p| p.is_absolute() && p.exists() && p.parent().is_some()).cloned());
        let read =
            read.iter().filter(|p| p.exists()).filter_map(|p| CString::new(p.as_os_str().as_bytes()).ok()).collect();
        Policy { read }
    }
}

/// Installs Landlock and the seccomp allow-list, as far as `offer` has them, in the calling process.
/// `false` when one of them did not take effect. Call last, after the rlimits (the filter forbids
/// changing them).
///
/// # Safety
/// Meant for the freshly forked, single-threaded candidate child.
pub(crate) unsafe fn apply(policy: &Policy, workdir: &Path, offer: &Protections) -> bool {
    // SAFETY: no_new_privs is required by both and only ever narrows what the process can do.
    if unsafe { libc::prctl(libc::PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) } != 0 {
        return false;
    }
    if let Some(abi) = offer.landlock_abi {
        // SAFETY: forwarded.
        if !unsafe { landlock(policy, workdir, abi) } {
            return false;
        }
    }
    // SAFETY: forwarded.
    !offer.seccomp || unsafe { seccomp() }
}

unsafe fn landlock(policy: &Policy, workdir: &Path, abi: u32) -> bool {
    let all = fs_rights(abi);
    let attr = RulesetAttr {
        handled_access_fs: all,
        handled_access_net: if abi >= 4 { NET_BIND_TCP | NET_CONNECT_TCP } else { 0 },
        scoped: if abi >= 6 { SCOPE_ABSTRACT_UNIX_SOCKET | SCOPE_SIGNAL } else { 0 },
    };
    let size = match abi {
        1..=3 => 8,
        4 | 5 => 16,
        _ => std::mem::size_of::<RulesetAttr>(),
    };
    // SAFETY: attr outlives the call; size matches the fields this ABI reads.
    let ruleset = unsafe { libc::syscall(libc::SYS_landlock_create_ruleset, &attr as *const RulesetAttr, size, 0u32) };
    if ruleset < 0 {
        return false;
    }
    let ruleset = ruleset as libc::c_int;
    let add = |path: &CString, access: u64| {
        // SAFETY: open/close on a path we own; the rule struct outlives the syscall.
        unsafe {
            let fd = libc::open(path.as_ptr(), libc::O_PATH | libc::O_CLOEXEC);
            if fd < 0 {
                return;
            }
            let rule = PathBeneathAttr { allowed_access: access, parent_fd: fd };
            libc::syscall(
                libc::SYS_landlock_add_rule,
                ruleset,
                RULE_PATH_BENEATH,
                &rule as *const PathBeneathAttr,
                0u32,
            );
            libc::close(fd);
        }
    };
    for path in &policy.read {
        add(path, FS_READ_FILE | FS_READ_DIR | FS_EXECUTE);
    }
    let null = c"/dev/null".to_owned();
    add(&null, FS_READ_FILE | FS_WRITE_FILE);
    if let Ok(dir) = CString::new(workdir.as_os_str().as_bytes()) {
        add(&dir, all);
    }
    // SAFETY: restricts only this process (and what it would fork).
    let ok = unsafe { libc::syscall(libc::SYS_landlock_restrict_self, ruleset, 0u32) } == 0;
    // SAFETY: our own fd.
    unsafe { libc::close(ruleset) };
    ok
}

// seccomp BPF (linux/filter.h, linux/seccomp.h).
const BPF_LD_W_ABS: u16 = 0x20;
const BPF_JEQ_K: u16 = 0x15;
const BPF_JGE_K: u16 = 0x35;
const BPF_JSET_K: u16 = 0x45;
const BPF_RET_K: u16 = 0x06;
const SECCOMP_RET_ALLOW: u32 = 0x7fff_0000;
const SECCOMP_RET_ERRNO: u32 = 0x0005_0000;
const SECCOMP_RET_KILL_PROCESS: u32 = 0x8000_0000;
const AUDIT_ARCH_X86_64: u32 = 0xC000_003E;
const X32_SYSCALL_BIT: u32 = 0x4000_0000;

fn stmt(code: u16, k: u32) -> libc::sock_filter {
    libc::sock_filter { code, jt: 0, jf: 0, k }
}

fn jump(code: u16, k: u32, jt: u8, jf: u8) -> libc::sock_filter {
    libc::sock_filter { code, jt, jf, k }
}

/// System calls a candidate may make with any arguments: what CPython, numpy and the runner use.
/// Everything else fails with EPERM (kill only for a foreign architecture or the x32 ABI). Not here
/// on purpose: sockets, exec, process creation (`fork`, non-thread `clone`), `setpgid`/`setsid`,
/// every mount and namespace call, SysV IPC, `memfd_create`, `mknod`, `chmod`/`chown`/`utime`/xattrs,
/// `swapon`, `fanotify`/`inotify`, clock/hostname/domain setting, `syslog`, `acct`, `vhangup`,
/// `mlock*`, scheduling changes (`sched_set*`, `setpriority`), `ptrace`, `bpf`, `perf_event_open`,
/// keyrings, `io_uring`, `userfaultfd`, and the shared-state calls of the module's invariant (`flock`,
/// `pipe`, `epoll`, `mincore`, `fadvise64`, `sysinfo`, `statfs`, `futex_waitv`, `cachestat`,
/// `preadv2`). `fcntl`, `futex`, `madvise` and `mmap` are allowed with some arguments only (see
/// [`filter`]).
#[cfg(target_arch = "x86_64")]
const ALLOWED: &[libc::c_long] = &[
    libc::SYS_read,
    libc::SYS_write,
    libc::SYS_readv,
    libc::SYS_writev,
    libc::SYS_pread64,
    libc::SYS_pwrite64,
    libc::SYS_preadv,
    libc::SYS_pwritev,
    libc::SYS_lseek,
    libc::SYS_close,
    libc::SYS_close_range,
    libc::SYS_open,
    libc::SYS_openat,
    libc::SYS_stat,
    libc::SYS_fstat,
    libc::SYS_lstat,
    libc::SYS_newfstatat,
    libc::SYS_statx,
    libc::SYS_access,
    libc::SYS_faccessat,
    libc::SYS_faccessat2,
    libc::SYS_readlink,
    libc::SYS_readlinkat,
    libc::SYS_getdents,
    libc::SYS_getdents64,
    libc::SYS_getcwd,
    libc::SYS_chdir,
    libc::SYS_fchdir,
    libc::SYS_fsync,
    libc::SYS_fdatasync,
    libc::SYS_truncate,
    libc::SYS_ftruncate,
    libc::SYS_fallocate,
    libc::SYS_mkdir,
    libc::SYS_mkdirat,
    libc::SYS_rmdir,
    libc::SYS_unlink,
    libc::SYS_unlinkat,
    libc::SYS_rename,
    libc::SYS_renameat,
    libc::SYS_renameat2,
    libc::SYS_umask,
    libc::SYS_dup,
    libc::SYS_dup2,
    libc::SYS_dup3,
    libc::SYS_poll,
    libc::SYS_ppoll,
    libc::SYS_select,
    libc::SYS_pselect6,
    libc::SYS_eventfd2,
    libc::SYS_munmap,
    libc::SYS_mprotect,
    libc::SYS_mremap,
    libc::SYS_msync,
    libc::SYS_brk,
    libc::SYS_rt_sigaction,
    libc::SYS_rt_sigprocmask,
    libc::SYS_rt_sigreturn,
    libc::SYS_rt_sigpending,
    libc::SYS_rt_sigtimedwait,
    libc::SYS_rt_sigsuspend,
    libc::SYS_sigaltstack,
    libc::SYS_pause,
    libc::SYS_kill,
    libc::SYS_tgkill,
    libc::SYS_tkill,
    libc::SYS_restart_syscall,
    libc::SYS_alarm,
    libc::SYS_getitimer,
    libc::SYS_setitimer,
    libc::SYS_timer_create,
    libc::SYS_timer_settime,
    libc::SYS_timer_gettime,
    libc::SYS_timer_getoverrun,
    libc::SYS_timer_delete,
    libc::SYS_nanosleep,
    libc::SYS_clock_nanosleep,
    libc::SYS_clock_gettime,
    libc::SYS_clock_getres,
    libc::SYS_gettimeofday,
    libc::SYS_time,
    libc::SYS_times,
    libc::SYS_getpid,
    libc::SYS_gettid,
    libc::SYS_getppid,
    libc::SYS_getpgrp,
    libc::SYS_getpgid,
    libc::SYS_getsid,
    libc::SYS_getuid,
    libc::SYS_geteuid,
    libc::SYS_getgid,
    libc::SYS_getegid,
    libc::SYS_getresuid,
    libc::SYS_getresgid,
    libc::SYS_getgroups,
    libc::SYS_capget,
    libc::SYS_getrlimit,
    libc::SYS_getrusage,
    libc::SYS_getpriority,
    libc::SYS_uname,
    libc::SYS_sched_yield,
    libc::SYS_sched_getaffinity,
    libc::SYS_sched_getparam,
    libc::SYS_sched_getscheduler,
    libc::SYS_sched_getattr,
    libc::SYS_sched_get_priority_max,
    libc::SYS_sched_get_priority_min,
    libc::SYS_sched_rr_get_interval,
    libc::SYS_getcpu,
    libc::SYS_set_robust_list,
    libc::SYS_get_robust_list,
    libc::SYS_set_tid_address,
    libc::SYS_rseq,
    libc::SYS_arch_prctl,
    libc::SYS_membarrier,
    libc::SYS_getrandom,
    libc::SYS_wait4,
    libc::SYS_waitid,
    libc::SYS_exit,
    libc::SYS_exit_group,
];

/// `ioctl` requests allowed: terminal and fd-flag queries only (no TIOCSTI, no TIOCLINUX).
const IOCTLS: &[u32] = &[
    0x5401, // TCGETS
    0x5413, // TIOCGWINSZ
    0x541B, // FIONREAD
    0x5421, // FIONBIO
    0x5450, // FIONCLEX
    0x5451, // FIOCLEX
];

/// `prctl` options allowed: queries and mapping names (nothing that changes the sandbox: no
/// PDEATHSIG, DUMPABLE, SECUREBITS, ambient capabilities, subreaper, PR_SET_MM or ptracer; and no
/// PR_SET_NAME: a thread's name is shown raw by the host's process tools, escape sequences included;
/// a mapping's name is checked by the kernel for printable characters).
const PRCTLS: &[u32] = &[
    2,           // PR_GET_PDEATHSIG
    3,           // PR_GET_DUMPABLE
    16,          // PR_GET_NAME
    21,          // PR_GET_SECCOMP
    23,          // PR_CAPBSET_READ
    27,          // PR_GET_SECUREBITS
    39,          // PR_GET_NO_NEW_PRIVS
    0x5356_4d41, // PR_SET_VMA (glibc names anonymous mappings)
];

/// `fcntl` commands allowed: duplicating descriptors and their flags. Everything else touches state
/// another process can see: record locks (F_SETLK/F_SETLKW/F_GETLK and the F_OFD_* ones, which also
/// work on a read-only descriptor of a shared file), leases, F_NOTIFY (dnotify on a shared folder),
/// F_SETOWN/F_SETSIG, F_SETPIPE_SZ (the per-user pipe quota), seals and write hints.
const FCNTLS: &[u32] = &[
    0,    // F_DUPFD
    1,    // F_GETFD
    2,    // F_SETFD
    3,    // F_GETFL
    4,    // F_SETFL
    1030, // F_DUPFD_CLOEXEC
];

/// `futex` flag that keys a futex by (process, address) instead of (inode, offset) for a shared
/// file mapping: without it, two processes that map the same view file meet on the same futex.
const FUTEX_PRIVATE_FLAG: u32 = 128;
/// FUTEX_WAIT and FUTEX_WAIT_BITSET, with and without FUTEX_CLOCK_REALTIME (256): without the
/// private flag they are answered EAGAIN ("the value changed, look again") without queueing the
/// waiter. glibc's `pthread_join` waits this way on a thread id (the kernel's wake at thread exit is
/// a shared one); on EAGAIN it simply looks at the id again, so a join still works (as a poll),
/// where EPERM would abort the process.
const SHARED_FUTEX_WAITS: &[u32] = &[0, 9, 256, 265];

/// `madvise` advice allowed: the process's own memory only. Not MADV_REMOVE (9), MADV_MERGEABLE and
/// MADV_UNMERGEABLE (12, 13: KSM shares equal pages across processes), MADV_COLD and MADV_PAGEOUT
/// (20, 21: page-cache reclaim of shared files), MADV_HWPOISON and MADV_SOFT_OFFLINE (100, 101).
const MADVICES: &[u32] = &[
    0,   // MADV_NORMAL
    1,   // MADV_RANDOM
    2,   // MADV_SEQUENTIAL
    3,   // MADV_WILLNEED (reads ahead: what a read does)
    4,   // MADV_DONTNEED (glibc's malloc and thread stacks)
    8,   // MADV_FREE
    10,  // MADV_DONTFORK
    11,  // MADV_DOFORK
    14,  // MADV_HUGEPAGE (numpy's large arrays)
    15,  // MADV_NOHUGEPAGE
    16,  // MADV_DONTDUMP
    17,  // MADV_DODUMP
    18,  // MADV_WIPEONFORK
    19,  // MADV_KEEPONFORK
    22,  // MADV_POPULATE_READ
    23,  // MADV_POPULATE_WRITE
    24,  // MADV_DONTNEED_LOCKED
    25,  // MADV_COLLAPSE
    102, // MADV_GUARD_INSTALL
    103, // MADV_GUARD_REMOVE
];

/// `mmap` flag refused: huge pages come from a host-wide pool another sandbox would see drained.
const MAP_HUGETLB: u32 = 0x40000;

/// Where the syscall arguments sit in `struct seccomp_data` (low 32 bits, little-endian).
const fn arg_lo(i: u32) -> u32 {
    16 + 8 * i
}

#[cfg(target_arch = "x86_64")]
fn filter() -> Vec<libc::sock_filter> {
    let allow = || stmt(BPF_RET_K, SECCOMP_RET_ALLOW);
    let eperm = || stmt(BPF_RET_K, SECCOMP_RET_ERRNO | libc::EPERM as u32);
    let mut f = vec![
        stmt(BPF_LD_W_ABS, 4), // arch
        jump(BPF_JEQ_K, AUDIT_ARCH_X86_64, 1, 0),
        stmt(BPF_RET_K, SECCOMP_RET_KILL_PROCESS),
        stmt(BPF_LD_W_ABS, 0), // syscall number
        jump(BPF_JGE_K, X32_SYSCALL_BIT, 0, 1),
        stmt(BPF_RET_K, SECCOMP_RET_KILL_PROCESS),
    ];
    for &nr in ALLOWED {
        f.push(jump(BPF_JEQ_K, nr as u32, 0, 1));
        f.push(allow());
    }
    // A block for one syscall whose arguments decide; it always returns, so the syscall number
    // needs no reloading after it.
    let guarded = |f: &mut Vec<libc::sock_filter>, nr: libc::c_long, block: Vec<libc::sock_filter>| {
        f.push(jump(BPF_JEQ_K, nr as u32, 0, block.len() as u8));
        f.extend(block);
    };
    let one_of = |arg: u32, values: &[u32]| {
        let mut b = vec![stmt(BPF_LD_W_ABS, arg_lo(arg))];
        for &v in values {
            b.push(jump(BPF_JEQ_K, v, 0, 1));
            b.push(allow());
        }
        b.push(eperm());
        b
    };
    guarded(&mut f, libc::SYS_ioctl, one_of(1, IOCTLS));
    guarded(&mut f, libc::SYS_prctl, one_of(0, PRCTLS));
    guarded(&mut f, libc::SYS_fcntl, one_of(1, FCNTLS));
    guarded(&mut f, libc::SYS_madvise, one_of(2, MADVICES));
    // futex: private ones only (the op's FUTEX_PRIVATE_FLAG); a shared wait is answered EAGAIN.
    let mut b = vec![stmt(BPF_LD_W_ABS, arg_lo(1))];
    let waits = SHARED_FUTEX_WAITS.len() as u8;
    // To `allow` (past the waits, EPERM and EAGAIN), else on to the waits.
    b.push(jump(BPF_JSET_K, FUTEX_PRIVATE_FLAG, waits + 2, 0));
    for (i, &op) in SHARED_FUTEX_WAITS.iter().enumerate() {
        // To EAGAIN: past the remaining waits and EPERM.
        b.push(jump(BPF_JEQ_K, op, waits - i as u8, 0));
    }
    b.push(eperm());
    b.push(stmt(BPF_RET_K, SECCOMP_RET_ERRNO | libc::EAGAIN as u32));
    b.push(allow());
    guarded(&mut f, libc::SYS_futex, b);
    // mmap: anything but huge pages from the host's pool.
    guarded(
        &mut f,
        libc::SYS_mmap,
        vec![stmt(BPF_LD_W_ABS, arg_lo(3)), jump(BPF_JSET_K, MAP_HUGETLB, 0, 1), eperm(), allow()],
    );
    // prlimit64: reading one's own limits only (pid 0, no new limit).
    let mut b = Vec::new();
    for off in [arg_lo(0), arg_lo(0) + 4, arg_lo(2), arg_lo(2) + 4] {
        b.push(stmt(BPF_LD_W_ABS, off));
        b.push(jump(BPF_JEQ_K, 0, 1, 0));
        b.push(eperm());
    }
    b.push(allow());
    guarded(&mut f, libc::SYS_prlimit64, b);
    // clone: threads only (CLONE_THREAD, no namespace flags).
    let namespaces = (libc::CLONE_NEWUSER
        | libc::CLONE_NEWNS
        | libc::CLONE_NEWPID
        | libc::CLONE_NEWNET
        | libc::CLONE_NEWIPC
        | libc::CLONE_NEWUTS
        | libc::CLONE_NEWCGROUP) as u32;
    guarded(
        &mut f,
        libc::SYS_clone,
        vec![
            stmt(BPF_LD_W_ABS, arg_lo(0)),
            jump(BPF_JSET_K, libc::CLONE_THREAD as u32, 1, 0),
            eperm(),
            jump(BPF_JSET_K, namespaces, 0, 1),
            eperm(),
            allow(),
        ],
    );
    // clone3 hides its flags behind a pointer: ENOSYS makes libc fall back to clone, whose flags we see.
    f.push(jump(BPF_JEQ_K, libc::SYS_clone3 as u32, 0, 1));
    f.push(stmt(BPF_RET_K, SECCOMP_RET_ERRNO | libc::ENOSYS as u32));
    f.push(eperm());
    f
}

#[cfg(target_arch = "x86_64")]
unsafe fn seccomp() -> bool {
    let filter = filter();
    let prog = libc::sock_fprog { len: filter.len() as u16, filter: filter.as_ptr() as *mut libc::sock_filter };
    // SAFETY: prog points at a valid filter for the duration of the call.
    unsafe { libc::prctl(libc::PR_SET_SECCOMP, libc::SECCOMP_MODE_FILTER, &prog as *const libc::sock_fprog) == 0 }
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn seccomp() -> bool {
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn landlock_rights_grow_with_the_abi() {
        assert_eq!(fs_rights(1).count_ones(), 13);
        assert_eq!(fs_rights(3).count_ones(), 15);
        assert_eq!(fs_rights(7).count_ones(), 16);
    }

    /// Runs the filter on one syscall (a tiny BPF interpreter for the instructions we emit); `args`
    /// are the low words of the first three arguments (high words are zero, the fourth is 0).
    #[cfg(target_arch = "x86_64")]
    fn verdict(nr: u32, args: &[u32; 3]) -> u32 {
        verdict4(nr, &[args[0], args[1], args[2], 0])
    }

    #[cfg(target_arch = "x86_64")]
    fn verdict4(nr: u32, args: &[u32; 4]) -> u32 {
        let f = filter();
        let (mut pc, mut acc) = (0usize, 0u32);
        let data = [nr, AUDIT_ARCH_X86_64, 0, 0, args[0], 0, args[1], 0, args[2], 0, args[3], 0];
        loop {
            let ins = &f[pc];
            pc += 1;
            match ins.code {
                BPF_LD_W_ABS => acc = data[ins.k as usize / 4],
                BPF_JEQ_K => pc += if acc == ins.k { ins.jt } else { ins.jf } as usize,
                BPF_JGE_K => pc += if acc >= ins.k { ins.jt } else { ins.jf } as usize,
                BPF_JSET_K => pc += if acc & ins.k != 0 { ins.jt } else { ins.jf } as usize,
                BPF_RET_K => return ins.k,
                other => panic!("unexpected opcode {other:#x}"),
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn filter_is_an_allow_list() {
        let eperm = SECCOMP_RET_ERRNO | libc::EPERM as u32;
        for denied in [
            libc::SYS_socket,
            libc::SYS_execve,
            libc::SYS_fork,
            libc::SYS_setrlimit,
            libc::SYS_setpgid,
            libc::SYS_setsid,
            libc::SYS_mknod,
            libc::SYS_mknodat,
            libc::SYS_mount,
            libc::SYS_mount_setattr,
            libc::SYS_fanotify_init,
            libc::SYS_swapon,
            libc::SYS_shmget,
            libc::SYS_msgget,
            libc::SYS_memfd_create,
            libc::SYS_settimeofday,
            libc::SYS_clock_settime,
            libc::SYS_sethostname,
            libc::SYS_setdomainname,
            libc::SYS_syslog,
            libc::SYS_acct,
            libc::SYS_vhangup,
            libc::SYS_mlockall,
            libc::SYS_sched_setscheduler,
            libc::SYS_sched_setaffinity,
            libc::SYS_setpriority,
            libc::SYS_chmod,
            libc::SYS_fchown,
            libc::SYS_utimensat,
            libc::SYS_setxattr,
            libc::SYS_ptrace,
            libc::SYS_unshare,
            // Shared state between sandboxes.
            libc::SYS_flock,
            libc::SYS_pipe,
            libc::SYS_pipe2,
            libc::SYS_epoll_create1,
            libc::SYS_epoll_ctl,
            libc::SYS_mincore,
            libc::SYS_fadvise64,
            libc::SYS_readahead,
            libc::SYS_preadv2,
            libc::SYS_sysinfo,
            libc::SYS_statfs,
            libc::SYS_fstatfs,
            libc::SYS_inotify_init1,
            libc::SYS_rt_sigqueueinfo,
            449, // futex_waitv
            451, // cachestat
            454, // futex_wake
            455, // futex_wait
            999,
        ] {
            assert_eq!(verdict(denied as u32, &[0, 0, 0]), eperm, "syscall {denied}");
        }
        for allowed in [libc::SYS_read, libc::SYS_write, libc::SYS_exit_group, libc::SYS_openat, libc::SYS_eventfd2] {
            assert_eq!(verdict(allowed as u32, &[0, 0, 0]), SECCOMP_RET_ALLOW, "syscall {allowed}");
        }
        assert_eq!(verdict(libc::SYS_clone3 as u32, &[0, 0, 0]), SECCOMP_RET_ERRNO | libc::ENOSYS as u32);
        // clone: a thread is allowed, a process or a thread in new namespaces is not.
        let thread = (libc::CLONE_VM | libc::CLONE_THREAD | libc::CLONE_SIGHAND) as u32;
        assert_eq!(verdict(libc::SYS_clone as u32, &[thread, 0, 0]), SECCOMP_RET_ALLOW);
        assert_eq!(verdict(libc::SYS_clone as u32, &[libc::SIGCHLD as u32, 0, 0]), eperm);
        assert_eq!(verdict(libc::SYS_clone as u32, &[thread | libc::CLONE_NEWNET as u32, 0, 0]), eperm);
        // ioctl: TCGETS yes, TIOCSTI and TIOCLINUX no.
        assert_eq!(verdict(libc::SYS_ioctl as u32, &[1, 0x5401, 0]), SECCOMP_RET_ALLOW);
        assert_eq!(verdict(libc::SYS_ioctl as u32, &[1, 0x5412, 0]), eperm);
        assert_eq!(verdict(libc::SYS_ioctl as u32, &[1, 0x541C, 0]), eperm);
        // prctl: naming a mapping yes; naming a thread (shown raw by the host's tools), clearing
        // PDEATHSIG or setting securebits no.
        assert_eq!(verdict(libc::SYS_prctl as u32, &[0x5356_4d41, 0, 0]), SECCOMP_RET_ALLOW);
        assert_eq!(verdict(libc::SYS_prctl as u32, &[15, 0, 0]), eperm);
        assert_eq!(verdict(libc::SYS_prctl as u32, &[1, 0, 0]), eperm);
        assert_eq!(verdict(libc::SYS_prctl as u32, &[28, 0, 0]), eperm);
        // prlimit64: reading own limits yes, setting or another process no.
        assert_eq!(verdict(libc::SYS_prlimit64 as u32, &[0, 0, 0]), SECCOMP_RET_ALLOW);
        assert_eq!(verdict(libc::SYS_prlimit64 as u32, &[0, 0, 0x1000]), eperm);
        assert_eq!(verdict(libc::SYS_prlimit64 as u32, &[7, 0, 0]), eperm);
        // fcntl: descriptor flags and dups yes; locks, leases, dnotify, owners, pipe sizes, seals no.
        let fcntl = libc::SYS_fcntl as u32;
        for cmd in [libc::F_DUPFD, libc::F_GETFD, libc::F_SETFD, libc::F_GETFL, libc::F_SETFL, libc::F_DUPFD_CLOEXEC] {
            assert_eq!(verdict(fcntl, &[3, cmd as u32, 0]), SECCOMP_RET_ALLOW, "fcntl {cmd}");
        }
        for cmd in [
            libc::F_GETLK,
            libc::F_SETLK,
            libc::F_SETLKW,
            libc::F_OFD_GETLK,
            libc::F_OFD_SETLK,
            libc::F_OFD_SETLKW,
            libc::F_SETLEASE,
            libc::F_GETLEASE,
            libc::F_NOTIFY,
            libc::F_SETOWN,
            10, // F_SETSIG
            15, // F_SETOWN_EX
            libc::F_SETPIPE_SZ,
            libc::F_GETPIPE_SZ,
            libc::F_ADD_SEALS,
            1036, // F_SET_RW_HINT
        ] {
            assert_eq!(verdict(fcntl, &[3, cmd as u32, 0]), eperm, "fcntl {cmd}");
        }
        // futex: private yes (every op); a shared wait EAGAIN without waiting; a shared wake,
        // requeue or PI operation EPERM.
        let futex = libc::SYS_futex as u32;
        let private = FUTEX_PRIVATE_FLAG;
        for op in [0, 1, 9, 10, 9 | 256, 5, 4, 6, 7] {
            assert_eq!(verdict(futex, &[0x1000, op | private, 0]), SECCOMP_RET_ALLOW, "futex {op} private");
        }
        for op in [0, 9, 256, 9 | 256] {
            assert_eq!(verdict(futex, &[0x1000, op, 0]), SECCOMP_RET_ERRNO | libc::EAGAIN as u32, "futex {op}");
        }
        for op in [1, 3, 4, 5, 6, 7, 8, 10, 11, 12, 13] {
            assert_eq!(verdict(futex, &[0x1000, op, 0]), eperm, "shared futex {op}");
        }
        // madvise: own memory yes; KSM, page-cache reclaim, poisoning no.
        let madvise = libc::SYS_madvise as u32;
        for advice in [libc::MADV_DONTNEED, libc::MADV_FREE, libc::MADV_HUGEPAGE, libc::MADV_WILLNEED] {
            assert_eq!(verdict(madvise, &[0x1000, 4096, advice as u32]), SECCOMP_RET_ALLOW, "madvise {advice}");
        }
        for advice in [9, 12, 13, 20, 21, 100, 101] {
            assert_eq!(verdict(madvise, &[0x1000, 4096, advice]), eperm, "madvise {advice}");
        }
        // mmap: anything but MAP_HUGETLB.
        let mmap = libc::SYS_mmap as u32;
        let anon = (libc::MAP_PRIVATE | libc::MAP_ANONYMOUS) as u32;
        assert_eq!(verdict4(mmap, &[0, 4096, 3, anon]), SECCOMP_RET_ALLOW);
        assert_eq!(verdict4(mmap, &[0, 4096, 1, libc::MAP_SHARED as u32]), SECCOMP_RET_ALLOW);
        assert_eq!(verdict4(mmap, &[0, 2 << 20, 3, anon | MAP_HUGETLB]), eperm);
        // The x32 ABI and foreign architectures are killed.
        assert_eq!(verdict(X32_SYSCALL_BIT | 1, &[0, 0, 0]), SECCOMP_RET_KILL_PROCESS);
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn filter_jumps_stay_inside_the_program() {
        let f = filter();
        for (i, ins) in f.iter().enumerate() {
            if ins.code & 0x07 == 0x05 {
                assert!(i + 1 + (ins.jt.max(ins.jf) as usize) < f.len(), "jump out of range at {i}");
            }
        }
        assert_eq!(f.last().unwrap().k, SECCOMP_RET_ERRNO | libc::EPERM as u32);
    }

    #[test]
    fn policy_drops_relative_and_missing_paths() {
        let p = Policy::new(&[PathBuf::from("relative"), PathBuf::from("/nonexistent/x"), PathBuf::from("/tmp")]);
        let paths: Vec<String> = p.read.iter().map(|c| c.to_string_lossy().into_owned()).collect();
        assert!(paths.contains(&"/tmp".to_string()) && paths.contains(&"/usr".to_string()));
        assert!(!paths.iter().any(|p| p == "relative" || p.starts_with("/nonexistent")));
    }
}
