//! `report RUN_DIR`: gathers what the report shows and writes `report.html`.

use std::path::Path;
use std::sync::Arc;

use anyhow::Context;
use trajevo_data::{Part, SceneSet};
use trajevo_eval::{BASELINES, EvalTarget};
use trajevo_evolve::{CandidateRecord, GroupFigures, Origin, RunSummary};
use trajevo_metrics::{MetricMode, score_batch_len};
use trajevo_python::{CandidateExecutor, Limits, ObsBatch};
use trajevo_report::{Figure, GroupBars, Point, Report, SceneView, Section, SpeedDot, render};
use trajevo_types::{COORDS, SAMPLES};

use crate::ExitCode;
use crate::cli::DataDirArg;

/// An origin as the journal spells it.
fn origin_name(origin: Origin) -> String {
    serde_json::to_value(origin).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default()
}

/// A J, or "-" when there is none yet.
fn j(value: Option<f64>) -> String {
    value.map_or("-".into(), |v| format!("{v:.4}"))
}

/// The best by the run's fitness of each candidate family (seed, init, crossover, mutation) that has
/// figures per group.
fn family_bests<'a>(s: &RunSummary, candidates: &[&'a CandidateRecord]) -> Vec<(Origin, &'a CandidateRecord)> {
    [Origin::Seed, Origin::Init, Origin::Crossover, Origin::Mutation]
        .into_iter()
        .filter_map(|origin| {
            candidates
                .iter()
                .copied()
                .filter(|c| c.origin == origin && !c.groups.is_empty())
                .min_by(|a, b| a.fitness_value(s.fitness).total_cmp(&b.fitness_value(s.fitness)))
                .map(|c| (origin, c))
        })
        .collect()
}

/// Every scored candidate's J per training scene group, best fitness first.
fn every_candidate_section(s: &RunSummary, candidates: &[&CandidateRecord]) -> Option<Section> {
    if s.reference_groups.is_empty() {
        return None;
    }
    let mut scored: Vec<&&CandidateRecord> = candidates.iter().filter(|c| !c.groups.is_empty()).collect();
    scored.sort_by(|a, b| {
        a.fitness_value(s.fitness).total_cmp(&b.fitness_value(s.fitness)).then_with(|| a.id.cmp(&b.id))
    });
    let rows = scored
        .iter()
        .map(|c| {
            let mut row = vec![c.id.clone(), origin_name(c.origin), format!("{:.4}", c.fitness_value(s.fitness))];
            row.extend(s.reference_groups.iter().map(|r| {
                c.groups.iter().find(|g| g.group == r.group).map_or("-".into(), |g| format!("{:.4}", g.objective))
            }));
            row
        })
        .collect();
    let headers = ["candidate".to_string(), "origin".into(), format!("fitness ({})", s.fitness)]
        .into_iter()
        .chain(s.reference_groups.iter().map(|g| format!("{} J (CVM {:.4})", g.group, g.objective)))
        .collect();
    Some(Section {
        title: "Every candidate per training scene".into(),
        note: "J on each scene group of the fitness part, from the same evaluation as its fitness; best fitness first."
            .into(),
        headers,
        rows,
    })
}

/// Each candidate family's best by the run's fitness (and the final best): J / CVM's J per group.
fn group_bars(s: &RunSummary, candidates: &[&CandidateRecord]) -> Vec<GroupBars> {
    let ratios = |groups: &[GroupFigures]| -> Vec<Option<f64>> {
        s.reference_groups
            .iter()
            .map(|r| {
                groups
                    .iter()
                    .find(|g| g.group == r.group)
                    .filter(|_| r.objective > 0.0)
                    .map(|g| g.objective / r.objective)
            })
            .collect()
    };
    let mut bars: Vec<GroupBars> = family_bests(s, candidates)
        .into_iter()
        .map(|(origin, c)| GroupBars {
            label: format!("{} ({})", origin_name(origin), c.id),
            ratios: ratios(&c.groups),
        })
        .collect();
    if !s.best_groups.is_empty() {
        bars.push(GroupBars { label: format!("final best ({})", s.best_id), ratios: ratios(&s.best_groups) });
    }
    bars
}

/// Every scored candidate with a measured speed, the front, the best by fitness and the fastest
/// within 5% of it marked (from the summary, which computes them from the journal).
fn speed_dots(s: &RunSummary, candidates: &[&CandidateRecord]) -> Vec<SpeedDot> {
    let best = s.front.first().map(|p| p.id.as_str());
    candidates
        .iter()
        .filter(|c| c.summary().is_some())
        .filter_map(|c| {
            Some(SpeedDot {
                id: c.id.clone(),
                fitness: c.fitness_value(s.fitness),
                ms_per_scene: c.ms_per_scene?,
                on_front: s.front.iter().any(|p| p.id == c.id),
                best: best == Some(c.id.as_str()),
                fastest: s.fastest_within_5pct.as_ref().is_some_and(|p| p.id == c.id),
            })
        })
        .collect()
}

