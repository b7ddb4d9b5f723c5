//! The executor's contract beyond the hostile suite (tests/hostile.rs): the sandbox is active, failure
//! messages say what was expected, secrets stay out, output is captured, reseeding makes runs repeatable.

mod common;

use std::time::Duration;

use trajevo_data::{Part, Split, load_split};
use trajevo_eval::{EvalTarget, Status};

const TIMEOUT: Duration = Duration::from_millis(1500);

#[tokio::test]
async fn every_protection_is_active_on_this_machine() {
    // The hostile suite relies on them: without Landlock (ABI 6+) or seccomp this fails, loudly.
    let info = common::executor(1).warm_up().await.unwrap();
    for (name, active, what) in info.protections.describe() {
        assert!(active, "{name} is not available on this machine ({what}): {:?}", info.protections);
    }
}

#[tokio::test]
async fn failure_messages_say_what_was_expected_and_what_came_back() {
    let root = common::data_dir();
    let target = EvalTarget::new(Split::Eth, Part::Test, load_split(&root, Split::Eth, Part::Test).unwrap());
    let evaluator = common::evaluator(1, TIMEOUT);
    let wrong_shape = "import numpy as np\ndef predict_trajectory(t):\n    return np.zeros((20, len(t), 8, 2))\n";
    let f = evaluator.evaluate(wrong_shape, &target).await.unwrap().outcome.into_failure().unwrap();
    assert!(f.message.contains("expected an array of shape (20, ") && f.message.contains(", 8, 2)"), "{}", f.message);
    assert!(f.message.starts_with("scene 0:"), "{}", f.message);
    let raising = "def predict_trajectory(t):\n    if len(t) > 3:\n        raise ValueError('too many agents')\n    import numpy as np\n    return np.zeros((20, len(t), 12, 2))\n";
    let f = evaluator.evaluate(raising, &target).await.unwrap().outcome.into_failure().unwrap();
    assert!(f.message.contains("ValueError: too many agents") && f.message.contains("line 3"), "{}", f.message);
    let timeout = "def predict_trajectory(t):\n    while True: pass\n";
    let f = evaluator.evaluate(timeout, &target).await.unwrap().outcome.into_failure().unwrap();
    assert!(
        f.message.starts_with("timeout: CPU limit reached (") && f.message.contains("; limit 1.5 s of CPU): "),
        "{}",
        f.message
    );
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
    assert_eq!(report.status(), Status::Ok, "{:?}", report.failure());
}

#[tokio::test]
async fn output_is_captured_and_reseeding_makes_random_candidates_deterministic() {
    let root = common::data_dir();
    let target = EvalTarget::new(Split::Eth, Part::Test, load_split(&root, Split::Eth, Part::Test).unwrap());
    let evaluator = common::evaluator(1, TIMEOUT);
    let noisy = "import numpy as np\ndef predict_trajectory(t):\n    print('hello from the candidate')\n    return t[:, -1][None, :, None, :] + np.random.randn(20, len(t), 12, 2)\n";
    let a = evaluator.evaluate(noisy, &target).await.unwrap();
    let b = evaluator.evaluate(noisy, &target).await.unwrap();
    assert_eq!(a.summary().unwrap().objective, b.summary().unwrap().objective);
    assert!(a.output.starts_with("hello from the candidate\n"), "{:?}", a.output);
    assert_eq!(a.output_bytes, 25 * target.scenes.len() as u64);
}

