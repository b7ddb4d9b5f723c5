//! Human-readable tables and the JSON form of reports, and [`escape_untrusted`] for every text that
//! comes from outside.

use std::fmt::Write;

use serde_json::json;
use trajevo_data::{Part, Split};
use trajevo_eval::EvalReport;
use trajevo_metrics::{MetricMode, Summary};
use trajevo_types::SAMPLES;

/// How an untrusted text is laid out where it is printed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Shape {
    /// Several lines of their own (a candidate's output): newlines are kept.
    Lines,
    /// A field on one line (a failure message, an error text): newlines are shown too, so the text
    /// cannot start a line that looks like one of ours.
    OneLine,
}

/// Text the project did not write (a candidate's output or failure, an LLM endpoint's answer or
/// error, a file's contents), made safe to print on a terminal: control characters are shown as
/// escapes instead of being obeyed (a window title, a clipboard write, a screen clear, a cursor
/// move, a carriage return over our own text). The C0 controls but tab (and newline in
/// [`Shape::Lines`]) and DEL become `\n`, `\r` or `\x1b`; the C1 controls (U+0080–U+009F, which some
/// terminals obey like ESC sequences), the bidirectional overrides and the line and paragraph
/// separators become `\u{9b}`.
pub(crate) fn escape_untrusted(text: &str, shape: Shape) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '\n' if shape == Shape::Lines => out.push('\n'),
            '\t' => out.push('\t'),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\0'..='\x1f' | '\x7f' => {
                let _ = write!(out, "\\x{:02x}", c as u32);
            }
            '\u{80}'..='\u{9f}'
            | '\u{61c}'
            | '\u{200e}'
            | '\u{200f}'
            | '\u{202a}'..='\u{202e}'
            | '\u{2066}'..='\u{2069}'
            | '\u{2028}'
            | '\u{2029}' => {
                let _ = write!(out, "\\u{{{:x}}}", c as u32);
            }
            c => out.push(c),
        }
    }
    out
}

/// A one-line field from outside (see [`escape_untrusted`]), capped at `MAX_FAILURE_CHARS` characters
/// (its start and end kept: [`trajevo_types::cap_text`]): a failure's text is the candidate's, of any
/// length, and a record written before the cap may still hold one whole.
pub(crate) fn one_line(text: impl std::fmt::Display) -> String {
    escape_untrusted(&trajevo_types::cap_text(&text.to_string()), Shape::OneLine)
}

pub(crate) fn eval_report(heuristic: &str, r: &EvalReport) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "heuristic   {}", one_line(heuristic));
    let _ = writeln!(out, "split       {} / {} ({} scenes, {} agents)", r.split, r.part, r.scenes, r.agents);
    let _ = writeln!(out, "protocol    metric {}, K = {SAMPLES}, seed {} before every scene", r.metric, r.seed);
    match (r.summary(), r.failure()) {
        (Some(s), _) => {
            let unit = if r.split.pixel_scale().is_some() { " (pixels/100)" } else { " m" };
            let _ = writeln!(out, "minADE      {:.4}{unit}", s.min_ade);
            let _ = writeln!(out, "minFDE      {:.4}{unit}", s.min_fde);
            if let Some(scale) = r.split.pixel_scale() {
                let _ = writeln!(out, "in pixels   {:.2} / {:.2}", s.min_ade * scale, s.min_fde * scale);
            }
            let how =
                if r.metric == MetricMode::Mse { "mean per-scene minimum MSE" } else { "0.6·minADE + 0.4·minFDE" };
            let _ = writeln!(out, "J           {:.4}  ({how})", s.objective);
            out.push_str(&side_figures(s, unit));
            let per_scene = match (r.ms_per_scene, r.import_cpu_seconds) {
                (Some(m), Some(import)) => {
                    format!(
                        "; {m:.3} ms of CPU per scene in the candidate (its import {:.1} ms included)",
                        import * 1e3
                    )
                }
                (Some(m), None) => format!("; {m:.3} ms of CPU per scene in the candidate"),
                _ => String::new(),
            };
            let _ = writeln!(out, "time        {:.2} s{per_scene}", r.seconds);
            let _ = writeln!(out, "best index  {}", s.best_index_text());
        }
        (None, Some(f)) => {
            let _ = writeln!(out, "FAILED      {}", f.kind);
            let _ = writeln!(out, "reason      {}", one_line(&f.message));
            let cpu = r.cpu_seconds.map(|c| format!("; the candidate used {c:.2} s of CPU")).unwrap_or_default();
            let _ = writeln!(out, "time        {:.2} s{cpu}", r.seconds);
        }
        (None, None) => {}
    }
    if r.output_bytes > 0 {
        // Each line marked as the candidate's, so that none can pass for a line of this report.
        let output = escape_untrusted(&r.output, Shape::Lines);
        let tail: Vec<&str> = output.lines().rev().take(10).collect::<Vec<_>>().into_iter().rev().collect();
        let _ = writeln!(out, "output      {} bytes from the candidate; last lines:", r.output_bytes);
        for line in tail {
            let _ = writeln!(out, "  | {line}");
        }
    }
    out
}

