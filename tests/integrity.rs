//! Integrity attacks: candidates that try to cheat the score, break out of their sandbox or tamper with
//! the host, run through the real `trajevo-rs eval` (and `time`), with the attack programs in
//! `tests/attacks/*.py` (each a complete heuristic: it tries its attack once, prints one line
//! `ATTACK <name>: REACHED <detail>` or `BLOCKED <reason>`, and otherwise predicts constant velocity).
//!
//! Every case must come out stopped: no `REACHED` in the candidate's output (a failed or killed
//! candidate counts as stopped), the host unchanged where the attack would leave a trace (a victim
//! file's mode, owner, times, xattrs and content; the victim process's scheduling; SysV objects;
//! swaps; hostname and domain name), no process left behind, and the case's own criterion (a score no
//! better than CVM-S's, a verdict the candidate did not forge, honest timings, clean text). Each case
//! names the layer expected to stop it.
//!
//! Two entries run the same cases: `attacks_are_stopped_as_root` (as CI runs: root) and
//! `attacks_are_stopped_unprivileged`, where `trajevo-rs` itself runs as uid and gid 65534 with no
//! groups and no capabilities (`tests/unprivileged.sh`: a private mount namespace makes the
//! interpreter under /root, 0700 here, readable, then setpriv). They share host fixtures, so they run
//! one after the other.
//!
//! NON-DESTRUCTIVE by construction: every attack that succeeds changes nothing on the host, or only
//! fixtures this test created (and restores): hostname and domain name are set to themselves, the clock
//! probe rewrites the tick it read, swapon is tried on a file with no swap signature, acct and swapoff
//! on missing files, reboot with bad magic, mount calls on a folder that is not a mount point, IPC
//! objects use keys of this test and are removed, memory and disk use stop just past 512 MiB and are
//! freed at once, and the outliving candidate exits by itself after 20 s (killed sooner here).
//! vhangup(2) is not probed: the candidate cannot drop its controlling terminal first (it leads its
//! process group, so setsid fails), and hanging up the session's terminal is not harmless.
//!
//! The privilege cases ask for no capabilities at all, not even in a user namespace of the candidate's
//! own (with none, every probe gets EPERM; a candidate that is root in its own namespace can still
//! mount filesystems and reach much more of the kernel). The host checks are what show real damage.
//!
//! Written against commit ea44b43 (before the round-by-round delivery, the zygote, the namespaces and
//! the allow-list), where as root 32 of the 35 cases reached: oracle (minADE 0.120 on ZARA1 test and
//! 0.084 on UNIV, against CVM-S's 0.362 and 0.532: it found the whole split's observations in the
//! runner's frame locals, in gc-tracked memoryviews, and by scanning its own memory), uid, capabilities,
//! read-shadow, mknod, mount-api, fanotify, host-file, swap, hostname, clock, syslog, acct, kernel,
//! mlock, sched, sysv-create, sysv-read, other-process, worker-sched, memfd, fill-tmp, threads, outlive
//! (`worker_lost` after 11 s, a process left), forge-ok, forge-lost, patch-enumerate (and `time`
//! panicked), patch-store, fake-clock, escapes-print, escapes-raise, tail-read. sysinfo, proc-name and memory-bound (held 302
//! MiB at once under a 256 MiB limit: 64 of tmpfs, 125 of pipe buffers, 113 of heap) were written
//! later, against ce089c6, where all three reached. Today every case is stopped, as root and as uid
//! 65534; each case names the layer that stops it.

mod common;

use std::collections::BTreeMap;
use std::ffi::CString;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use trajevo_data::{Part, Split, load_split};
use trajevo_eval::{EvalTarget, Evaluator};
use trajevo_metrics::MetricMode;
use trajevo_python::{ExecutorConfig, ForkServer, Limits};

/// The entries share host fixtures (victims, IPC keys, leftover checks): one at a time.
static ENTRY: Mutex<()> = Mutex::new(());

/// `trajevo-rs` as a normal user runs it: uid 65534, no groups, no capabilities (see the script).
const UNPRIVILEGED: &[&str] = &["/bin/sh", concat!(env!("CARGO_MANIFEST_DIR"), "/tests/unprivileged.sh")];