/// A checkout under the host's `/tmp` has its venv there: the interpreter's paths under `/tmp` must
/// stay importable inside the sandbox (whose own `/tmp` is a private tmpfs), and read-only. Here a
/// package folder under `/tmp` on the worker's PYTHONPATH stands for that venv; the candidate imports
/// it lazily (as `import numpy.ma` inside a function does) and cannot write beside it.
#[tokio::test]
async fn interpreter_paths_under_the_hosts_tmp_stay_importable_and_read_only() {
    let dir = tempfile::Builder::new().prefix("trajevo-pypath").tempdir_in("/tmp").unwrap();
    std::fs::write(dir.path().join("late_probe_mod.py"), "OFFSET = 0.0\n").unwrap();
    let site = std::fs::read_dir(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/lib"))
        .unwrap()
        .flatten()
        .map(|e| e.path().join("site-packages"))
        .find(|p| p.is_dir())
        .expect("the venv's site-packages (run scripts/bootstrap)");
    let mut config = trajevo_python::ExecutorConfig::new(common::worker_program());
    config.workers = 1;
    config.python_path = Some(format!("{}:{}", site.display(), dir.path().display()).into());
    let evaluator = trajevo_eval::Evaluator::new(
        trajevo_python::ForkServer::new(config),
        trajevo_python::Limits { timeout: TIMEOUT * 10, budget: None, ..trajevo_python::Limits::default() },
        trajevo_metrics::MetricMode::Joint,
    );
    let root = common::data_dir();
    let target = EvalTarget::new(Split::Eth, Part::Test, load_split(&root, Split::Eth, Part::Test).unwrap());
    let code = format!(
        "import numpy as np\ndef predict_trajectory(t):\n    import late_probe_mod\n    try:\n        \
         open({:?} + '/written', 'w')\n        wrote = True\n    except OSError:\n        wrote = False\n    \
         last = t[:, -1:, :] + late_probe_mod.OFFSET + (np.nan if wrote else 0.0)\n    \
         return np.broadcast_to(last[None], (20, len(t), 12, 2)).copy()\n",
        dir.path().display().to_string()
    );
    let report = evaluator.evaluate(&code, &target).await.unwrap();
    assert_eq!(report.status(), Status::Ok, "{:?}", report.failure());
    assert!(!dir.path().join("written").exists());
    // Its working folder still starts empty and writable (the bound folders are beside it, not in it).
    let probe = "import os, numpy as np\ndef predict_trajectory(t):\n    if not os.path.exists('s.txt'):\n        \
                 assert not os.listdir('.'), os.listdir('.')\n        open('s.txt', 'w').write('ok')\n    \
                 return np.zeros((20, len(t), 12, 2))\n";
    let report = evaluator.evaluate(probe, &target).await.unwrap();
    assert_eq!(report.status(), Status::Ok, "{:?}", report.failure());
}

// ---------------------------------------------------------------------------------------------------
// A failure's text is the candidate's, and as long as it likes: capped where it is stored and printed.

/// The most characters of a failure's text anywhere (the start and the end kept, a marker between).
fn cap() -> usize {
    trajevo_types::defaults::MAX_FAILURE_CHARS
}

/// `tests/attacks/huge_failure.py`: a failure of 900,000 characters, from its own failure frame.
fn huge_failure() -> String {
    common::repo_file("tests/attacks/huge_failure.py")
}

/// A capped text: at most `cap()` characters, both ends of the original kept, the cut said.
fn assert_capped(what: &str, text: &str) {
    let chars = text.chars().count();
    assert!(chars <= cap(), "{what}: {chars} characters (cap {})", cap());
    assert!(text.contains("HUGE-FAILURE-HEAD") && text.contains("HUGE-FAILURE-TAIL"), "{what}: an end is lost");
    assert!(text.contains("characters cut"), "{what}: the cut is not said");
}

#[tokio::test]
async fn a_huge_failure_is_capped_in_the_report_and_the_cache() {
    let root = common::data_dir();
    let target = EvalTarget::new(Split::Eth, Part::Test, load_split(&root, Split::Eth, Part::Test).unwrap());
    let cache_dir = tempfile::tempdir().unwrap();
    let limits = trajevo_python::Limits { timeout: TIMEOUT, ..trajevo_python::Limits::default() };
    let cache = trajevo_eval::EvalCache::new(cache_dir.path(), &limits).unwrap();
    let evaluator =
        trajevo_eval::Evaluator::new(common::executor(1), limits, trajevo_metrics::MetricMode::Joint).with_cache(cache);
    let report = evaluator.evaluate(&huge_failure(), &target).await.unwrap();
    let failure = report.failure().expect("it reports a failure");
    assert_capped("the report's failure", &failure.message);
    // The entry on disk (a deterministic failure is cached) holds the capped text, and reads back.
    let bytes: u64 = walk(cache_dir.path()).iter().map(|p| std::fs::metadata(p).unwrap().len()).sum();
    assert!(bytes < 64 << 10, "the cache holds {bytes} bytes for one failed candidate");
    let again = evaluator.evaluate(&huge_failure(), &target).await.unwrap();
    assert!(again.from_cache, "the failure was not cached");
    assert_eq!(again.failure(), report.failure(), "a cached failure reads back as it was stored");
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() { out.extend(walk(&p)) } else { out.push(p) }
    }
    out
}

