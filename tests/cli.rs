//! The `trajevo-rs` binary: `eval` JSON and exit codes, `data fetch` against a local HTTP server
//! (with a corrupted file), `data check`.

mod common;

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};

use common::{stderr, stdout, trajevo};

#[test]
fn eval_json_has_the_documented_keys_and_exit_code_zero() {
    let out =
        trajevo(&["eval", "--heuristic", "python/baselines/cvm.py", "--split", "zara1", "--part", "test", "--json"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = stdout(&out);
    assert_eq!(text.lines().count(), 1, "exactly one JSON object: {text}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for key in [
        "heuristic",
        "split",
        "part",
        "metric",
        "seed",
        "scenes",
        "agents",
        "min_ade",
        "min_fde",
        "objective",
        "best_index_counts",
        "status",
        "failure",
        "seconds",
        "ms_per_scene",
        "cpu_seconds",
        "import_cpu_seconds",
        "wall_seconds",
    ] {
        assert!(v.get(key).is_some(), "missing key {key}: {v}");
    }
    assert_eq!(v["status"], "ok");
    assert_eq!(v["failure"], serde_json::Value::Null);
    assert_eq!(v["scenes"], 602);
    assert_eq!(v["metric"], "joint");
    assert_eq!(v["best_index_counts"].as_array().unwrap().len(), 20);
    assert!((v["min_ade"].as_f64().unwrap() - 0.4240).abs() < 0.005);
}

/// Issue 16, 9: a byte-order mark (as some editors save UTF-8) is not part of the program.
#[test]
fn a_byte_order_mark_before_a_heuristic_is_not_a_syntax_error() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bom.py");
    std::fs::write(&file, format!("\u{feff}{}", common::repo_file("python/baselines/cvm.py"))).unwrap();
    let out = trajevo(&["eval", "--heuristic", file.to_str().unwrap(), "--split", "zara1", "--json"]);
    assert_eq!(out.status.code(), Some(0), "{}{}", stdout(&out), stderr(&out));
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(v["status"], "ok", "{v}");
}

#[test]
fn eval_metric_modes_and_seed_are_reported() {
    let out = trajevo(&[
        "eval",
        "--heuristic",
        "python/baselines/cvm_s.py",
        "--split",
        "eth",
        "--metric",
        "per-agent",
        "--seed",
        "7",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!((v["metric"].as_str(), v["seed"].as_u64()), (Some("per-agent"), Some(7)));
    let joint =
        trajevo(&["eval", "--heuristic", "python/baselines/cvm_s.py", "--split", "eth", "--seed", "7", "--json"]);
    let j: serde_json::Value = serde_json::from_str(&stdout(&joint)).unwrap();
    // Per-agent best-of-20 can only be better than (or equal to) the scene-joint one.
    assert!(v["min_ade"].as_f64().unwrap() < j["min_ade"].as_f64().unwrap());
}

#[test]
fn failed_candidate_exits_one_with_the_failure_in_json() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bad.py");
    std::fs::write(&file, "def predict_trajectory(t):\n    return None\n").unwrap();
    let out = trajevo(&["eval", "--heuristic", file.to_str().unwrap(), "--split", "eth", "--json"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(v["status"], "failed");
    assert_eq!(v["failure"]["kind"], "bad_output");
    assert!(v["failure"]["message"].as_str().unwrap().contains("got None"));
    // The human form says it too.
    let human = trajevo(&["eval", "--heuristic", file.to_str().unwrap(), "--split", "eth"]);
    assert_eq!(human.status.code(), Some(1));
    assert!(stdout(&human).contains("FAILED      bad_output"), "{}", stdout(&human));
}

#[test]
fn usage_and_data_errors_exit_two_with_a_hint() {
    let out = trajevo(&["eval", "--heuristic", "python/baselines/cvm.py", "--split", "zara3"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("zara3"), "{}", stderr(&out));
    let out = trajevo(&["eval", "--heuristic", "nope.py", "--split", "eth"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("nope.py"), "{}", stderr(&out));
    let empty = tempfile::tempdir().unwrap();
    let out = trajevo(&[
        "eval",
        "--heuristic",
        "python/baselines/cvm.py",
        "--split",
        "eth",
        "--data-dir",
        empty.path().to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("trajevo-rs data fetch"), "{}", stderr(&out));
    let out = trajevo(&["eval", "--heuristic", "python/baselines/cvm.py", "--split", "sdd", "--part", "train"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("only a test part"), "{}", stderr(&out));
}

#[test]
fn malformed_data_names_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let part = dir.path().join("eth_ucy/eth/test");
    std::fs::create_dir_all(&part).unwrap();
    std::fs::write(part.join("broken.txt"), "10\t1.0\t1.0\t2.0\n20\t1.0\tnan\t2.0\n").unwrap();
    let out = trajevo(&[
        "eval",
        "--heuristic",
        "python/baselines/cvm.py",
        "--split",
        "eth",
        "--data-dir",
        dir.path().to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("broken.txt:2: column 3 (x) is not finite"), "{}", stderr(&out));
}

/// Serves `files` (URL path → bytes) over HTTP/1.1 on 127.0.0.1, one thread per connection.
fn serve(files: Arc<Mutex<HashMap<String, Vec<u8>>>>) -> String {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let files = files.clone();
            std::thread::spawn(move || {
                let mut reader = BufReader::new(stream.try_clone().unwrap());
                let mut request = String::new();
                if reader.read_line(&mut request).is_err() {
                    return;
                }
                let mut line = String::new();
                while reader.read_line(&mut line).map(|n| n > 2).unwrap_or(false) {
                    line.clear();
                }
                let path = request.split_whitespace().nth(1).unwrap_or("/").to_string();
                let body = files.lock().unwrap().get(&path).cloned();
                let (status, body) = match body {
                    Some(b) => ("200 OK", b),
                    None => ("404 Not Found", b"not found".to_vec()),
                };
                let head = format!("HTTP/1.1 {status}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n", body.len());
                let _ = stream.write_all(head.as_bytes());
                let _ = stream.write_all(&body);
            });
        }
    });
    url
}

/// The shared benchmark, keyed by the upstream layout (`/<scene>/<part>/<file>`, `/sdd/test/<file>`).
fn upstream_files(root: &Path) -> HashMap<String, Vec<u8>> {
    let manifest = trajevo_data::Manifest::builtin();
    manifest
        .entries
        .iter()
        .map(|e| {
            let url_path = format!("/{}", e.path.strip_prefix("eth_ucy/").unwrap_or(&e.path));
            (url_path, std::fs::read(root.join(&e.path)).unwrap())
        })
        .collect()
}

#[test]
fn fetch_verifies_checksums_and_check_reports_scene_counts() {
    let files = Arc::new(Mutex::new(upstream_files(&common::data_dir())));
    let corrupted = "/zara1/test/crowds_zara01.txt";
    let good = files.lock().unwrap().insert(corrupted.to_string(), b"0\t1\t2\t3\n".to_vec()).expect("file exists");
    let base = serve(files.clone());
    let dest = tempfile::tempdir().unwrap();
    let dest_str = dest.path().to_str().unwrap();

    let out = trajevo(&["data", "fetch", "--data-dir", dest_str, "--base-url", &base]);
    assert_eq!(out.status.code(), Some(2), "{}{}", stdout(&out), stderr(&out));
    assert!(stdout(&out).contains("102 downloaded, 0 already present, 1 failed"), "{}", stdout(&out));
    assert!(
        stderr(&out).contains("checksum mismatch") && stderr(&out).contains("crowds_zara01.txt"),
        "{}",
        stderr(&out)
    );
    assert!(
        !dest.path().join("eth_ucy/zara1/test/crowds_zara01.txt").exists(),
        "a file with a wrong checksum must not be kept"
    );

    let out = trajevo(&["data", "check", "--data-dir", dest_str]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stdout(&out).contains("missing   eth_ucy/zara1/test/crowds_zara01.txt"), "{}", stdout(&out));

    files.lock().unwrap().insert(corrupted.to_string(), good);
    let out = trajevo(&["data", "fetch", "--data-dir", dest_str, "--base-url", &base]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(stdout(&out).contains("1 downloaded, 102 already present, 0 failed"), "{}", stdout(&out));

    let out = trajevo(&["data", "check", "--data-dir", dest_str, "--json"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(v["problems"].as_array().unwrap().len(), 0);
    let scenes = v["scenes"].as_array().unwrap();
    assert_eq!(scenes.len(), 16);
    let zara1_test = scenes.iter().find(|s| s["split"] == "zara1" && s["part"] == "test").unwrap();
    assert_eq!(zara1_test["scenes"], 602);

    // A tampered file is reported with both checksums.
    std::fs::write(dest.path().join("sdd/test/coupa_3.txt"), "0\t0\t0\t0\n").unwrap();
    let out = trajevo(&["data", "check", "--data-dir", dest_str]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stdout(&out).contains("checksum  sdd/test/coupa_3.txt"), "{}", stdout(&out));
}

#[test]
fn fetch_reports_http_errors_per_file() {
    let mut files = upstream_files(&common::data_dir());
    files.remove("/sdd/test/coupa_3.txt");
    let base = serve(Arc::new(Mutex::new(files)));
    let dest = tempfile::tempdir().unwrap();
    let out = trajevo(&["data", "fetch", "--data-dir", dest.path().to_str().unwrap(), "--base-url", &base]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("coupa_3.txt") && stderr(&out).contains("404"), "{}", stderr(&out));
}

#[test]
fn doctor_reports_the_sandbox_python_and_data() {
    let out = trajevo(&["doctor", "--json"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert!(v["python"].as_str().unwrap().starts_with("3."), "{v}");
    assert!(v["numpy"].as_str().is_some());
    let protections = v["protections"].as_array().unwrap();
    assert_eq!(protections.len(), 11);
    // This machine has them all (Debian's kernel: unprivileged user namespaces on); the hostile
    // suite depends on it.
    assert!(protections.iter().all(|p| p["active"] == true), "{protections:?}");
    assert!(v["data"].as_str().unwrap().starts_with("all 103 files"), "{v}");
    // Measured from inside a candidate: not root, no capability at all, the allow-list installed,
    // alone in its PID namespace, and neither /proc, /etc/shadow nor the data within reach.
    let c = &v["candidate"];
    assert_ne!(c["uid"], 0, "{c}");
    assert_ne!(c["euid"], 0, "{c}");
    for set in ["effective", "permitted", "inheritable", "bounding"] {
        assert_eq!(c[set], 0, "{set}: {c}");
    }
    assert_eq!(c["no_new_privs"], true, "{c}");
    assert_eq!(c["seccomp_mode"], 2, "{c}");
    assert_eq!(c["pid"], 1, "{c}");
    assert_eq!(c["readable"].as_array().unwrap().len(), 0, "{c}");
    let human = stdout(&trajevo(&["doctor"]));
    assert!(human.contains("[on ] seccomp allow-list") && human.contains("RLIMIT_AS"), "{human}");
    assert!(human.contains("the benchmark data   out of reach"), "{human}");
}

#[test]
fn doctor_reads_the_data_folder_like_every_other_command() {
    let empty = tempfile::tempdir().unwrap();
    let empty_dir = empty.path().to_str().unwrap();
    let doctor = |env: &str, args: &[&str]| {
        let out = Command::new(common::worker_program()).arg("doctor").args(args).env("TRAJEVO_DATA", env).output();
        let out = out.unwrap();
        assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
        out
    };
    // $TRAJEVO_DATA, as eval, baselines, time and data check read it.
    let v: serde_json::Value = serde_json::from_str(&stdout(&doctor(empty_dir, &["--json"]))).unwrap();
    assert_eq!(v["data_dir"], empty_dir);
    assert!(v["data"].as_str().unwrap().starts_with("103 of 103 files missing"), "{v}");
    let shared = common::data_dir();
    let v: serde_json::Value = serde_json::from_str(&stdout(&doctor(shared.to_str().unwrap(), &["--json"]))).unwrap();
    assert!(v["data"].as_str().unwrap().starts_with("all 103 files"), "{v}");
    // --data-dir wins over it.
    let out = doctor(shared.to_str().unwrap(), &["--data-dir", empty_dir]);
    assert!(stdout(&out).contains(&format!("data        {empty_dir} (103 of 103")), "{}", stdout(&out));
}

/// The README's two commands run `scripts/bootstrap` with no extras asked (CI asks for ray): it must
/// not trip over the unset variable (`set -u`).
#[test]
fn bootstrap_runs_without_extras_asked() {
    let o = std::process::Command::new("bash")
        .arg(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/bootstrap"))
        .env_remove("TRAJEVO_EXTRAS")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}
