//! The cost of a journal line with its high-water mark, as a ratio taken in the same command:
//!
//! - appended / bare: `RunDir::append` (the line written and synced, then `high_water.json` written,
//!   synced and renamed) against the same bytes written and synced to a plain file, one line at a
//!   time (what a journal line cost before the mark).
//!
//! `cargo bench --bench journal [-- LINES]` (default 200 lines of 4 KiB, about a run's journal; in a
//! temporary folder, on the disk `$TMPDIR` is on). Prints a markdown table.

use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

use trajevo_data::{Part, SceneSet, Split};
use trajevo_eval::EvalTarget;
use trajevo_evolve::{Event, RunDir, RunManifest};

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

fn main() {
    let lines: usize = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(200);
    let tmp = tempfile::tempdir().unwrap();
    let config = trajevo_config::Config::parse("[run]\nsplit = \"zara1\"\n", Path::new("c.toml")).unwrap();
    let target = |part| EvalTarget::new(Split::Zara1, part, SceneSet::default());
    let manifest =
        RunManifest::new(&config, tmp.path(), &target(Part::Train), &target(Part::Test), None, "x = 1\n").unwrap();
    let run = RunDir::create(&tmp.path().join("runs"), "bench", "", &manifest, "bench").unwrap();
    // A line of about 4 KiB, as an LLM call's line is.
    let event = Event::ConfigChanged { time: "t".into(), changes: vec!["x".repeat(4096)], manifest_sha256: "h".into() };
    let bytes = serde_json::to_vec(&event).unwrap();
    let mut plain = std::fs::File::create(tmp.path().join("plain.jsonl")).unwrap();
    let (mut appended, mut bare) = (Vec::new(), Vec::new());
    // Interleaved, so that both meet the same load.
    for _ in 0..lines {
        let t = Instant::now();
        run.append(&event).unwrap();
        appended.push(t.elapsed());
        let t = Instant::now();
        plain.write_all(&bytes).and_then(|_| plain.write_all(b"\n")).and_then(|_| plain.sync_data()).unwrap();
        bare.push(t.elapsed());
    }
    let (a, b) = (median(appended), median(bare));
    println!("| per journal line ({lines} lines of 4 KiB, median) | time |");
    println!("|---|---|");
    println!("| bare: written + fsync | {:.3} ms |", b.as_secs_f64() * 1e3);
    println!(
        "| appended: written + fsync, then the mark written + fsync + renamed | {:.3} ms |",
        a.as_secs_f64() * 1e3
    );
    println!("| appended / bare | {:.2} |", a.as_secs_f64() / b.as_secs_f64());
}