#[test]
fn eval_prints_a_huge_failure_capped() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("huge.py");
    std::fs::write(&file, huge_failure()).unwrap();
    for json in [false, true] {
        let mut args = vec!["eval", "--heuristic", file.to_str().unwrap(), "--split", "eth"];
        if json {
            args.push("--json");
        }
        let o = common::trajevo(&args);
        assert_eq!(o.status.code(), Some(1), "{}", common::stderr(&o));
        let printed = o.stdout.len() + o.stderr.len();
        assert!(printed < 4 * cap() + 4096, "json {json}: {printed} bytes printed");
        let out = common::stdout(&o);
        if json {
            let v: serde_json::Value = serde_json::from_str(&out).unwrap();
            assert_capped("eval --json", v["failure"]["message"].as_str().unwrap());
        } else {
            assert!(
                out.contains("HUGE-FAILURE-HEAD")
                    && out.contains("HUGE-FAILURE-TAIL")
                    && out.contains("characters cut"),
                "{out}"
            );
        }
    }
}

#[test]
fn a_run_of_huge_failures_keeps_its_journal_summary_and_cache_small() {
    // Every answer of the "LLM" is the huge failure: 9 candidates, each 900,000 characters of text
    // (5.4 MB of journal before the cap).
    let tmp = tempfile::tempdir().unwrap();
    let answer = tmp.path().join("answer.md");
    std::fs::write(&answer, format!("```python\n{}```\n", huge_failure())).unwrap();
    let text = format!(
        "[run]\nname = \"huge\"\nsplit = \"zara1\"\nbudget = 9\n[evolution]\ninit_pop_size = 4\npop_size = 4\n[data]\nmax_scenes_per_file = 20\n\
         [evaluator]\nworkers = 1\n[llm]\nprovider = \"command\"\n[llm.command]\n\
         argv = [\"sh\", \"-c\", \"cat > /dev/null; cat {}\"]\n",
        answer.display()
    );
    let cfg = tmp.path().join("run.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = tmp.path().join("runs");
    let o = common::trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    let run = common::run_folder(&out).unwrap_or_else(|| panic!("no run folder: {}", common::stderr(&o)));
    let events = common::journal(&run);
    let failed: Vec<_> = common::of_kind(&events, "candidate")
        .into_iter()
        .filter_map(|c| c["failure"]["message"].as_str())
        .filter(|m| m.contains("HUGE-FAILURE-HEAD"))
        .collect();
    assert!(failed.len() >= 8, "{} candidates failed with the huge text: {}", failed.len(), common::stderr(&o));
    for m in &failed {
        assert_capped("a journaled failure", m);
    }
    let size = |p: &std::path::Path| std::fs::metadata(p).unwrap().len();
    let journal = size(&run.join("events.jsonl"));
    assert!(journal < 1 << 20, "journal of {journal} bytes for {} huge failures", failed.len());
    assert!(size(&run.join("summary.json")) < 256 << 10);
    let cache: u64 = walk(&out.join("cache")).iter().map(|p| size(p)).sum();
    assert!(cache < 1 << 20, "cache of {cache} bytes");
}
