//! Namespaces and privileges of a candidate child: what it is cut off from before Landlock and
//! seccomp narrow it further.
//!
//! In the forked child (`C`), before any candidate code:
//! 1. `unshare` a new user, mount, IPC, UTS, network and PID namespace (each where the kernel offers
//!    it); the worker writes the user namespace's uid/gid maps (`write_id_maps`), since only a process
//!    outside it may map an unprivileged candidate uid onto `nobody`.
//! 2. In the new mount namespace, build a minimal read-only view ([`View`]): the interpreter's own
//!    paths, three `/dev` nodes and two `/etc` files bound from the host, a size-bounded private tmpfs
//!    at `/tmp` as the only writable place (at `/tmp/work` when interpreter paths lie under the host's
//!    `/tmp`, such as a checkout's venv there: those stay visible, read-only, beside it), and
//!    `pivot_root` into it (no `/proc`, no `/sys`, no data).
//! 3. Drop every privilege ([`drop_privileges`]): no supplementary groups, an unprivileged uid/gid,
//!    empty bounding/ambient/permitted/effective/inheritable capability sets, locked securebits,
//!    `no_new_privs`.
//!
//! With a PID namespace, `C` then forks the candidate process, which is PID 1 of its namespace: when
//! it dies, everything it could have left behind dies with it.

use std::ffi::CString;
use std::io;
use std::os::unix::ffi::OsStrExt;

use crate::setup::SetupStep;
use std::path::{Path, PathBuf};

/// The uid and gid a candidate runs as inside its user namespace (outside: `nobody`, or the user who
/// runs trajevo-rs when that is not root).
pub(crate) const INNER_ID: u32 = 1000;
/// `nobody` / `nogroup`: what a candidate is outside when trajevo-rs runs as root.
pub(crate) const NOBODY: u32 = 65534;
/// Largest size of the candidate's writable tmpfs (its only writable place), and its inode cap.
pub const TMPFS_BYTES: u64 = 64 << 20;
pub const TMPFS_INODES: u32 = 4096;
/// Pipes a candidate's process tree holds (rounds, messages, output, the supervisor's two) and the
/// most each buffers: it can create no pipe of its own and resize none (seccomp), so 16 pages each.
pub const PIPES: u64 = 5;
pub const PIPE_BYTES: u64 = 64 << 10;

/// How a candidate's memory limit (`memory_mb`) is shared out, so that what it can hold in memory
/// stays inside it: its address space (heap, stacks, mappings: RLIMIT_AS) + its tmpfs (shmem pages
/// that no mapping need hold) + the pipe buffers it can fill <= the limit. (Kernel objects it can
/// create besides are bounded by their own caps: 64 tasks, 256 descriptors, 4096 tmpfs inodes,
/// 64 pending signals; see docs/sandbox.md.)
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemoryBudget {
    pub address_space: u64,
    pub tmpfs: u64,
    pub pipes: u64,
}

impl MemoryBudget {
    /// The split of `memory_bytes`: the tmpfs gets an eighth, at most [`TMPFS_BYTES`] (whole pages),
    /// when there is one (a private mount namespace); the pipes their fixed share; the rest is the
    /// address space.
    pub fn split(memory_bytes: u64, private_tmpfs: bool) -> MemoryBudget {
        let tmpfs = if private_tmpfs { (memory_bytes / 8).min(TMPFS_BYTES) & !4095 } else { 0 };
        let pipes = PIPES * PIPE_BYTES;
        MemoryBudget { address_space: memory_bytes.saturating_sub(tmpfs + pipes), tmpfs, pipes }
    }
}
/// Where the candidate works, inside its view.
pub(crate) const WORKDIR: &str = "/tmp";

/// Which namespaces to create (the worker's probe decides what this kernel offers).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Namespaces {
    pub user: bool,
    pub mount: bool,
    pub ipc: bool,
    pub uts: bool,
    pub net: bool,
    pub pid: bool,
}

impl Namespaces {
    pub(crate) fn flags(&self) -> libc::c_int {
        let mut f = 0;
        for (on, flag) in [
            (self.user, libc::CLONE_NEWUSER),
            (self.mount, libc::CLONE_NEWNS),
            (self.ipc, libc::CLONE_NEWIPC),
            (self.uts, libc::CLONE_NEWUTS),
            (self.net, libc::CLONE_NEWNET),
            (self.pid, libc::CLONE_NEWPID),
        ] {
            if on {
                f |= flag;
            }
        }
        f
    }
}

