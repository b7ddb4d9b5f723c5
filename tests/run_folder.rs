//! The run folder as users and operators meet it, through the `trajevo-rs` binary: one writer at a
//! time (two real processes), a resume that refuses a changed config or data, a journal that verifies
//! itself, a completed run that stays as it is, a failed final test that is not hidden, signals and a
//! full disk that end with a summary or one clear message, and runs that are reproducible.

mod common;

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{assert_nothing_repeated, command, of_kind, quickstart, run_folder, stderr, stdout, summary, trajevo};

/// A slow LLM (400 ms a call, two at a time): a run lasts long enough to be caught in the middle.
const SLOW: &[(&str, &str)] =
    &[("latency_ms = 50", "latency_ms = 400"), ("max_concurrency = 8", "max_concurrency = 2")];
const FAST: &[(&str, &str)] = &[("latency_ms = 50", "latency_ms = 5")];

/// Waits (at most two minutes, against a hang) until `ready` holds.
fn wait_for(what: &str, mut ready: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(120);
    while !ready() {
        assert!(Instant::now() < deadline, "gave up waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn spawn(args: &[&str]) -> Child {
    command(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()
}

fn kill(mut child: Child) {
    child.kill().unwrap();
    child.wait().unwrap();
}

/// Starts `run` with the slow LLM and waits until `calls` LLM answers are journaled.
fn started_run(tmp: &Path, calls: usize) -> (Child, PathBuf) {
    let cfg = quickstart(tmp, SLOW);
    let out = tmp.join("runs");
    let child = spawn(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    let mut dir = None;
    wait_for("the run's first answers", || {
        dir = run_folder(&out);
        dir.as_ref().is_some_and(|d| of_kind(&common::journal_so_far(d).0, "llm").len() >= calls)
    });
    (child, dir.unwrap())
}

/// A run killed (SIGKILL) after some of its work is journaled.
fn killed_run(tmp: &Path, calls: usize) -> PathBuf {
    let (child, dir) = started_run(tmp, calls);
    kill(child);
    assert!(
        of_kind(&common::journal_so_far(&dir).0, "run_finished").is_empty(),
        "the run finished before it was killed"
    );
    dir
}

fn completed_run(tmp: &Path, patches: &[(&str, &str)]) -> PathBuf {
    let cfg = quickstart(tmp, patches);
    let out = tmp.join("runs");
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    run_folder(&out).unwrap()
}

/// Issue 16, 1: two writers of one folder.
#[test]
fn a_second_writer_is_refused_and_told_who_holds_the_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let (run, dir) = started_run(tmp.path(), 2);
    let dir_arg = dir.to_str().unwrap().to_string();

    // A resume while the run is going.
    let o = trajevo(&["resume", &dir_arg]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("in use") && err.contains(&format!("pid {}", run.id())), "{err}");
    kill(run);

    // A resume while another resume is going.
    let first = spawn(&["resume", &dir_arg]);
    wait_for("the first resume to start", || of_kind(&common::journal_so_far(&dir).0, "run_started").len() >= 2);
    let o = trajevo(&["resume", &dir_arg]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(stderr(&o).contains(&format!("pid {}", first.id())), "{}", stderr(&o));
    kill(first);

    // A sweep folder locked by another program (util-linux `flock`, which writes no holder) is refused.
    let sweep = tmp.path().join("sweep");
    std::fs::create_dir_all(&sweep).unwrap();
    let mut holder = Command::new("flock")
        // One process holds it (no fork, exec), so killing it frees the lock and leaves nothing behind.
        .args(["--no-fork", sweep.join("lock").to_str().unwrap(), "sh", "-c", "echo locked; exec sleep 60"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("util-linux `flock` runs this test");
    let mut line = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(holder.stdout.take().unwrap()), &mut line).unwrap();
    assert_eq!(line, "locked\n");
    let cfg = quickstart(tmp.path(), FAST);
    let o = trajevo(&["sweep", cfg.to_str().unwrap(), "--splits", "eth", "--output-dir", sweep.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(stderr(&o).contains("in use"), "{}", stderr(&o));
    kill(holder);

    // The holder was killed: its lock went with it, and the next writer finishes the run.
    assert!(dir.join("lock").is_file());
    let o = trajevo(&["resume", &dir_arg]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let events = common::journal(&dir);
    assert_nothing_repeated(&events);
    assert_eq!(summary(&dir)["status"], "completed");
}

/// Issue 16, 2: a changed config or data is refused, with what changed; `--allow-changed` accepts
/// it, journals it, and no candidate is compared with one scored on other scenes.
#[test]
fn resume_refuses_a_changed_config_or_data_and_allows_it_when_asked() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = killed_run(tmp.path(), 4);
    let dir_arg = dir.to_str().unwrap().to_string();
    let journal_before = std::fs::read(dir.join("events.jsonl")).unwrap();
    let original = std::fs::read_to_string(dir.join("config.toml")).unwrap();

    for (from, to, key) in [
        ("split = \"zara1\"", "split = \"eth\"", "run.split"),
        ("max_scenes_per_file = 60", "max_scenes_per_file = 30", "data.max_scenes_per_file"),
        ("seed = 0", "seed = 1", "run.seed"),
    ] {
        std::fs::write(dir.join("config.toml"), common::patched(&original, "the run's config.toml", &[(from, to)]))
            .unwrap();
        let o = trajevo(&["resume", &dir_arg]);
        assert_eq!(o.status.code(), Some(2), "{key}: {}", stderr(&o));
        let err = stderr(&o);
        assert!(err.contains(key) && err.contains("--allow-changed"), "{key}: {err}");
        assert_eq!(std::fs::read(dir.join("events.jsonl")).unwrap(), journal_before, "{key}: the journal changed");
    }
    std::fs::write(dir.join("config.toml"), &original).unwrap();

    // The same benchmark files elsewhere, then with one training file missing, then one changed.
    let data = tmp.path().join("data");
    for part in ["train", "val", "test"] {
        let from = common::data_dir().join("eth_ucy/zara1").join(part);
        let to = data.join("eth_ucy/zara1").join(part);
        std::fs::create_dir_all(&to).unwrap();
        for f in std::fs::read_dir(&from).unwrap().flatten() {
            std::fs::copy(f.path(), to.join(f.file_name())).unwrap();
        }
    }
    let file = data.join("eth_ucy/zara1/train/students001_train.txt");
    let content = std::fs::read_to_string(&file).unwrap();
    let resume_with = |data: &Path, extra: &[&str]| {
        let mut args = vec!["resume", &dir_arg];
        args.extend(extra);
        command(&args).env("TRAJEVO_DATA", data).output().unwrap()
    };
    std::fs::remove_file(&file).unwrap();
    let o = resume_with(&data, &[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("students001_train.txt"), "{}", stderr(&o));
    std::fs::write(&file, content.replacen('\n', "1\n", 1)).unwrap();
    let o = resume_with(&data, &[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("students001_train.txt") && stderr(&o).contains("--allow-changed"), "{}", stderr(&o));
    assert_eq!(std::fs::read(dir.join("events.jsonl")).unwrap(), journal_before);
    std::fs::write(&file, &content).unwrap();

    // An intended change: fewer scenes per file, from the copy.
    let fingerprints_before: HashSet<String> = of_kind(&common::journal_so_far(&dir).0, "candidate")
        .iter()
        .filter_map(|c| c["scenes"].as_str().map(str::to_string))
        .collect();
    std::fs::write(
        dir.join("config.toml"),
        common::patched(
            &original,
            "the run's config.toml",
            &[("max_scenes_per_file = 60", "max_scenes_per_file = 30")],
        ),
    )
    .unwrap();
    let o = resume_with(&data, &["--allow-changed"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let events = common::journal(&dir);
    let changes = of_kind(&events, "config_changed");
    assert_eq!(changes.len(), 1, "the allowed change is journaled once");
    assert!(changes[0]["changes"].to_string().contains("data.max_scenes_per_file"), "{}", changes[0]);
    let s = summary(&dir);
    assert_eq!(s["status"], "completed");
    assert!(s["fitness_scenes"].as_u64().unwrap() < 400, "{s}");
    // Every candidate the summary counts (the last record of each id) was scored on the new scenes.
    let mut last = std::collections::BTreeMap::new();
    for c in of_kind(&events, "candidate") {
        last.insert(c["id"].as_str().unwrap().to_string(), c["scenes"].clone());
    }
    let now: HashSet<String> = last.values().map(|v| v.as_str().unwrap().to_string()).collect();
    assert_eq!(now.len(), 1, "candidates of one summary were scored on different scene sets: {now:?}");
    assert!(now.is_disjoint(&fingerprints_before));
}

/// Issue 16, 3: a lost journal is not a new run.
#[test]
fn a_missing_or_empty_journal_is_an_error_not_a_restart() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = completed_run(tmp.path(), FAST);
    let dir_arg = dir.to_str().unwrap();
    let summary_before = std::fs::read(dir.join("summary.json")).unwrap();
    std::fs::rename(dir.join("events.jsonl"), tmp.path().join("events.jsonl")).unwrap();
    let o = trajevo(&["resume", dir_arg]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("events.jsonl"), "{}", stderr(&o));
    assert!(!dir.join("events.jsonl").exists(), "the refusal created a journal");
    std::fs::write(dir.join("events.jsonl"), b"").unwrap();
    let o = trajevo(&["resume", dir_arg]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("events.jsonl"), "{}", stderr(&o));
    assert_eq!(std::fs::read(dir.join("summary.json")).unwrap(), summary_before);
    assert_eq!(std::fs::read(dir.join("events.jsonl")).unwrap(), b"");
}

/// Issue 16, 4: damage inside the journal stops resume with its line; a torn last line (one that ends
/// inside a UTF-8 character too) is skipped.
#[test]
fn damage_inside_the_journal_stops_resume_with_its_line() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = killed_run(tmp.path(), 6);
    let dir_arg = dir.to_str().unwrap();
    let path = dir.join("events.jsonl");
    let intact = std::fs::read(&path).unwrap();
    let lines: Vec<&[u8]> = intact.split(|&b| b == b'\n').filter(|l| !l.is_empty()).collect();
    let has = |l: &[u8], what: &[u8]| l.windows(what.len()).any(|w| w == what);
    let n = 1 + lines
        .iter()
        .position(|l| has(l, b"\"event\":\"candidate\"") && has(l, b"\"code_hash\":\""))
        .expect("a candidate with code is journaled");
    assert!(n < lines.len(), "the damaged line must not be the last");

    let damaged = |f: &dyn Fn(&mut Vec<Vec<u8>>)| {
        let mut l: Vec<Vec<u8>> = lines.iter().map(|l| l.to_vec()).collect();
        f(&mut l);
        let mut bytes = l.join(&b'\n');
        bytes.push(b'\n');
        std::fs::write(&path, bytes).unwrap();
        trajevo(&["resume", dir_arg])
    };
    // One character of a code hash changed.
    let at = |line: &[u8]| line.windows(13).position(|w| w == b"\"code_hash\":\"").unwrap() + 13;
    let o = damaged(&|l| {
        let i = at(&l[n - 1]);
        l[n - 1][i] = if l[n - 1][i] == b'0' { b'1' } else { b'0' };
    });
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains(&format!("events.jsonl:{n}")), "{}", stderr(&o));
    // A byte that is not UTF-8.
    let o = damaged(&|l| {
        let i = at(&l[n - 1]);
        l[n - 1][i] = 0xff;
    });
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains(&format!("events.jsonl:{n}")), "{}", stderr(&o));
    // A whole line gone.
    let o = damaged(&|l| {
        l.remove(n - 1);
    });
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains(&format!("events.jsonl:{n}")), "{}", stderr(&o));
    assert!(!of_kind(&common::journal_so_far(&dir).0, "run_started").iter().any(|e| e["resumed"] == true));

    // A torn last line that ends inside a two-byte character: skipped, and the run finishes.
    let mut torn = intact.clone();
    torn.extend_from_slice("{\"event\":\"llm\",\"key\":\"torn\",\"prompt\":\"caf\u{e9}".as_bytes());
    torn.pop();
    std::fs::write(&path, &torn).unwrap();
    let o = trajevo(&["resume", dir_arg]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stderr(&o).contains("torn"), "{}", stderr(&o));
    let events = common::journal(&dir);
    assert_nothing_repeated(&events);
    assert_eq!(summary(&dir)["status"], "completed");
}

/// CVM-S that raises after 450 scenes: it passes the fitness part (400 scenes) and fails the test
/// part (602 scenes). It counts its calls, so the run uses one worker (more would split the test part
/// into shards of 301 scenes, each in its own process).
fn fails_on_the_test_part() -> String {
    let cvm_s = common::repo_file("python/baselines/cvm_s.py").replace("def predict_trajectory", "def _cvm_s");
    format!(
        "{cvm_s}\n\nCALLS = [0]\n\n\ndef predict_trajectory(trajectory):\n    CALLS[0] += 1\n    \
         if CALLS[0] > 450:\n        raise RuntimeError(\"too many scenes\")\n    return _cvm_s(trajectory)\n"
    )
}

/// Issue 16, 5: the final test is part of the run: its failure is recorded, shown, and retried.
#[test]
fn a_failed_final_test_is_recorded_and_retried() {
    let tmp = tempfile::tempdir().unwrap();
    let answer = tmp.path().join("answer.md");
    std::fs::write(&answer, format!("```python\n{}```\n", fails_on_the_test_part())).unwrap();
    let text = format!(
        "[run]\nname = \"t\"\nsplit = \"zara1\"\nbudget = 10\n[data]\nmax_scenes_per_file = 60\n[evaluator]\ncache = false\nworkers = 1\n\
         [llm]\nprovider = \"command\"\n[llm.command]\nargv = [\"sh\", \"-c\", \"cat > /dev/null; cat {}\"]\n",
        answer.display()
    );
    let cfg = tmp.path().join("run.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = tmp.path().join("runs");
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("test_failed") && stdout(&o).contains("python_error"), "{}", stdout(&o));
    let dir = run_folder(&out).unwrap();
    let s = summary(&dir);
    assert_eq!(s["status"], "test_failed", "{s}");
    assert_eq!(s["test_failure"]["kind"], "python_error", "{s}");
    assert!(s["test_failure"]["message"].as_str().unwrap().contains("too many scenes"), "{s}");
    assert_eq!(of_kind(&common::journal(&dir), "test").len(), 1);
    // Resume tries the test again (and it fails again).
    let o = trajevo(&["resume", dir.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert_eq!(of_kind(&common::journal(&dir), "test").len(), 2, "the failed test was not retried");
    assert_eq!(summary(&dir)["status"], "test_failed");
}

/// Issue 16, 6: resuming a completed run says so and changes nothing; lost files come back.
#[test]
fn resuming_a_completed_run_changes_nothing_and_restores_lost_files() {
    let tmp = tempfile::tempdir().unwrap();
    let faults = "latency_ms = 5\nrate_429 = 0.2\nretry_after_s = 0\nrate_500 = 0.15\nrate_no_code = 0.05";
    let dir = completed_run(
        tmp.path(),
        // Failed calls wanted, but not the stop after several in a row (its own test is elsewhere).
        &[
            ("latency_ms = 50", faults),
            ("max_concurrency = 8", "max_concurrency = 8\nmax_retries = 1\nmax_failed_calls_in_row = 1000"),
        ],
    );
    let s = summary(&dir);
    assert!(s["retries"].as_u64().unwrap() > 0 && s["llm_failed_calls"].as_u64().unwrap() > 0, "{s}");
    let counted: u64 = s["faults_by_kind"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(counted, s["retries"].as_u64().unwrap() + s["llm_failed_calls"].as_u64().unwrap(), "{s}");

    let journal_before = std::fs::read(dir.join("events.jsonl")).unwrap();
    let summary_before = std::fs::read(dir.join("summary.json")).unwrap();
    let best_id = s["best_id"].as_str().unwrap();
    let lost = [format!("candidates/{best_id}.py"), "candidates/seed.py".into(), "best.py".into()];
    let contents: Vec<Vec<u8>> = lost.iter().map(|f| std::fs::read(dir.join(f)).unwrap()).collect();
    for f in &lost {
        std::fs::remove_file(dir.join(f)).unwrap();
    }
    let o = trajevo(&["resume", dir.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stderr(&o).contains("already complete"), "{}", stderr(&o));
    assert_eq!(std::fs::read(dir.join("events.jsonl")).unwrap(), journal_before, "the journal changed");
    assert_eq!(std::fs::read(dir.join("summary.json")).unwrap(), summary_before, "the summary changed");
    for (f, c) in lost.iter().zip(&contents) {
        assert_eq!(&std::fs::read(dir.join(f)).unwrap(), c, "{f} not restored");
    }
}

/// `summary.json` without what differs between runs by nature: the folder and the times.
fn comparable(run: &Path) -> String {
    let text = std::fs::read_to_string(run.join("summary.json")).unwrap();
    let mut s: serde_json::Value = serde_json::from_str(&text).unwrap();
    // The times, and what is computed from measured speeds (the fitness-speed front), differ by run;
    // so does how far the journal goes (its last line's `h` covers its times).
    for key in ["run_dir", "wall_seconds", "front", "fastest_within_5pct", "journal"] {
        assert!(s.as_object_mut().unwrap().remove(key).is_some(), "summary.json has no {key}");
    }
    serde_json::to_string_pretty(&s).unwrap()
}

/// Issue 16, 7: three uninterrupted runs of one seed with the built-in mock give the same summary
/// (but the times, the folder and the speed front, which are measurements), and the same code.
#[test]
fn three_runs_of_one_seed_give_identical_summaries() {
    let tmp = tempfile::tempdir().unwrap();
    let mut summaries = Vec::new();
    let mut best = Vec::new();
    for i in 0..3 {
        let dir = tmp.path().join(format!("r{i}"));
        std::fs::create_dir_all(&dir).unwrap();
        let run = completed_run(&dir, FAST);
        summaries.push(comparable(&run));
        best.push(std::fs::read_to_string(run.join("best.py")).unwrap());
    }
    assert_eq!(summaries[0], summaries[1]);
    assert_eq!(summaries[0], summaries[2]);
    assert!(best.iter().all(|b| *b == best[0]));
}

/// A CVM seed that sleeps 10 ms a scene: its evaluation lasts seconds, so a signal lands before the
/// seed is scored.
fn slow_seed(dir: &Path) -> PathBuf {
    let path = dir.join("slow_seed.py");
    let cvm = common::repo_file("python/baselines/cvm.py").replace("def predict_trajectory", "def _cvm");
    std::fs::write(
        &path,
        format!("import time\n{cvm}\n\ndef predict_trajectory(trajectory):\n    time.sleep(0.01)\n    return _cvm(trajectory)\n"),
    )
    .unwrap();
    path
}

/// Issue 16, 8 and 9: SIGTERM and SIGHUP stop a run like Ctrl-C (summary, resume hint, exit 128 + the
/// signal), and a stop before the seed is scored shows no seed J rather than "inf" (Ctrl-C too).
#[test]
fn sigterm_and_sighup_stop_the_run_like_ctrl_c() {
    let tmp = tempfile::tempdir().unwrap();
    let seed = slow_seed(tmp.path());
    let mut stopped = Vec::new();
    for (signal, code) in [(libc::SIGTERM, 143), (libc::SIGHUP, 129), (libc::SIGINT, 130)] {
        let dir = tmp.path().join(format!("s{signal}"));
        std::fs::create_dir_all(&dir).unwrap();
        let line = format!("cges_temperature = 1.0\nseed_heuristic = {:?}", seed.display().to_string());
        let cfg = quickstart(&dir, &[("cges_temperature = 1.0", &line)]);
        let out = dir.join("runs");
        let child = spawn(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
        wait_for("the run to start", || {
            run_folder(&out).is_some_and(|d| !of_kind(&common::journal_so_far(&d).0, "run_started").is_empty())
        });
        // SAFETY: signals our own child.
        unsafe { libc::kill(child.id() as i32, signal) };
        let o = child.wait_with_output().unwrap();
        assert_eq!(o.status.code(), Some(code), "signal {signal}: {}", stderr(&o));
        assert!(stderr(&o).contains("trajevo-rs resume"), "{}", stderr(&o));
        let text = stdout(&o);
        assert!(text.contains("(interrupted)") && !text.contains("inf"), "{text}");
        assert!(text.lines().any(|l| l.starts_with("seed J") && l.trim_end().ends_with('-')), "{text}");
        let dir = run_folder(&out).unwrap();
        let s = summary(&dir);
        assert_eq!(s["status"], "interrupted");
        assert!(s["seed_objective"].is_null(), "{s}");
        stopped.push(dir);
    }
    let o = trajevo(&["resume", stopped[0].to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(summary(&stopped[0])["status"], "completed");
}

fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        if e.path().is_dir() {
            out.extend(files_under(&e.path()));
        } else {
            out.push(e.path());
        }
    }
    out
}

/// Issue 16, 8: a full disk (a 200 KiB tmpfs in a private mount namespace) ends the run with exit 3,
/// the OS error once, what to do, and no temp file; on a disk with room, the run resumes.
#[test]
fn a_full_disk_ends_with_one_message_and_no_temp_files() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = quickstart(tmp.path(), &[("latency_ms = 50", "latency_ms = 5"), ("cache = true", "cache = false")]);
    let (mnt, copy) = (tmp.path().join("mnt"), tmp.path().join("copy"));
    std::fs::create_dir_all(&mnt).unwrap();
    let script = format!(
        "mount -t tmpfs -o size=200k tmpfs {m} || exit 99; {bin} run {cfg} --output-dir {m}/runs; code=$?; \
         cp -a {m}/runs {copy}; exit $code",
        m = mnt.display(),
        bin = common::worker_program().display(),
        cfg = cfg.display(),
        copy = copy.display()
    );
    let o = Command::new("unshare")
        .args(["-rm", "sh", "-c", &script])
        .env("TRAJEVO_DATA", common::data_dir())
        .output()
        .expect("util-linux `unshare` runs this test");
    assert_ne!(o.status.code(), Some(99), "cannot mount a tmpfs in a user namespace here: {}", stderr(&o));
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let err = stderr(&o);
    assert_eq!(err.matches("No space left on device").count(), 1, "{err}");
    assert!(err.contains("trajevo-rs resume"), "{err}");
    let leftovers: Vec<PathBuf> =
        files_under(&copy).into_iter().filter(|p| p.to_string_lossy().ends_with(".tmp")).collect();
    assert!(leftovers.is_empty(), "temp files left behind: {leftovers:?}");
    let dir = run_folder(&copy).unwrap();
    let o = trajevo(&["resume", dir.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(summary(&dir)["status"], "completed");
}

/// The journal's lines, without their newlines.
fn journal_lines(dir: &Path) -> Vec<Vec<u8>> {
    let bytes = std::fs::read(dir.join("events.jsonl")).unwrap();
    bytes.split(|&b| b == b'\n').filter(|l| !l.is_empty()).map(<[u8]>::to_vec).collect()
}

fn write_journal(dir: &Path, lines: &[Vec<u8>]) {
    let bytes: Vec<u8> = lines.iter().flat_map(|l| l.iter().copied().chain([b'\n'])).collect();
    std::fs::write(dir.join("events.jsonl"), bytes).unwrap();
}

fn contains(line: &[u8], what: &str) -> bool {
    line.windows(what.len()).any(|w| w == what.as_bytes())
}

/// `line` with the number after the first `"key":` replaced by `value` (an edit in place, as by hand).
fn with_number(line: &[u8], key: &str, value: &str) -> Vec<u8> {
    let text = String::from_utf8(line.to_vec()).unwrap();
    let at = text.find(&format!("\"{key}\":")).unwrap_or_else(|| panic!("no {key} in {text}")) + key.len() + 3;
    let end = at + text[at..].find([',', '}']).unwrap();
    format!("{}{value}{}", &text[..at], &text[end..]).into_bytes()
}

/// `line` without its `"h"` (the last field).
fn without_h(line: &[u8]) -> Vec<u8> {
    let text = String::from_utf8(line.to_vec()).unwrap();
    let at = text.rfind(",\"h\":\"").unwrap_or_else(|| panic!("no h in {text}"));
    format!("{}}}", &text[..at]).into_bytes()
}

/// Issue 23, 8: CRLF, a trailing space on every line, or every `"h"` removed made the journal read as
/// one of a version without checksums, so an edited test figure reached the restored summary.json and
/// an edited objective steered the resumed search. A run folder whose journal is chained refuses any
/// line that is not, with its line number and what to do (exit 2), in `resume`, `report` and `export`.
#[test]
fn a_chained_journal_refuses_any_unchained_line() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = completed_run(tmp.path(), FAST);
    let dir_arg = dir.to_str().unwrap();
    let intact = journal_lines(&dir);
    let test = intact.iter().position(|l| contains(l, "\"event\":\"test\"")).expect("a test line");
    type Unchain = fn(&[u8]) -> Vec<u8>;
    let cases: [(&str, Unchain); 3] =
        [("CRLF", |l| [l, b"\r"].concat()), ("a trailing space", |l| [l, b" "].concat()), ("no \"h\"", without_h)];
    for (what, unchain) in cases {
        // A better test figure, every line unchained, and the summary removed: resume would restore it
        // from the journal.
        let mut lines = intact.clone();
        lines[test] = with_number(&lines[test], "objective", "0.01");
        let lines: Vec<Vec<u8>> = lines.iter().map(|l| unchain(l)).collect();
        write_journal(&dir, &lines);
        let _ = std::fs::remove_file(dir.join("summary.json"));
        let o = trajevo(&["resume", dir_arg]);
        assert_eq!(o.status.code(), Some(2), "{what}: {}", stderr(&o));
        assert!(stderr(&o).contains("events.jsonl:1:"), "{what}: {}", stderr(&o));
        assert!(!dir.join("summary.json").exists(), "{what}: a summary was restored from an unchained journal");
        for command in ["report", "export"] {
            let o = trajevo(&[command, dir_arg]);
            assert_eq!(o.status.code(), Some(2), "{what}, {command}: {}", stderr(&o));
            assert!(stderr(&o).contains("events.jsonl:1:"), "{what}, {command}: {}", stderr(&o));
        }
    }
    // What each case says to do.
    write_journal(&dir, &intact.iter().map(|l| [l.as_slice(), b"\r"].concat()).collect::<Vec<_>>());
    let err = stderr(&trajevo(&["resume", dir_arg]));
    assert!(err.contains("carriage return") || err.contains("CRLF"), "{err}");
    write_journal(&dir, &intact.iter().map(|l| without_h(l)).collect::<Vec<_>>());
    let err = stderr(&trajevo(&["resume", dir_arg]));
    assert!(err.contains("no checksum"), "{err}");

    // A killed run whose candidate objectives are edited and every line ends in CRLF: the search
    // is not steered by them.
    let tmp = tempfile::tempdir().unwrap();
    let dir = killed_run(tmp.path(), 6);
    let lines: Vec<Vec<u8>> = journal_lines(&dir)
        .iter()
        .map(|l| if contains(l, "\"objective\":") { with_number(l, "objective", "0.01") } else { l.clone() })
        .map(|l| [l.as_slice(), b"\r"].concat())
        .collect();
    write_journal(&dir, &lines);
    let o = trajevo(&["resume", dir.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("events.jsonl:1:"), "{}", stderr(&o));
}

/// A folder as a version without checksums left it: no manifest, no lock, no high-water mark, and
/// journal lines without `at`, `h` or the fields only chained versions write. It is read as it is,
/// and resumed to the end (the protection starts with its first resume).
#[test]
fn a_folder_of_a_version_before_checksums_still_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = killed_run(tmp.path(), 6);
    let old: Vec<Vec<u8>> = common::journal_so_far(&dir)
        .0
        .into_iter()
        .map(|mut e| {
            let o = e.as_object_mut().unwrap();
            for key in ["at", "h", "invocation", "command", "pid", "host", "manifest_sha256", "high_water"] {
                o.remove(key);
            }
            serde_json::to_vec(&e).unwrap()
        })
        .collect();
    write_journal(&dir, &old);
    for file in ["manifest.json", "lock", "high_water.json"] {
        let _ = std::fs::remove_file(dir.join(file));
    }
    let o = trajevo(&["resume", dir.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stderr(&o).contains("without checksums"), "{}", stderr(&o));
    assert_eq!(summary(&dir)["status"], "completed");
    assert!(dir.join("manifest.json").is_file());
    // From then on, its chained part is protected: a CRLF on its last line is refused.
    let mut lines = journal_lines(&dir);
    let last = lines.len() - 1;
    lines[last].push(b'\r');
    lines.push(b"{}".to_vec());
    write_journal(&dir, &lines);
    let o = trajevo(&["report", dir.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains(&format!("events.jsonl:{}:", last + 1)), "{}", stderr(&o));
}

/// Issue 23, 9: a journal cut at a line boundary was resumed silently, under a summary.json that says
/// `completed` with more calls: the cut calls were paid again and the summary forgot them. The run
/// records how far its journal goes (high_water.json after every line, summary.json at every end);
/// `resume`, `report` and `export` refuse a journal shorter than that, with what was expected, what
/// is there and what to do; `resume --allow-truncated` goes on from the cut, journaled.
#[test]
fn a_journal_shorter_than_the_run_recorded_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = completed_run(tmp.path(), FAST);
    let dir_arg = dir.to_str().unwrap();
    let intact = journal_lines(&dir);
    let n = intact.len();
    let calls = summary(&dir)["llm_calls"].as_u64().unwrap();
    let refused = |what: &str| {
        for command in ["resume", "report", "export"] {
            let o = trajevo(&[command, dir_arg]);
            assert_eq!(o.status.code(), Some(2), "{what}, {command}: {}", stderr(&o));
            let err = stderr(&o);
            assert!(
                err.contains(&format!("{} lines", n - 7))
                    && err.contains(&n.to_string())
                    && err.contains("--allow-truncated"),
                "{what}, {command}: {err}"
            );
        }
    };
    write_journal(&dir, &intact[..n - 7]);
    refused("7 lines cut");
    // The summary gone too: the high-water mark still says how far the journal went.
    std::fs::remove_file(dir.join("summary.json")).unwrap();
    refused("and the summary removed");
    // The mark gone too: the manifest says the run keeps one.
    std::fs::remove_file(dir.join("high_water.json")).unwrap();
    let o = trajevo(&["resume", dir_arg]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("high_water.json") && stderr(&o).contains("--allow-truncated"), "{}", stderr(&o));
    // Accepted when asked: journaled, and the run goes on from the cut to the end.
    let o = trajevo(&["resume", dir_arg, "--allow-truncated"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let events = common::journal(&dir);
    assert_eq!(of_kind(&events, "journal_truncated").len(), 1);
    assert_eq!(summary(&dir)["status"], "completed");
    assert_eq!(summary(&dir)["llm_calls"].as_u64().unwrap(), calls);
    let o = trajevo(&["report", dir_arg]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));

    // A killed run: its mark follows every line.
    let tmp = tempfile::tempdir().unwrap();
    let dir = killed_run(tmp.path(), 6);
    let lines = journal_lines(&dir);
    write_journal(&dir, &lines[..lines.len() - 3]);
    let o = trajevo(&["resume", dir.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains(&format!("{} lines", lines.len() - 3)), "{}", stderr(&o));
}

/// Sets `path`'s modification time `seconds` back.
fn age(path: &Path, seconds: u64) {
    let t = std::time::SystemTime::now() - Duration::from_secs(seconds);
    std::fs::File::open(path).unwrap().set_modified(t).unwrap();
}

/// Issue 23, 10: a run SIGKILLed while its folder is made leaves `.NAME.new` behind (made whole, then
/// renamed, it is never half there under its own name). The next run in that output_dir removes
/// the ones whose creator is gone (their lock is free) and leaves one whose lock a live process holds.
#[test]
fn a_run_removes_half_made_folders_of_killed_runs_and_no_live_one() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("runs");
    let half_made = |name: &str| {
        let dir = out.join(name);
        std::fs::create_dir_all(dir.join("candidates")).unwrap();
        std::fs::write(dir.join("config.toml"), "[run]\n").unwrap();
        std::fs::write(dir.join("lock"), "{\"pid\": 1, \"host\": \"h\", \"since\": \"t\", \"command\": \"run\"}\n")
            .unwrap();
        dir
    };
    let dead = half_made(".quickstart-20260101-000000.new");
    let live = half_made(".quickstart-20260101-000001.new");
    let mut holder = Command::new("flock")
        .args(["--no-fork", live.join("lock").to_str().unwrap(), "sh", "-c", "echo locked; exec sleep 60"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("util-linux `flock` runs this test");
    let mut line = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(holder.stdout.take().unwrap()), &mut line).unwrap();
    assert_eq!(line, "locked\n");
    for dir in [&dead, &live] {
        age(&dir.join("lock"), 7200);
        age(dir, 7200);
    }
    let cfg = quickstart(tmp.path(), FAST);
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(!dead.exists(), "the half-made folder of a dead run is still there");
    assert!(live.join("config.toml").is_file(), "a folder another process holds was touched");
    assert!(stderr(&o).contains(&format!("removed {}", dead.display())), "{}", stderr(&o));
    kill(holder);
}

/// Issue 23, 10: the default evaluation cache lives beside the run folder; a folder copied elsewhere
/// and resumed writes its cache beside the copy, not into the output_dir its config.toml recorded.
#[test]
fn a_copied_run_folder_resumes_with_its_cache_beside_the_copy() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = killed_run(tmp.path(), 4);
    let original = tmp.path().join("runs");
    assert!(original.join("cache").is_dir(), "the run had no cache beside it");
    let elsewhere = tmp.path().join("elsewhere");
    std::fs::create_dir_all(&elsewhere).unwrap();
    let copy = elsewhere.join(dir.file_name().unwrap());
    let o = Command::new("cp").args(["-a", dir.to_str().unwrap(), copy.to_str().unwrap()]).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    // The original place is gone (another machine, a deleted scratch disk).
    std::fs::remove_dir_all(&original).unwrap();
    let o = trajevo(&["resume", copy.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(summary(&copy)["status"], "completed");
    assert!(!original.exists(), "the resumed copy wrote into the original output_dir");
    let entries = std::fs::read_dir(elsewhere.join("cache")).unwrap().count();
    assert!(entries > 0, "no cache beside the copy");
}

/// Issue 23, 15: an output_dir that is a file is said as such (exit 2), not as "File exists".
#[test]
fn an_output_dir_that_is_a_file_is_said_as_such() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("runs");
    std::fs::write(&file, "not a folder\n").unwrap();
    let cfg = quickstart(tmp.path(), FAST);
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", file.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains(&format!("{} is a file", file.display())) && err.contains("--output-dir"), "{err}");
    assert!(!err.contains("File exists"), "{err}");
}
