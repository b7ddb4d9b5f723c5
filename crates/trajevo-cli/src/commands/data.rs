use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;
use trajevo_data::{CustomSpec, FetchEvent, FileStatus, Manifest, Shape, Split};

use crate::ExitCode;
use crate::cli::DataCommand;
use crate::exit::usage;

/// The pinned public copy of the benchmark (the files the published TrajEvo code used).
pub(crate) const DEFAULT_BASE_URL: &str = "https://raw.githubusercontent.com/ai4co/trajevo/d30234ea8c4942c474467f62f416adc040851e29/trajectory_prediction/datasets";

pub(crate) async fn run(cmd: DataCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        DataCommand::Fetch { data, base_url } => fetch(&super::data_dir(&data), &base_url).await,
        DataCommand::Check { data, json, format: Some(format), obs_len, pred_len, frame_step, all } => {
            let spec = CustomSpec { format, shape: Shape::new(obs_len, pred_len), frame_step, scale: 1.0 };
            check_custom(&super::data_dir(&data), &spec, json, all)
        }
        DataCommand::Check { data, json, .. } => check(&super::data_dir(&data), json),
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

/// Rejections shown per file unless `--all`.
const SHOWN: usize = 20;

/// `data check --format F`: what each file of a dataset of one's own holds, and what was rejected.
/// Gaps only shorten the scenes; a file that cannot be read (a broken link, no permission, too large,
/// not UTF-8), malformed rows, NaN and duplicates would stop a run (which reads the same files
/// strictly), and so would a data set that gives no scene: each makes the exit status a failure,
/// said for what it is.
fn check_custom(root: &std::path::Path, spec: &CustomSpec, as_json: bool, all: bool) -> anyhow::Result<ExitCode> {
    if spec.shape.obs_len < 2 || spec.shape.fut_len < 1 {
        return Err(usage("--obs-len must be at least 2 and --pred-len at least 1".to_string()));
    }
    let checks = trajevo_data::check_files(&[root.to_path_buf()], spec)?;
    let fatal = |r: &trajevo_data::Rejection| !r.reason.starts_with("gap");
    let unreadable = checks.iter().filter(|c| c.error.is_some()).count();
    let malformed = checks.iter().filter(|c| c.error.is_none() && c.rejected.iter().any(fatal)).count();
    let (scenes, agents): (usize, usize) = checks.iter().fold((0, 0), |(s, a), c| (s + c.scenes, a + c.scene_agents));
    if as_json {
        let files: Vec<_> = checks
            .iter()
            .map(|c| {
                let rejected: Vec<_> = c.rejected.iter().map(|r| json!({"line": r.line, "reason": r.reason})).collect();
                json!({
                    "path": c.path.display().to_string(), "rows": c.rows, "agents": c.agents, "scenes": c.scenes,
                    "scene_agents": c.scene_agents, "rejected": rejected,
                    "error": c.error.as_ref().map(|e| e.to_string()),
                })
            })
            .collect();
        println!(
            "{}",
            json!({
                "data_dir": root.display().to_string(), "format": spec.format.name(),
                "obs_len": spec.shape.obs_len, "pred_len": spec.shape.fut_len, "frame_step": spec.frame_step,
                "scenes": scenes, "agents": agents, "files": files,
            })
        );
    } else {
        println!(
            "{}: {} {} file(s), scenes of {} observed + {} predicted frames{}",
            root.display(),
            checks.len(),
            spec.format,
            spec.shape.obs_len,
            spec.shape.fut_len,
            spec.frame_step.map(|s| format!(", frame step {s}")).unwrap_or_default()
        );
        println!("{:>7} {:>7} {:>7} {:>9} {:>9}  file", "rows", "agents", "scenes", "in scenes", "rejected");
        for c in &checks {
            println!(
                "{:>7} {:>7} {:>7} {:>9} {:>9}  {}",
                c.rows,
                c.agents,
                c.scenes,
                c.scene_agents,
                c.rejected.len(),
                c.path.display()
            );
        }
        for c in &checks {
            if let Some(e) = &c.error {
                println!("  error: {e}");
            }
            let shown = if all { c.rejected.len() } else { SHOWN.min(c.rejected.len()) };
            for r in &c.rejected[..shown] {
                println!("  {}:{}: {}", c.path.display(), r.line, r.reason);
            }
            if shown < c.rejected.len() {
                println!("  ... and {} more in {} (--all lists them)", c.rejected.len() - shown, c.path.display());
            }
        }
        println!("total: {scenes} scenes, {agents} agents in scenes");
    }
    let mut problems = Vec::new();
    if unreadable > 0 {
        problems.push(format!(
            "{unreadable} of {} file(s) cannot be read (each error above names the file and why: fix it, or remove it \
             from the folder)",
            checks.len()
        ));
    }
    if malformed > 0 {
        problems.push(format!(
            "{malformed} of {} file(s) have malformed, non-finite or duplicate rows (listed above with their lines): \
             fix or delete those lines",
            checks.len()
        ));
    }
    if scenes == 0 {
        problems.push(no_scenes(&checks, spec));
    }
    if problems.is_empty() {
        Ok(ExitCode::SUCCESS)
    } else {
        Err(usage(format!("{}; each would stop a run", problems.join("; "))))
    }
}

/// Why a data set gives no scene, and what to change.
fn no_scenes(checks: &[trajevo_data::FileCheck], spec: &CustomSpec) -> String {
    let seq = spec.shape.seq_len();
    let (obs, pred) = (spec.shape.obs_len, spec.shape.fut_len);
    let read = checks.iter().filter(|c| c.error.is_none()).count();
    if read == 0 {
        return "no scene: no file could be read".into();
    }
    if spec.format == trajevo_data::DataFormat::Trajnet {
        return format!(
            "no scene: no TrajNet++ scene line of the {read} file(s) read fits {obs} observed + {pred} predicted frames \
             (each rejected one is listed above with why)"
        );
    }
    let longest = checks.iter().map(|c| c.longest_track).max().unwrap_or(0);
    let step = spec.frame_step.map(|s| format!(" (frame step {s}: a larger step ends a track)")).unwrap_or_default();
    if longest < seq {
        format!(
            "no scene: a scene needs agents tracked for {seq} consecutive frames (--obs-len {obs} + --pred-len {pred}), \
             and the longest track of any agent is {longest} frames{step}: lower --obs-len / --pred-len (data.obs_len, \
             data.pred_len), or check --frame-step"
        )
    } else {
        format!(
            "no scene: no window of {seq} consecutive frames (--obs-len {obs} + --pred-len {pred}) has 2 agents present \
             in all of its frames (the longest track is {longest} frames{step}, but no other agent is there with it); a \
             scene needs at least 2 agents"
        )
    }
}