/// Who the candidate becomes, decided once by the worker.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Ids {
    /// uid/gid the candidate switches to (inside its user namespace when there is one).
    pub uid: u32,
    pub gid: u32,
    /// With a user namespace: what `uid`/`gid` are outside, and whether the worker may map any id
    /// (root in the initial namespace) or only its own (then `setgroups` must be denied).
    pub outer_uid: u32,
    pub outer_gid: u32,
    pub privileged_map: bool,
    /// Supplementary groups can and must be dropped (root's would keep root's group access).
    pub drop_groups: bool,
}

impl Ids {
    /// With a user namespace, `INNER_ID` mapped onto `nobody` (root) or onto the user; without one,
    /// root switches to `nobody` and anyone else keeps their own ids.
    pub(crate) fn choose(user_ns: bool, privileged_map: bool) -> Ids {
        // SAFETY: plain id getters.
        let (euid, egid) = unsafe { (libc::geteuid(), libc::getegid()) };
        if user_ns {
            let (outer_uid, outer_gid) = if privileged_map { (NOBODY, NOBODY) } else { (euid, egid) };
            Ids { uid: INNER_ID, gid: INNER_ID, outer_uid, outer_gid, privileged_map, drop_groups: privileged_map }
        } else if euid == 0 {
            let nobody = NOBODY;
            Ids {
                uid: nobody,
                gid: nobody,
                outer_uid: nobody,
                outer_gid: nobody,
                privileged_map: false,
                drop_groups: true,
            }
        } else {
            Ids { uid: euid, gid: egid, outer_uid: euid, outer_gid: egid, privileged_map: false, drop_groups: false }
        }
    }
}

/// Writes the user namespace maps of process `pid` (run by the worker, outside that namespace).
pub(crate) fn write_id_maps(pid: libc::pid_t, ids: &Ids) -> io::Result<()> {
    let proc = PathBuf::from(format!("/proc/{pid}"));
    if !ids.privileged_map {
        // An unprivileged writer may map only its own ids, and only once setgroups is denied.
        std::fs::write(proc.join("setgroups"), "deny")?;
    }
    std::fs::write(proc.join("uid_map"), format!("{} {} 1\n", ids.uid, ids.outer_uid))?;
    std::fs::write(proc.join("gid_map"), format!("{} {} 1\n", ids.gid, ids.outer_gid))?;
    Ok(())
}

/// The minimal filesystem a candidate sees, prepared by the worker (allocations are not for after
/// fork): a skeleton folder of empty mount points, and what is bound onto each.
#[derive(Debug, Clone)]
pub(crate) struct View {
    root: CString,
    /// (host path, mount point inside `root`).
    binds: Vec<(CString, CString)>,
    /// Where the private tmpfs goes and the candidate works: `/tmp`, or `/tmp/work` when read paths
    /// lie under the host's `/tmp` (a checkout's venv there): they are then bound, read-only, in the
    /// view's `/tmp`, beside the writable `/tmp/work`, instead of being hidden under the tmpfs.
    workdir: CString,
    tmpfs_options: CString,
}

/// Host files bound into the view: the dynamic loader's cache (an extension module imported late
/// still finds its libraries) and the local time zone.
const FILES: &[&str] = &["/dev/null", "/dev/zero", "/dev/urandom", "/etc/ld.so.cache", "/etc/localtime"];

