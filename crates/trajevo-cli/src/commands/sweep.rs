//! `sweep`: the leave-one-out protocol over splits and seeds, then the paper-style tables.

use std::path::Path;

use anyhow::Context;
use futures_util::StreamExt;
use serde_json::json;
use trajevo_config::Config;
use trajevo_data::{Part, Split};
use trajevo_eval::{BASELINES, EvalTarget};
use trajevo_evolve::{RunRecord, RunSummary};
use trajevo_types::SAMPLES;

use crate::ExitCode;
use crate::cli::SweepArgs;
use crate::exit::usage;
use crate::render;

const TABLE_BASELINES: [&str; 3] = ["CVM", "CVM-S", "LinReg"];

pub(crate) async fn run(args: SweepArgs) -> anyhow::Result<ExitCode> {
    // Resolved once: every path in it is absolute, so the run.toml written for each point means the same
    // in the point's folder.
    let mut base = Config::load(&args.config).map_err(|e| usage(e.to_string()))?;
    if base.data.dataset == trajevo_config::Dataset::Custom {
        return Err(usage(
            "a sweep holds out each ETH-UCY split in turn; a custom dataset (data.dataset = \"custom\") has its own \
             parts: run it with `trajevo-rs run`, once per run.seed",
        ));
    }
    if let Some(backend) = args.backend {
        base.evaluator.backend = backend;
    }
    if args.splits.contains(&Split::Sdd) {
        return Err(usage("--splits: sdd is never trained on (every sweep tests on it)"));
    }
    if args.seeds.is_empty() || args.parallel == 0 {
        return Err(usage("--seeds needs at least one seed and --parallel at least 1"));
    }
    let folder =
        args.output_dir.clone().unwrap_or_else(|| base.run.output_dir.join(format!("sweep-{}", base.run.name)));
    let points: Vec<(Split, u64)> =
        args.splits.iter().flat_map(|&s| args.seeds.iter().map(move |&seed| (s, seed))).collect();
    let per_run_llm = (base.llm.max_concurrency / args.parallel).max(1);
    let per_run_workers = (super::cores() / args.parallel).max(1);
    // On Ray each point's whole run is one task, its evaluations local to the node that runs it (its
    // run.toml says backend = "local": a task never submits tasks of its own).
    let cluster = if base.evaluator.backend == trajevo_config::Backend::Ray {
        let cluster = super::ray_executor(&base.evaluator.ray_or_default()).await?;
        let c = cluster.cluster();
        eprintln!(
            "every run is a task on Ray {}: {} node(s), {} CPUs, {} point(s) at once",
            c.ray_version,
            c.nodes.len(),
            c.cpus,
            args.parallel.min(trajevo_python::CandidateExecutor::workers(&cluster))
        );
        base.evaluator.backend = trajevo_config::Backend::Local;
        Some(cluster)
    } else {
        None
    };
    // Made (and locked) once the cluster answered: a sweep that cannot start leaves no folder.
    std::fs::create_dir_all(&folder).with_context(|| format!("cannot create {}", folder.display()))?;
    // One sweep per folder at a time (each run also locks its own folder).
    let _lock = trajevo_evolve::FolderLock::acquire(&folder, "sweep")?;
    eprintln!(
        "sweep of {} run(s) in {} (at most {} at once); rerun the same command to resume",
        points.len(),
        folder.display(),
        args.parallel.min(points.len())
    );

    let jobs = points.iter().map(|&(split, seed)| {
        let (base, folder, cluster) = (base.clone(), folder.clone(), cluster.as_ref());
        async move {
            let result = one_run(base, &folder, split, seed, per_run_llm, per_run_workers, cluster).await;
            match &result {
                Ok(s) => eprintln!(
                    "  {split} seed {seed}: {} (best J {})",
                    s.status,
                    s.best_objective.map_or("-".into(), |j| format!("{j:.4}"))
                ),
                Err(e) => eprintln!("  {split} seed {seed}: failed: {}", render::one_line(format!("{e:#}"))),
            }
            ((split, seed), result)
        }
    });
    let mut results: Vec<((Split, u64), anyhow::Result<RunSummary>)> =
        futures_util::stream::iter(jobs).buffer_unordered(args.parallel).collect().await;
    results.sort_by_key(|r| r.0);
    let mut summaries = Vec::new();
    for ((split, seed), r) in results {
        summaries.push(((split, seed), r.with_context(|| format!("the run for {split}, seed {seed}"))?));
    }

    // Baselines and every best on SDD, which no run ever saw.
    let root = super::resolve_data_dir(base.data.dir.clone());
    let evaluator = super::test_evaluator(base.evaluator.rng_seed, trajevo_metrics::MetricMode::Joint)?;
    let sdd = EvalTarget::new(Split::Sdd, Part::Test, trajevo_data::load_split(&root, Split::Sdd, Part::Test)?);
    let mut baseline_rows = Vec::new();
    for name in TABLE_BASELINES {
        let source = BASELINES.iter().find(|b| b.name == name).expect("shipped").source;
        let mut cells = Vec::new();
        for &split in &args.splits {
            let target = EvalTarget::new(split, Part::Test, trajevo_data::load_split(&root, split, Part::Test)?);
            let s = evaluator.evaluate(source, &target).await?.outcome.into_summary().context("a baseline failed")?;
            cells.push((split, vec![(s.min_ade, s.min_fde)]));
        }
        let s = evaluator.evaluate(source, &sdd).await?.outcome.into_summary().context("a baseline failed on SDD")?;
        baseline_rows.push((name.to_string(), cells, vec![(s.min_ade, s.min_fde)]));
    }
    let mut evolved = Vec::new();
    let mut evolved_sdd = Vec::new();
    for &split in &args.splits {
        let mut figures = Vec::new();
        for (_, summary) in summaries.iter().filter(|((s, _), _)| *s == split) {
            if let (Some(a), Some(f)) = (summary.test_min_ade, summary.test_min_fde) {
                figures.push((a, f));
            }
            let code = RunRecord::load(Path::new(&summary.run_dir))?.best_code()?;
            if let Some(x) = evaluator.evaluate(&code, &sdd).await?.outcome.into_summary() {
                evolved_sdd.push((x.min_ade, x.min_fde));
            }
        }
        evolved.push((split, figures));
    }
    let mut rows = baseline_rows;
    rows.push(("trajevo-rs (evolved)".into(), evolved, evolved_sdd));

    let text = render_tables(&rows, &args.splits, args.seeds.len(), base.evaluator.rng_seed);
    if let Some(path) = &args.csv {
        std::fs::write(path, csv(&rows)).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if args.json {
        let v = json!({
            "metric": "joint", "seeds": args.seeds, "splits": args.splits.iter().map(|s| s.name()).collect::<Vec<_>>(),
            "runs": summaries.iter().map(|((s, seed), r)| json!({"split": s.name(), "seed": seed, "run_dir": r.run_dir, "status": r.status,
                "best_objective": r.best_objective, "test_min_ade": r.test_min_ade, "test_min_fde": r.test_min_fde})).collect::<Vec<_>>(),
            "table": rows.iter().map(|(name, cells, sdd)| json!({"method": name,
                "eth_ucy": cells.iter().map(|(s, v)| json!({"split": s.name(), "values": v})).collect::<Vec<_>>(),
                "sdd": sdd})).collect::<Vec<_>>(),
        });
        println!("{v}");
    } else {
        print!("{text}");
    }
    std::fs::write(folder.join("tables.md"), &text)?;
    Ok(ExitCode::SUCCESS)
}

/// Runs (or resumes, or reuses) the run of one sweep point in `<folder>/<split>-s<seed>/`.
async fn one_run(
    mut config: Config,
    folder: &Path,
    split: Split,
    seed: u64,
    llm: usize,
    workers: usize,
    cluster: Option<&trajevo_ray::RayExecutor>,
) -> anyhow::Result<RunSummary> {
    let point = folder.join(format!("{split}-s{seed}"));
    std::fs::create_dir_all(&point)?;
    let existing = run_folder(&point)?;
    if let Some(run) = existing.as_deref() {
        if let Some(record) = RunRecord::load(run).ok().filter(|r| r.is_finished()) {
            return Ok(here(record.summary.expect("a finished run has a summary"), run));
        }
    }
    // The same decision locally and on Ray: resume the point's run folder, else start its run.
    let mut argv: Vec<std::ffi::OsString> = Vec::new();
    match &existing {
        Some(run) => {
            argv.extend(["resume".into(), run.into()]);
        }
        None => {
            config.run.split = split;
            config.run.seed = seed;
            config.llm.mock.seed = seed;
            config.run.name = format!("{split}-s{seed}");
            config.llm.max_concurrency = llm;
            config.evaluator.workers = Some(workers);
            let cfg = point.join("run.toml");
            std::fs::write(&cfg, config.to_toml())?;
            argv.extend(["run".into(), cfg.into(), "--output-dir".into(), point.clone().into()]);
        }
    }
    let (success, status) = match cluster {
        None => {
            let log = std::fs::File::create(point.join("log.txt"))?;
            let status = tokio::process::Command::new(std::env::current_exe()?)
                .args(&argv)
                .stdout(log.try_clone()?)
                .stderr(log)
                .kill_on_drop(true)
                .status()
                .await?;
            (status.success(), status.to_string())
        }
        Some(cluster) => {
            let argv: Vec<String> = argv.iter().map(|a| a.to_string_lossy().into_owned()).collect();
            let exit = cluster.run_point(&argv, &point, point_env(&config)).await.with_context(|| {
                format!(
                    "{split} seed {seed} on Ray; the point's log (if it started): {}",
                    point.join("log.txt").display()
                )
            })?;
            let status = match exit.code {
                Some(code) => format!("exit status: {code}"),
                None => "a signal".to_string(),
            };
            eprintln!("  {split} seed {seed}: Ray task {} on node {} exited with {status}", exit.task, exit.host);
            if exit.code != Some(0) && !exit.tail.is_empty() {
                // The run's own error (which may span lines), else its last line.
                let from = exit.tail.rfind("error:").or_else(|| exit.tail.rfind('\n').map(|i| i + 1)).unwrap_or(0);
                let said: String = render::one_line(&exit.tail[from..]).chars().take(600).collect();
                eprintln!("    its log ends: {said}");
            }
            (exit.code == Some(0), status)
        }
    };
    let run = run_folder(&point)?.with_context(|| format!("no run folder (the run exited with {status})"))?;
    // A best that failed its test part is a result too (without test figures); a rerun tries again.
    let record = RunRecord::load(&run).ok().filter(|r| success || r.test_failed());
    match record.and_then(|r| r.summary) {
        Some(summary) => Ok(here(summary, &run)),
        _ => anyhow::bail!("the run exited with {status}; see {}", point.join("log.txt").display()),
    }
}

/// A point's summary with its run folder as this machine sees it (a run packed to a node without the
/// shared folder recorded that node's path).
fn here(mut summary: RunSummary, run: &Path) -> RunSummary {
    summary.run_dir = run.display().to_string();
    summary
}

/// What a point's run needs of this environment on its node: the data folder and the LLM key
/// (`trajevo-ray` adds PATH, LANG and the Python settings).
fn point_env(config: &Config) -> std::collections::HashMap<String, String> {
    std::env::vars()
        .filter(|(k, _)| {
            k.starts_with("TRAJEVO_") || (!config.llm.api_key_env.is_empty() && *k == config.llm.api_key_env)
        })
        .collect()
}

/// The run folder of a sweep point (not the cache, nor a hidden folder a `run` was killed making).
fn run_folder(point: &Path) -> std::io::Result<Option<std::path::PathBuf>> {
    Ok(std::fs::read_dir(point)?.flatten().map(|e| e.path()).find(|p| {
        p.join("config.toml").is_file() && !p.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.'))
    }))
}

type Row = (String, Vec<(Split, Vec<(f64, f64)>)>, Vec<(f64, f64)>);

fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 { values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (mean, var.sqrt())
}

fn cell(values: &[(f64, f64)], scale: f64, d: usize) -> String {
    if values.is_empty() {
        return "-".into();
    }
    let (a, sa) = mean_std(&values.iter().map(|v| v.0 * scale).collect::<Vec<_>>());
    let (f, sf) = mean_std(&values.iter().map(|v| v.1 * scale).collect::<Vec<_>>());
    if values.len() > 1 { format!("{a:.d$}±{sa:.d$}/{f:.d$}±{sf:.d$}") } else { format!("{a:.d$}/{f:.d$}") }
}

fn render_tables(rows: &[Row], splits: &[Split], seeds: usize, rng_seed: u32) -> String {
    let mut s = format!(
        "\nETH-UCY, held-out test splits: minADE/minFDE in metres (joint best-of-{SAMPLES}, seed {rng_seed} per scene); evolved: mean ± std over {seeds} seed(s)\n\n| method |"
    );
    for split in splits {
        s.push_str(&format!(" {split} |"));
    }
    s.push_str(" avg |\n|---|");
    s.push_str(&"---|".repeat(splits.len() + 1));
    s.push('\n');
    for (name, cells, _) in rows {
        s.push_str(&format!("| {name} |"));
        let mut means = Vec::new();
        for (_, values) in cells {
            s.push_str(&format!(" {} |", cell(values, 1.0, 3)));
            if !values.is_empty() {
                means.push((
                    mean_std(&values.iter().map(|v| v.0).collect::<Vec<_>>()).0,
                    mean_std(&values.iter().map(|v| v.1).collect::<Vec<_>>()).0,
                ));
            }
        }
        let avg = if means.len() == cells.len() && !means.is_empty() {
            let n = means.len() as f64;
            format!(
                "{:.3}/{:.3}",
                means.iter().map(|m| m.0).sum::<f64>() / n,
                means.iter().map(|m| m.1).sum::<f64>() / n
            )
        } else {
            "-".into()
        };
        s.push_str(&format!(" {avg} |\n"));
    }
    s.push_str("\nSDD (never seen; every evolved heuristic of the sweep), minADE/minFDE in pixels\n\n| method | sdd (px) |\n|---|---|\n");
    for (name, _, sdd) in rows {
        s.push_str(&format!("| {name} | {} |\n", cell(sdd, 100.0, 2)));
    }
    s
}

fn csv(rows: &[Row]) -> String {
    let mut s = String::from("method,split,min_ade,min_fde,n\n");
    for (name, cells, sdd) in rows {
        for (split, values) in cells {
            let (a, _) = mean_std(&values.iter().map(|v| v.0).collect::<Vec<_>>());
            let (f, _) = mean_std(&values.iter().map(|v| v.1).collect::<Vec<_>>());
            s.push_str(&format!("{name},{split},{a:.6},{f:.6},{}\n", values.len()));
        }
        let (a, _) = mean_std(&sdd.iter().map(|v| v.0).collect::<Vec<_>>());
        let (f, _) = mean_std(&sdd.iter().map(|v| v.1).collect::<Vec<_>>());
        s.push_str(&format!("{name},sdd,{a:.6},{f:.6},{}\n", sdd.len()));
    }
    s
}
