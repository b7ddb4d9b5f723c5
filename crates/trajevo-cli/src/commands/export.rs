//! `export` (a run's best heuristic as a standalone module) and `time` (its inference time).

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde_json::json;
use trajevo_data::{Part, Split};
use trajevo_eval::{EvalTarget, Evaluator};
use trajevo_python::{ExecutorConfig, ForkServer, Limits};
use trajevo_types::{COORDS, SAMPLES};

use crate::ExitCode;
use crate::exit::{CANDIDATE_FAILED, usage};
use crate::render;

pub(crate) fn export(run_dir: &Path, out: Option<PathBuf>, fastest_within: Option<f64>) -> anyhow::Result<ExitCode> {
    let record = super::run_record(run_dir)?;
    let mut summary = super::finished_summary(&record)?.clone();
    let mut code = super::best_code(&record)?;
    let mut chosen = String::new();
    if let Some(margin) = fastest_within {
        // The fastest within the margin of the best fitness, over every scored candidate.
        let scored: Vec<&trajevo_evolve::CandidateRecord> =
            record.candidates().filter(|c| c.summary().is_some()).collect();
        let points: Vec<trajevo_evolve::pareto::Point> = scored
            .iter()
            .map(|c| trajevo_evolve::pareto::Point {
                fitness: c.fitness_value(summary.fitness),
                ms_per_scene: c.ms_per_scene,
            })
            .collect();
        let i = trajevo_evolve::pareto::fastest_within(&points, margin)
            .ok_or_else(|| usage(format!("{}: no candidate scored; nothing to export", run_dir.display())))?;
        let c = scored[i];
        let path = run_dir.join("candidates").join(format!("{}.py", c.id));
        code = std::fs::read_to_string(&path).map_err(|e| usage(format!("cannot read {}: {e}", path.display())))?;
        if !c.code_hash.as_deref().is_some_and(|h| trajevo_evolve::is_hash_of(h, &code)) {
            return Err(usage(format!("{} is not the code the run scored as {}", path.display(), c.id)));
        }
        let s = c.summary().expect("scored");
        chosen = format!(
            "Chosen:    the fastest candidate within {:.1}% of the best fitness: {} at {} ms per fitness scene \
             (the final best, {}, {})\n",
            margin * 100.0,
            c.id,
            c.ms_per_scene.map_or("not measured".into(), |m| format!("{m:.3}")),
            summary.best_id,
            scored
                .iter()
                .find(|p| p.id == summary.best_id)
                .and_then(|p| p.ms_per_scene)
                .map_or("speed not measured".into(), |m| format!("{m:.3} ms per scene"))
        ) + "\n";
        if c.id != summary.best_id {
            // Its own fitness figures; the test part was scored for the final best (and finalists) only.
            let test = summary.finalists.iter().find(|f| f.id == c.id);
            summary.best_id = c.id.clone();
            summary.best_objective = Some(s.objective);
            summary.best_min_ade = Some(s.min_ade);
            summary.best_min_fde = Some(s.min_fde);
            summary.test_min_ade = test.and_then(|t| t.test_min_ade);
            summary.test_min_fde = test.and_then(|t| t.test_min_fde);
        }
    }
    let rng_seed = record.config.evaluator.rng_seed;
    let data = &record.config.data;
    let (obs_len, fut_len, units) = (data.obs_len, data.pred_len, data.units.as_str());
    let f = |v: Option<f64>| v.map(|v| format!("{v:.4}")).unwrap_or_else(|| "not measured".into());
    let header = format!(
        "\"\"\"Trajectory-prediction heuristic evolved by trajevo-rs {version}.\n\n\
         Run:       {run} ({status}), candidate {id}\n\
         Held out:  {split} (never seen during the search)\n\
         Fitness:   {split} {part}, {scenes} scenes, metric {metric}: J {j}, minADE {ade}, minFDE {fde}\n\
         Test:      {split} test: minADE {tade}, minFDE {tfde} (scored once, at the end of the run)\n\
         Seed J:    {seed_j} (the heuristic the search started from)\n\
         Protocol:  predict_trajectory(trajectory [N, {obs_len}, {COORDS}] float32, absolute positions ({units}))\n\
         \x20          -> [{SAMPLES}, N, {fut_len}, {COORDS}]: {SAMPLES} futures of the whole scene; numpy's global RNG was reset with\n\
         \x20          np.random.seed({rng_seed}) before every scene; joint best-of-{SAMPLES}, J = 0.6 minADE + 0.4 minFDE.\n\n\
         {chosen}\
         Usage:     from <this module> import predict_trajectory\n\"\"\"\n\n",
        version = env!("CARGO_PKG_VERSION"),
        run = run_dir.display(),
        status = summary.status,
        id = summary.best_id,
        split = summary.split,
        part = summary.fitness_part,
        scenes = summary.fitness_scenes,
        metric = summary.metric,
        j = f(summary.best_objective),
        ade = f(summary.best_min_ade),
        fde = f(summary.best_min_fde),
        tade = f(summary.test_min_ade),
        tfde = f(summary.test_min_fde),
        seed_j = f(summary.seed_objective),
    );
    let name =
        run_dir.file_name().map(|n| n.to_string_lossy().replace(['-', '.'], "_")).unwrap_or_else(|| "run".into());
    let out = out.unwrap_or_else(|| PathBuf::from(format!("trajevo_{}_{name}.py", summary.split)));
    std::fs::write(&out, format!("{header}{code}")).with_context(|| format!("cannot write {}", out.display()))?;
    println!("{}", out.display());
    Ok(ExitCode::SUCCESS)
}