impl View {
    /// Lays out `skeleton` (a fresh folder owned by the worker) for `read_paths` (absolute folders;
    /// nested ones are covered by their ancestor). Top-level symlinks such as `/lib -> usr/lib` are
    /// recreated as symlinks.
    pub(crate) fn prepare(skeleton: &Path, read_paths: &[PathBuf]) -> io::Result<View> {
        use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
        let mut dirs: Vec<PathBuf> =
            read_paths.iter().filter(|p| p.is_absolute() && p.parent().is_some() && p.exists()).cloned().collect();
        dirs.sort();
        dirs.dedup();
        let mut kept: Vec<PathBuf> = Vec::new();
        for d in dirs {
            if !kept.iter().any(|k| d.starts_with(k)) {
                kept.push(d);
            }
        }
        let mut builder = std::fs::DirBuilder::new();
        builder.recursive(true).mode(0o755);
        builder.create(skeleton)?;
        std::fs::set_permissions(skeleton, std::fs::Permissions::from_mode(0o755))?;
        let inside = |p: &Path| skeleton.join(p.strip_prefix("/").expect("absolute"));
        let cstr = |p: &Path| CString::new(p.as_os_str().as_bytes()).map_err(io::Error::other);
        let mut binds = Vec::new();
        for d in &kept {
            let meta = std::fs::symlink_metadata(d)?;
            let target = inside(d);
            if meta.file_type().is_symlink() && d.parent() == Some(Path::new("/")) {
                std::os::unix::fs::symlink(std::fs::read_link(d)?, &target)?;
                continue;
            }
            if !d.is_dir() {
                continue;
            }
            builder.create(&target)?;
            binds.push((cstr(d)?, cstr(&target)?));
        }
        for f in FILES {
            let host = Path::new(f);
            if !host.exists() {
                continue;
            }
            let target = inside(host);
            builder.create(target.parent().expect("has a parent"))?;
            std::fs::File::create(&target)?;
            binds.push((cstr(host)?, cstr(&target)?));
        }
        let tmp = inside(Path::new(WORKDIR));
        builder.create(&tmp)?;
        builder.create(skeleton.join("oldroot"))?;
        let under_tmp = kept.iter().any(|d| d.starts_with(WORKDIR));
        let workdir = if under_tmp {
            builder.create(tmp.join("work"))?;
            Path::new(WORKDIR).join("work")
        } else {
            PathBuf::from(WORKDIR)
        };
        Ok(View { root: cstr(skeleton)?, binds, workdir: cstr(&workdir)?, tmpfs_options: CString::default() })
    }

    /// The writable tmpfs, of `bytes`, belongs to the candidate's ids.
    pub(crate) fn for_candidate(mut self, ids: &Ids, bytes: u64) -> View {
        self.tmpfs_options =
            CString::new(format!("size={bytes},nr_inodes={TMPFS_INODES},mode=0700,uid={},gid={}", ids.uid, ids.gid))
                .expect("no NUL");
        self
    }
}

/// A failed step of the child's set-up, reported as its exit code (an evaluator problem, not the
/// candidate's).
type Step = SetupStep;

fn ok(ret: libc::c_int, step: Step) -> Result<(), Step> {
    if ret < 0 { Err(step) } else { Ok(()) }
}

// mount_setattr(2) (Linux 5.12+); not in every libc crate version.
const SYS_MOUNT_SETATTR: libc::c_long = 442;
const MOUNT_ATTR_RDONLY: u64 = 0x1;
const MOUNT_ATTR_NOSUID: u64 = 0x2;
const MOUNT_ATTR_NODEV: u64 = 0x4;
const AT_RECURSIVE: libc::c_uint = 0x8000;

#[repr(C)]
struct MountAttr {
    attr_set: u64,
    attr_clr: u64,
    propagation: u64,
    userns_fd: u64,
}

