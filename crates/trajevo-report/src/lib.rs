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
    /// Tables after the test figures: the final pick, the figures per scene group.
    pub sections: Vec<Section>,
    /// Every scored candidate's fitness and speed (the plot of fitness against speed).
    pub speed: Vec<SpeedDot>,
    /// The training scene groups and each family's best relative to CVM on them (the per-scene plot).
    pub groups: Vec<String>,
    pub group_bars: Vec<GroupBars>,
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

/// A plot's frame: the opening `<svg>` with its title, the plot area, and labels on the y axis at
/// `ticks` (value, its y position), written with `decimals` decimals.
fn frame(
    title: &str,
    (w, h, left, top, bottom): (f64, f64, f64, f64, f64),
    ticks: &[(f64, f64)],
    decimals: usize,
) -> String {
    let mut s = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" role="img"><title>{title}</title>"#
    );
    let _ = write!(
        s,
        r##"<rect x="{left}" y="{top}" width="{}" height="{}" fill="#fafafa" stroke="#cccccc"/>"##,
        w - left - 20.0,
        h - top - bottom
    );
    for (v, y) in ticks {
        let _ = write!(
            s,
            r##"<text x="{}" y="{}" font-size="11" text-anchor="end" fill="#555555">{v:.decimals$}</text>"##,
            left - 6.0,
            y + 4.0
        );
    }
    s
}

/// One bar group of the per-scene plot: a candidate (a family's best) and its J / CVM's J on each
/// scene group, in the order of the plot's groups (`None`: no figure there).
#[derive(Debug, Clone)]
pub struct GroupBars {
    pub label: String,
    pub ratios: Vec<Option<f64>>,
}

