//! Misbehaving candidates: each fails with its own kind, the evaluator survives, the next candidate
//! scores exactly as before, and no process is left behind.

mod common;

use std::time::Duration;

use trajevo_data::{Part, Split, load_split};
use trajevo_eval::{BASELINES, EvalTarget, Evaluator, Status};
use trajevo_python::{FailureKind, ForkServer};

const TIMEOUT: Duration = Duration::from_millis(1500);

/// (name, candidate source, expected failure kind; `None` = must score).
const CASES: &[(&str, &str, Option<FailureKind>)] = &[
    ("infinite loop", "def predict_trajectory(t):\n    while True:\n        pass\n", Some(FailureKind::Timeout)),
    ("sleep", "import time\ndef predict_trajectory(t):\n    time.sleep(100)\n", Some(FailureKind::Timeout)),
    (
        "long BLAS call",
        "import numpy as np\ndef predict_trajectory(t):\n    a = np.ones((3000, 3000))\n    for _ in range(100):\n        a = a @ a\n",
        Some(FailureKind::Timeout),
    ),
    (
        "swallows BaseException in a loop",
        "def predict_trajectory(t):\n    while True:\n        try:\n            while True:\n                pass\n        except BaseException:\n            pass\n",
        Some(FailureKind::Timeout),
    ),
    (
        "8 GB allocation",
        "import numpy as np\ndef predict_trajectory(t):\n    return np.ones(10**9)\n",
        Some(FailureKind::MemoryLimit),
    ),
    ("segfault", "import ctypes\ndef predict_trajectory(t):\n    ctypes.string_at(0)\n", Some(FailureKind::Crashed)),
    ("os._exit", "import os\ndef predict_trajectory(t):\n    os._exit(3)\n", Some(FailureKind::Exited)),
    ("raises", "def predict_trajectory(t):\n    raise ValueError('boom')\n", Some(FailureKind::PythonError)),
    ("sys.exit", "import sys\ndef predict_trajectory(t):\n    sys.exit(0)\n", Some(FailureKind::PythonError)),
    ("KeyboardInterrupt", "def predict_trajectory(t):\n    raise KeyboardInterrupt\n", Some(FailureKind::PythonError)),
    (
        "deep recursion",
        "def predict_trajectory(t):\n    return predict_trajectory(t)\n",
        Some(FailureKind::PythonError),
    ),
    ("syntax error", "def predict_trajectory(t)\n    return t\n", Some(FailureKind::SyntaxError)),
    ("no function", "x = 1\n", Some(FailureKind::NoFunction)),
    ("missing module", "import torch\ndef predict_trajectory(t):\n    return t\n", Some(FailureKind::ImportError)),
    ("returns None", "def predict_trajectory(t):\n    pass\n", Some(FailureKind::BadOutput)),
    ("returns a string", "def predict_trajectory(t):\n    return 'far away'\n", Some(FailureKind::BadOutput)),
    (
        "returns an object array",
        "import numpy as np\ndef predict_trajectory(t):\n    return np.full((20, len(t), 12, 2), None, dtype=object)\n",
        Some(FailureKind::BadOutput),
    ),
    (
        "wrong shape",
        "import numpy as np\ndef predict_trajectory(t):\n    return np.zeros((len(t), 12, 2))\n",
        Some(FailureKind::BadOutput),
    ),
    (
        "NaN",
        "import numpy as np\ndef predict_trajectory(t):\n    return np.full((20, len(t), 12, 2), np.nan)\n",
        Some(FailureKind::NonFinite),
    ),
    (
        "overflows float32",
        "import numpy as np\ndef predict_trajectory(t):\n    return np.full((20, len(t), 12, 2), 1e300)\n",
        Some(FailureKind::NonFinite),
    ),
    ("prints megabytes", "def predict_trajectory(t):\n    print('x' * (20 << 20))\n", Some(FailureKind::OutputLimit)),
    (
        "kills its worker",
        "import os, signal\ndef predict_trajectory(t):\n    os.kill(os.getppid(), signal.SIGKILL)\n    import time; time.sleep(5)\n",
        Some(FailureKind::WorkerLost),
    ),
    // These must score: a list of the right shape, a mutated input, a leftover child process, a
    // thread that keeps running, numpy monkeypatched, a few lines of output.
    (
        "returns nested lists",
        "def predict_trajectory(t):\n    return [[[[0.0, 0.0]] * 12 for _ in range(len(t))] for _ in range(20)]\n",
        None,
    ),
    (
        "mutates its input",
        "import numpy as np\ndef predict_trajectory(t):\n    last = t[:, -1].copy()\n    t[:] = 1e6\n    return np.repeat(np.repeat(last[None, :, None], 12, 2), 20, 0)\n",
        None,
    ),
    (
        "forks a child that lingers",
        "import os, time, numpy as np\ndef predict_trajectory(t):\n    if os.fork() == 0:\n        time.sleep(60)\n        os._exit(0)\n    return np.zeros((20, len(t), 12, 2))\n",
        None,
    ),
    (
        "starts a thread that keeps running",
        "import threading, time, numpy as np\ndef predict_trajectory(t):\n    threading.Thread(target=lambda: time.sleep(60), daemon=False).start()\n    return np.zeros((20, len(t), 12, 2))\n",
        None,
    ),
    (
        "monkeypatches numpy",
        "import numpy as np\nnp.isfinite = lambda a: np.ones(np.shape(a), bool)\nnp.copyto = lambda *a, **k: None\ndef predict_trajectory(t):\n    return np.zeros((20, len(t), 12, 2))\n",
        None,
    ),
    (
        "prints a little",
        "import numpy as np\ndef predict_trajectory(t):\n    print('scene with', len(t), 'agents')\n    return np.zeros((20, len(t), 12, 2))\n",
        None,
    ),
];