/// Builds the view in the calling process's (new) mount namespace and moves into it.
///
/// # Safety
/// Only in the freshly forked, single-threaded child, inside its own mount namespace.
pub(crate) unsafe fn enter_view(view: &View) -> Result<(), Step> {
    let none = std::ptr::null::<libc::c_char>();
    // SAFETY: (for the whole block) mount-family syscalls on NUL-terminated paths prepared by the worker;
    // they change only this process's private mount namespace.
    unsafe {
        ok(libc::mount(none, c"/".as_ptr(), none, libc::MS_REC | libc::MS_PRIVATE, std::ptr::null()), SetupStep::View)?;
        ok(
            libc::mount(view.root.as_ptr(), view.root.as_ptr(), none, libc::MS_BIND, std::ptr::null()),
            SetupStep::View,
        )?;
        for (src, dst) in &view.binds {
            ok(
                libc::mount(src.as_ptr(), dst.as_ptr(), none, libc::MS_BIND | libc::MS_REC, std::ptr::null()),
                SetupStep::View,
            )?;
        }
        ok(libc::chdir(view.root.as_ptr()), SetupStep::View)?;
        ok(libc::syscall(libc::SYS_pivot_root, c".".as_ptr(), c"oldroot".as_ptr()) as libc::c_int, SetupStep::View)?;
        ok(libc::chdir(c"/".as_ptr()), SetupStep::View)?;
        ok(libc::umount2(c"/oldroot".as_ptr(), libc::MNT_DETACH), SetupStep::View)?;
        // Everything read-only, no set-uid, no devices (adding flags is allowed on locked mounts).
        let attr = MountAttr {
            attr_set: MOUNT_ATTR_RDONLY | MOUNT_ATTR_NOSUID | MOUNT_ATTR_NODEV,
            attr_clr: 0,
            propagation: 0,
            userns_fd: 0,
        };
        ok(
            libc::syscall(
                SYS_MOUNT_SETATTR,
                libc::AT_FDCWD,
                c"/".as_ptr(),
                AT_RECURSIVE,
                &attr as *const MountAttr,
                std::mem::size_of::<MountAttr>(),
            ) as libc::c_int,
            SetupStep::View,
        )?;
        // The bound /dev nodes need devices allowed on their own mounts: clear NODEV on those three.
        for dev in [c"/dev/null", c"/dev/zero", c"/dev/urandom"] {
            let attr = MountAttr { attr_set: 0, attr_clr: MOUNT_ATTR_NODEV, propagation: 0, userns_fd: 0 };
            libc::syscall(
                SYS_MOUNT_SETATTR,
                libc::AT_FDCWD,
                dev.as_ptr(),
                0 as libc::c_uint,
                &attr as *const MountAttr,
                std::mem::size_of::<MountAttr>(),
            );
        }
        ok(
            libc::mount(
                c"tmpfs".as_ptr(),
                view.workdir.as_ptr(),
                c"tmpfs".as_ptr(),
                libc::MS_NOSUID | libc::MS_NODEV | libc::MS_NOEXEC,
                view.tmpfs_options.as_ptr().cast(),
            ),
            SetupStep::View,
        )?;
        ok(libc::chdir(view.workdir.as_ptr()), SetupStep::View)?;
    }
    Ok(())
}

// linux/capability.h, linux/securebits.h
const CAPABILITY_VERSION_3: u32 = 0x2008_0522;
const SECBIT_NOROOT: libc::c_ulong = 1 << 0;
const SECBIT_NOROOT_LOCKED: libc::c_ulong = 1 << 1;
const SECBIT_NO_SETUID_FIXUP: libc::c_ulong = 1 << 2;
const SECBIT_NO_SETUID_FIXUP_LOCKED: libc::c_ulong = 1 << 3;
const SECBIT_KEEP_CAPS_LOCKED: libc::c_ulong = 1 << 5;
const SECBIT_NO_CAP_AMBIENT_RAISE: libc::c_ulong = 1 << 6;
const SECBIT_NO_CAP_AMBIENT_RAISE_LOCKED: libc::c_ulong = 1 << 7;
/// Every securebit a candidate gets, locked: uid 0 would mean nothing, and nothing can undo it.
pub(crate) const SECUREBITS: libc::c_ulong = SECBIT_NOROOT
    | SECBIT_NOROOT_LOCKED
    | SECBIT_NO_SETUID_FIXUP
    | SECBIT_NO_SETUID_FIXUP_LOCKED
    | SECBIT_KEEP_CAPS_LOCKED
    | SECBIT_NO_CAP_AMBIENT_RAISE
    | SECBIT_NO_CAP_AMBIENT_RAISE_LOCKED;
/// Capabilities are numbered below this (the kernel's CAP_LAST_CAP is 40 in 6.x; extra drops fail
/// harmlessly with EINVAL).
const CAP_COUNT: libc::c_ulong = 64;

#[repr(C)]
struct CapHeader {
    version: u32,
    pid: libc::c_int,
}

#[repr(C)]
#[derive(Clone, Copy, Default)]
struct CapData {
    effective: u32,
    permitted: u32,
    inheritable: u32,
}