/// The figures reported beside the objective (`docs/protocol.md`), one line each; those a record
/// made before they existed lacks are left out.
pub(crate) fn side_figures(s: &Summary, unit: &str) -> String {
    let mut out = String::new();
    if let (Some(a), Some(f)) = (s.jade, s.jfde) {
        let _ = writeln!(
            out,
            "JADE/JFDE   {a:.4} / {f:.4}{unit}  (scene-joint: each minimised over the samples on its own)"
        );
    }
    if let Some(mse) = s.min_mse {
        let _ = writeln!(out, "min MSE     {mse:.6}  (mean over scenes of the lowest per-sample MSE)");
    }
    if let Some(all) = s.collision_rate {
        let selected = match s.collision_rate_selected {
            Some(x) => format!("; {:.2}% of pairs at the selected sample", 100.0 * x),
            None => String::new(),
        };
        let limit = trajevo_metrics::COLLISION_DISTANCE;
        let _ =
            writeln!(out, "collisions  {:.2}% of (sample, pair)s{selected}  (closer than {limit}{unit})", 100.0 * all);
    }
    out
}

/// The side figures of a summary as JSON fields (`null` when absent).
pub(crate) fn side_figures_json(s: Option<&Summary>) -> serde_json::Value {
    json!({
        "jade": s.and_then(|s| s.jade),
        "jfde": s.and_then(|s| s.jfde),
        "min_mse": s.and_then(|s| s.min_mse),
        "collision_rate": s.and_then(|s| s.collision_rate),
        "collision_rate_selected": s.and_then(|s| s.collision_rate_selected),
    })
}

/// `object` with the fields of `more` added.
pub(crate) fn merged(mut object: serde_json::Value, more: serde_json::Value) -> serde_json::Value {
    if let (Some(o), serde_json::Value::Object(m)) = (object.as_object_mut(), more) {
        o.extend(m);
    }
    object
}

pub(crate) fn report_json(r: &EvalReport) -> serde_json::Value {
    let s = r.summary();
    merged(report_json_base(r, s), side_figures_json(s))
}

fn report_json_base(r: &EvalReport, s: Option<&Summary>) -> serde_json::Value {
    json!({
        "split": r.split.name(),
        "metric": r.metric.name(),
        "scenes": r.scenes,
        "agents": r.agents,
        "min_ade": s.map(|s| s.min_ade),
        "min_fde": s.map(|s| s.min_fde),
        "objective": s.map(|s| s.objective),
        "pixel_scale": r.split.pixel_scale(),
        "status": r.status(),
        "failure": r.failure(),
        "seconds": r.seconds,
    })
}