/// J / CVM's J per training scene group for each candidate family's best: bars around the 1.0 line
/// (CVM), one colour per family, one cluster per group.
pub fn groups_svg(groups: &[String], bars: &[GroupBars]) -> String {
    let (w, h, left, top, bottom) = (720.0, 260.0, 60.0, 20.0, 56.0);
    let values: Vec<f64> =
        bars.iter().flat_map(|b| b.ratios.iter().flatten().copied()).filter(|v| v.is_finite()).collect();
    let hi = values.iter().copied().fold(1.2_f64, f64::max) * 1.05;
    let y = |v: f64| top + (h - top - bottom) * (hi - v) / hi;
    let cluster = (w - left - 20.0) / groups.len().max(1) as f64;
    let bar = cluster * 0.8 / bars.len().max(1) as f64;
    let ticks: Vec<(f64, f64)> = (0..=4).map(|k| hi * k as f64 / 4.0).map(|v| (v, y(v))).collect();
    let mut s = frame("J relative to CVM per training scene", (w, h, left, top, bottom), &ticks, 2);
    let _ = write!(
        s,
        r##"<line x1="{left}" x2="{}" y1="{:.1}" y2="{:.1}" stroke="#222222" stroke-dasharray="4 3"/>"##,
        w - 20.0,
        y(1.0),
        y(1.0)
    );
    let palette = ["#222222", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b"];
    for (gi, g) in groups.iter().enumerate() {
        let x0 = left + cluster * gi as f64 + cluster * 0.1;
        let _ = write!(
            s,
            r##"<text x="{:.1}" y="{}" font-size="11" text-anchor="middle" fill="#333333">{}</text>"##,
            x0 + cluster * 0.4,
            h - bottom + 14.0,
            escape(g)
        );
        for (bi, b) in bars.iter().enumerate() {
            if let Some(v) = b.ratios.get(gi).copied().flatten().filter(|v| v.is_finite()) {
                let _ = write!(
                    s,
                    r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{}"><title>{}: {} {v:.3} × CVM</title></rect>"##,
                    x0 + bar * bi as f64,
                    y(v),
                    bar * 0.9,
                    (y(0.0) - y(v)).max(0.0),
                    palette[bi % palette.len()],
                    escape(&b.label),
                    escape(g)
                );
            }
        }
    }
    for (bi, b) in bars.iter().enumerate() {
        let x = left + 150.0 * (bi % 4) as f64;
        let yy = h - 22.0 + 12.0 * (bi / 4) as f64;
        let _ = write!(
            s,
            r##"<rect x="{x:.1}" y="{:.1}" width="10" height="10" fill="{}"/><text x="{:.1}" y="{yy:.1}" font-size="11" fill="#333333">{}</text>"##,
            yy - 9.0,
            palette[bi % palette.len()],
            x + 14.0,
            escape(&b.label)
        );
    }
    s.push_str("</svg>");
    s
}

/// A scored candidate on the speed plot.
#[derive(Debug, Clone)]
pub struct SpeedDot {
    pub id: String,
    pub fitness: f64,
    /// Measured ms of CPU per fitness scene.
    pub ms_per_scene: f64,
    pub on_front: bool,
    pub best: bool,
    /// The fastest within 5% of the best fitness.
    pub fastest: bool,
}

/// Fitness against measured ms per scene (log scale): every scored candidate, the front joined by a
/// line, the best and the fastest within 5% of it marked and named.
pub fn speed_svg(dots: &[SpeedDot]) -> String {
    let (w, h, left, top, bottom) = (720.0, 300.0, 60.0, 20.0, 40.0);
    let finite: Vec<&SpeedDot> =
        dots.iter().filter(|d| d.fitness.is_finite() && d.ms_per_scene.is_finite() && d.ms_per_scene > 0.0).collect();
    let range = |v: Vec<f64>, pad: f64| match (v.iter().cloned().reduce(f64::min), v.iter().cloned().reduce(f64::max)) {
        (Some(lo), Some(hi)) if hi > lo => (lo - (hi - lo) * pad, hi + (hi - lo) * pad),
        (Some(v), _) => (v - 0.1, v + 0.1),
        _ => (0.0, 1.0),
    };
    let (lo, hi) = range(finite.iter().map(|d| d.fitness).collect(), 0.08);
    let (xlo, xhi) = range(finite.iter().map(|d| d.ms_per_scene.log10()).collect(), 0.05);
    let x = |ms: f64| left + (w - left - 20.0) * (ms.log10() - xlo) / (xhi - xlo);
    let y = |v: f64| top + (h - top - bottom) * (hi - v) / (hi - lo);
    let ticks: Vec<(f64, f64)> = (0..=4).map(|k| lo + (hi - lo) * k as f64 / 4.0).map(|v| (v, y(v))).collect();
    let mut s = frame("Fitness against speed", (w, h, left, top, bottom), &ticks, 3);
    for k in 0..=4 {
        let ms = 10f64.powf(xlo + (xhi - xlo) * k as f64 / 4.0);
        let _ = write!(
            s,
            r##"<text x="{}" y="{}" font-size="11" text-anchor="middle" fill="#555555">{ms:.2}</text>"##,
            x(ms),
            h - bottom + 14.0
        );
    }
    let _ = write!(
        s,
        r##"<text x="{}" y="{}" font-size="12" text-anchor="middle" fill="#333333">ms of CPU per fitness scene (log scale, measured)</text>"##,
        (w + left) / 2.0,
        h - 8.0
    );
    let _ = write!(
        s,
        r##"<text x="14" y="{}" font-size="12" fill="#333333" transform="rotate(-90 14 {})">fitness (lower is better)</text>"##,
        h / 2.0 + 50.0,
        h / 2.0 + 50.0
    );
    let mut front: Vec<&&SpeedDot> = finite.iter().filter(|d| d.on_front).collect();
    front.sort_by(|a, b| a.ms_per_scene.total_cmp(&b.ms_per_scene));
    let path: Vec<String> = front.iter().map(|d| format!("{:.1},{:.1}", x(d.ms_per_scene), y(d.fitness))).collect();
    if path.len() > 1 {
        let _ =
            write!(s, r##"<polyline points="{}" fill="none" stroke="#d62728" stroke-width="1.5"/>"##, path.join(" "));
    }
    for d in &finite {
        let fill = if d.on_front { "#d62728" } else { "#888888" };
        let _ = write!(
            s,
            r##"<circle cx="{:.1}" cy="{:.1}" r="3.5" fill="{fill}"><title>{}: {:.4}, {:.3} ms/scene</title></circle>"##,
            x(d.ms_per_scene),
            y(d.fitness),
            escape(&d.id),
            d.fitness,
            d.ms_per_scene
        );
        for (mark, label, dy) in [(d.best, "best", -8.0), (d.fastest, "fastest within 5%", 14.0)] {
            if mark {
                let _ = write!(
                    s,
                    r##"<circle cx="{:.1}" cy="{:.1}" r="7" fill="none" stroke="#222222"/><text x="{:.1}" y="{:.1}" font-size="11" fill="#222222">{label}: {}</text>"##,
                    x(d.ms_per_scene),
                    y(d.fitness),
                    x(d.ms_per_scene) + 9.0,
                    y(d.fitness) + dy,
                    escape(&d.id)
                );
            }
        }
    }
    s.push_str("</svg>");
    s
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
    let ticks: Vec<(f64, f64)> = (0..=4).map(|k| lo + (hi - lo) * k as f64 / 4.0).map(|v| (v, y(v))).collect();
    let mut s = frame("Convergence of J", (w, h, left, top, bottom), &ticks, 3);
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
    for t in &r.sections {
        s.push_str(&section(t));
    }
    if let Some(a) = &r.analysis {
        s.push_str(&section(a));
    }
    if !r.group_bars.is_empty() {
        s.push_str("\n<h2>Per training scene, relative to CVM</h2><p class=\"legend\">J of each candidate family's best (by the run's fitness) divided by CVM's J on each training scene group; below the dashed line is better than CVM. The held-out scene is none of these.</p>");
        s.push_str(&groups_svg(&r.groups, &r.group_bars));
    }
    if !r.speed.is_empty() {
        s.push_str("\n<h2>Fitness against speed</h2><p class=\"legend\">red: the front (no other candidate is both better and faster); ringed: the best by fitness and the fastest within 5% of it (<code>trajevo-rs export --fastest-within 5%</code>). Speeds are the candidate's CPU time per scene (every CPU second of its process, its import included), measured by the worker, outside the candidate: load on the machine barely changes them.</p>");
        s.push_str(&speed_svg(&r.speed));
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