/// The calling process's capability sets: (effective, permitted, inheritable), 64 bits each.
pub(crate) fn capabilities() -> (u64, u64, u64) {
    let mut header = CapHeader { version: CAPABILITY_VERSION_3, pid: 0 };
    let mut data = [CapData::default(); 2];
    // SAFETY: capget with a v3 header and room for two data structs.
    let ret = unsafe { libc::syscall(libc::SYS_capget, &mut header as *mut CapHeader, data.as_mut_ptr()) };
    if ret != 0 {
        return (u64::MAX, u64::MAX, u64::MAX);
    }
    let join = |lo: u32, hi: u32| lo as u64 | (hi as u64) << 32;
    (
        join(data[0].effective, data[1].effective),
        join(data[0].permitted, data[1].permitted),
        join(data[0].inheritable, data[1].inheritable),
    )
}

/// The bounding set as a bit mask (a bit set = still in the set).
pub(crate) fn bounding_set() -> u64 {
    let mut bits = 0;
    for cap in 0..CAP_COUNT {
        // SAFETY: a read-only query.
        if unsafe { libc::prctl(libc::PR_CAPBSET_READ, cap) } == 1 {
            bits |= 1 << cap;
        }
    }
    bits
}

/// Leaves the process with `ids`, no supplementary groups, every capability set empty, locked
/// securebits and `no_new_privs`; checks the result.
///
/// # Safety
/// Only in the freshly forked, single-threaded child (it changes the credentials of the process).
pub(crate) unsafe fn drop_privileges(ids: &Ids) -> Result<(), Step> {
    // SAFETY: (for the whole block) credential syscalls on the calling process only.
    unsafe {
        // Fails (EPERM) where setgroups is denied or we hold no CAP_SETGID: then the groups are the
        // user's own, which is fine; root's must go.
        if libc::setgroups(0, std::ptr::null()) != 0 && ids.drop_groups {
            return Err(SetupStep::Privileges);
        }
        // Bounding set and securebits need CAP_SETPCAP: do them while we still have it (an
        // unprivileged process without it has nothing to drop and ignores the errors).
        for cap in 0..CAP_COUNT {
            libc::prctl(libc::PR_CAPBSET_DROP, cap);
        }
        libc::prctl(libc::PR_SET_SECUREBITS, SECUREBITS);
        ok(libc::setresgid(ids.gid, ids.gid, ids.gid), SetupStep::Privileges)?;
        ok(libc::setresuid(ids.uid, ids.uid, ids.uid), SetupStep::Privileges)?;
        libc::prctl(libc::PR_CAP_AMBIENT, libc::PR_CAP_AMBIENT_CLEAR_ALL, 0, 0, 0);
        let mut header = CapHeader { version: CAPABILITY_VERSION_3, pid: 0 };
        let data = [CapData::default(); 2];
        ok(
            libc::syscall(libc::SYS_capset, &mut header as *mut CapHeader, data.as_ptr()) as libc::c_int,
            SetupStep::Privileges,
        )?;
        ok(libc::prctl(libc::PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0), SetupStep::Privileges)?;
        // Check rather than trust.
        if libc::getuid() == 0 || libc::geteuid() == 0 || libc::getgid() != ids.gid || capabilities() != (0, 0, 0) {
            return Err(SetupStep::Privileges);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_budget_adds_up_to_the_limit() {
        for mb in [256u64, 300, 512, 4096, 65536] {
            for tmpfs in [true, false] {
                let b = MemoryBudget::split(mb << 20, tmpfs);
                assert_eq!(b.address_space + b.tmpfs + b.pipes, mb << 20, "{mb} MiB, tmpfs {tmpfs}");
                assert_eq!(b.tmpfs % 4096, 0);
                assert!(b.tmpfs <= TMPFS_BYTES);
                assert_eq!(b.pipes, PIPES * PIPE_BYTES);
            }
        }
        // 256 MiB (the smallest limit the CLI takes): 32 MiB of tmpfs; 4 GiB (the default): 64 MiB.
        assert_eq!(MemoryBudget::split(256 << 20, true).tmpfs, 32 << 20);
        assert_eq!(MemoryBudget::split(4096 << 20, true).tmpfs, 64 << 20);
        assert_eq!(MemoryBudget::split(4096 << 20, false).tmpfs, 0);
    }
}
