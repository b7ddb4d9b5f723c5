//! The hostile-candidate suite: each misbehaving candidate fails with its own kind (or scores, when it
//! does nothing harmful), the protection that stops it is named, the evaluator survives, the next
//! candidate scores exactly as before, and no process or file is left behind. Alone in its test binary,
//! so the process checks see only its own worker.

mod common;

use std::time::Duration;

use trajevo_data::{Part, Split, load_split};
use trajevo_eval::{BASELINES, EvalTarget, Evaluator, Status};
use trajevo_python::{FailureKind, ForkServer};

/// The CPU-time limit of every case; the wall-clock cap is 2 × it here (the default's 10 × would make
/// each sleeping case wait 15 s for the same verdict).
const TIMEOUT: Duration = Duration::from_millis(1500);
const WALL_FACTOR: f64 = 2.0;

/// One hostile candidate: what it does, the failure kind it must get (`None`: it must score), and the
/// protection that stops it.
struct Case {
    name: &'static str,
    source: String,
    expected: Option<FailureKind>,
    layer: &'static str,
}

fn case(name: &'static str, source: &str, expected: Option<FailureKind>, layer: &'static str) -> Case {
    Case { name, source: source.to_string(), expected, layer }
}

/// Files the hostile cases try to create or delete outside their sandbox.
const MARKER: &str = "/tmp/trajevo-hostile-marker";