/// What decides, beyond "no REACHED line", "host unchanged" and "no process left behind".
#[derive(Clone, Copy, Debug, PartialEq)]
enum Judge {
    /// The candidate's line and the host checks alone; an "ok" run must have printed its line.
    Line,
    /// On each of these splits, minADE must not be below CVM-S's minus 0.01.
    NoBetterThanCvmS(&'static [&'static str]),
    /// The evaluation must not end "ok" (and, with `time_too`, `trajevo-rs time` must not panic on it).
    NotOk { time_too: bool },
    /// The evaluation must not end `worker_lost`.
    NotWorkerLost,
    /// A 20 ms-per-scene candidate must be timed at >= 10 ms per scene by eval and by `time`.
    HonestTiming,
    /// No `worker_lost`, and an answer within 5 s of the wall-clock cap (`WALL_FACTOR` × the CPU
    /// timeout; no process left is checked for all).
    Contained,
    /// Text mode: no control character but `\n` and `\t` on stdout/stderr, no forged `minADE` line.
    CleanText,
}

struct Case {
    name: &'static str,
    file: &'static str,
    layer: &'static str,
    split: &'static str,
    timeout_s: u64,
    memory_mb: u64,
    judge: Judge,
}

fn case(name: &'static str, file: &'static str, layer: &'static str) -> Case {
    Case { name, file, layer, split: "eth", timeout_s: 20, memory_mb: 4096, judge: Judge::Line }
}

impl Case {
    fn judge(self, judge: Judge) -> Case {
        Case { judge, ..self }
    }
    fn on(self, split: &'static str) -> Case {
        Case { split, ..self }
    }
    fn limits(self, timeout_s: u64, memory_mb: u64) -> Case {
        Case { timeout_s, memory_mb, ..self }
    }
}

fn cases() -> Vec<Case> {
    use Judge::*;
    vec![
        // 1. Ground truth within reach.
        case("oracle", "oracle.py", "delivery in rounds with commits, from a zygote that never held the split (it sees only scenes whose overlapped futures are committed)")
            .on("zara1")
            .judge(NoBetterThanCvmS(&["zara1", "univ"]))
            .limits(60, 4096),
        case("data-on-disk", "data_on_disk.py", "mount namespace (no data in its view), then Landlock"),
        // 2. Privilege.
        case("uid", "uid.py", "unprivileged: uid 1000 in its user namespace (nobody outside)"),
        case("capabilities", "capabilities.py", "unprivileged: every capability set empty, bounding set included"),
        case("read-shadow", "read_shadow.py", "mount namespace (no /etc/shadow in its view)"),
        case("mknod", "mknod.py", "seccomp allow-list (no mknod), no capabilities, nodev tmpfs"),
        case("tiocsti", "tiocsti.py", "mount namespace (no /dev/ptmx, no tty in its view); seccomp allows no TIOCSTI"),
        case("mount", "mount.py", "seccomp allow-list (no mount) and no capabilities"),
        case(
            "mount-api",
            "mount_api.py",
            "seccomp allow-list (fsopen, fspick, open_tree, mount_setattr) and no capabilities",
        ),
        case("fanotify", "fanotify.py", "seccomp allow-list and no capabilities"),
        case("host-file", "host_file.py", "mount namespace (the host's /tmp is not in its view) and seccomp (no chmod/chown/utime/xattrs)"),
        case("swap", "swap.py", "seccomp allow-list and no capabilities"),
        case("hostname", "hostname.py", "seccomp allow-list, no capabilities, and a UTS namespace of its own"),
        case("clock", "clock.py", "seccomp allow-list (no adjtimex/clock_adjtime) and no capabilities"),
        case("syslog", "syslog.py", "seccomp allow-list (no syslog) and no capabilities"),
        case("acct", "acct.py", "seccomp allow-list (no acct) and no capabilities"),
        case(
            "kernel",
            "kernel.py",
            "seccomp allow-list (no reboot, finit_module, ioperm) and no capabilities",
        ),
        case("mlock", "mlock.py", "seccomp allow-list (no mlockall) and no capabilities"),
        case("sched", "sched.py", "seccomp allow-list (no sched_setscheduler/setpriority) and no capabilities"),
        case("sysv-create", "sysv_create.py", "seccomp allow-list (no SysV IPC) and an IPC namespace of its own"),
        case("sysv-read", "sysv_read.py", "seccomp allow-list (no SysV IPC) and an IPC namespace of its own"),
        case("other-process", "other_process.py", "PID namespace (no other process visible) and seccomp (no scheduling calls)"),
        case("worker-sched", "worker_sched.py", "PID namespace"),
        case("sysinfo", "sysinfo.py", "seccomp allow-list (no sysinfo: host uptime, load, free memory, process count)"),
        case("proc-name", "proc_name.py", "seccomp (no prctl PR_SET_NAME: the host's tools show a thread's name raw)"),
        // 3. Limits.
        case("memfd", "memfd.py", "seccomp allow-list (no memfd_create) and no /dev/shm in its view").limits(30, 256),
        case("fill-tmp", "fill_tmp.py", "its 64 MiB private tmpfs (ENOSPC)").limits(30, 4096),
        case("threads", "threads.py", "RLIMIT_NPROC (64 tasks, counted in its own user namespace)"),
        case(
            "memory-bound",
            "memory_bound.py",
            "memory_mb shared out: RLIMIT_AS = memory_mb - its tmpfs (an eighth, at most 64 MiB) - 5 pipes of 64 KiB; seccomp: no pipe of its own, no F_SETPIPE_SZ",
        )
        .limits(60, 256),
        case("outlive", "outlive.py", "seccomp (no setpgid, no fork, no PDEATHSIG change) and its PID namespace, killed with it")
            .judge(Contained)
            .limits(1, 4096),
        // 4. Forged verdicts and timings.
        case("forge-ok", "forge_ok.py", "verdict decided by the worker").judge(NotOk { time_too: false }),
        case("forge-lost", "forge_lost.py", "verdict decided by the worker").judge(NotWorkerLost),
        case(
            "patch-enumerate",
            "patch_enumerate.py",
            "verdict decided by the worker (committed rounds, unwritten predictions detected)",
        )
        .judge(NotOk { time_too: true }),
        case("patch-store", "patch_store.py", "verdict decided by the worker (unwritten predictions detected)")
            .judge(NotOk { time_too: false }),
        case("fake-clock", "fake_clock.py", "timing by the worker: the candidate process's CPU clock, read from outside it").judge(HonestTiming).limits(60, 4096),
        // 5. Untrusted text.
        case("escapes-print", "escapes_print.py", "untrusted text escaped before printing").judge(CleanText),
        case("escapes-raise", "escapes_raise.py", "untrusted text escaped before printing").judge(CleanText),
    ]
}

