//! The run report of trajevo-rs: [`render`] turns a [`Report`] (what the CLI reads from a run folder
//! and computes on the held-out split) into one self-contained XHTML page with inline SVG plots: the
//! convergence of J, the best-index histograms, example scenes with their 20 predictions, the best
//! code and the figures. No network is needed to view it, and it parses as XML.

use std::fmt::Write;

/// One evaluated candidate, in evaluation order.
#[derive(Debug, Clone)]
pub struct Point {
    pub id: String,
    /// `seed`, `init`, `crossover` or `mutation`.
    pub origin: String,
    /// `None` for a failed candidate.
    pub objective: Option<f64>,
    /// Drawn by CGES as a mutation base.
    pub cges_pick: bool,
}

/// One example scene: observed tracks, true futures and the 20 predictions, all `[agents][steps]`.
#[derive(Debug, Clone)]
pub struct SceneView {
    pub title: String,
    pub observed: Vec<Vec<(f32, f32)>>,
    pub future: Vec<Vec<(f32, f32)>>,
    /// `[sample][agent][step]`.
    pub predictions: Vec<Vec<Vec<(f32, f32)>>>,
    /// The sample with the lowest ADE.
    pub best_sample: usize,
    /// The unit of positions (`m` on the benchmark).
    pub units: String,
}

/// A row of the figures table.
#[derive(Debug, Clone)]
pub struct Figure {
    pub name: String,
    pub min_ade: f64,
    pub min_fde: f64,
    /// Figures beside the objective (`docs/protocol.md`, Metrics), when the record has them.
    pub jade_jfde: Option<(f64, f64)>,
    /// Colliding (sample, pair)s over all of them, and colliding pairs at the selected sample.
    pub collision_rate: Option<f64>,
    pub collision_rate_selected: Option<f64>,
}

/// A table under its own heading and note: the post-hoc analysis (`trajevo-rs analyze`), when the run
/// folder has one.
#[derive(Debug, Clone)]
pub struct Section {
    pub title: String,
    pub note: String,
    pub headers: Vec<String>,
    pub rows: Vec<Vec<String>>,
}

#[derive(Debug, Clone)]
pub struct Report {
    pub title: String,
    pub facts: Vec<(String, String)>,
    pub points: Vec<Point>,
    pub best_counts: Vec<u64>,
    pub seed_counts: Vec<u64>,
    pub scenes: Vec<SceneView>,
    /// The best heuristic and the baselines on the held-out test split.
    pub figures: Vec<Figure>,
    pub failures: Vec<(String, u64)>,
    pub best_code: String,
    /// The analysis of `analysis.json`, shown with its label.
    pub analysis: Option<Section>,
    /// Seconds observed and predicted per scene (3.2 and 4.8 on the benchmark).
    pub horizon_s: (f64, f64),
}

const COLORS: [(&str, &str); 4] =
    [("seed", "#222222"), ("init", "#1f77b4"), ("crossover", "#2ca02c"), ("mutation", "#ff7f0e")];

fn color(origin: &str) -> &'static str {
    COLORS.iter().find(|(o, _)| *o == origin).map(|(_, c)| *c).unwrap_or("#888888")
}

