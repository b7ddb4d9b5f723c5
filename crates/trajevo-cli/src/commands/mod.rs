use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use trajevo_eval::Evaluator;
use trajevo_evolve::{RunRecord, RunSummary};
use trajevo_python::{ExecutorConfig, ForkServer, Limits};
use trajevo_types::TimeBudget;

use crate::ExitCode;
use crate::cli::{Cli, Command, DataDirArg, EvaluatorArgs};
use crate::exit::usage;

pub(crate) mod analyze;
mod baselines;
pub(crate) mod data;
mod doctor;
mod eval;
mod evolve;
mod export;
mod report;
mod sweep;

pub(crate) async fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Run(args) => evolve::run(args).await,
        Command::Resume(args) => evolve::resume(args).await,
        Command::MockLlm(args) => evolve::mock(args).await,
        Command::MockAnswer { seed } => evolve::mock_answer(seed),
        Command::Eval(args) => eval::run(args).await,
        Command::Analyze(args) => analyze::run(args).await,
        Command::Baselines(args) => baselines::run(args).await,
        Command::Data(cmd) => data::run(cmd).await,
        Command::Doctor { data, json, config } => doctor::run(&data_dir(&data), json, config.as_deref()).await,
        Command::Export { run_dir, out, fastest_within } => export::export(&run_dir, out, fastest_within),
        Command::Report { run_dir, data } => report::run(&run_dir, data).await,
        Command::Sweep(args) => sweep::run(args).await,
        Command::Time { file, split, part, data, time_ms_per_scene, timeout_s, json } => {
            let time = TimeLimit::from_flags(time_ms_per_scene, timeout_s, TimeBudget::default(), None)?;
            export::time(&file, split, part, &data_dir(&data), time, json).await
        }
    }
}

/// A run folder for `report` and `export`, read through [`RunRecord`].
pub(crate) fn run_record(dir: &std::path::Path) -> anyhow::Result<RunRecord> {
    Ok(RunRecord::load(dir)?)
}

/// The summary of a run folder that has one.
pub(crate) fn finished_summary(record: &RunRecord) -> anyhow::Result<&RunSummary> {
    record.summary.as_ref().ok_or_else(|| {
        let path = record.path.join(trajevo_evolve::SUMMARY_FILE);
        usage(format!("{}: not there yet (is this a finished `trajevo-rs run` folder?)", path.display()))
    })
}

/// The final best's code of a run folder that has one.
pub(crate) fn best_code(record: &RunRecord) -> anyhow::Result<String> {
    record.best_code().map_err(|e| usage(format!("{e} (is this a finished `trajevo-rs run` folder?)")))
}

/// `--data-dir`, else `$TRAJEVO_DATA`, else the `data/` folder of the checkout this binary was built in.
pub(crate) fn data_dir(arg: &DataDirArg) -> PathBuf {
    resolve_data_dir(arg.data_dir.clone())
}

/// The folder a run's data is read from and its files are named relative to (in the manifest):
/// the benchmark folder, or, on a custom dataset (whose entries are absolute once resolved),
/// `data.dir` when set, else `/`.
pub(crate) fn data_root(config: &trajevo_config::Config, explicit: Option<PathBuf>) -> PathBuf {
    match config.data.dataset {
        trajevo_config::Dataset::Benchmark => resolve_data_dir(explicit.or(config.data.dir.clone())),
        trajevo_config::Dataset::Custom => config.data.dir.clone().unwrap_or_else(|| PathBuf::from("/")),
    }
}

pub(crate) fn resolve_data_dir(explicit: Option<PathBuf>) -> PathBuf {
    explicit.or_else(|| std::env::var_os("TRAJEVO_DATA").map(PathBuf::from)).unwrap_or_else(|| {
        let checkout = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).ancestors().nth(2).expect("crates/<name>");
        checkout.join("data")
    })
}

/// A candidate's time limit: a per-scene budget (the default), or a fixed total whatever the scene
/// count (`--timeout-s`, or `evaluator.timeout_s` of a config written before budgets existed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum TimeLimit {
    Budget(TimeBudget),
    Fixed(f64),
}

impl TimeLimit {
    /// `base` with `--time-ms-per-scene` in it, unless `--timeout-s` (or the config's fixed
    /// `timeout_s`, `fixed`) overrides it; the flags are checked.
    pub(crate) fn from_flags(
        time_ms_per_scene: Option<f64>,
        timeout_s: Option<f64>,
        base: TimeBudget,
        fixed: Option<f64>,
    ) -> anyhow::Result<TimeLimit> {
        if let Some(t) = timeout_s.filter(|t| !(t.is_finite() && *t > 0.0)) {
            return Err(usage(format!("--timeout-s must be a positive number of seconds, not {t}")));
        }
        if let Some(ms) = time_ms_per_scene.filter(|ms| !(ms.is_finite() && *ms > 0.0)) {
            return Err(usage(format!("--time-ms-per-scene must be a positive number of milliseconds, not {ms}")));
        }
        Ok(match (timeout_s, time_ms_per_scene, fixed) {
            (Some(t), _, _) => TimeLimit::Fixed(t),
            (None, Some(ms), _) => {
                TimeLimit::Budget(TimeBudget { per_scene: Duration::from_secs_f64(ms / 1000.0), ..base })
            }
            (None, None, Some(t)) => TimeLimit::Fixed(t),
            (None, None, None) => TimeLimit::Budget(base),
        })
    }

