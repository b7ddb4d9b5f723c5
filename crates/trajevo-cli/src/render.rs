//! Human-readable tables and the JSON form of reports.

use std::fmt::Write;

use serde_json::json;
use trajevo_data::{Part, Split};
use trajevo_eval::EvalReport;
use trajevo_metrics::MetricMode;

pub(crate) fn eval_report(heuristic: &str, r: &EvalReport) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "heuristic   {heuristic}");
    let _ = writeln!(out, "split       {} / {} ({} scenes, {} agents)", r.split, r.part, r.scenes, r.agents);
    let _ = writeln!(out, "protocol    metric {}, K = 20, seed {} before every scene", r.metric, r.seed);
    match (&r.summary, &r.failure) {
        (Some(s), _) => {
            let unit = if r.split.pixel_scale().is_some() { " (pixels/100)" } else { " m" };
            let _ = writeln!(out, "minADE      {:.4}{unit}", s.min_ade);
            let _ = writeln!(out, "minFDE      {:.4}{unit}", s.min_fde);
            if let Some(scale) = r.split.pixel_scale() {
                let _ = writeln!(out, "in pixels   {:.2} / {:.2}", s.min_ade * scale, s.min_fde * scale);
            }
            let _ = writeln!(out, "J           {:.4}  (0.6·minADE + 0.4·minFDE)", s.objective);
            let per_scene =
                r.ms_per_scene.map(|m| format!(", {m:.3} ms per scene in the candidate")).unwrap_or_default();
            let _ = writeln!(out, "time        {:.2} s{per_scene}", r.seconds);
            let _ = writeln!(out, "best index  {}", s.best_index_text());
        }
        (None, Some(f)) => {
            let _ = writeln!(out, "FAILED      {}", f.kind);
            let _ = writeln!(out, "reason      {}", f.message);
            let _ = writeln!(out, "time        {:.2} s", r.seconds);
        }
        (None, None) => {}
    }
    if r.output_bytes > 0 {
        let tail: String =
            r.output.lines().rev().take(10).collect::<Vec<_>>().into_iter().rev().collect::<Vec<_>>().join("\n");
        let _ = writeln!(out, "output      {} bytes from the candidate; last lines:\n{tail}", r.output_bytes);
    }
    out
}

pub(crate) fn report_json(r: &EvalReport) -> serde_json::Value {
    let s = r.summary.as_ref();
    json!({
        "split": r.split.name(),
        "scenes": r.scenes,
        "agents": r.agents,
        "min_ade": s.map(|s| s.min_ade),
        "min_fde": s.map(|s| s.min_fde),
        "objective": s.map(|s| s.objective),
        "pixel_scale": r.split.pixel_scale(),
        "status": r.status,
        "failure": r.failure,
        "seconds": r.seconds,
    })
}

/// Mean minADE/minFDE over the five ETH-UCY splits, when all five were scored.
pub(crate) fn eth_ucy_average(row: &[EvalReport]) -> Option<(f64, f64)> {
    let scored: Vec<_> = row
        .iter()
        .filter(|r| Split::ETH_UCY.contains(&r.split))
        .map(|r| r.summary.as_ref().map(|s| (s.min_ade, s.min_fde)))
        .collect::<Option<Vec<_>>>()?;
    (scored.len() == 5).then(|| {
        let n = scored.len() as f64;
        (scored.iter().map(|x| x.0).sum::<f64>() / n, scored.iter().map(|x| x.1).sum::<f64>() / n)
    })
}

pub(crate) fn baselines_table(
    names: &[&str],
    table: &[Vec<EvalReport>],
    metric: MetricMode,
    part: Part,
    seed: u32,
) -> String {
    let mut out = String::new();
    let _ =
        writeln!(out, "minADE/minFDE on the {part} splits; metric {metric}, K = 20, seed {seed} before every scene");
    let _ = writeln!(out, "ETH-UCY in metres; SDD in pixels/100 and in pixels");
    let splits: Vec<Split> = table.first().map(|row| row.iter().map(|r| r.split).collect()).unwrap_or_default();
    let _ = write!(out, "{:<12}", "method");
    for split in &splits {
        let _ = write!(out, " {:>13}", if *split == Split::Sdd { "sdd".to_string() } else { split.to_string() });
    }
    let has_all = Split::ETH_UCY.iter().all(|s| splits.contains(s));
    if has_all {
        let _ = write!(out, " {:>13}", "avg(eth-ucy)");
    }
    if splits.contains(&Split::Sdd) {
        let _ = write!(out, " {:>13}", "sdd (px)");
    }
    out.push('\n');
    let cell = |r: &EvalReport, scale: f64, decimals: usize| match &r.summary {
        Some(s) => format!("{:.d$}/{:.d$}", s.min_ade * scale, s.min_fde * scale, d = decimals),
        None => format!("FAIL:{}", r.failure.as_ref().map(|f| f.kind.as_str()).unwrap_or("?")),
    };
    let mut failures = Vec::new();
    for (name, row) in names.iter().zip(table) {
        let _ = write!(out, "{name:<12}");
        for r in row {
            let _ = write!(out, " {:>13}", cell(r, 1.0, 4));
            if let Some(f) = &r.failure {
                failures.push(format!("{name} on {}: {f}", r.split));
            }
        }
        if has_all {
            let avg = eth_ucy_average(row).map(|(a, f)| format!("{a:.4}/{f:.4}")).unwrap_or_else(|| "-".into());
            let _ = write!(out, " {avg:>13}");
        }
        if let Some(r) = row.iter().find(|r| r.split == Split::Sdd) {
            let _ = write!(out, " {:>13}", cell(r, 100.0, 2));
        }
        out.push('\n');
    }
    for f in failures {
        let _ = writeln!(out, "failed: {f}");
    }
    out
}