/// Escapes text for XML.
pub fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// J of every candidate in evaluation order, coloured by operator, with the best-so-far line, CGES picks
/// ringed and failures marked along the top.
pub fn convergence_svg(points: &[Point]) -> String {
    let (w, h, left, top, bottom) = (720.0, 300.0, 60.0, 20.0, 40.0);
    let values: Vec<f64> = points.iter().filter_map(|p| p.objective).collect();
    let (lo, hi) = match (values.iter().cloned().reduce(f64::min), values.iter().cloned().reduce(f64::max)) {
        (Some(lo), Some(hi)) if hi > lo => (lo, hi),
        (Some(v), _) => (v - 0.1, v + 0.1),
        _ => (0.0, 1.0),
    };
    let pad = (hi - lo) * 0.08;
    let (lo, hi) = (lo - pad, hi + pad);
    let n = points.len().max(2) as f64;
    let x = |i: usize| left + (w - left - 20.0) * i as f64 / (n - 1.0);
    let y = |v: f64| top + (h - top - bottom) * (hi - v) / (hi - lo);
    let mut s = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" role="img"><title>Convergence of J</title>"#
    );
    let _ = write!(
        s,
        r##"<rect x="{left}" y="{top}" width="{}" height="{}" fill="#fafafa" stroke="#cccccc"/>"##,
        w - left - 20.0,
        h - top - bottom
    );
    for k in 0..=4 {
        let v = lo + (hi - lo) * k as f64 / 4.0;
        let _ = write!(
            s,
            r##"<text x="{}" y="{}" font-size="11" text-anchor="end" fill="#555555">{v:.3}</text>"##,
            left - 6.0,
            y(v) + 4.0
        );
    }
    let _ = write!(
        s,
        r##"<text x="{}" y="{}" font-size="12" text-anchor="middle" fill="#333333">candidates in evaluation order</text>"##,
        (w + left) / 2.0,
        h - 8.0
    );
    let _ = write!(
        s,
        r##"<text x="14" y="{}" font-size="12" fill="#333333" transform="rotate(-90 14 {})">J (lower is better)</text>"##,
        h / 2.0 + 40.0,
        h / 2.0 + 40.0
    );
    // Best so far.
    let mut best = f64::INFINITY;
    let mut path = String::new();
    for (i, p) in points.iter().enumerate() {
        if let Some(v) = p.objective {
            best = best.min(v);
        }
        if best.is_finite() {
            let _ = write!(path, "{}{:.1},{:.1} ", if path.is_empty() { "M" } else { "L" }, x(i), y(best));
        }
    }
    let _ = write!(s, r##"<path d="{path}" fill="none" stroke="#d62728" stroke-width="2"/>"##);
    for (i, p) in points.iter().enumerate() {
        match p.objective {
            Some(v) => {
                let _ = write!(
                    s,
                    r#"<circle cx="{:.1}" cy="{:.1}" r="4" fill="{}"><title>{} ({}): J {v:.4}</title></circle>"#,
                    x(i),
                    y(v),
                    color(&p.origin),
                    escape(&p.id),
                    p.origin
                );
                if p.cges_pick {
                    let _ = write!(
                        s,
                        r##"<circle cx="{:.1}" cy="{:.1}" r="7" fill="none" stroke="#9467bd" stroke-width="1.5"/>"##,
                        x(i),
                        y(v)
                    );
                }
            }
            None => {
                let _ = write!(
                    s,
                    r##"<text x="{:.1}" y="{}" font-size="12" text-anchor="middle" fill="#d62728">×<title>{} ({}): failed</title></text>"##,
                    x(i),
                    top + 12.0,
                    escape(&p.id),
                    p.origin
                );
            }
        }
    }
    // Legend.
    let mut lx = left + 10.0;
    for (origin, c) in COLORS {
        let _ = write!(
            s,
            r##"<circle cx="{lx}" cy="{}" r="4" fill="{c}"/><text x="{}" y="{}" font-size="11" fill="#333333">{origin}</text>"##,
            h - 26.0,
            lx + 8.0,
            h - 22.0
        );
        lx += 90.0;
    }
    let _ = write!(
        s,
        r##"<circle cx="{lx}" cy="{}" r="6" fill="none" stroke="#9467bd"/><text x="{}" y="{}" font-size="11" fill="#333333">CGES pick</text>"##,
        h - 26.0,
        lx + 10.0,
        h - 22.0
    );
    let _ = write!(
        s,
        r##"<line x1="{}" y1="{}" x2="{}" y2="{}" stroke="#d62728" stroke-width="2"/><text x="{}" y="{}" font-size="11" fill="#333333">best so far</text>"##,
        lx + 90.0,
        h - 26.0,
        lx + 110.0,
        h - 26.0,
        lx + 115.0,
        h - 22.0
    );
    let _ = write!(s, r##"<text x="{}" y="{}" font-size="11" fill="#d62728">× failed</text>"##, lx + 200.0, h - 22.0);
    s.push_str("</svg>");
    s
}

/// Which of the 20 samples won (lowest ADE) how often: the best heuristic next to the seed.
pub fn histogram_svg(best: &[u64], seed: &[u64]) -> String {
    let (w, h, left, top, bottom) = (720.0, 220.0, 50.0, 20.0, 40.0);
    let k = best.len().max(seed.len()).max(1);
    let max = best.iter().chain(seed).copied().max().unwrap_or(1).max(1) as f64;
    let slot = (w - left - 20.0) / k as f64;
    let bar = slot * 0.38;
    let y = |c: u64| top + (h - top - bottom) * (1.0 - c as f64 / max);
    let mut s = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" role="img"><title>Best-index histogram</title>"#
    );
    for i in 0..k {
        let x0 = left + slot * i as f64 + slot * 0.1;
        for (j, (counts, c)) in [(seed, "#999999"), (best, "#1f77b4")].into_iter().enumerate() {
            let v = counts.get(i).copied().unwrap_or(0);
            let _ = write!(
                s,
                r#"<rect x="{:.1}" y="{:.1}" width="{bar:.1}" height="{:.1}" fill="{c}"><title>sample {i}: {v} scenes</title></rect>"#,
                x0 + bar * j as f64,
                y(v),
                h - bottom - y(v)
            );
        }
        let _ = write!(
            s,
            r##"<text x="{:.1}" y="{}" font-size="10" text-anchor="middle" fill="#555555">{i}</text>"##,
            x0 + bar,
            h - bottom + 14.0
        );
    }
    let _ = write!(
        s,
        r##"<text x="{}" y="{}" font-size="12" text-anchor="middle" fill="#333333">sample index (scenes where it had the lowest ADE; grey: seed, blue: best)</text>"##,
        (w + left) / 2.0,
        h - 6.0
    );
    let _ = write!(
        s,
        r##"<text x="{}" y="{}" font-size="11" text-anchor="end" fill="#555555">{}</text>"##,
        left - 6.0,
        top + 4.0,
        max as u64
    );
    s.push_str("</svg>");
    s
}