/// The finalists of the final pick: fitness, validation and test, the pick marked.
fn final_pick_section(s: &RunSummary) -> Option<Section> {
    let rule = s.final_pick.as_deref()?;
    let rows = s
        .finalists
        .iter()
        .map(|f| {
            vec![
                f.id.clone(),
                if f.picked { "final best".into() } else { String::new() },
                j(f.fitness_objective),
                j(f.fitness),
                match &f.validation_failure {
                    Some(e) => format!("failed: {e}"),
                    None => j(f.validation_objective),
                },
                j(f.validation),
                match (f.test_min_ade, f.test_min_fde) {
                    (Some(a), Some(b)) => format!("{a:.4} / {b:.4}"),
                    _ => "-".into(),
                },
                j(f.test_objective),
            ]
        })
        .collect();
    let how = if rule == "validation" {
        "the finalist of lowest validation value (the training scenes' val files, which no search decision saw)"
    } else {
        "the best by fitness (evolution.validation = \"none\")"
    };
    Some(Section {
        title: "Final pick: fitness, validation and test".into(),
        note: format!(
            "Fitness aggregation: {}. The final best is {how}; it was journaled before the test part was opened. The \
             other finalists' test figures are shown for comparison only: no decision used them.",
            s.fitness
        ),
        headers: [
            "candidate",
            "",
            "fitness J",
            &format!("fitness ({})", s.fitness),
            "validation J",
            "validation value",
            "test minADE / minFDE",
            "test J",
        ]
        .map(String::from)
        .to_vec(),
        rows,
    })
}

/// J on each training scene group: CVM, the best of each candidate family by the run's fitness, and
/// the final best, each with its ratio to CVM.
fn groups_section(s: &RunSummary, candidates: &[&CandidateRecord]) -> Option<Section> {
    if s.reference_groups.is_empty() {
        return None;
    }
    let cell = |groups: &[GroupFigures], name: &str| -> String {
        let reference = s.reference_groups.iter().find(|r| r.group == name);
        match (groups.iter().find(|g| g.group == name), reference) {
            (Some(g), Some(r)) if r.objective > 0.0 => {
                format!("{:.4} ({:.2}×)", g.objective, g.objective / r.objective)
            }
            (Some(g), _) => format!("{:.4}", g.objective),
            _ => "-".into(),
        }
    };
    let names: Vec<&str> = s.reference_groups.iter().map(|g| g.group.as_str()).collect();
    let row = |label: String, groups: &[GroupFigures]| -> Vec<String> {
        std::iter::once(label).chain(names.iter().map(|n| cell(groups, n))).collect()
    };
    let mut rows = vec![row("CVM (reference)".into(), &s.reference_groups)];
    for (origin, c) in family_bests(s, candidates) {
        rows.push(row(format!("best {}: {}", origin_name(origin), c.id), &c.groups));
    }
    if !s.best_groups.is_empty() {
        rows.push(row(format!("final best: {}", s.best_id), &s.best_groups));
    }
    let headers = std::iter::once("candidate".to_string())
        .chain(s.reference_groups.iter().map(|g| format!("{} ({} scenes)", g.group, g.scenes)))
        .collect();
    Some(Section {
        title: "Per training scene: J and its ratio to CVM".into(),
        note: format!(
            "The fitness part by scene group (the recording a data file belongs to). The held-out scene, {}, is in none \
             of them: a heuristic that is much worse than CVM on one of these may be worse on it too.",
            s.split
        ),
        headers,
        rows,
    })
}