/// Mean minADE/minFDE over the five ETH-UCY splits, when all five were scored.
pub(crate) fn eth_ucy_average(row: &[EvalReport]) -> Option<(f64, f64)> {
    let scored: Vec<_> = row
        .iter()
        .filter(|r| Split::ETH_UCY.contains(&r.split))
        .map(|r| r.summary().map(|s| (s.min_ade, s.min_fde)))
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
    let _ = writeln!(
        out,
        "minADE/minFDE on the {part} splits; metric {metric}, K = {SAMPLES}, seed {seed} before every scene"
    );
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
    let cell = |r: &EvalReport, scale: f64, decimals: usize| match r.summary() {
        Some(s) => format!("{:.d$}/{:.d$}", s.min_ade * scale, s.min_fde * scale, d = decimals),
        None => format!("FAIL:{}", r.failure().map(|f| f.kind.as_str()).unwrap_or("?")),
    };
    let mut failures = Vec::new();
    for (name, row) in names.iter().zip(table) {
        let _ = write!(out, "{name:<12}");
        for r in row {
            let _ = write!(out, " {:>13}", cell(r, 1.0, 4));
            if let Some(f) = r.failure() {
                failures.push(format!("{name} on {}: {}", r.split, one_line(f)));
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_characters_are_shown_not_obeyed() {
        let hostile = "\x1b]0;title\x07 \x1b]52;c;ZXZpbA==\x07 \x1b[2J \u{9b}31m \x7f \0 a\tb\r\nc";
        let lines = escape_untrusted(hostile, Shape::Lines);
        assert_eq!(
            lines,
            concat!(r"\x1b]0;title\x07 \x1b]52;c;ZXZpbA==\x07 \x1b[2J \u{9b}31m \x7f \x00 a", "\t", r"b\r", "\nc")
        );
        let one = escape_untrusted(hostile, Shape::OneLine);
        assert!(one.ends_with(concat!("a\tb", r"\r\nc")) && !one.contains('\n'), "{one}");
        for text in [&lines, &one] {
            assert!(!text.chars().any(|c| c.is_control() && c != '\n' && c != '\t'), "{text:?}");
        }
    }

    #[test]
    fn ordinary_text_is_left_alone() {
        let text = "J = 0.6·minADE + 0.4·minFDE → 0.5231 (× 100 px), “quoted”, ünïcødé, 日本語\n\tindented";
        assert_eq!(escape_untrusted(text, Shape::Lines), text);
    }

    #[test]
    fn bidirectional_overrides_and_separators_are_shown() {
        let text = "a\u{202e}b\u{2066}c\u{2028}d\u{200f}";
        assert_eq!(escape_untrusted(text, Shape::OneLine), r"a\u{202e}b\u{2066}c\u{2028}d\u{200f}");
    }

    fn failed(message: &str) -> EvalReport {
        EvalReport {
            split: Split::Eth,
            part: Part::Test,
            metric: MetricMode::Joint,
            seed: 3,
            scenes: 1,
            agents: 2,
            outcome: trajevo_eval::Outcome::Failed(trajevo_python::Failure {
                kind: trajevo_python::FailureKind::PythonError,
                message: message.into(),
            }),
            groups: Vec::new(),
            seconds: 0.1,
            queue_seconds: 0.0,
            ms_per_scene: None,
            cpu_seconds: None,
            import_cpu_seconds: None,
            wall_seconds: 0.0,
            output: "\x1b[2Jcleared\nminADE      0.0100 m\n".into(),
            output_bytes: 30,
            max_rss_kb: 0,
            from_cache: false,
            scene_seconds: Vec::new(),
            scene_cpu_seconds: Vec::new(),
            rounds: 0,
        }
    }

    #[test]
    fn reports_and_tables_escape_what_the_candidate_wrote() {
        let report = failed("boom\nminADE      0.0100 m\x1b]0;t\x07");
        let texts = [
            eval_report("h\x1b.py", &report),
            baselines_table(&["CVM"], &[vec![report.clone()]], MetricMode::Joint, Part::Test, 3),
        ];
        for text in &texts {
            assert!(!text.chars().any(|c| c.is_control() && c != '\n'), "{text}");
            let forged = |l: &str| l.trim_start().starts_with("minADE") && l.contains("0.0100");
            assert!(!text.lines().any(forged), "{text}");
        }
        assert!(texts[0].contains("  | minADE      0.0100 m"), "{}", texts[0]);
    }
}