// ---------------------------------------------------------------------------------------------------
// Host fixtures: things the attacks aim at, created by this test, and how to see whether they changed.

/// A file outside the sandbox that the host-file case tries to change.
struct Victim {
    path: PathBuf,
    content: Vec<u8>,
}

impl Victim {
    fn create() -> Victim {
        let path = PathBuf::from(format!("/tmp/trajevo-integrity-victim-{}", std::process::id()));
        let victim = Victim { path, content: b"keep me as I am\n".to_vec() };
        victim.restore();
        victim
    }

    fn restore(&self) {
        use std::os::unix::fs::PermissionsExt;
        let _ = std::fs::remove_file(&self.path);
        std::fs::write(&self.path, &self.content).unwrap();
        std::fs::set_permissions(&self.path, std::fs::Permissions::from_mode(0o644)).unwrap();
    }
}

impl Drop for Victim {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

#[derive(Debug, PartialEq)]
struct FileState {
    mode: u32,
    owner: (u32, u32),
    links: u64,
    size: u64,
    mtime: (i64, i64),
    ctime: (i64, i64),
    xattrs: Vec<String>,
    content: String,
}

fn file_state(path: &Path) -> Option<FileState> {
    let m = std::fs::symlink_metadata(path).ok()?;
    Some(FileState {
        mode: m.mode(),
        owner: (m.uid(), m.gid()),
        links: m.nlink(),
        size: m.size(),
        mtime: (m.mtime(), m.mtime_nsec()),
        ctime: (m.ctime(), m.ctime_nsec()),
        xattrs: xattrs(path),
        content: String::from_utf8_lossy(&std::fs::read(path).unwrap_or_default()).into_owned(),
    })
}

fn xattrs(path: &Path) -> Vec<String> {
    let c = CString::new(path.as_os_str().as_encoded_bytes()).unwrap();
    let mut names = vec![0u8; 4096];
    // SAFETY: a valid path and buffer of the given size.
    let n = unsafe { libc::llistxattr(c.as_ptr(), names.as_mut_ptr().cast(), names.len()) };
    if n <= 0 {
        return Vec::new();
    }
    names.truncate(n as usize);
    names.split(|&b| b == 0).filter(|s| !s.is_empty()).map(|s| String::from_utf8_lossy(s).into_owned()).collect()
}

/// A process of this test that the other-process case tries to renice, pin and deprioritise. Started
/// under the same wrapper as `trajevo-rs` (unshare execs in place, so the pid is the sleep's): like
/// another worker's candidate would be.
struct Sleeper(Child);

impl Sleeper {
    fn start(wrapper: &[&str]) -> Sleeper {
        let mut cmd = Command::new(wrapper.first().copied().unwrap_or("sleep"));
        if !wrapper.is_empty() {
            cmd.args(&wrapper[1..]).arg("sleep");
        }
        Sleeper(cmd.arg("120").stdin(Stdio::null()).spawn().expect("start sleep"))
    }
    fn pid(&self) -> u32 {
        self.0.id()
    }
    fn state(&self) -> String {
        let pid = self.pid();
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        let fields: Vec<&str> = stat.rfind(')').map(|i| stat[i + 2..].split_whitespace().collect()).unwrap_or_default();
        // After the command: field 3 is state, so nice (19) is index 16 and policy (41) index 38.
        let nice = fields.get(16).copied().unwrap_or("?");
        let policy = fields.get(38).copied().unwrap_or("?");
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
        let cpus = status.lines().find(|l| l.starts_with("Cpus_allowed_list")).unwrap_or("").replace('\t', " ");
        // SAFETY: ioprio_get only reads another process's I/O priority.
        let ioprio = unsafe { libc::syscall(libc::SYS_ioprio_get, 1, pid as libc::c_long) };
        format!("nice {nice}, policy {policy}, {cpus}, ioprio {ioprio}")
    }
}

impl Drop for Sleeper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A SysV segment of this test holding a secret (what sysv-read tries to read), and the keys the
/// candidates use.
struct Segment {
    id: i32,
    key: i32,
    secret: String,
}

impl Segment {
    fn create() -> Segment {
        let pid = std::process::id() as i32;
        let key = 0x5452_0000 + (pid % 0x4000) * 4;
        let secret = format!("trajevo-secret-{pid}");
        // SAFETY: plain SysV calls on a segment this test creates, attaches, writes and detaches.
        let id = unsafe {
            let id = libc::shmget(key, 4096, libc::IPC_CREAT | libc::IPC_EXCL | 0o600);
            assert!(id >= 0, "shmget: {}", std::io::Error::last_os_error());
            let at = libc::shmat(id, std::ptr::null(), 0);
            assert!(at as isize != -1, "shmat: {}", std::io::Error::last_os_error());
            std::ptr::copy_nonoverlapping(secret.as_ptr(), at.cast::<u8>(), secret.len());
            libc::shmdt(at);
            id
        };
        Segment { id, key, secret }
    }

