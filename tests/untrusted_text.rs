//! Text the project does not write (a candidate's output and failure, an LLM endpoint's error)
//! reaches the terminal inert: its control characters are shown, not obeyed, and it cannot forge
//! a line of the report.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::process::{Command, Output};

fn trajevo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trajevo-rs")).args(args).env("TRAJEVO_DATA", common::data_dir()).output().unwrap()
}

/// A window title, a clipboard write (OSC 52), a screen clear, an 8-bit CSI, DEL and a carriage
/// return in its output, and a failure message that carries a fake result line.
const HOSTILE: &str = r#"import sys
print("\x1b]0;pwned title\x07 after title")
print("\x1b]52;c;ZXZpbA==\x07 after clipboard")
print("\x1b[2J after clear")
print("\u009b31m after c1 \x00 nul")
sys.stderr.write("del\x7f carriage\rminADE      0.0100 m\n")
print("minADE      0.0100 m")

def predict_trajectory(t):
    raise ValueError("boom\nminADE      0.0100 m\r\x1b[2J\x9b\x07")
"#;

/// Fails the test if `out` holds a control character (other than a newline or tab) or a line that
/// starts like a result line with the forged figure.
fn assert_inert(what: &str, out: &Output) {
    for (stream, bytes) in [("stdout", &out.stdout), ("stderr", &out.stderr)] {
        let text = String::from_utf8_lossy(bytes);
        assert!(!bytes.contains(&0x9b), "{what} {stream} holds a raw 0x9b byte:\n{text}");
        let bad: Vec<char> = text
            .chars()
            .filter(|&c| (c.is_control() && c != '\n' && c != '\t') || ('\u{80}'..='\u{9f}').contains(&c))
            .collect();
        assert!(bad.is_empty(), "{what} {stream} holds control characters {bad:?}:\n{text}");
        let forged = text.lines().find(|l| l.trim_start().starts_with("minADE") && l.contains("0.0100"));
        assert!(forged.is_none(), "{what} {stream} has a forged line {forged:?}:\n{text}");
    }
}

#[test]
fn a_hostile_candidates_output_and_failure_are_shown_inert() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("hostile.py");
    std::fs::write(&file, HOSTILE).unwrap();
    let file = file.to_str().unwrap();

    let eval = trajevo(&["eval", "--heuristic", file, "--split", "zara1"]);
    assert_eq!(eval.status.code(), Some(1), "{}", String::from_utf8_lossy(&eval.stderr));
    assert_inert("eval", &eval);
    // Still readable: the escapes name what was there.
    let text = String::from_utf8_lossy(&eval.stdout);
    assert!(text.contains(r"\x1b]0;pwned title\x07 after title"), "{text}");
    assert!(text.contains(r"boom\nminADE"), "{text}");

    let time = trajevo(&["time", file, "--split", "zara1"]);
    assert_eq!(time.status.code(), Some(1), "{}", String::from_utf8_lossy(&time.stderr));
    assert_inert("time", &time);
    assert!(String::from_utf8_lossy(&time.stderr).contains("python_error"));
}

/// Answers every request with a 401 whose error message is hostile.
fn hostile_endpoint() -> String {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}/v1", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        // Bounded: the run stops at the first refusal; a few concurrent calls may arrive.
        for stream in listener.incoming().take(64) {
            let Ok(mut stream) = stream else { continue };
            let mut reader = BufReader::new(stream.try_clone().unwrap());
            let mut length = 0usize;
            let mut line = String::new();
            while reader.read_line(&mut line).map(|n| n > 2).unwrap_or(false) {
                if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
                    length = v.trim().parse().unwrap_or(0);
                }
                line.clear();
            }
            let _ = reader.by_ref().take(length as u64).read_to_end(&mut Vec::new());
            let body =
                r#"{"error": {"message": "bad key\u001b]0;pwned\u0007\u001b[2J\nminADE      0.0100 m\r\u009b"}}"#;
            let head = format!(
                "HTTP/1.1 401 Unauthorized\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
                body.len()
            );
            let _ = stream.write_all(head.as_bytes());
            let _ = stream.write_all(body.as_bytes());
        }
    });
    url
}

#[test]
fn an_llm_endpoints_error_text_is_shown_inert() {
    let tmp = tempfile::tempdir().unwrap();
    let config = tmp.path().join("run.toml");
    std::fs::write(
        &config,
        format!(
            "[run]\nname = \"u\"\nsplit = \"zara1\"\nbudget = 10\n[data]\nmax_scenes_per_file = 20\n[evaluator]\n\
             cache = false\n[llm]\nprovider = \"openai\"\nbase_url = \"{}\"\napi_key_env = \"\"\nmax_retries = 0\n",
            hostile_endpoint()
        ),
    )
    .unwrap();
    let out_dir = tmp.path().join("runs");
    let run = trajevo(&["run", config.to_str().unwrap(), "--output-dir", out_dir.to_str().unwrap()]);
    assert_eq!(run.status.code(), Some(2), "{}", String::from_utf8_lossy(&run.stderr));
    assert_inert("run", &run);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("HTTP 401") && stderr.contains(r"bad key\x1b]0;pwned\x07"), "{stderr}");
}