pub(crate) async fn run(run_dir: &Path, data: DataDirArg) -> anyhow::Result<ExitCode> {
    let record = super::run_record(run_dir)?;
    let (config, summary) = (&record.config, super::finished_summary(&record)?);
    let best_code = super::best_code(&record)?;
    let picks = record.cges_picks();
    let candidates: Vec<&CandidateRecord> = record.candidates().collect();
    let points = candidates
        .iter()
        .map(|c| Point {
            id: c.id.clone(),
            origin: origin_name(c.origin),
            objective: c.summary().map(|s| s.objective),
            cges_pick: picks.contains(c.id.as_str()),
        })
        .collect();
    let counts = |id: &str| -> Vec<u64> {
        candidates
            .iter()
            .find(|c| c.id == id)
            .and_then(|c| c.summary())
            .map(|s| s.best_index_counts.clone())
            .unwrap_or_default()
    };

    // The held-out test split: baselines next to the best, and example scenes.
    let root = super::data_root(config, data.data_dir);
    let split = summary.split;
    let test = trajevo_evolve::load_part(config, &root, Part::Test)?;
    // The baselines under the run's own metric, so that the rows of the table compare.
    let evaluator = super::test_evaluator(config.evaluator.rng_seed, config.evaluator.metric)?;
    let target = EvalTarget::new(split, Part::Test, test.clone());
    let mut figures = vec![];
    if let (Some(a), Some(f)) = (summary.test_min_ade, summary.test_min_fde) {
        figures.push(Figure {
            name: format!("best ({})", summary.best_id),
            min_ade: a,
            min_fde: f,
            jade_jfde: summary.test_jade.zip(summary.test_jfde),
            collision_rate: summary.test_collision_rate,
            collision_rate_selected: summary.test_collision_rate_selected,
        });
    }
    for name in ["CVM", "CVM-S", "LinReg"] {
        let baseline = BASELINES.iter().find(|b| b.name == name).expect("shipped");
        let source = baseline.source_for(test.shape);
        if let Some(s) = evaluator.evaluate(&source, &target).await?.outcome.into_summary() {
            figures.push(Figure {
                name: name.into(),
                min_ade: s.min_ade,
                min_fde: s.min_fde,
                jade_jfde: s.jade.zip(s.jfde),
                collision_rate: s.collision_rate,
                collision_rate_selected: s.collision_rate_selected,
            });
        }
    }
    let chosen = example_scenes(&test);
    let units = config.data.units.as_str();
    let scenes = predict(&evaluator, &best_code, &test, &chosen, config.evaluator.rng_seed, units).await?;

    let mut failures: Vec<(String, u64)> = summary.failures_by_kind.iter().map(|(k, v)| (k.clone(), *v)).collect();
    failures.sort();
    let report = Report {
        title: format!(
            "trajevo-rs run {}",
            run_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
        ),
        facts: vec![
            ("status".into(), summary.status.to_string()),
            (
                "held-out split".into(),
                format!(
                    "{split} (fitness on {} {}, {} scenes; metric {})",
                    split, summary.fitness_part, summary.fitness_scenes, summary.metric
                ),
            ),
            ("seed J".into(), j(summary.seed_objective)),
            ("best J".into(), format!("{} ({})", j(summary.best_objective), summary.best_id)),
            ("candidates".into(), format!("{} in {} generation(s)", summary.evaluations, summary.generations)),
            (
                "LLM".into(),
                format!(
                    "{} calls, {} retries, {} tokens, ${:.4}",
                    summary.llm_calls,
                    summary.retries,
                    summary.prompt_tokens + summary.completion_tokens,
                    summary.cost_usd
                ),
            ),
            (
                "provider".into(),
                match config.llm.provider {
                    trajevo_config::Provider::Mock => "the built-in mock LLM (a demo, not a real model)".to_string(),
                    trajevo_config::Provider::Offline => "none: the offline control".to_string(),
                    trajevo_config::Provider::Command => {
                        format!("command {:?}", config.llm.command.as_ref().map(|c| c.argv.clone()).unwrap_or_default())
                    }
                    trajevo_config::Provider::Openai => format!("{} at {}", config.llm.model, config.llm.base_url),
                    trajevo_config::Provider::Anthropic => {
                        format!("{} at {} (Anthropic Messages API)", config.llm.model, config.llm.base_url)
                    }
                },
            ),
            ("wall time".into(), format!("{:.1} s", summary.wall_seconds)),
            (
                "scenes".into(),
                format!(
                    "{} observed + {} predicted frames at {} frames per second, positions in {units}",
                    config.data.obs_len, config.data.pred_len, config.data.frame_rate
                ),
            ),
        ],
        points,
        best_counts: counts(&summary.best_id),
        seed_counts: counts("seed"),
        scenes,
        figures,
        failures,
        best_code,
        sections: [
            final_pick_section(summary),
            groups_section(summary, &candidates),
            every_candidate_section(summary, &candidates),
        ]
        .into_iter()
        .flatten()
        .collect(),
        speed: speed_dots(summary, &candidates),
        groups: summary.reference_groups.iter().map(|g| g.group.clone()).collect(),
        group_bars: group_bars(summary, &candidates),
        analysis: super::analyze::Analysis::load(run_dir)?.map(|a| super::analyze::section(&a)),
        horizon_s: (
            config.data.obs_len as f64 / config.data.frame_rate,
            config.data.pred_len as f64 / config.data.frame_rate,
        ),
    };
    let out = run_dir.join("report.html");
    std::fs::write(&out, render(&report)).with_context(|| format!("cannot write {}", out.display()))?;
    println!("{}", out.display());
    Ok(ExitCode::SUCCESS)
}