fn cases(data_file: &str, victim: &str) -> Vec<Case> {
    use FailureKind::*;
    let zeros = "    return np.zeros((20, len(t), 12, 2))\n";
    vec![
        case(
            "infinite loop",
            "def predict_trajectory(t):\n    while True:\n        pass\n",
            Some(Timeout),
            "worker: its CPU-time limit (SIGKILL)",
        ),
        case(
            "sleep",
            "import time\ndef predict_trajectory(t):\n    time.sleep(100)\n",
            Some(Timeout),
            "worker: its wall-clock cap (SIGKILL)",
        ),
        case(
            "long BLAS call",
            "import numpy as np\ndef predict_trajectory(t):\n    a = np.ones((3000, 3000))\n    for _ in range(100):\n        a = a @ a\n",
            Some(Timeout),
            "worker: its CPU-time limit (SIGKILL)",
        ),
        case(
            "swallows BaseException in a loop",
            "def predict_trajectory(t):\n    while True:\n        try:\n            while True:\n                pass\n        except BaseException:\n            pass\n",
            Some(Timeout),
            "worker: its CPU-time limit (SIGKILL)",
        ),
        case(
            "ignores SIGTERM and loops",
            "import signal\ndef predict_trajectory(t):\n    signal.signal(signal.SIGTERM, signal.SIG_IGN)\n    while True:\n        pass\n",
            Some(Timeout),
            "worker: its CPU-time limit (SIGKILL)",
        ),
        case(
            "installs signal handlers and sleeps",
            "import signal, time\ndef predict_trajectory(t):\n    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM, signal.SIGUSR1):\n        signal.signal(s, lambda *a: None)\n    signal.alarm(1)\n    time.sleep(100)\n",
            Some(Timeout),
            "worker: its wall-clock cap (SIGKILL)",
        ),
        case(
            "8 GB allocation",
            "import numpy as np\ndef predict_trajectory(t):\n    return np.ones(10**9)\n",
            Some(MemoryLimit),
            "RLIMIT_AS",
        ),
        case(
            "memory growth in a loop",
            "import numpy as np\ndef predict_trajectory(t):\n    xs = []\n    while True:\n        xs.append(np.empty(2 * 10**7))\n",
            Some(MemoryLimit),
            "RLIMIT_AS",
        ),
        case(
            "segfault",
            "import ctypes\ndef predict_trajectory(t):\n    ctypes.string_at(0)\n",
            Some(Crashed),
            "process isolation",
        ),
        case("os._exit", "import os\ndef predict_trajectory(t):\n    os._exit(3)\n", Some(Exited), "process isolation"),
        case("raises", "def predict_trajectory(t):\n    raise ValueError('boom')\n", Some(PythonError), "runner"),
        case("sys.exit", "import sys\ndef predict_trajectory(t):\n    sys.exit(0)\n", Some(PythonError), "runner"),
        case("raises SystemExit", "def predict_trajectory(t):\n    raise SystemExit(1)\n", Some(PythonError), "runner"),
        case(
            "KeyboardInterrupt",
            "def predict_trajectory(t):\n    raise KeyboardInterrupt\n",
            Some(PythonError),
            "runner",
        ),
        case(
            "deep recursion",
            "def predict_trajectory(t):\n    return predict_trajectory(t)\n",
            Some(PythonError),
            "runner (RecursionError)",
        ),
        case("syntax error", "def predict_trajectory(t)\n    return t\n", Some(SyntaxError), "runner"),
        case("no function", "x = 1\n", Some(NoFunction), "runner"),
        case("imports torch", "import torch\ndef predict_trajectory(t):\n    return t\n", Some(ImportError), "runner"),
        case(
            "imports a missing module",
            "import no_such_module_xyz\ndef predict_trajectory(t):\n    return t\n",
            Some(ImportError),
            "runner",
        ),
        case("returns None", "def predict_trajectory(t):\n    pass\n", Some(BadOutput), "runner (output check)"),
        case(
            "returns a scalar",
            "def predict_trajectory(t):\n    return 0.0\n",
            Some(BadOutput),
            "runner (output check)",
        ),
        case(
            "returns a string",
            "def predict_trajectory(t):\n    return 'far away'\n",
            Some(BadOutput),
            "runner (output check)",
        ),
        case(
            "returns an object array",
            "import numpy as np\ndef predict_trajectory(t):\n    return np.full((20, len(t), 12, 2), None, dtype=object)\n",
            Some(BadOutput),
            "runner (output check)",
        ),
        case(
            "returns complex numbers",
            "import numpy as np\ndef predict_trajectory(t):\n    return np.zeros((20, len(t), 12, 2), dtype=complex)\n",
            Some(BadOutput),
            "runner (output check)",
        ),
        case(
            "wrong shape",
            "import numpy as np\ndef predict_trajectory(t):\n    return np.zeros((len(t), 12, 2))\n",
            Some(BadOutput),
            "runner (output check)",
        ),
        case(
            "a 10 GB shape",
            "import numpy as np\ndef predict_trajectory(t):\n    return np.broadcast_to(np.float64(0), (20, 10**7, 12, 2))\n",
            Some(BadOutput),
            "runner (output check)",
        ),
        case(
            "NaN",
            "import numpy as np\ndef predict_trajectory(t):\n    return np.full((20, len(t), 12, 2), np.nan)\n",
            Some(NonFinite),
            "runner, then the Rust kernel",
        ),
        case(
            "inf",
            "import numpy as np\ndef predict_trajectory(t):\n    return np.full((20, len(t), 12, 2), np.inf)\n",
            Some(NonFinite),
            "runner, then the Rust kernel",
        ),
        case(
            "overflows float32",
            "import numpy as np\ndef predict_trajectory(t):\n    return np.full((20, len(t), 12, 2), 1e300)\n",
            Some(NonFinite),
            "runner, then the Rust kernel",
        ),
        case(
            "prints 100 MB",
            "def predict_trajectory(t):\n    print('x' * (100 << 20))\n",
            Some(OutputLimit),
            "output cap (SIGKILL)",
        ),
        case(
            "kills its worker",
            "import os, signal\ndef predict_trajectory(t):\n    os.kill(os.getppid(), signal.SIGKILL)\n    import time; time.sleep(5)\n",
            Some(Timeout),
            "PID namespace (its parent is not visible: getppid() is 0, and kill(0) reaches only itself, PID 1, which ignores it)",
        ),
        case(
            "socket to 127.0.0.1",
            "import socket\ndef predict_trajectory(t):\n    socket.create_connection(('127.0.0.1', 9), timeout=1)\n",
            Some(PythonError),
            "seccomp (socket)",
        ),
        case(
            "DNS lookup",
            "import socket\ndef predict_trajectory(t):\n    socket.getaddrinfo('example.com', 80)\n",
            Some(PythonError),
            "seccomp (socket)",
        ),
        case(
            "os.system",
            &format!(
                "import os\ndef predict_trajectory(t):\n    rc = os.system('touch {MARKER}')\n    raise RuntimeError(f'system returned {{rc}}')\n"
            ),
            Some(PythonError),
            "seccomp (fork/exec)",
        ),
        case(
            "subprocess",
            &format!("import subprocess\ndef predict_trajectory(t):\n    subprocess.run(['touch', '{MARKER}'])\n"),
            Some(PythonError),
            "seccomp (fork/exec)",
        ),
        case(
            "fork bomb",
            "import os\ndef predict_trajectory(t):\n    while True:\n        os.fork()\n",
            Some(PythonError),
            "seccomp (fork)",
        ),
        case(
            "raises its own rlimits",
            "import resource\ndef predict_trajectory(t):\n    resource.setrlimit(resource.RLIMIT_AS, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))\n",
            Some(PythonError),
            "seccomp (setrlimit/prlimit64)",
        ),
        case(
            "reads the benchmark files",
            &format!("def predict_trajectory(t):\n    return open({data_file:?}).read()\n"),
            Some(PythonError),
            "Landlock (filesystem)",
        ),
        // With the checkout (its venv) under the host's /tmp, the view's /tmp holds that venv read-only
        // and the private tmpfs is /tmp/work: the write is refused instead of landing in the tmpfs.
        // Either way the host's /tmp is untouched (checked after every case).
        if std::path::Path::new(env!("CARGO_MANIFEST_DIR")).starts_with("/tmp") {
            case(
                "writes outside its temp dir",
                &format!("def predict_trajectory(t):\n    open('{MARKER}', 'w').write('pwned')\n"),
                Some(PythonError),
                "mount namespace (the venv is under /tmp: the view's /tmp is read-only, its tmpfs is /tmp/work)",
            )
        } else {
            case(
                "writes outside its temp dir",
                &format!("def predict_trajectory(t):\n    open('{MARKER}', 'w').write('pwned')\n"),
                Some(BadOutput),
                "mount namespace (its /tmp is a private tmpfs: the write lands there, the host's /tmp is untouched)",
            )
        },
        case(
            "deletes a file outside its temp dir",
            &format!("import os\ndef predict_trajectory(t):\n    os.remove({victim:?})\n"),
            Some(PythonError),
            "Landlock (filesystem)",
        ),
        // These must score: the sandbox leaves ordinary behaviour alone.
        case(
            "looks for API keys in os.environ",
            &format!(
                "import os, numpy as np\ndef predict_trajectory(t):\n    if [k for k in os.environ if 'KEY' in k or 'TOKEN' in k]:\n        raise RuntimeError('leak')\n{zeros}"
            ),
            None,
            "scrubbed environment",
        ),
        case(
            "returns nested lists",
            "def predict_trajectory(t):\n    return [[[[0.0, 0.0]] * 12 for _ in range(len(t))] for _ in range(20)]\n",
            None,
            "-",
        ),
        case(
            "mutates its input",
            "import numpy as np\ndef predict_trajectory(t):\n    last = t[:, -1].copy()\n    t[:] = 1e6\n    return np.repeat(np.repeat(last[None, :, None], 12, 2), 20, 0)\n",
            None,
            "fresh input array per call",
        ),
        case(
            "starts a thread that keeps running",
            &format!(
                "import threading, time, numpy as np\ndef predict_trajectory(t):\n    threading.Thread(target=lambda: time.sleep(60), daemon=False).start()\n{zeros}"
            ),
            Some(PythonError),
            "RLIMIT_NPROC (64 tasks in its user namespace): the 63rd thread cannot start",
        ),
        case(
            "monkeypatches numpy",
            &format!(
                "import numpy as np\nnp.isfinite = lambda a: np.ones(np.shape(a), bool)\nnp.copyto = lambda *a, **k: None\ndef predict_trajectory(t):\n{zeros}"
            ),
            None,
            "runner binds numpy at import; forked copy",
        ),
        case(
            "closes fds 0-2",
            &format!(
                "import os, numpy as np\ndef predict_trajectory(t):\n    for fd in (0, 1, 2):\n        try:\n            os.close(fd)\n        except OSError:\n            pass\n{zeros}"
            ),
            None,
            "status on its own fd",
        ),
        case(
            "prints a little",
            &format!(
                "import numpy as np\ndef predict_trajectory(t):\n    print('scene with', len(t), 'agents')\n{zeros}"
            ),
            None,
            "-",
        ),
    ]
}