pub(crate) async fn time(
    file: &Path,
    split: Split,
    part: Part,
    data_dir: &Path,
    time: super::TimeLimit,
    as_json: bool,
) -> anyhow::Result<ExitCode> {
    let source = std::fs::read_to_string(file).map_err(|e| usage(format!("cannot read {}: {e}", file.display())))?;
    let target = EvalTarget::new(split, part, trajevo_data::load_split(data_dir, split, part)?);
    let program = std::env::current_exe().context("cannot locate the trajevo-rs binary")?;
    let mut config = ExecutorConfig::new(program);
    config.workers = 1;
    let limits = time.apply(Limits { time_scenes: true, ..Limits::default() });
    let evaluator = Evaluator::new(ForkServer::new(config), limits, Default::default());
    let report = evaluator.evaluate(&source, &target).await.context("timing failed")?;
    if let Some(f) = report.failure() {
        eprintln!("error: the heuristic failed: {}", render::one_line(f));
        return Ok(ExitCode::from(CANDIDATE_FAILED));
    }
    // The worker times every committed scene itself; anything else is an evaluator fault, not a panic.
    let (cpu_times, wall_times) = (report.scene_cpu_seconds.clone(), report.scene_seconds.clone());
    if cpu_times.len() != target.scenes.len() || wall_times.len() != target.scenes.len() {
        anyhow::bail!(
            "timing failed: {} of {} scenes were timed; this is an evaluator problem",
            cpu_times.len().min(wall_times.len()),
            target.scenes.len()
        );
    }
    let (Some(ranked), Some(import_s)) = (report.ms_per_scene, report.import_cpu_seconds) else {
        anyhow::bail!("timing failed: the candidate's CPU time was not measured; this is an evaluator problem");
    };
    let cpu = Stats::of(cpu_times);
    let wall = Stats::of(wall_times);
    let agents = target.scenes.total_agents() as f64 / target.scenes.len() as f64;
    let scenes = target.scenes.len();
    if as_json {
        let v = json!({
            "heuristic": file.display().to_string(), "split": split.name(), "part": part.name(), "scenes": scenes,
            "mean_agents": agents, "ms_per_scene": ranked, "import_ms": import_s * 1e3,
            "cpu_seconds": report.cpu_seconds, "wall_seconds": report.wall_seconds,
            "median_ms": cpu.median, "p95_ms": cpu.p95, "mean_ms": cpu.mean, "max_ms": cpu.max,
            "wall_median_ms": wall.median, "wall_p95_ms": wall.p95, "wall_mean_ms": wall.mean, "wall_max_ms": wall.max,
        });
        println!("{v}");
    } else {
        println!("heuristic   {}", render::one_line(file.display()));
        println!(
            "scenes      {scenes} ({split} {part}, {agents:.1} agents on average), one per round, numpy reseeded per scene"
        );
        println!(
            "ranked      {ranked:.3} ms of CPU per scene: every CPU second of its process over the scenes (its import \
             {:.1} ms, its calls, its threads), what the speed objective ranks",
            import_s * 1e3
        );
        println!(
            "per call    median {:.3} ms, p95 {:.3} ms, mean {:.3} ms, max {:.3} ms of CPU",
            cpu.median, cpu.p95, cpu.mean, cpu.max
        );
        println!(
            "wall clock  median {:.3} ms, p95 {:.3} ms, mean {:.3} ms, max {:.3} ms (the machine's load shows here)",
            wall.median, wall.p95, wall.mean, wall.max
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Quantiles of per-scene times, in ms.
struct Stats {
    median: f64,
    p95: f64,
    mean: f64,
    max: f64,
}

impl Stats {
    /// Of at least one time, in seconds.
    fn of(mut times: Vec<f64>) -> Stats {
        times.sort_by(f64::total_cmp);
        let pick = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize] * 1e3;
        let mean = times.iter().sum::<f64>() / times.len() as f64 * 1e3;
        Stats { median: pick(0.5), p95: pick(0.95), mean, max: pick(1.0) }
    }
}
