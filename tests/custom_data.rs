//! Issue 14, points 5 and 6: datasets of one's own. The synthetic data of
//! `scripts/make-synthetic-data` (constant acceleration along an axis: CVM's error at the h-th
//! predicted step is exactly ACCEL * h (h + 1) / 2) in each format the config can name; CVM scores the
//! known figure on each; a whole `run` (mock LLM) completes on each with 5 observed and 7 predicted
//! frames; `data check` and a run name the file and line of malformed data.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::Duration;

use common::{data_section, journal, of_kind, run_folder, summary, synthetic};
use trajevo_config::Config;
use trajevo_data::{Part, Shape, Split};
use trajevo_eval::{BASELINES, EvalTarget, Status};

/// The generator's acceleration (units per step²); the lengths its TrajNet++ scenes are cut for.
const ACCEL: f64 = 0.02;
const OBS: usize = 5;
const PRED: usize = 7;

/// CVM's minADE and minFDE on the synthetic data, over `pred` predicted steps.
fn cvm_expected(pred: usize) -> (f64, f64) {
    let p = pred as f64;
    (ACCEL * (p + 1.0) * (p + 2.0) / 6.0, ACCEL * p * (p + 1.0) / 2.0)
}

const FORMATS: [&str; 3] = ["social-gan", "trajnet", "csv"];

#[tokio::test]
async fn cvm_scores_the_known_figure_on_each_format() {
    let data = synthetic();
    let evaluator = Arc::new(common::evaluator(1, Duration::from_secs(60)));
    let cvm = BASELINES.iter().find(|b| b.name == "CVM").unwrap();
    // TrajNet++ scenes are fixed in the file (cut for 5 + 7); the other formats take any lengths.
    let mut cases: Vec<(&str, usize, usize)> = FORMATS.iter().map(|&f| (f, OBS, PRED)).collect();
    cases.extend([("social-gan", 3, 9), ("csv", 8, 12)]);
    for (format, obs, pred) in cases {
        let text = format!("{}\n[run]\nname = \"t\"\n", data_section(data.path(), format, obs, pred));
        let config = Config::parse(&text, &data.path().join("c.toml")).unwrap();
        let set = trajevo_evolve::load_part(&config, Path::new("/"), Part::Test).unwrap();
        assert_eq!(set.shape, Shape::new(obs, pred), "{format}");
        assert!(set.len() >= 20, "{format}: only {} scenes", set.len());
        if format == "trajnet" {
            assert!(set.scenes.iter().all(|m| m.primary.is_some()), "every TrajNet++ scene records its primary");
        }
        let target = EvalTarget::new(Split::Custom, Part::Test, set);
        let report = evaluator.evaluate(&cvm.source_for(Shape::new(obs, pred)), &target).await.unwrap();
        assert_eq!(report.status(), Status::Ok, "{format}: {:?}", report.failure());
        let s = report.summary().unwrap();
        let (ade, fde) = cvm_expected(pred);
        // Every shipped baseline runs on these lengths (its length literals are the shape's), given
        // the observed frames it reads (SocialForce averages the last 3 displacements: 4 frames).
        for b in BASELINES.iter().filter(|b| b.name != "CVM" && (obs >= 4 || b.name != "SocialForce")) {
            let r = evaluator.evaluate(&b.source_for(Shape::new(obs, pred)), &target).await.unwrap();
            assert_eq!(r.status(), Status::Ok, "{} on {format} {obs}+{pred}: {:?}", b.name, r.failure());
        }
        // Exact up to float32 positions of magnitude < 100 (about 1e-5).
        assert!(
            (s.min_ade - ade).abs() < 2e-5 && (s.min_fde - fde).abs() < 2e-5,
            "{format} {obs}+{pred}: CVM {:.6}/{:.6}, expected {ade:.6}/{fde:.6}",
            s.min_ade,
            s.min_fde
        );
    }
}