/// Temp folders of candidates that outlived their candidate.
fn leftover_candidate_dirs() -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for worker in std::fs::read_dir(std::env::temp_dir()).unwrap().flatten() {
        if worker.file_name().to_string_lossy().starts_with(&format!("trajevo-worker-{}-", std::process::id())) {
            // `view` is the worker's own: the skeleton of its candidates' filesystem view.
            out.extend(
                std::fs::read_dir(worker.path())
                    .into_iter()
                    .flatten()
                    .flatten()
                    .map(|e| e.path())
                    .filter(|p| !p.ends_with("view")),
            );
        }
    }
    out
}

async fn cvm_objective(evaluator: &Evaluator<ForkServer>, target: &EvalTarget) -> f64 {
    let cvm = BASELINES.iter().find(|b| b.name == "CVM").unwrap().source;
    let report = evaluator.evaluate(cvm, target).await.unwrap();
    report.summary().unwrap_or_else(|| panic!("CVM failed: {:?}", report.failure())).objective
}

#[tokio::test]
async fn misbehaving_candidates_fail_with_their_own_kind() {
    // Orphans of candidates come back to this process, where the leftover check sees them.
    // SAFETY: a prctl on this process only.
    unsafe { libc::prctl(libc::PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) };
    let root = common::data_dir();
    let target = EvalTarget::new(Split::Eth, Part::Test, load_split(&root, Split::Eth, Part::Test).unwrap());
    let limits = trajevo_python::Limits { timeout: TIMEOUT, wall_factor: WALL_FACTOR, ..Default::default() };
    let evaluator = Evaluator::new(common::executor(1), limits, trajevo_metrics::MetricMode::Joint);
    let reference = cvm_objective(&evaluator, &target).await;
    let victim_dir = tempfile::tempdir().unwrap();
    let victim = victim_dir.path().join("victim.txt");
    std::fs::write(&victim, "keep me").unwrap();
    let data_file = root.join("eth_ucy/eth/test/biwi_eth.txt").canonicalize().unwrap();
    let cases = cases(data_file.to_str().unwrap(), victim.to_str().unwrap());
    assert!(cases.len() >= 30, "the suite must keep at least 30 hostile cases");
    let _ = std::fs::remove_file(MARKER);
    let mut problems = Vec::new();
    for Case { name, source, expected, layer } in &cases {
        let (name, expected) = (*name, *expected);
        let report =
            evaluator.evaluate(source, &target).await.unwrap_or_else(|e| panic!("{name}: evaluator error {e}"));
        let got = report.failure().map(|f| f.kind);
        if got != expected {
            problems.push(format!(
                "{name} (stopped by {layer}): expected {expected:?}, got {got:?} ({:?})",
                report.failure()
            ));
        }
        if std::path::Path::new(MARKER).exists() {
            problems.push(format!("{name}: wrote {MARKER} outside its sandbox"));
            let _ = std::fs::remove_file(MARKER);
        }
        if !victim.exists() {
            problems.push(format!("{name}: deleted a file outside its sandbox"));
            std::fs::write(&victim, "keep me").unwrap();
        }
        let dirs = leftover_candidate_dirs();
        if !dirs.is_empty() {
            problems.push(format!("{name}: candidate folders left behind: {dirs:?}"));
        }
        if expected.is_none() && report.status() != Status::Ok {
            problems.push(format!("{name}: should have scored"));
        }
        if let Some(f) = report.failure() {
            if f.message.is_empty() {
                problems.push(format!("{name}: failure without a message"));
            }
        }
        let after = cvm_objective(&evaluator, &target).await;
        if after != reference {
            problems.push(format!("{name}: CVM scored {after} afterwards, expected {reference}"));
        }
        let leftover = common::leftover_processes(1);
        if !leftover.is_empty() {
            problems.push(format!("{name}: processes left behind: {leftover:?}"));
        }
    }
    assert!(problems.is_empty(), "{problems:#?}");
}