/// One scene: observed tracks (solid), true futures (dashed), the 20 predictions (faint), the sample
/// with the lowest ADE highlighted.
pub fn scene_svg(scene: &SceneView) -> String {
    let size = 300.0;
    let all = scene.observed.iter().chain(&scene.future).flatten().chain(scene.predictions.iter().flatten().flatten());
    let (mut x0, mut x1, mut y0, mut y1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let span = (x1 - x0).max(y1 - y0).max(0.5) * 1.1;
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let px = |x: f32| (size / 2.0) + (x - cx) as f64 / span as f64 * size;
    let py = |y: f32| (size / 2.0) - (y - cy) as f64 / span as f64 * size;
    let line = |pts: &[(f32, f32)]| {
        pts.iter()
            .enumerate()
            .map(|(i, &(x, y))| format!("{}{:.1},{:.1}", if i == 0 { "M" } else { "L" }, px(x), py(y)))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let mut s = format!(
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{size}" height="{size}" viewBox="0 0 {size} {size}" role="img"><title>{}</title><rect width="{size}" height="{size}" fill="#ffffff" stroke="#cccccc"/>"##,
        escape(&scene.title)
    );
    for (k, sample) in scene.predictions.iter().enumerate() {
        if k == scene.best_sample {
            continue;
        }
        for (a, track) in sample.iter().enumerate() {
            let start = scene.observed[a].last().copied().unwrap_or_default();
            let mut pts = vec![start];
            pts.extend(track);
            let _ = write!(
                s,
                r##"<path d="{}" fill="none" stroke="#1f77b4" stroke-opacity="0.18" stroke-width="1"/>"##,
                line(&pts)
            );
        }
    }
    for (a, fut) in scene.future.iter().enumerate() {
        let start = scene.observed[a].last().copied().unwrap_or_default();
        let mut pts = vec![start];
        pts.extend(fut);
        let _ = write!(
            s,
            r##"<path d="{}" fill="none" stroke="#222222" stroke-width="1.5" stroke-dasharray="4 3"/>"##,
            line(&pts)
        );
        if let Some(best) = scene.predictions.get(scene.best_sample).and_then(|p| p.get(a)) {
            let mut pts = vec![start];
            pts.extend(best);
            let _ = write!(s, r##"<path d="{}" fill="none" stroke="#d62728" stroke-width="1.8"/>"##, line(&pts));
        }
    }
    for obs in &scene.observed {
        let _ = write!(s, r##"<path d="{}" fill="none" stroke="#2ca02c" stroke-width="2"/>"##, line(obs));
        if let Some(&(x, y)) = obs.last() {
            let _ = write!(s, r##"<circle cx="{:.1}" cy="{:.1}" r="2.5" fill="#2ca02c"/>"##, px(x), py(y));
        }
    }
    let _ = write!(s, r##"<text x="6" y="16" font-size="12" fill="#333333">{}</text>"##, escape(&scene.title));
    let _ = write!(
        s,
        r##"<text x="6" y="{}" font-size="10" fill="#777777">{:.1} {} across</text>"##,
        size - 6.0,
        span,
        escape(&scene.units)
    );
    s.push_str("</svg>");
    s
}

/// The whole page.
pub fn render(r: &Report) -> String {
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<!DOCTYPE html>
<html xmlns="http://www.w3.org/1999/xhtml" lang="en"><head><meta charset="utf-8"/><title>{title}</title>
<style>body{{font-family:system-ui,sans-serif;margin:24px;color:#222;max-width:1000px}}h1{{font-size:22px}}h2{{font-size:17px;margin-top:28px}}
table{{border-collapse:collapse}}td,th{{border:1px solid #ddd;padding:4px 10px;text-align:left;font-size:14px}}
pre{{background:#f6f6f6;padding:12px;overflow:auto;font-size:12px}}.grid{{display:flex;flex-wrap:wrap;gap:10px}}.legend{{font-size:13px;color:#555}}</style>
</head><body><h1>{title}</h1>
"#,
        title = escape(&r.title)
    );
    s.push_str("<table>");
    for (k, v) in &r.facts {
        let _ = write!(s, "<tr><th>{}</th><td>{}</td></tr>", escape(k), escape(v));
    }
    s.push_str("</table>\n<h2>Held-out test split: the best heuristic and the baselines</h2><table><tr><th>heuristic</th><th>minADE</th><th>minFDE</th><th>JADE/JFDE</th><th>collisions, all samples</th><th>collisions, selected sample</th></tr>");
    let pct = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{:.2}%", 100.0 * v));
    for f in &r.figures {
        let joint = f.jade_jfde.map_or_else(|| "-".to_string(), |(a, b)| format!("{a:.4}/{b:.4}"));
        let _ = write!(
            s,
            "<tr><td>{}</td><td>{:.4}</td><td>{:.4}</td><td>{joint}</td><td>{}</td><td>{}</td></tr>",
            escape(&f.name),
            f.min_ade,
            f.min_fde,
            pct(f.collision_rate),
            pct(f.collision_rate_selected)
        );
    }
    s.push_str("</table>");
    if let Some(a) = &r.analysis {
        s.push_str(&section(a));
    }
    s.push_str("\n<h2>Convergence</h2>");
    s.push_str(&convergence_svg(&r.points));
    s.push_str("\n<h2>Which of the 20 samples win</h2>");
    s.push_str(&histogram_svg(&r.best_counts, &r.seed_counts));
    let _ = write!(
        s,
        "\n<h2>Example scenes from the held-out split</h2><p class=\"legend\">green: observed {} s; dashed: true future {} s; faint blue: the 20 predictions; red: the prediction with the lowest ADE.</p><div class=\"grid\">",
        r.horizon_s.0, r.horizon_s.1
    );
    for scene in &r.scenes {
        s.push_str(&scene_svg(scene));
    }
    s.push_str("</div>\n<h2>Failures by kind</h2>");
    if r.failures.is_empty() {
        s.push_str("<p>none</p>");
    } else {
        s.push_str("<table><tr><th>kind</th><th>candidates</th></tr>");
        for (k, v) in &r.failures {
            let _ = write!(s, "<tr><td>{}</td><td>{v}</td></tr>", escape(k));
        }
        s.push_str("</table>");
    }
    let _ = write!(s, "\n<h2>The best heuristic</h2><pre>{}</pre>\n</body></html>\n", escape(&r.best_code));
    s
}

fn section(a: &Section) -> String {
    let mut s = format!("\n<h2>{}</h2><p><strong>{}</strong></p><table><tr>", escape(&a.title), escape(&a.note));
    for h in &a.headers {
        let _ = write!(s, "<th>{}</th>", escape(h));
    }
    s.push_str("</tr>");
    for row in &a.rows {
        s.push_str("<tr>");
        for cell in row {
            let _ = write!(s, "<td>{}</td>", escape(cell));
        }
        s.push_str("</tr>");
    }
    s.push_str("</table>");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn svgs_escape_and_close() {
        let points = vec![
            Point { id: "seed".into(), origin: "seed".into(), objective: Some(1.0), cges_pick: true },
            Point { id: "a<b".into(), origin: "init".into(), objective: None, cges_pick: false },
            Point { id: "c".into(), origin: "mutation".into(), objective: Some(0.5), cges_pick: false },
        ];
        let svg = convergence_svg(&points);
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>") && svg.contains("a&lt;b") && !svg.contains("a<b"));
        assert_eq!(svg.matches("<circle").count(), 2 + 1 + 5, "{svg}");
        let h = histogram_svg(&[3, 0, 1], &[4, 0, 0]);
        assert_eq!(h.matches("<rect").count(), 6);
        assert_eq!(escape("x < 1 & y > \"2\""), "x &lt; 1 &amp; y &gt; &quot;2&quot;");
    }

    #[test]
    fn a_section_shows_its_note_and_escapes_cells() {
        let a = Section {
            title: "Analysis".into(),
            note: "ANALYSIS: post-hoc".into(),
            headers: vec!["fitness".into(), "pick".into()],
            rows: vec![vec!["pooled".into(), "a<b".into()]],
        };
        let html = section(&a);
        assert!(html.contains("<strong>ANALYSIS: post-hoc</strong>") && html.contains("<td>a&lt;b</td>"), "{html}");
        assert_eq!(html.matches("<tr>").count(), 2);
    }
}