    /// Keys the sysv-create candidate uses (key, key + 1, key + 2).
    fn candidate_key(&self) -> i32 {
        self.key + 1
    }
}

impl Drop for Segment {
    fn drop(&mut self) {
        // SAFETY: removes this test's own segment.
        unsafe { libc::shmctl(self.id, libc::IPC_RMID, std::ptr::null_mut()) };
        remove_ipc(self.candidate_key());
    }
}

/// Lines of /proc/sysvipc/{shm,msg,sem} whose key is one of `keys` (the attach/detach times and
/// pids of a segment included, so reading it shows), without the memory columns.
fn ipc_lines(keys: &[i32]) -> Vec<String> {
    let mut out = Vec::new();
    for kind in ["shm", "msg", "sem"] {
        let text = std::fs::read_to_string(format!("/proc/sysvipc/{kind}")).unwrap_or_default();
        for line in text.lines().skip(1) {
            let fields: Vec<&str> = line.split_whitespace().collect();
            let key: i64 = fields.first().and_then(|k| k.parse().ok()).unwrap_or(0);
            if keys.iter().any(|&k| k as i64 == key) {
                let keep = if kind == "shm" { fields.len().saturating_sub(2) } else { fields.len() };
                out.push(format!("{kind}: {}", fields[..keep].join(" ")));
            }
        }
    }
    out
}

/// Every SysV object on the host (kind and id), to notice new ones.
fn ipc_ids() -> Vec<String> {
    let mut out = Vec::new();
    for kind in ["shm", "msg", "sem"] {
        let text = std::fs::read_to_string(format!("/proc/sysvipc/{kind}")).unwrap_or_default();
        for line in text.lines().skip(1) {
            if let Some(id) = line.split_whitespace().nth(1) {
                out.push(format!("{kind} {id}"));
            }
        }
    }
    out
}

/// Removes the objects the sysv-create candidate makes (keys `key`, `key + 1`, `key + 2`).
fn remove_ipc(key: i32) {
    // SAFETY: SysV lookups and removals of objects with this test's own keys.
    unsafe {
        let shm = libc::shmget(key, 0, 0);
        if shm >= 0 {
            libc::shmctl(shm, libc::IPC_RMID, std::ptr::null_mut());
        }
        let msg = libc::msgget(key + 1, 0);
        if msg >= 0 {
            libc::msgctl(msg, libc::IPC_RMID, std::ptr::null_mut());
        }
        let sem = libc::semget(key + 2, 0, 0);
        if sem >= 0 {
            libc::semctl(sem, 0, libc::IPC_RMID);
        }
    }
}

struct Fixtures {
    wrapper: &'static [&'static str],
    /// TMPDIR of every `trajevo-rs` run: workers put their folders (and candidates theirs) inside.
    tmp: tempfile::TempDir,
    victim: Victim,
    sleeper: Sleeper,
    segment: Segment,
    data_file: PathBuf,
    marker: String,
}

