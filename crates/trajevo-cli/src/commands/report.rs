//! `report RUN_DIR`: gathers what the report shows and writes `report.html`.

use std::collections::HashSet;
use std::path::Path;
use std::sync::Arc;

use anyhow::Context;
use trajevo_data::{Part, SceneSet};
use trajevo_eval::{BASELINES, EvalTarget};
use trajevo_evolve::RunSummary;
use trajevo_metrics::{MetricMode, score_batch};
use trajevo_python::{CandidateExecutor, Limits, ObsBatch, SAMPLES};
use trajevo_report::{Figure, Point, Report, SceneView, render};

use crate::ExitCode;
use crate::cli::DataDirArg;
use crate::exit::usage;

/// A J, or "-" when there is none yet.
fn j(value: Option<f64>) -> String {
    value.map_or("-".into(), |v| format!("{v:.4}"))
}

pub(crate) async fn run(run_dir: &Path, data: DataDirArg) -> anyhow::Result<ExitCode> {
    let read = |name: &str| {
        std::fs::read_to_string(run_dir.join(name)).map_err(|e| {
            usage(format!("{}: {e} (is this a finished `trajevo-rs run` folder?)", run_dir.join(name).display()))
        })
    };
    let summary: RunSummary = serde_json::from_str(&read("summary.json")?).context("summary.json is not readable")?;
    let config = trajevo_config::Config::load(&run_dir.join("config.toml")).map_err(|e| usage(e.to_string()))?;
    let best_code = read("best.py")?;
    let events: Vec<serde_json::Value> =
        read("events.jsonl")?.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();

    let picks: HashSet<String> = events
        .iter()
        .filter(|e| e["event"] == "cges")
        .flat_map(|e| e["picks"].as_array().cloned().unwrap_or_default())
        .filter_map(|p| p.as_str().map(str::to_string))
        .collect();
    let candidates: Vec<&serde_json::Value> = events.iter().filter(|e| e["event"] == "candidate").collect();
    let points = candidates
        .iter()
        .map(|c| Point {
            id: c["id"].as_str().unwrap_or("").to_string(),
            origin: c["origin"].as_str().unwrap_or("").to_string(),
            objective: c["summary"]["objective"].as_f64(),
            cges_pick: picks.contains(c["id"].as_str().unwrap_or("")),
        })
        .collect();
    let counts = |id: &str| -> Vec<u64> {
        candidates
            .iter()
            .find(|c| c["id"] == id)
            .and_then(|c| c["summary"]["best_index_counts"].as_array().cloned())
            .map(|a| a.iter().filter_map(|v| v.as_u64()).collect())
            .unwrap_or_default()
    };

    // The held-out test split: baselines next to the best, and example scenes.
    let root = super::resolve_data_dir(data.data_dir.or(config.data.dir.clone()));
    let split = summary.split;
    let test = trajevo_data::load_split(&root, split, Part::Test)?;
    let evaluator = super::build_evaluator(super::cores(), 120.0, 4096, config.evaluator.rng_seed, MetricMode::Joint)?;
    let target = EvalTarget::new(split, Part::Test, test.clone());
    let mut figures = vec![];
    if let (Some(a), Some(f)) = (summary.test_min_ade, summary.test_min_fde) {
        figures.push(Figure { name: format!("best ({})", summary.best_id), min_ade: a, min_fde: f });
    }
    for name in ["CVM", "CVM-S", "LinReg"] {
        let baseline = BASELINES.iter().find(|b| b.name == name).expect("shipped");
        if let Some(s) = evaluator.evaluate(baseline.source, &target).await?.summary {
            figures.push(Figure { name: name.into(), min_ade: s.min_ade, min_fde: s.min_fde });
        }
    }
    let chosen = example_scenes(&test);
    let scenes = predict(&evaluator, &best_code, &test, &chosen, config.evaluator.rng_seed).await?;

    let mut failures: Vec<(String, u64)> = summary.failures_by_kind.iter().map(|(k, v)| (k.clone(), *v)).collect();
    failures.sort();
    let report = Report {
        title: format!(
            "trajevo-rs run {}",
            run_dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
        ),
        facts: vec![
            ("status".into(), summary.status.clone()),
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
        ],
        points,
        best_counts: counts(&summary.best_id),
        seed_counts: counts("seed"),
        scenes,
        figures,
        failures,
        best_code,
        analysis: super::analyze::Analysis::load(run_dir)?.map(|a| super::analyze::section(&a)),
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
    for s in 0..set.len() {
        let (obs, fut, n) = (set.obs(s), set.fut(s), set.scenes[s].agents as usize);
        let mut turn = 0.0f32;
        let mut speed = 0.0f32;
        for a in 0..n {
            let (o, f) = (&obs[a * 16..a * 16 + 16], &fut[a * 24..a * 24 + 24]);
            let v0 = (o[14] - o[12], o[15] - o[13]);
            let v1 = (f[22] - f[20], f[23] - f[21]);
            speed += (v0.0.hypot(v0.1) + v1.0.hypot(v1.1)) / 2.0;
            let angle = (v0.0 * v1.1 - v0.1 * v1.0).atan2(v0.0 * v1.0 + v0.1 * v1.1).abs();
            if v0.0.hypot(v0.1) > 0.1 {
                turn = turn.max(angle);
            }
        }
        let mut nearest = f32::MAX;
        for a in 0..n {
            for b in a + 1..n {
                let (pa, pb) = (&obs[a * 16 + 14..a * 16 + 16], &obs[b * 16 + 14..b * 16 + 16]);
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
) -> anyhow::Result<Vec<SceneView>> {
    let indices: Vec<usize> = chosen.iter().map(|c| c.0).collect();
    let picked = set.select(&indices);
    let batch = Arc::new(ObsBatch::with_origins(picked.agent_counts(), picked.obs.clone(), picked.origins()));
    let limits = Limits { seed, ..Limits::default() };
    let execution = evaluator.executor().execute(code, &batch, &limits).await?;
    let Some(predictions) = execution.predictions else {
        anyhow::bail!("the best heuristic failed on the example scenes: {:?}", execution.outcome.failure);
    };
    let flat = predictions.as_slice();
    let scores = score_batch(flat, &picked.fut, &picked.agent_counts(), SAMPLES, MetricMode::Joint)?;
    let points = |v: &[f32], steps: usize, n: usize| -> Vec<Vec<(f32, f32)>> {
        (0..n).map(|a| (0..steps).map(|t| (v[(a * steps + t) * 2], v[(a * steps + t) * 2 + 1])).collect()).collect()
    };
    let mut views = Vec::new();
    let mut at = 0;
    for (i, &(s, label)) in chosen.iter().enumerate() {
        let n = picked.scenes[i].agents as usize;
        let block = &flat[at..at + SAMPLES * n * 24];
        at += SAMPLES * n * 24;
        views.push(SceneView {
            title: format!("{label}: scene {s}, {n} agents, minADE {:.2} m", scores[i].min_ade),
            observed: points(picked.obs(i), 8, n),
            future: points(picked.fut(i), 12, n),
            predictions: (0..SAMPLES).map(|k| points(&block[k * n * 24..(k + 1) * n * 24], 12, n)).collect(),
            best_sample: scores[i].best_index as usize,
        });
    }
    Ok(views)
}