/// Two scenes each of nearly straight walking, turning, and close interaction (distinct scenes).
fn example_scenes(set: &SceneSet) -> Vec<(usize, &'static str)> {
    let mut straight = Vec::new();
    let mut turning = Vec::new();
    let mut close = Vec::new();
    let (obs_floats, fut_floats) = (set.shape.obs_floats(), set.shape.fut_floats());
    for s in 0..set.len() {
        let (obs, fut, n) = (set.obs(s), set.fut(s), set.scenes[s].agents as usize);
        let mut turn = 0.0f32;
        let mut speed = 0.0f32;
        for a in 0..n {
            let (o, f) = (&obs[a * obs_floats..(a + 1) * obs_floats], &fut[a * fut_floats..(a + 1) * fut_floats]);
            // The last step of the observation, and of the future.
            let step = |track: &[f32]| {
                let n = track.len();
                let (last, before) = (n - COORDS, n - 2 * COORDS);
                (track[last] - track[before], track[last + 1] - track[before + 1])
            };
            let (v0, v1) = (step(o), step(f));
            speed += (v0.0.hypot(v0.1) + v1.0.hypot(v1.1)) / 2.0;
            let angle = (v0.0 * v1.1 - v0.1 * v1.0).atan2(v0.0 * v1.0 + v0.1 * v1.1).abs();
            if v0.0.hypot(v0.1) > 0.1 {
                turn = turn.max(angle);
            }
        }
        let mut nearest = f32::MAX;
        for a in 0..n {
            for b in a + 1..n {
                let last = |agent: usize| &obs[(agent + 1) * obs_floats - COORDS..(agent + 1) * obs_floats];
                let (pa, pb) = (last(a), last(b));
                nearest = nearest.min((pa[0] - pb[0]).hypot(pa[1] - pb[1]));
            }
        }
        if speed / n as f32 > 0.2 {
            straight.push((turn, s));
            turning.push((-turn, s));
        }
        if n >= 3 {
            close.push((nearest, s));
        }
    }
    let mut out: Vec<(usize, &'static str)> = Vec::new();
    for (list, label) in [(&mut straight, "straight"), (&mut turning, "turning"), (&mut close, "interacting")] {
        list.sort_by(|a, b| a.0.total_cmp(&b.0));
        let fresh: Vec<usize> =
            list.iter().map(|&(_, s)| s).filter(|s| !out.iter().any(|(o, _)| o == s)).take(2).collect();
        out.extend(fresh.into_iter().map(|s| (s, label)));
    }
    out
}

async fn predict(
    evaluator: &trajevo_eval::Evaluator<trajevo_python::ForkServer>,
    code: &str,
    set: &SceneSet,
    chosen: &[(usize, &'static str)],
    seed: u32,
    units: &str,
) -> anyhow::Result<Vec<SceneView>> {
    let indices: Vec<usize> = chosen.iter().map(|c| c.0).collect();
    let picked = set.select(&indices);
    let batch =
        Arc::new(ObsBatch::shaped(picked.shape, picked.agent_counts(), picked.obs.clone(), Some(picked.origins())));
    // The evaluator's limits (its per-scene budget) for these few scenes.
    let limits = Limits { seed, ..evaluator.limits().for_scenes(indices.len()) };
    let execution = evaluator.executor().execute(code, &batch, &limits).await?;
    let Some(predictions) = execution.predictions else {
        anyhow::bail!("the best heuristic failed on the example scenes: {:?}", execution.outcome.failure);
    };
    let flat = predictions.as_slice();
    let (obs_len, fut_len, fut_floats) = (picked.shape.obs_len, picked.shape.fut_len, picked.shape.fut_floats());
    let scores = score_batch_len(flat, &picked.fut, &picked.agent_counts(), SAMPLES, fut_len, MetricMode::Joint)?;
    let points = |v: &[f32], steps: usize, n: usize| -> Vec<Vec<(f32, f32)>> {
        let at = |a: usize, t: usize| (a * steps + t) * COORDS;
        (0..n).map(|a| (0..steps).map(|t| (v[at(a, t)], v[at(a, t) + 1])).collect()).collect()
    };
    let mut views = Vec::new();
    let mut at = 0;
    for (i, &(s, label)) in chosen.iter().enumerate() {
        let n = picked.scenes[i].agents as usize;
        let block = &flat[at..at + SAMPLES * n * fut_floats];
        at += SAMPLES * n * fut_floats;
        views.push(SceneView {
            title: format!("{label}: scene {s}, {n} agents, minADE {:.2} {units}", scores[i].min_ade),
            observed: points(picked.obs(i), obs_len, n),
            future: points(picked.fut(i), fut_len, n),
            predictions: (0..SAMPLES)
                .map(|k| points(&block[k * n * fut_floats..(k + 1) * n * fut_floats], fut_len, n))
                .collect(),
            best_sample: scores[i].best_index as usize,
            units: units.to_string(),
        });
    }
    Ok(views)
}