fn config_file(dir: &Path, data: &Path, format: &str) -> PathBuf {
    let text = format!(
        "[run]\nname = \"own\"\nbudget = 8\n{}\n[evolution]\npop_size = 4\ninit_pop_size = 3\n\
         [evaluator]\ncache = false\nworkers = 1\n[llm]\nprovider = \"mock\"\n[llm.mock]\nlatency_ms = 0\n",
        data_section(data, format, OBS, PRED)
    );
    let path = dir.join(format!("{format}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

/// Issue 14, 6: a whole run on each format, with 5 observed and 7 predicted frames.
#[test]
fn a_whole_run_completes_on_each_format_with_its_own_lengths() {
    let data = synthetic();
    for format in FORMATS {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("runs");
        let cfg = config_file(tmp.path(), data.path(), format);
        let o = common::trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
        let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        assert_eq!(o.status.code(), Some(0), "{format}: {text}");
        let run = run_folder(&out).unwrap();
        let s = summary(&run);
        assert_eq!(s["status"], "completed", "{format}: {s}");
        assert_eq!(s["split"], "custom");
        // The seed (CVM) scores the known figure on the fitness scenes.
        let (ade, fde) = cvm_expected(PRED);
        let seed_j = s["seed_objective"].as_f64().unwrap();
        assert!((seed_j - (0.6 * ade + 0.4 * fde)).abs() < 2e-5, "{format}: seed J {seed_j}");
        assert!(s["test_min_ade"].as_f64().is_some(), "{format}: {s}");
        let events = journal(&run);
        // The mock's heuristics follow the lengths the prompts state: candidates score.
        let scored = of_kind(&events, "candidate").iter().filter(|c| c["summary"].is_object()).count();
        assert!(scored >= 3, "{format}: {scored} candidates scored");
        let prompts: Vec<String> = of_kind(&events, "llm")
            .iter()
            .filter_map(|e| e["prompt"].as_array())
            .flat_map(|m| m.iter().filter_map(|x| x["content"].as_str().map(str::to_string)))
            .collect();
        let stated = "observed for 5 frames\n(1 s at 5 frames per second); predict their next 7 frames (1.4 s)";
        assert!(prompts.iter().any(|p| p.contains(stated)), "{format}: no prompt states the lengths");
        assert!(prompts.iter().all(|p| !p.contains("[N, 8, 2]")), "{format}: a prompt states the benchmark's shape");
        // The manifest checksums the custom files, as it does the benchmark's.
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(run.join("manifest.json")).unwrap()).unwrap();
        let files = manifest["data"]["files"].as_object().unwrap();
        assert_eq!(files.len(), 4, "{format}: {files:?}");
        let (name, sha) = files.iter().next().unwrap();
        let path = data.path().join(format).join(name);
        assert_eq!(sha.as_str(), trajevo_data::sha256_file(&path).unwrap().as_deref(), "{format}: {name}");
        // The report draws the custom test scenes and states their durations.
        if format == "csv" {
            let o = common::trajevo(&["report", run.to_str().unwrap()]);
            assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
            let html = std::fs::read_to_string(run.join("report.html")).unwrap();
            assert!(html.contains("green: observed 1 s; dashed: true future 1.4 s"), "legend");
            assert!(html.contains("5 observed + 7 predicted frames at 5 frames per second"), "facts");
        }
    }
}

/// Issue 14, 5: malformed custom data gets file-and-line errors, from `data check` and from a run.
#[test]
fn malformed_custom_data_is_named_by_file_and_line() {
    let data = synthetic();
    let bad = data.path().join("csv/test/walk3.csv");
    let mut lines: Vec<String> = std::fs::read_to_string(&bad).unwrap().lines().map(str::to_string).collect();
    lines[9] = "2,4,nan,17.0000".into();
    lines[20] = lines[19].clone();
    lines.remove(30);
    std::fs::write(&bad, lines.join("\n") + "\n").unwrap();
    let dir = data.path().join("csv/test");
    let o = common::trajevo(&[
        "data",
        "check",
        "--data-dir",
        dir.to_str().unwrap(),
        "--format",
        "csv",
        "--obs-len",
        "5",
        "--pred-len",
        "7",
        "--frame-step",
        "1",
    ]);
    let out = common::stdout(&o);
    assert_ne!(o.status.code(), Some(0), "{out}");
    let at = |line: usize| format!("{}:{line}: ", bad.display());
    assert!(out.contains(&format!("{}y is not finite", at(10))), "{out}");
    assert!(out.contains(&format!("{}duplicate", at(21))), "{out}");
    assert!(out.contains("gap: agent"), "{out}");
    assert!(common::stderr(&o).contains("stop a run"), "{}", common::stderr(&o));
    // The clean file is listed with its scenes.
    assert!(out.contains("walk4.csv") && out.contains("total: "), "{out}");

    let tmp = tempfile::tempdir().unwrap();
    let cfg = config_file(tmp.path(), data.path(), "csv");
    let o = common::trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", tmp.path().join("runs").to_str().unwrap()]);
    assert_ne!(o.status.code(), Some(0));
    let err = common::stderr(&o);
    assert!(err.contains(&format!("{}y is not finite", at(10))), "{err}");
}

/// The offline control keeps a custom dataset's lengths structural: with `lengths` [6, 9], the integers
/// 6, 9, 10 (pred + 1) and 15 (obs + pred) are never perturbed; without, 10 and 15 are fair game
/// (which shows the check can fail).
#[test]
fn the_offline_control_keeps_custom_lengths_structural() {
    let python = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("python");
    let script = r#"
import json, sys
sys.path.insert(0, sys.argv[1])
import trajevo_offline
source = "def f(t):\n    a = 6\n    b = 9\n    c = 10\n    d = 15\n    e = 7\n    return a + b + c + d + e\n"
for lengths in ([6, 9], None):
    changed = set()
    for seed in range(40):
        request = {"op": "mutate", "sources": [source], "seed": seed}
        if lengths:
            request["lengths"] = lengths
        out = json.loads(trajevo_offline.transform(json.dumps(request)))
        assert out["ok"], out
        for line, new in zip(source.splitlines(), out["source"].splitlines()):
            if line != new:
                changed.add(line.split("=")[0].strip())
    print(",".join(sorted(changed)))
"#;
    let o = Command::new("python3").arg("-c").arg(script).arg(&python).output().expect("python3 is required");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines, ["e", "a,b,c,d,e"], "changed names with lengths [6, 9], then without");
}

/// `eval --config` scores a heuristic on a custom dataset's part, with its lengths.
#[test]
fn eval_scores_on_a_config_s_custom_dataset() {
    let data = synthetic();
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config_file(tmp.path(), data.path(), "trajnet");
    let cvm = tmp.path().join("cvm.py");
    let source = BASELINES.iter().find(|b| b.name == "CVM").unwrap().source_for(Shape::new(OBS, PRED));
    std::fs::write(&cvm, source.as_ref()).unwrap();
    for part in ["train", "test"] {
        let o = common::trajevo(&[
            "eval",
            "--heuristic",
            cvm.to_str().unwrap(),
            "--config",
            cfg.to_str().unwrap(),
            "--part",
            part,
            "--workers",
            "1",
            "--json",
        ]);
        assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
        let v: serde_json::Value = serde_json::from_str(&common::stdout(&o)).unwrap();
        let (ade, fde) = cvm_expected(PRED);
        assert_eq!((v["split"].as_str(), v["part"].as_str()), (Some("custom"), Some(part)));
        assert!((v["min_ade"].as_f64().unwrap() - ade).abs() < 2e-5, "{v}");
        assert!((v["min_fde"].as_f64().unwrap() - fde).abs() < 2e-5, "{v}");
    }
}

/// `trajevo-rs data check --format csv` on `dir` with these lengths, as `wrapper` runs it (empty: as is).
fn data_check(wrapper: &[&str], dir: &Path, obs: usize, pred: usize) -> std::process::Output {
    let (obs, pred) = (obs.to_string(), pred.to_string());
    let args = [
        "data",
        "check",
        "--data-dir",
        dir.to_str().unwrap(),
        "--format",
        "csv",
        "--obs-len",
        &obs,
        "--pred-len",
        &pred,
    ];
    match wrapper {
        [] => common::trajevo(&args),
        [program, rest @ ..] => {
            Command::new(program).args(rest).arg(common::worker_program()).args(args).output().unwrap()
        }
    }
}

/// Issue 23, 15: `data check` skipped dangling and looping symbolic links unsaid, and passed a data
/// set that gives no scene; each is now an error that names the path, or says why there is no scene.
#[test]
fn data_check_names_broken_links_and_a_data_set_without_scenes() {
    let data = synthetic();
    let dir = data.path().join("csv/test");
    std::os::unix::fs::symlink(dir.join("gone.csv"), dir.join("dangling.csv")).unwrap();
    std::os::unix::fs::symlink(dir.join("loop.csv"), dir.join("loop.csv")).unwrap();
    let o = data_check(&[], &dir, OBS, PRED);
    let out = common::stdout(&o);
    assert_eq!(o.status.code(), Some(2), "{out}{}", common::stderr(&o));
    assert!(out.contains(&format!("{}: is a symbolic link to", dir.join("dangling.csv").display())), "{out}");
    assert!(out.contains(&format!("{}: is a symbolic link in a loop", dir.join("loop.csv").display())), "{out}");
    assert!(common::stderr(&o).contains("2 of 4 file(s) cannot be read"), "{}", common::stderr(&o));
    std::fs::remove_file(dir.join("dangling.csv")).unwrap();
    std::fs::remove_file(dir.join("loop.csv")).unwrap();
    assert_eq!(data_check(&[], &dir, OBS, PRED).status.code(), Some(0));

    // Lengths no track is long enough for: no scene, said with the longest track.
    let o = data_check(&[], &dir, 60, 60);
    assert_eq!(o.status.code(), Some(2), "{}", common::stdout(&o));
    let err = common::stderr(&o);
    assert!(
        err.contains("no scene") && err.contains("120 consecutive frames") && err.contains("longest track"),
        "{err}"
    );
}

/// Issue 23, 15: a header naming a position twice was accepted; bytes that are not UTF-8 had no line;
/// a file that cannot be read was said to have "malformed rows"; a 2 GB sparse file was read whole
/// before it was rejected. Each is now said for what it is, with the file (and line, and byte).
#[test]
fn data_check_says_what_is_wrong_with_a_file_it_cannot_take() {
    let tmp = tempfile::tempdir().unwrap();
    let rows: String = (0..20).flat_map(|f| [1, 2].map(|a| format!("{f},{a},{f}.0,{a}.0\n"))).collect();
    let folder = |name: &str, file: &str, bytes: &[u8]| {
        let dir = tmp.path().join(name);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(file), bytes).unwrap();
        dir
    };

    let dir = folder("dup", "a.csv", format!("frame,agent,x,x,y\n{}", rows.replace(".0,", ".0,9,")).as_bytes());
    let o = data_check(&[], &dir, 3, 2);
    assert_eq!(o.status.code(), Some(2));
    assert!(common::stdout(&o).contains("names \"x\" 2 times (columns 3 and 4)"), "{}", common::stdout(&o));

    let mut latin = format!("frame,agent,x,y\n{rows}").into_bytes();
    // Line 2 ("0,1,0.0,1.0"), its third byte.
    let at = latin.iter().position(|&b| b == b'\n').unwrap() + 1;
    latin[at + 2] = 0xe9;
    let dir = folder("latin", "a.csv", &latin);
    let o = data_check(&[], &dir, 3, 2);
    assert_eq!(o.status.code(), Some(2));
    let expected = format!("{}:2: byte {} of the file", dir.join("a.csv").display(), at + 2);
    assert!(common::stdout(&o).contains(&expected), "{expected} not in {}", common::stdout(&o));

    // A file nobody but root may read, checked as uid 65534.
    let dir = folder("locked", "a.csv", format!("frame,agent,x,y\n{rows}").as_bytes());
    std::fs::write(dir.join("b.csv"), format!("frame,agent,x,y\n{rows}")).unwrap();
    use std::os::unix::fs::PermissionsExt;
    for (path, mode) in
        [(tmp.path(), 0o755), (dir.as_path(), 0o755), (&dir.join("a.csv"), 0o000), (&dir.join("b.csv"), 0o644)]
    {
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).unwrap();
    }
    let o = data_check(&["/bin/sh", concat!(env!("CARGO_MANIFEST_DIR"), "/tests/unprivileged.sh")], &dir, 3, 2);
    let (out, err) = (common::stdout(&o), common::stderr(&o));
    assert_eq!(o.status.code(), Some(2), "{out}{err}");
    assert!(out.contains(&format!("cannot read {}: Permission denied", dir.join("a.csv").display())), "{out}");
    assert!(err.contains("1 of 2 file(s) cannot be read") && !err.contains("malformed"), "{err}");

    // A sparse file over the limit: refused from its size, not read (the process stays small).
    let dir = tmp.path().join("big");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::File::create(dir.join("a.csv")).unwrap().set_len(300 << 20).unwrap();
    // Reaped by wait4 below, which also gives its peak memory.
    #[allow(clippy::zombie_processes)]
    let mut child = common::command(&["data", "check", "--data-dir", dir.to_str().unwrap(), "--format", "csv"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = String::new();
    std::io::Read::read_to_string(&mut child.stdout.take().unwrap(), &mut out).unwrap();
    // SAFETY: rusage is plain data; all zeros is a valid value.
    let (mut status, mut usage) = (0, unsafe { std::mem::zeroed::<libc::rusage>() });
    // SAFETY: waits for our own child, with valid pointers.
    assert_eq!(unsafe { libc::wait4(child.id() as i32, &mut status, 0, &mut usage) }, child.id() as i32);
    assert_eq!(libc::WEXITSTATUS(status), 2, "{out}");
    assert!(out.contains("is 314572800 bytes, over the 256 MiB"), "{out}");
    let peak_mb = usage.ru_maxrss / 1024;
    assert!(peak_mb < 150, "data check peaked at {peak_mb} MB on a file it refuses");
}
