use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;
use trajevo_data::{FetchEvent, FileStatus, Manifest, Split};

use crate::ExitCode;
use crate::cli::DataCommand;
use crate::exit::usage;

/// The pinned public copy of the benchmark (the files the published TrajEvo code used).
pub(crate) const DEFAULT_BASE_URL: &str = "https://raw.githubusercontent.com/ai4co/trajevo/d30234ea8c4942c474467f62f416adc040851e29/trajectory_prediction/datasets";

pub(crate) async fn run(cmd: DataCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        DataCommand::Fetch { data, base_url } => fetch(&super::data_dir(&data), &base_url).await,
        DataCommand::Check { data, json } => check(&super::data_dir(&data), json),
    }
}

async fn fetch(root: &std::path::Path, base_url: &str) -> anyhow::Result<ExitCode> {
    let manifest = Manifest::builtin();
    let progress = ProgressBar::new(manifest.entries.len() as u64).with_style(
        ProgressStyle::with_template("{spinner} fetching [{bar:30}] {pos}/{len} {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let report = trajevo_data::fetch(base_url, &manifest, root, |event| {
        match &event {
            FetchEvent::Present { path } | FetchEvent::Downloaded { path, .. } => progress.set_message(path.clone()),
            FetchEvent::Failed { path, message } => {
                progress.println(format!("failed: {path}: {}", crate::render::one_line(message)))
            }
        }
        progress.inc(1);
    })
    .await?;
    progress.finish_and_clear();
    println!(
        "{}: {} downloaded, {} already present, {} failed",
        root.display(),
        report.downloaded,
        report.present,
        report.failed.len()
    );
    if let Some(first) = report.failed.first() {
        let first = crate::render::one_line(first);
        return Err(usage(format!("{} file(s) could not be fetched; first: {first}", report.failed.len())));
    }
    Ok(ExitCode::SUCCESS)
}

fn check(root: &std::path::Path, as_json: bool) -> anyhow::Result<ExitCode> {
    let statuses = Manifest::builtin().verify(root)?;
    let bad: Vec<_> = statuses.iter().filter(|(_, s)| *s != FileStatus::Ok).collect();
    let mut counts = Vec::new();
    if bad.is_empty() {
        for split in Split::ALL {
            for &part in split.parts() {
                let set = trajevo_data::load_split(root, split, part)?;
                counts.push((split, part, set.len(), set.total_agents()));
            }
        }
    }
    if as_json {
        let problems: Vec<_> = bad
            .iter()
            .map(|(e, s)| match s {
                FileStatus::Missing => json!({"path": e.path, "problem": "missing"}),
                FileStatus::Mismatch { actual } => {
                    json!({"path": e.path, "problem": "checksum", "expected": e.sha256, "actual": actual})
                }
                FileStatus::Ok => unreachable!(),
            })
            .collect();
        let scenes: Vec<_> = counts
            .iter()
            .map(|(s, p, n, a)| json!({"split": s.name(), "part": p.name(), "scenes": n, "agents": a}))
            .collect();
        println!(
            "{}",
            json!({"data_dir": root.display().to_string(), "files": statuses.len(), "problems": problems, "scenes": scenes})
        );
    } else {
        println!("{}: {} files in the manifest, {} ok", root.display(), statuses.len(), statuses.len() - bad.len());
        for (entry, status) in &bad {
            match status {
                FileStatus::Missing => println!("  missing   {}", entry.path),
                FileStatus::Mismatch { actual } => {
                    println!("  checksum  {} (expected {}, got {actual})", entry.path, entry.sha256)
                }
                FileStatus::Ok => {}
            }
        }
        if !counts.is_empty() {
            println!("{:<8} {:<6} {:>7} {:>7}", "split", "part", "scenes", "agents");
            for (split, part, n, a) in &counts {
                println!("{:<8} {:<6} {n:>7} {a:>7}", split.name(), part.name());
            }
        }
    }
    if bad.is_empty() {
        Ok(ExitCode::SUCCESS)
    } else {
        Err(usage(format!(
            "{} of {} files are missing or wrong; run `trajevo-rs data fetch` to repair",
            bad.len(),
            statuses.len()
        )))
    }
}
