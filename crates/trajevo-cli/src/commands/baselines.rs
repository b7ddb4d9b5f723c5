use std::sync::Arc;

use anyhow::Context;
use futures_util::StreamExt;
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;
use trajevo_data::Split;
use trajevo_eval::{BASELINES, EvalReport, EvalTarget};

use crate::ExitCode;
use crate::cli::BaselinesArgs;
use crate::exit::CANDIDATE_FAILED;
use crate::render;

pub(crate) async fn run(args: BaselinesArgs) -> anyhow::Result<ExitCode> {
    let root = super::data_dir(&args.evaluator.data);
    let splits: Vec<Split> = Split::ALL.into_iter().filter(|s| s.parts().contains(&args.part)).collect();
    let mut targets = Vec::new();
    for &split in &splits {
        targets.push(Arc::new(EvalTarget::new(split, args.part, trajevo_data::load_split(&root, split, args.part)?)));
    }
    let evaluator = Arc::new(super::evaluator(&args.evaluator, usize::MAX)?);
    let jobs: Vec<(usize, usize)> =
        (0..BASELINES.len()).flat_map(|b| (0..targets.len()).map(move |t| (b, t))).collect();
    let progress = ProgressBar::new(jobs.len() as u64).with_style(
        ProgressStyle::with_template("{spinner} baselines [{bar:30}] {pos}/{len} {msg} ({elapsed})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let workers = evaluator.executor().workers();
    let mut results = futures_util::stream::iter(jobs.into_iter().map(|(b, t)| {
        let (evaluator, target) = (evaluator.clone(), targets[t].clone());
        async move { (b, t, evaluator.evaluate(BASELINES[b].source, &target).await) }
    }))
    .buffer_unordered(workers);
    let mut table: Vec<Vec<Option<EvalReport>>> = vec![vec![None; targets.len()]; BASELINES.len()];
    while let Some((b, t, report)) = results.next().await {
        let report = report.with_context(|| format!("evaluating {} on {}", BASELINES[b].name, targets[t].split))?;
        progress.set_message(format!("{} on {}", BASELINES[b].name, targets[t].split));
        progress.inc(1);
        table[b][t] = Some(report);
    }
    progress.finish_and_clear();
    let table: Vec<Vec<EvalReport>> =
        table.into_iter().map(|row| row.into_iter().map(|r| r.expect("all done")).collect()).collect();
    let any_failed = table.iter().flatten().any(|r| r.failure().is_some());
    if let Some(path) = &args.csv {
        let mut text = String::from("method,split,part,metric,min_ade,min_fde,objective,status\n");
        for (baseline, row) in BASELINES.iter().zip(&table) {
            for r in row {
                let s = r.summary();
                let f = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
                text.push_str(&format!(
                    "{},{},{},{},{},{},{},{}\n",
                    baseline.name,
                    r.split,
                    r.part,
                    r.metric.name(),
                    f(s.map(|s| s.min_ade)),
                    f(s.map(|s| s.min_fde)),
                    f(s.map(|s| s.objective)),
                    if r.failure().is_some() { "failed" } else { "ok" }
                ));
            }
        }
        std::fs::write(path, text).map_err(|e| crate::exit::usage(format!("cannot write {}: {e}", path.display())))?;
    }

    if args.json {
        let rows: Vec<_> = BASELINES
            .iter()
            .zip(&table)
            .map(|(baseline, row)| {
                let cells: Vec<_> = row.iter().map(render::report_json).collect();
                json!({
                    "baseline": baseline.name,
                    "file": format!("python/baselines/{}", baseline.file),
                    "results": cells,
                    "eth_ucy_average": render::eth_ucy_average(row).map(|(a, f)| json!({"min_ade": a, "min_fde": f})),
                })
            })
            .collect();
        println!(
            "{}",
            json!({"part": args.part.name(), "metric": args.evaluator.metric.name(), "seed": args.evaluator.seed, "baselines": rows})
        );
    } else {
        print!(
            "{}",
            render::baselines_table(
                &BASELINES.map(|b| b.name),
                &table,
                args.evaluator.metric,
                args.part,
                args.evaluator.seed
            )
        );
    }
    Ok(if any_failed { ExitCode::from(CANDIDATE_FAILED) } else { ExitCode::SUCCESS })
}