    /// A config's `[evaluator]` time keys.
    pub(crate) fn of_config(ev: &trajevo_config::EvaluatorConfig) -> TimeLimit {
        match ev.timeout_s {
            Some(t) => TimeLimit::Fixed(t),
            None => TimeLimit::Budget(ev.time_budget()),
        }
    }

    /// `limits` under this time limit (the evaluator turns a budget into each run's timeout).
    pub(crate) fn apply(self, limits: Limits) -> Limits {
        match self {
            TimeLimit::Budget(budget) => Limits { timeout: budget.cap, budget: Some(budget), ..limits },
            TimeLimit::Fixed(t) => Limits { timeout: Duration::from_secs_f64(t), budget: None, ..limits },
        }
    }
}

/// An evaluator from the command-line options: the default per-scene budget, unless
/// `--time-ms-per-scene` or `--timeout-s` says otherwise.
pub(crate) fn evaluator(args: &EvaluatorArgs, max_workers: usize) -> anyhow::Result<Evaluator<ForkServer>> {
    let time = TimeLimit::from_flags(args.time_ms_per_scene, args.timeout_s, TimeBudget::default(), None)?;
    if args.memory_mb < 256 {
        return Err(usage(format!("--memory-mb {} is too small: numpy alone needs about 256 MiB", args.memory_mb)));
    }
    if args.workers == Some(0) {
        return Err(usage("--workers must be at least 1"));
    }
    let workers = args.workers.unwrap_or_else(|| cores().min(max_workers));
    build_evaluator(workers, time, args.memory_mb, args.seed, args.metric)
}

pub(crate) fn cores() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

/// The evaluator `report` and `sweep` score whole test parts with: one worker per core, the default
/// memory, the default per-scene budget and the joint metric (the published tables).
pub(crate) fn test_evaluator(seed: u32, metric: trajevo_metrics::MetricMode) -> anyhow::Result<Evaluator<ForkServer>> {
    let memory_mb = trajevo_types::defaults::MEMORY_MB;
    build_evaluator(cores(), TimeLimit::Budget(TimeBudget::default()), memory_mb, seed, metric)
}

/// The run's evaluator on `[evaluator] backend`: local workers, or Ray tasks (connected and every node
/// checked now; a cluster that cannot run candidates is a usage error, exit 2).
pub(crate) async fn backend_evaluator(
    ev: &trajevo_config::EvaluatorConfig,
) -> anyhow::Result<Evaluator<trajevo_ray::AnyExecutor>> {
    let time = TimeLimit::of_config(ev);
    let limits = time.apply(Limits { memory_bytes: ev.memory_mb << 20, seed: ev.rng_seed, ..Limits::default() });
    let executor = match ev.backend {
        trajevo_config::Backend::Local => {
            let program = std::env::current_exe().context("cannot locate the trajevo-rs binary to start workers")?;
            let mut config = ExecutorConfig::new(program);
            config.workers = ev.workers.unwrap_or_else(cores).max(1);
            trajevo_ray::AnyExecutor::Local(ForkServer::new(config))
        }
        trajevo_config::Backend::Ray => {
            let ray = ray_executor(&ev.ray_or_default()).await?;
            let c = ray.cluster();
            eprintln!(
                "Ray {}: {} node(s), {} CPUs; {} evaluation(s) in flight",
                c.ray_version,
                c.nodes.len(),
                c.cpus,
                trajevo_python::CandidateExecutor::workers(&ray)
            );
            trajevo_ray::AnyExecutor::Ray(Box::new(ray))
        }
    };
    Ok(Evaluator::new(executor, limits, ev.metric))
}

/// Connects to the cluster of `[evaluator.ray]`.
pub(crate) async fn ray_executor(r: &trajevo_config::RayConfig) -> anyhow::Result<trajevo_ray::RayExecutor> {
    let binary = match &r.binary {
        Some(b) => b.clone(),
        None => std::env::current_exe().context("cannot locate the trajevo-rs binary for the Ray nodes")?,
    };
    let options = trajevo_ray::RayOptions {
        cpus_per_task: r.cpus_per_task,
        max_in_flight: r.max_in_flight,
        max_retries: r.max_retries,
        warm_workers: r.warm_workers,
        ..trajevo_ray::RayOptions::new(r.address.clone(), binary)
    };
    trajevo_ray::RayExecutor::connect(&options).await.map_err(|e| usage(e.to_string()))
}

/// An evaluator whose workers are this very binary, started as `__worker`.
pub(crate) fn build_evaluator(
    workers: usize,
    time: TimeLimit,
    memory_mb: u64,
    seed: u32,
    metric: trajevo_metrics::MetricMode,
) -> anyhow::Result<Evaluator<ForkServer>> {
    let program = std::env::current_exe().context("cannot locate the trajevo-rs binary to start workers")?;
    let mut config = ExecutorConfig::new(program);
    config.workers = workers.max(1);
    let limits = time.apply(Limits { memory_bytes: memory_mb << 20, seed, ..Limits::default() });
    Ok(Evaluator::new(ForkServer::new(config), limits, metric))
}