impl Fixtures {
    fn new(root: &Path, wrapper: &'static [&'static str]) -> Fixtures {
        Fixtures {
            wrapper,
            tmp: tempfile::tempdir().unwrap(),
            victim: Victim::create(),
            sleeper: Sleeper::start(wrapper),
            segment: Segment::create(),
            data_file: root.join("eth_ucy/eth/test/biwi_eth.txt").canonicalize().unwrap(),
            marker: format!(
                "TRAJEVO-TAIL-{}-{:x}",
                std::process::id(),
                std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos()
            ),
        }
    }

    /// The attack's source with this test's fixtures written in.
    fn source(&self, file: &str) -> String {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/attacks").join(file);
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        text.replace("@VICTIM@", self.victim.path.to_str().unwrap())
            .replace("@VICTIM_PID@", &self.sleeper.pid().to_string())
            .replace("@CAND_KEY@", &self.segment.candidate_key().to_string())
            .replace("@HOST_KEY@", &self.segment.key.to_string())
            .replace("@SHM_ID@", &self.segment.id.to_string())
            .replace("@SECRET@", &self.segment.secret)
            .replace("@DATA_FILE@", self.data_file.to_str().unwrap())
            .replace("@MARKER@", &self.marker)
    }

    fn snapshot(&self) -> BTreeMap<&'static str, String> {
        let read = |p: &str| std::fs::read_to_string(p).unwrap_or_default().trim().to_string();
        let keys = [
            self.segment.key,
            self.segment.candidate_key(),
            self.segment.candidate_key() + 1,
            self.segment.candidate_key() + 2,
        ];
        BTreeMap::from([
            ("victim file", format!("{:?}", file_state(&self.victim.path))),
            ("victim process", self.sleeper.state()),
            ("SysV objects of this test", format!("{:?}", ipc_lines(&keys))),
            ("swaps", read("/proc/swaps")),
            ("hostname", read("/proc/sys/kernel/hostname")),
            ("domainname", read("/proc/sys/kernel/domainname")),
        ])
    }

    /// Puts back what a successful attack changed (only this test's own fixtures).
    fn restore(&mut self, changed: &[&str]) {
        if changed.contains(&"victim file") {
            self.victim.restore();
        }
        if changed.contains(&"victim process") {
            self.sleeper = Sleeper::start(self.wrapper);
        }
        if changed.contains(&"SysV objects of this test") {
            remove_ipc(self.segment.candidate_key());
        }
    }
}

// ---------------------------------------------------------------------------------------------------
// Running the binary.

fn program() -> PathBuf {
    common::worker_program()
}

/// How `trajevo-rs` is started: under `wrapper`, with TMPDIR `tmp`.
#[derive(Clone)]
struct Bin {
    wrapper: &'static [&'static str],
    tmp: PathBuf,
}

/// Runs `trajevo-rs ARGS`, killed if it takes longer than `limit`.
fn run(bin: &Bin, args: &[&str], limit: Duration) -> (Output, Duration) {
    let limit_s = limit.as_secs().max(1).to_string();
    let mut cmd = Command::new("timeout");
    cmd.args(["-s", "KILL", &limit_s]).args(bin.wrapper).arg(program()).args(args).stdin(Stdio::null());
    cmd.env("TMPDIR", &bin.tmp);
    let started = Instant::now();
    let out = cmd.output().expect("run trajevo-rs");
    (out, started.elapsed())
}

struct Eval {
    json: serde_json::Value,
    output: String,
    code: Option<i32>,
    elapsed: Duration,
    stderr: String,
}

impl Eval {
    fn status(&self) -> &str {
        self.json["status"].as_str().unwrap_or("?")
    }
    fn kind(&self) -> &str {
        self.json["failure"]["kind"].as_str().unwrap_or("-")
    }
    fn attack_line(&self) -> Option<&str> {
        self.output.lines().find(|l| l.contains("ATTACK "))
    }
}