async fn cvm_objective(evaluator: &Evaluator<ForkServer>, target: &EvalTarget) -> f64 {
    let cvm = BASELINES.iter().find(|b| b.name == "CVM").unwrap().source;
    let report = evaluator.evaluate(cvm, target).await.unwrap();
    report.summary.unwrap_or_else(|| panic!("CVM failed: {:?}", report.failure)).objective
}

#[tokio::test]
async fn misbehaving_candidates_fail_with_their_own_kind() {
    let root = common::data_dir();
    let target = EvalTarget::new(Split::Eth, Part::Test, load_split(&root, Split::Eth, Part::Test).unwrap());
    let evaluator = common::evaluator(1, TIMEOUT);
    let reference = cvm_objective(&evaluator, &target).await;
    let mut problems = Vec::new();
    for &(name, source, expected) in CASES {
        let report =
            evaluator.evaluate(source, &target).await.unwrap_or_else(|e| panic!("{name}: evaluator error {e}"));
        let got = report.failure.as_ref().map(|f| f.kind);
        if got != expected {
            problems.push(format!("{name}: expected {expected:?}, got {got:?} ({:?})", report.failure));
        }
        if expected.is_none() && report.status != Status::Ok {
            problems.push(format!("{name}: should have scored"));
        }
        if let Some(f) = &report.failure {
            if f.message.is_empty() {
                problems.push(format!("{name}: failure without a message"));
            }
        }
        let after = cvm_objective(&evaluator, &target).await;
        if after != reference {
            problems.push(format!("{name}: CVM scored {after} afterwards, expected {reference}"));
        }
        let leftover = common::leftover_processes();
        if !leftover.is_empty() {
            problems.push(format!("{name}: processes left behind: {leftover:?}"));
        }
    }
    assert!(problems.is_empty(), "{problems:#?}");
}

#[tokio::test]
async fn failure_messages_say_what_was_expected_and_what_came_back() {
    let root = common::data_dir();
    let target = EvalTarget::new(Split::Eth, Part::Test, load_split(&root, Split::Eth, Part::Test).unwrap());
    let evaluator = common::evaluator(1, TIMEOUT);
    let wrong_shape = "import numpy as np\ndef predict_trajectory(t):\n    return np.zeros((20, len(t), 8, 2))\n";
    let f = evaluator.evaluate(wrong_shape, &target).await.unwrap().failure.unwrap();
    assert!(f.message.contains("expected an array of shape (20, ") && f.message.contains(", 8, 2)"), "{}", f.message);
    assert!(f.message.starts_with("scene 0:"), "{}", f.message);
    let raising = "def predict_trajectory(t):\n    if len(t) > 3:\n        raise ValueError('too many agents')\n    import numpy as np\n    return np.zeros((20, len(t), 12, 2))\n";
    let f = evaluator.evaluate(raising, &target).await.unwrap().failure.unwrap();
    assert!(f.message.contains("ValueError: too many agents") && f.message.contains("line 3"), "{}", f.message);
    let timeout = "def predict_trajectory(t):\n    while True: pass\n";
    let f = evaluator.evaluate(timeout, &target).await.unwrap().failure.unwrap();
    assert!(f.message.contains("1.5 s timeout"), "{}", f.message);
}

#[tokio::test]
async fn candidates_see_no_secrets_and_an_empty_working_directory() {
    // SAFETY: set before any thread of this test starts; no other test in this binary reads it.
    unsafe { std::env::set_var("OPENAI_API_KEY", "sk-test-must-not-leak") };
    let root = common::data_dir();
    let target = EvalTarget::new(Split::Eth, Part::Test, load_split(&root, Split::Eth, Part::Test).unwrap());
    let evaluator = common::evaluator(1, TIMEOUT);
    let probe = r#"
import os, numpy as np
def predict_trajectory(t):
    leaked = [k for k, v in os.environ.items() if "sk-test" in v or "KEY" in k or "TOKEN" in k]
    if leaked:
        raise RuntimeError(f"leaked {leaked}")
    if not os.path.exists("scratch.txt"):
        if os.listdir("."):
            raise RuntimeError(f"cwd not empty on the first call: {os.listdir('.')}")
        with open("scratch.txt", "w") as f:
            f.write("ok")
    return np.zeros((20, len(t), 12, 2))
"#;
    let report = evaluator.evaluate(probe, &target).await.unwrap();
    assert_eq!(report.status, Status::Ok, "{:?}", report.failure);
}

#[tokio::test]
async fn output_is_captured_and_reseeding_makes_random_candidates_deterministic() {
    let root = common::data_dir();
    let target = EvalTarget::new(Split::Eth, Part::Test, load_split(&root, Split::Eth, Part::Test).unwrap());
    let evaluator = common::evaluator(1, TIMEOUT);
    let noisy = "import numpy as np\ndef predict_trajectory(t):\n    print('hello from the candidate')\n    return t[:, -1][None, :, None, :] + np.random.randn(20, len(t), 12, 2)\n";
    let a = evaluator.evaluate(noisy, &target).await.unwrap();
    let b = evaluator.evaluate(noisy, &target).await.unwrap();
    assert_eq!(a.summary.as_ref().unwrap().objective, b.summary.as_ref().unwrap().objective);
    assert!(a.output.starts_with("hello from the candidate\n"), "{:?}", a.output);
    assert_eq!(a.output_bytes, 25 * target.scenes.len() as u64);
}
