//! The candidate child's confinement beyond rlimits, with what works unprivileged on Linux:
//!
//! - **Landlock** (filesystem and, from ABI 4, TCP): the child may read only the interpreter's own
//!   paths (its prefix and `sys.path` entries, `/usr`, `/lib*`, `/etc`, a few `/dev` nodes), may write only
//!   in its temp folder, may not bind or connect TCP sockets, and (ABI 6+) may not signal processes
//!   outside its sandbox, such as its worker. The benchmark files, and with them the future, stay out of
//!   reach.
//! - **seccomp** (a BPF filter): no sockets at all (so no network, loopback or DNS), no `execve`, no new
//!   processes (threads are allowed), no raising of rlimits, no ptrace, namespaces, mounts, BPF or
//!   keyrings.
//!
//! [`probe`] says what this kernel offers; [`apply`] installs both in the calling (child) process.

use std::ffi::CString;
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};

/// What the sandbox can do on this machine (reported by the worker and by `trajevo-rs doctor`).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Protections {
    /// The Landlock ABI version, when Landlock is enabled in this kernel.
    pub landlock_abi: Option<u32>,
    /// A seccomp filter can be installed (x86_64 only for now).
    pub seccomp: bool,
}

impl Protections {
    pub fn describe(&self) -> Vec<(String, bool, String)> {
        let abi = self.landlock_abi.unwrap_or(0);
        vec![
            (
                "seccomp filter".into(),
                self.seccomp,
                "no sockets (network, loopback, DNS), no exec, no new processes, no raising rlimits".into(),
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

/// What this kernel offers.
pub fn probe() -> Protections {
    // SAFETY: PR_GET_SECCOMP only reads the calling thread's mode.
    let seccomp_mode = unsafe { libc::prctl(libc::PR_GET_SECCOMP) };
    Protections { landlock_abi: landlock_abi(), seccomp: cfg!(target_arch = "x86_64") && seccomp_mode == 0 }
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

/// Installs Landlock (when available) and the seccomp filter in the calling process. Returns which
/// took effect. Call after the rlimits are set (the filter forbids changing them).
///
/// # Safety
/// Meant for the freshly forked, single-threaded candidate child.
pub(crate) unsafe fn apply(policy: &Policy, workdir: &Path, offer: &Protections) -> Protections {
    let mut applied = Protections::default();
    // SAFETY: no_new_privs is required by both and only ever narrows what the process can do.
    if unsafe { libc::prctl(libc::PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) } != 0 {
        return applied;
    }
    if let Some(abi) = offer.landlock_abi {
        // SAFETY: forwarded.
        if unsafe { landlock(policy, workdir, abi) } {
            applied.landlock_abi = Some(abi);
        }
    }
    // SAFETY: forwarded.
    if offer.seccomp && unsafe { seccomp() } {
        applied.seccomp = true;
    }
    applied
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

/// Syscalls refused with EPERM.
#[cfg(target_arch = "x86_64")]
const DENIED: &[libc::c_long] = &[
    libc::SYS_socket,
    libc::SYS_socketpair,
    libc::SYS_execve,
    libc::SYS_execveat,
    libc::SYS_fork,
    libc::SYS_vfork,
    libc::SYS_setrlimit,
    libc::SYS_prlimit64,
    libc::SYS_ptrace,
    libc::SYS_process_vm_readv,
    libc::SYS_process_vm_writev,
    libc::SYS_unshare,
    libc::SYS_setns,
    libc::SYS_mount,
    libc::SYS_umount2,
    libc::SYS_chroot,
    libc::SYS_pivot_root,
    libc::SYS_bpf,
    libc::SYS_perf_event_open,
    libc::SYS_keyctl,
    libc::SYS_add_key,
    libc::SYS_request_key,
    libc::SYS_userfaultfd,
    libc::SYS_io_uring_setup,
];

#[cfg(target_arch = "x86_64")]
fn filter() -> Vec<libc::sock_filter> {
    let errno = |e: i32| stmt(BPF_RET_K, SECCOMP_RET_ERRNO | e as u32);
    let mut f = vec![
        stmt(BPF_LD_W_ABS, 4), // arch
        jump(BPF_JEQ_K, AUDIT_ARCH_X86_64, 1, 0),
        stmt(BPF_RET_K, SECCOMP_RET_KILL_PROCESS),
        stmt(BPF_LD_W_ABS, 0), // syscall number
        jump(BPF_JGE_K, X32_SYSCALL_BIT, 0, 1),
        errno(libc::EPERM),
    ];
    for &nr in DENIED {
        f.push(jump(BPF_JEQ_K, nr as u32, 0, 1));
        f.push(errno(libc::EPERM));
    }
    // clone3 hides its flags behind a pointer: refuse it so libc falls back to clone, whose flags we see.
    f.push(jump(BPF_JEQ_K, libc::SYS_clone3 as u32, 0, 1));
    f.push(errno(libc::ENOSYS));
    // clone: threads (CLONE_THREAD) only.
    f.push(jump(BPF_JEQ_K, libc::SYS_clone as u32, 0, 4));
    f.push(stmt(BPF_LD_W_ABS, 16)); // low word of args[0], the flags
    f.push(jump(BPF_JSET_K, libc::CLONE_THREAD as u32, 0, 1));
    f.push(stmt(BPF_RET_K, SECCOMP_RET_ALLOW));
    f.push(errno(libc::EPERM));
    // Not clone: allow (the accumulator may hold the flags only on the clone path, which returned).
    f.push(stmt(BPF_RET_K, SECCOMP_RET_ALLOW));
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

    /// Runs the filter on one syscall (a tiny BPF interpreter for the instructions we emit).
    #[cfg(target_arch = "x86_64")]
    fn verdict(nr: u32, arg0: u32) -> u32 {
        let f = filter();
        let (mut pc, mut acc) = (0usize, 0u32);
        loop {
            let ins = &f[pc];
            pc += 1;
            match ins.code {
                BPF_LD_W_ABS => acc = [nr, AUDIT_ARCH_X86_64, 0, 0, arg0][ins.k as usize / 4],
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
    fn filter_refuses_what_it_should_and_nothing_else() {
        let eperm = SECCOMP_RET_ERRNO | libc::EPERM as u32;
        assert_eq!(verdict(libc::SYS_socket as u32, 2), eperm);
        assert_eq!(verdict(libc::SYS_execve as u32, 0), eperm);
        assert_eq!(verdict(libc::SYS_fork as u32, 0), eperm);
        assert_eq!(verdict(libc::SYS_prlimit64 as u32, 0), eperm);
        assert_eq!(verdict(libc::SYS_clone3 as u32, 0), SECCOMP_RET_ERRNO | libc::ENOSYS as u32);
        // clone: a thread is allowed, a process is not.
        let thread = (libc::CLONE_VM | libc::CLONE_THREAD | libc::CLONE_SIGHAND) as u32;
        assert_eq!(verdict(libc::SYS_clone as u32, thread), SECCOMP_RET_ALLOW);
        assert_eq!(verdict(libc::SYS_clone as u32, libc::SIGCHLD as u32), eperm);
        for allowed in
            [libc::SYS_read, libc::SYS_write, libc::SYS_mmap, libc::SYS_exit_group, libc::SYS_openat, libc::SYS_futex]
        {
            assert_eq!(verdict(allowed as u32, 0), SECCOMP_RET_ALLOW, "syscall {allowed}");
        }
        assert_eq!(verdict(X32_SYSCALL_BIT | 1, 0), eperm);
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
        assert_eq!(f.last().unwrap().k, SECCOMP_RET_ALLOW);
    }

    #[test]
    fn policy_drops_relative_and_missing_paths() {
        let p = Policy::new(&[PathBuf::from("relative"), PathBuf::from("/nonexistent/x"), PathBuf::from("/tmp")]);
        let paths: Vec<String> = p.read.iter().map(|c| c.to_string_lossy().into_owned()).collect();
        assert!(paths.contains(&"/tmp".to_string()) && paths.contains(&"/usr".to_string()));
        assert!(!paths.iter().any(|p| p == "relative" || p.starts_with("/nonexistent")));
    }
}
