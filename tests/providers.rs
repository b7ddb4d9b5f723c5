//! The `command` provider (any local program answers) and the `offline` LLM-free control.

mod common;

use std::path::{Path, PathBuf};

use common::{journal, run_folder, summary, trajevo};
use serde_json::Value;

fn write_config(dir: &Path, text: &str) -> PathBuf {
    let path = dir.join("run.toml");
    std::fs::write(&path, text).unwrap();
    path
}

const BASE: &str = "[run]\nname = \"p\"\nsplit = \"zara1\"\nbudget = 30\n[data]\nmax_scenes_per_file = 40\n[evaluator]\ncache = false\n";

#[test]
fn command_provider_answers_through_the_repository_script() {
    let tmp = tempfile::tempdir().unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/llm-command-mock.py");
    let text = format!(
        "{BASE}[llm]\nprovider = \"command\"\nmodel = \"scripted\"\nmax_concurrency = 4\n[llm.command]\nargv = [\"python3\", {script:?}]\n\
         env = {{ TRAJEVO_BIN = {:?}, MOCK_FAIL_RATE = \"0.2\" }}\n",
        common::worker_program()
    );
    let cfg = write_config(tmp.path(), &text);
    let dry = trajevo(&["run", cfg.to_str().unwrap(), "--dry-run"]);
    assert!(
        String::from_utf8_lossy(&dry.stdout).contains("provider: the command"),
        "{}",
        String::from_utf8_lossy(&dry.stdout)
    );
    let out = tmp.path().join("runs");
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let run = run_folder(&out).unwrap();
    let events = journal(&run);
    let llm: Vec<&Value> = events.iter().filter(|e| e["event"] == "llm").collect();
    assert_eq!(llm.len(), 60);
    assert!(llm.iter().all(|e| e["model"] == "scripted"));
    // The journal holds the command's answers.
    let code_answers =
        llm.iter().filter(|e| e["answer"].as_str().is_some_and(|a| a.contains("def predict_trajectory"))).count();
    assert!(code_answers >= 30, "{code_answers}");
    let s = summary(&run);
    assert_eq!(s["status"], "completed");
    assert!(s["faults_by_kind"]["command_failed"].as_u64().unwrap_or(0) > 0, "{s}");
}

#[test]
fn a_failing_command_is_a_failed_call_with_its_stderr_journaled() {
    let tmp = tempfile::tempdir().unwrap();
    let text = format!(
        "{BASE}[llm]\nprovider = \"command\"\nmax_retries = 0\nmax_concurrency = 4\n[llm.command]\n\
         argv = [\"sh\", \"-c\", \"cat > /dev/null; echo model exploded >&2; exit 7\"]\n"
    );
    let cfg = write_config(tmp.path(), &text);
    let out = tmp.path().join("runs");
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    // Every call fails: the run stops after a few in a row, with its own status and exit code.
    assert_eq!(o.status.code(), Some(4), "{}", String::from_utf8_lossy(&o.stderr));
    let run = run_folder(&out).unwrap();
    let events = journal(&run);
    let failed: Vec<&Value> = events.iter().filter(|e| e["event"] == "llm" && e["error"].is_string()).collect();
    assert!(!failed.is_empty());
    let error = failed[0]["error"].as_str().unwrap();
    assert!(error.contains("model exploded") && error.contains("exit status: 7"), "{error}");
    assert_eq!(failed[0]["attempts"], 1);
    let s = summary(&run);
    assert_eq!(s["status"], "llm_unavailable", "{s}");
    assert!(s["stop_reason"].as_str().unwrap().contains("in a row"), "{s}");
    assert!(s["failures_by_kind"]["llm_failed"].as_u64().unwrap() > 0);
    // A program that does not exist stops the run at once, with what to fix.
    let cfg = write_config(
        tmp.path(),
        &format!("{BASE}[llm]\nprovider = \"command\"\n[llm.command]\nargv = [\"no-such-program-xyz\"]\n"),
    );
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", tmp.path().join("runs2").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no-such-program-xyz"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn offline_control_improves_on_the_cvm_seed_without_an_llm() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_config(tmp.path(), &format!("{BASE}[llm]\nprovider = \"offline\"\n"));
    let out = tmp.path().join("runs");
    let o = trajevo(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let run = run_folder(&out).unwrap();
    let s = summary(&run);
    assert_eq!(s["status"], "completed");
    assert!(s["best_objective"].as_f64().unwrap() < s["seed_objective"].as_f64().unwrap(), "{s}");
    let events = journal(&run);
    // Reflections are empty, and the journal says so.
    let reflections: Vec<&Value> =
        events.iter().filter(|e| e["event"] == "llm" && e["operator"] == "reflection").collect();
    assert!(!reflections.is_empty() && reflections.iter().all(|e| e["answer"] == ""));
    // Children are real edits of their parents: constants changed, code otherwise the same.
    let mutant = events
        .iter()
        .find(|e| e["event"] == "candidate" && e["origin"] == "mutation" && e["failure"].is_null())
        .unwrap();
    let parent = mutant["parents"][0].as_str().unwrap();
    let (a, b) = (
        std::fs::read_to_string(run.join(format!("candidates/{parent}.py"))).unwrap(),
        std::fs::read_to_string(run.join(format!("candidates/{}.py", mutant["id"].as_str().unwrap()))).unwrap(),
    );
    assert_eq!(a.lines().count(), b.lines().count());
    assert!(a != b || mutant["cached"] == true);
}