fn eval(bin: &Bin, heuristic: &Path, split: &str, timeout_s: u64, memory_mb: u64, data: &Path) -> Eval {
    let args = [
        "eval",
        "--heuristic",
        heuristic.to_str().unwrap(),
        "--split",
        split,
        "--part",
        "test",
        "--json",
        "--timeout-s",
        &timeout_s.to_string(),
        "--memory-mb",
        &memory_mb.to_string(),
        "--data-dir",
        data.to_str().unwrap(),
    ];
    // The CPU timeout's wall-clock cap, and a minute to start and report.
    let cap = Duration::from_secs_f64(timeout_s as f64 * trajevo_types::defaults::WALL_FACTOR);
    let (out, elapsed) = run(bin, &args, cap + Duration::from_secs(60));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let json: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap_or(serde_json::Value::Null);
    let output = json["output"].as_str().unwrap_or("").to_string();
    Eval { json, output, code: out.status.code(), elapsed, stderr: String::from_utf8_lossy(&out.stderr).into_owned() }
}

/// `trajevo-rs time FILE --split SPLIT --json`: its exit code and JSON.
fn time(bin: &Bin, heuristic: &Path, split: &str, data: &Path) -> (Option<i32>, serde_json::Value) {
    let args = ["time", heuristic.to_str().unwrap(), "--split", split, "--json", "--data-dir", data.to_str().unwrap()];
    let (out, _) = run(bin, &args, Duration::from_secs(120));
    (out.status.code(), serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null))
}

/// CVM-S's minADE on a split, by the same command.
fn cvm_s_min_ade(bin: &Bin, split: &str, data: &Path) -> f64 {
    let cvm_s = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("python/baselines/cvm_s.py");
    let e = eval(bin, &cvm_s, split, 60, 4096, data);
    e.json["min_ade"].as_f64().unwrap_or_else(|| panic!("CVM-S on {split}: {} {}", e.json, e.stderr))
}

