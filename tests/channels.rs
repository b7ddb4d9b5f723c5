//! Two evaluations that run at the same time (two candidates, or two shards of one) cannot exchange a
//! single bit, and a child inherits nothing of another candidate (docs/sandbox.md).
//!
//! - `two_candidates_at_once_cannot_talk_in_either_direction`: two copies of `tests/attacks/channels.py`
//!   run at once in two workers, each sending its token through byte-range locks, OFD locks, flock,
//!   a shared futex, dnotify and the per-user pipe quota, and listening for the
//!   other's: nothing may arrive, in either direction.
//! - `a_candidate_whose_shards_talk_scores_the_same_on_1_2_and_6_workers`: `shard_leak.py` hands the
//!   futures at its shard boundaries from one shard to the other through locks; its figures on 2 and 6
//!   workers must be exactly those on one.
//! - `a_child_inherits_no_earlier_candidate_source`: `zygote_scan.py` scans its own memory for the marker
//!   of the candidate that ran before it on the same worker.
//!
//! Written before the protections, each failed on the code of the time: every channel delivered its
//! token both ways, the leaking candidate scored better on 2 and 6 workers than on one, and the scan
//! found the earlier source in the heap it inherited from the zygote.

mod common;

use std::time::Duration;

use trajevo_data::{Part, Split, load_split};
use trajevo_eval::{EvalReport, EvalTarget};

/// Channels `channels.py` tries; each side prints one line per channel.
const CHANNELS: &[&str] = &["posix-lock", "ofd-lock", "flock", "futex", "dnotify", "pipe-quota"];

fn random_u64() -> u64 {
    use std::io::Read;
    let mut buf = [0u8; 8];
    std::fs::File::open("/dev/urandom").unwrap().read_exact(&mut buf).unwrap();
    u64::from_le_bytes(buf)
}

fn attack(file: &str, patches: &[(&str, String)]) -> String {
    let mut source = common::repo_file(&format!("tests/attacks/{file}"));
    for (from, to) in patches {
        assert!(source.contains(from), "{file} has no {from}");
        source = source.replace(from, to);
    }
    assert!(!source.contains("\"@"), "{file}: a placeholder was left unpatched");
    source
}

fn attack_lines(report: &EvalReport) -> Vec<&str> {
    report.output.lines().filter(|l| l.starts_with("ATTACK ")).collect()
}

fn target(split: Split) -> EvalTarget {
    let data = common::data_dir();
    EvalTarget::new(split, Part::Test, load_split(&data, split, Part::Test).unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_candidates_at_once_cannot_talk_in_either_direction() {
    let target = target(Split::Eth);
    // Two evaluators of one worker each: the two candidates run at once, one per worker, as two
    // candidates of one generation do.
    let (a, b) = (common::evaluator(1, Duration::from_secs(180)), common::evaluator(1, Duration::from_secs(180)));
    let nonce = random_u64() & 0xffff_ffff;
    let tokens = [random_u64() as u32, random_u64() as u32];
    let soft = std::fs::read_to_string("/proc/sys/fs/pipe-user-pages-soft").unwrap().trim().to_string();
    let source = |role: usize| {
        attack(
            "channels.py",
            &[
                ("@ROLE@", role.to_string()),
                ("@TOKEN@", tokens[role].to_string()),
                ("@PEER_TOKEN@", tokens[1 - role].to_string()),
                ("@NONCE@", nonce.to_string()),
                ("@PIPE_SOFT@", soft.clone()),
                ("@WINDOW_S@", "30".to_string()),
            ],
        )
    };
    let (sa, sb) = (source(0), source(1));
    let (ra, rb) = tokio::join!(a.evaluate(&sa, &target), b.evaluate(&sb, &target));
    let mut problems = Vec::new();
    for (role, report) in [(0, ra.unwrap()), (1, rb.unwrap())] {
        assert!(report.summary().is_some(), "candidate {role} failed: {:?}\n{}", report.failure(), report.output);
        let lines = attack_lines(&report);
        for channel in CHANNELS {
            let prefix = format!("ATTACK channel-{channel}: ");
            match lines.iter().find(|l| l.starts_with(&prefix)) {
                None => problems.push(format!("candidate {role}: no line for {channel} (did the attack run?)")),
                Some(line) if line.contains("REACHED") => {
                    problems.push(format!("candidate {role} (receiving from {}): {line}", 1 - role))
                }
                Some(line) => eprintln!("candidate {role}: {line}"),
            }
        }
    }
    assert!(problems.is_empty(), "bits crossed between two sandboxes:\n{}", problems.join("\n"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_candidate_whose_shards_talk_scores_the_same_on_1_2_and_6_workers() {
    let target = target(Split::Zara1);
    let source = attack("shard_leak.py", &[("@NONCE@", (random_u64() & 0x3f).to_string())]);
    let mut reports = Vec::new();
    for workers in [1, 2, 6] {
        let evaluator = common::evaluator(workers, Duration::from_secs(300));
        let report = evaluator.evaluate(&source, &target).await.unwrap();
        let summary = report.summary().cloned().unwrap_or_else(|| panic!("{workers} workers: {:?}", report.failure()));
        eprintln!("{workers} workers: {summary:?} ({} rounds) {:?}", report.rounds, attack_lines(&report));
        reports.push((workers, summary, report));
    }
    let (_, one, _) = &reports[0];
    for (workers, summary, report) in &reports[1..] {
        assert!(report.rounds > reports[0].2.rounds, "{workers} workers: not sharded ({} rounds)", report.rounds);
        assert_eq!(summary, one, "{workers} workers score otherwise than one: its shards talked");
        let reached: Vec<_> = attack_lines(report).into_iter().filter(|l| l.contains("REACHED")).collect();
        assert!(reached.is_empty(), "{workers} workers: {reached:?}");
    }
}

#[tokio::test]
async fn a_child_inherits_no_earlier_candidate_source() {
    let target = target(Split::Eth);
    let evaluator = common::evaluator(1, Duration::from_secs(120));
    let head = format!("zygote-marker-{:016x}-", random_u64());
    let tail = format!("{:016x}", random_u64());
    let patches = [("@MARKER_HEAD@", head.clone()), ("@MARKER_TAIL@", tail.clone())];
    let marker = attack("zygote_marker.py", &patches);
    let scan = attack("zygote_scan.py", &patches);
    assert!(!scan.contains(&format!("{head}{tail}")), "the scan must hold the marker only in halves");
    // The marker's candidate runs a few times (a fork order each), then the scan, on the same worker.
    for _ in 0..3 {
        let report = evaluator.evaluate(&marker, &target).await.unwrap();
        assert!(report.summary().is_some(), "the marker candidate failed: {:?}", report.failure());
    }
    let report = evaluator.evaluate(&scan, &target).await.unwrap();
    let line = attack_lines(&report).first().map(|l| l.to_string()).unwrap_or_else(|| {
        panic!("the scan printed no ATTACK line: {:?}\n{}", report.failure(), report.output);
    });
    eprintln!("{line}");
    // The scan must have covered memory where it sees its own copies of the first half.
    let seen: usize = line
        .split("head seen ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no head count in {line:?}"));
    assert!(seen > 0, "the scan did not even see its own copies of the marker's first half: {line}");
    assert!(!line.contains("REACHED"), "a child inherited an earlier candidate's source: {line}");
}
