use anyhow::Context;
use serde_json::json;
use trajevo_eval::{EvalTarget, Status};

use crate::ExitCode;
use crate::cli::EvalArgs;
use crate::exit::{CANDIDATE_FAILED, usage};
use crate::render;

pub(crate) async fn run(args: EvalArgs) -> anyhow::Result<ExitCode> {
    let source = std::fs::read_to_string(&args.heuristic)
        .map_err(|e| usage(format!("cannot read heuristic {}: {e}", args.heuristic.display())))?;
    let (split, scenes) = match (&args.config, args.split) {
        (Some(path), _) => {
            let config = trajevo_config::Config::load(path).map_err(|e| usage(e.to_string()))?;
            let root = super::data_root(&config, args.evaluator.data.data_dir.clone());
            (config.split(), trajevo_evolve::load_part(&config, &root, args.part)?)
        }
        (None, Some(split)) => {
            let root = super::data_dir(&args.evaluator.data);
            (split, trajevo_data::load_split(&root, split, args.part)?)
        }
        (None, None) => return Err(usage("--split or --config is required")),
    };
    let target = EvalTarget::new(split, args.part, scenes);
    // Every core: the candidate's scenes are split across the workers (same figures as one).
    let evaluator = super::evaluator(&args.evaluator, usize::MAX)?;
    let report = evaluator.evaluate(&source, &target).await.context("evaluation failed")?;

    if args.json {
        let summary = report.summary();
        let object = json!({
            "heuristic": args.heuristic.display().to_string(),
            "split": report.split.name(),
            "part": report.part.name(),
            "metric": report.metric.name(),
            "metric_averaging": report.metric.averaging(),
            "seed": report.seed,
            "scenes": report.scenes,
            "agents": report.agents,
            "min_ade": summary.map(|s| s.min_ade),
            "min_fde": summary.map(|s| s.min_fde),
            "objective": summary.map(|s| s.objective),
            "best_index_counts": summary.map(|s| s.best_index_counts.clone()),
            "pixel_scale": report.split.pixel_scale(),
            "status": report.status(),
            "failure": report.failure(),
            "seconds": report.seconds,
            "ms_per_scene": report.ms_per_scene,
            "cpu_seconds": report.cpu_seconds,
            "import_cpu_seconds": report.import_cpu_seconds,
            "wall_seconds": report.wall_seconds,
            "rounds": report.rounds,
            "output": report.output,
            "output_bytes": report.output_bytes,
            "max_rss_kb": report.max_rss_kb,
        });
        println!("{}", render::merged(object, render::side_figures_json(summary)));
    } else {
        print!("{}", render::eval_report(&args.heuristic.display().to_string(), &report));
    }
    Ok(match report.status() {
        Status::Ok => ExitCode::SUCCESS,
        Status::Failed => ExitCode::from(CANDIDATE_FAILED),
    })
}