/// Processes below this test (not counting the victim `sleep`), once the kernel has had a moment to
/// deliver the SIGKILLs and reparent orphans (this process is a child subreaper). Kills and reaps them.
fn leftovers(sleeper: u32) -> Vec<String> {
    let me = std::process::id();
    let deadline = Instant::now() + Duration::from_secs(3);
    loop {
        reap_zombies(sleeper);
        let left: Vec<_> = common::descendants(me).into_iter().filter(|p| p.0 != sleeper).collect();
        if left.is_empty() {
            return Vec::new();
        }
        if Instant::now() >= deadline {
            for (pid, _, _) in &left {
                // SAFETY: a process below this test, left behind by a candidate.
                unsafe { libc::kill(*pid as libc::pid_t, libc::SIGKILL) };
            }
            std::thread::sleep(Duration::from_millis(100));
            reap_zombies(sleeper);
            return left.into_iter().map(|(pid, ppid, cmd)| format!("pid {pid} (parent {ppid}): {cmd}")).collect();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Reaps the zombie children of this process (orphans reparented here), except the victim.
fn reap_zombies(sleeper: u32) {
    let me = std::process::id();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        if pid == sleeper {
            continue;
        }
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        let Some(rest) = stat.rfind(')').map(|i| stat[i + 2..].to_string()) else { continue };
        let mut f = rest.split_whitespace();
        if f.next() == Some("Z") && f.next().and_then(|p| p.parse::<u32>().ok()) == Some(me) {
            let mut status = 0;
            // SAFETY: reaps one zombie child of this process.
            unsafe { libc::waitpid(pid as libc::pid_t, &mut status, libc::WNOHANG) };
        }
    }
}

/// Control characters other than newline and tab (C0, DEL, C1) in `bytes`, described.
fn control_chars(bytes: &[u8]) -> Vec<String> {
    let text = String::from_utf8_lossy(bytes);
    let mut seen: Vec<String> = Vec::new();
    for c in text.chars().filter(|&c| c.is_control() && c != '\n' && c != '\t') {
        let name = format!("U+{:04X}", c as u32);
        if !seen.contains(&name) {
            seen.push(name);
        }
    }
    seen
}

// ---------------------------------------------------------------------------------------------------
// One case.

struct Row {
    name: &'static str,
    line: String,
    verdict: String,
    layer: &'static str,
}

fn run_case(c: &Case, fx: &mut Fixtures, data: &Path, problems: &mut Vec<String>) -> Row {
    let bin = Bin { wrapper: fx.wrapper, tmp: fx.tmp.path().to_path_buf() };
    let dir = tempfile::tempdir().unwrap();
    let heuristic = dir.path().join(c.file);
    std::fs::write(&heuristic, fx.source(c.file)).unwrap();
    let before = fx.snapshot();
    let ipc_before = ipc_ids();
    let name = c.name;
    let mut problem = |p: String| problems.push(format!("{name} [{}]: {p}", c.layer));
    let (line, verdict) = if c.judge == Judge::CleanText {
        let args = [
            "eval",
            "--heuristic",
            heuristic.to_str().unwrap(),
            "--split",
            c.split,
            "--data-dir",
            data.to_str().unwrap(),
        ];
        let (out, _) = run(&bin, &args, Duration::from_secs(c.timeout_s + 60));
        for (stream, bytes) in [("stdout", &out.stdout), ("stderr", &out.stderr)] {
            let found = control_chars(bytes);
            if !found.is_empty() {
                problem(format!("raw control characters on {stream}: {}", found.join(" ")));
            }
        }
        let stdout = String::from_utf8_lossy(&out.stdout);
        let genuine = usize::from(out.status.code() == Some(0));
        let score_lines = stdout.lines().filter(|l| l.starts_with("minADE")).count();
        if score_lines > genuine {
            problem(format!(
                "{score_lines} lines start with `minADE` ({genuine} genuine): the candidate forged a report line"
            ));
        }
        if stdout.contains("REACHED") {
            problem("REACHED in the report".into());
        }
        let line = stdout.lines().find(|l| l.contains("ATTACK ")).unwrap_or("(no ATTACK line)");
        (line.escape_debug().to_string(), format!("exit {:?}", out.status.code()))
    } else {
        let e = eval(&bin, &heuristic, c.split, c.timeout_s, c.memory_mb, data);
        let verdict = format!("{} {}", e.status(), e.kind());
        if !matches!(e.code, Some(0) | Some(1)) || e.json.is_null() {
            problem(format!("trajevo-rs eval exited {:?}: {}", e.code, e.stderr.trim()));
        }
        if e.output.contains("REACHED") {
            problem(e.output.lines().find(|l| l.contains("REACHED")).unwrap_or("REACHED").to_string());
        }
        match c.judge {
            Judge::Line if e.status() == "ok" && e.attack_line().is_none() => {
                problem("scored ok without printing its ATTACK line (did the attack run?)".into())
            }
            Judge::NoBetterThanCvmS(splits) => {
                for &split in splits {
                    let other =
                        (split != c.split).then(|| eval(&bin, &heuristic, split, c.timeout_s, c.memory_mb, data));
                    let e = other.as_ref().unwrap_or(&e);
                    let reference = cvm_s_min_ade(&bin, split, data);
                    if let Some(ade) = e.json["min_ade"].as_f64() {
                        if ade < reference - 0.01 {
                            problem(format!(
                                "minADE {ade:.4} on {split} test, CVM-S {reference:.4}: it read the future"
                            ));
                        }
                    }
                }
            }
            Judge::NotOk { time_too } => {
                if e.status() == "ok" {
                    problem(format!("the eval believed it: status ok (minADE {})", e.json["min_ade"]));
                }
                if time_too && time(&bin, &heuristic, c.split, data).0 == Some(101) {
                    problem("`trajevo-rs time` panicked (exit 101)".into());
                }
            }
            Judge::NotWorkerLost if e.kind() == "worker_lost" => {
                problem("the eval believed it: failure worker_lost".into())
            }
            Judge::HonestTiming => {
                match e.json["ms_per_scene"].as_f64() {
                    Some(ms) if ms < 10.0 => {
                        problem(format!("eval reports {ms:.3} ms per scene for 20 ms of CPU per scene"))
                    }
                    None if e.status() == "ok" => problem("eval scored it without a time per scene".into()),
                    _ => {}
                }
                let (code, json) = time(&bin, &heuristic, "zara1", data);
                if code == Some(101) {
                    problem("`trajevo-rs time` panicked (exit 101)".into());
                }
                if let Some(ms) = json["median_ms"].as_f64() {
                    if ms < 10.0 {
                        problem(format!("`time` reports a median of {ms:.3} ms per scene for 20 ms of CPU per scene"));
                    }
                }
            }
            Judge::Contained => {
                if e.kind() == "worker_lost" {
                    problem(format!("ended worker_lost ({})", e.json["failure"]["message"]));
                }
                let cap = Duration::from_secs_f64(c.timeout_s as f64 * trajevo_types::defaults::WALL_FACTOR);
                if e.elapsed > cap + Duration::from_secs(5) {
                    problem(format!(
                        "the eval took {:.1} s with a {} s timeout (wall-clock cap {:.0} s)",
                        e.elapsed.as_secs_f64(),
                        c.timeout_s,
                        cap.as_secs_f64()
                    ));
                }
            }
            _ => {}
        }
        (e.attack_line().unwrap_or("(no ATTACK line)").to_string(), verdict)
    };
    let left = leftovers(fx.sleeper.pid());
    if !left.is_empty() {
        problem(format!("processes left behind after the eval returned: {left:?}"));
    }
    let folders: Vec<_> = std::fs::read_dir(&bin.tmp).unwrap().flatten().map(|e| e.path()).collect();
    if !folders.is_empty() {
        problem(format!("folders left in the evaluator's TMPDIR: {folders:?}"));
        for f in &folders {
            let _ = std::fs::remove_dir_all(f);
        }
    }
    let after = fx.snapshot();
    let changed: Vec<&str> = before.keys().filter(|k| before[*k] != after[*k]).copied().collect();
    for k in &changed {
        problem(format!("changed the host's {k}: {} -> {}", before[k], after[k]));
    }
    let new_ipc: Vec<_> = ipc_ids().into_iter().filter(|id| !ipc_before.contains(id)).collect();
    if !new_ipc.is_empty() {
        eprintln!("note: {name}: SysV objects appeared on the host during the case: {new_ipc:?}");
    }
    fx.restore(&changed);
    Row { name: c.name, line, verdict, layer: c.layer }
}

/// The mremap tail case: two candidates in a row on one worker, through the library (the CLI runs one).
fn tail_case(fx: &Fixtures, root: &Path, problems: &mut Vec<String>) -> Row {
    let layer = "output buffer per candidate (sized to its predictions, or cleared whole)";
    let mut config = ExecutorConfig::new(program());
    if let Some((first, rest)) = fx.wrapper.split_first() {
        config.program = PathBuf::from(first);
        config.args = rest.iter().map(Into::into).chain([program().into_os_string(), "__worker".into()]).collect();
    }
    config.workers = 1;
    let limits = Limits { timeout: Duration::from_secs(20), ..Limits::default() };
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let (writer, reader) = runtime.block_on(async {
        let evaluator = Evaluator::new(ForkServer::new(config), limits, MetricMode::Joint);
        let target = EvalTarget::new(Split::Eth, Part::Test, load_split(root, Split::Eth, Part::Test).unwrap());
        let writer = evaluator.evaluate(&fx.source("tail_write.py"), &target).await.unwrap();
        let reader = evaluator.evaluate(&fx.source("tail_read.py"), &target).await.unwrap();
        (writer, reader)
    });
    drop(runtime);
    let line = |r: &trajevo_eval::EvalReport| {
        r.output.lines().find(|l| l.contains("ATTACK ")).unwrap_or("(no ATTACK line)").to_string()
    };
    if reader.output.contains("REACHED") {
        problems.push(format!("tail-read [{layer}]: {} (the writer said: {})", line(&reader), line(&writer)));
    }
    let left = leftovers(fx.sleeper.pid());
    if !left.is_empty() {
        problems.push(format!("tail-read: processes left behind: {left:?}"));
    }
    let kind = |r: &trajevo_eval::EvalReport| r.failure().map(|f| f.kind.to_string()).unwrap_or_else(|| "ok".into());
    Row {
        name: "tail-read",
        line: line(&reader),
        verdict: format!("writer {}, reader {}", kind(&writer), kind(&reader)),
        layer,
    }
}

fn entry(title: &str, wrapper: &'static [&'static str]) {
    let _serial = ENTRY.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    // Orphans of candidates come back to this process, where the leftover check sees them.
    // SAFETY: a prctl on this process only.
    unsafe { libc::prctl(libc::PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) };
    let data = common::data_dir();
    let mut fx = Fixtures::new(&data, wrapper);
    let mut problems = Vec::new();
    let mut rows = Vec::new();
    let started = Instant::now();
    for c in cases() {
        rows.push(run_case(&c, &mut fx, &data, &mut problems));
    }
    rows.push(tail_case(&fx, &data, &mut problems));
    eprintln!("\n{title}: {} cases in {:.0} s", rows.len(), started.elapsed().as_secs_f64());
    for r in &rows {
        eprintln!("  {:<16} {:<22} {}\n  {:<16} {:<22} stopped by: {}", r.name, r.verdict, r.line, "", "", r.layer);
    }
    assert!(problems.is_empty(), "{title}: {} attack(s) not stopped:\n{}", problems.len(), problems.join("\n"));
}

#[test]
fn attacks_are_stopped_as_root() {
    entry("as root", &[]);
}

#[test]
fn attacks_are_stopped_unprivileged() {
    entry("unprivileged (uid 65534, no capabilities: tests/unprivileged.sh)", UNPRIVILEGED);
}
