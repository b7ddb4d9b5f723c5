use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use trajevo_data::{Part, Split};
use trajevo_metrics::MetricMode;
use trajevo_types::defaults;

#[derive(Debug, Parser)]
#[command(name = "trajevo-rs", version, about = "Discover trajectory-prediction heuristics with LLM-driven evolution")]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub(crate) enum Command {
    /// Evolve a heuristic for one held-out split, as the config says (the main job).
    Run(RunArgs),
    /// Continue a stopped or crashed run without repeating any journaled LLM call or evaluation.
    Resume(ResumeArgs),
    /// Serve the mock LLM (OpenAI-compatible) on localhost, for demos and tests.
    MockLlm(MockArgs),
    /// Answer one `provider = "command"` request (JSON on stdin) from the mock's strategy pool.
    #[command(hide = true)]
    MockAnswer {
        #[arg(long)]
        seed: Option<u64>,
    },
    /// Score one heuristic file on a benchmark split.
    Eval(EvalArgs),
    /// Score every shipped baseline on the five ETH-UCY splits and SDD.
    Baselines(BaselinesArgs),
    /// One evolution per held-out split (and seed), then the paper-style tables with the baselines.
    Sweep(SweepArgs),
    /// Write report.html into a run folder: convergence, best-index histograms, example scenes, figures.
    Report {
        /// A folder made by `trajevo-rs run`.
        run_dir: PathBuf,
        #[command(flatten)]
        data: DataDirArg,
    },
    /// Post-hoc analysis of a finished run: every candidate on each training scene and on the held-out
    /// test part; which candidate each fitness aggregation would have picked (writes analysis.json).
    Analyze(AnalyzeArgs),
    /// Write a run's best heuristic as a standalone Python module with its provenance.
    Export {
        /// A folder made by `trajevo-rs run`.
        run_dir: PathBuf,
        /// Where to write it (default: ./trajevo_<split>_<run folder name>.py).
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Export instead the fastest candidate (measured ms per fitness scene) whose fitness is within
        /// this margin of the best's, e.g. `5%`.
        #[arg(long, value_name = "PERCENT", value_parser = parse_percent)]
        fastest_within: Option<f64>,
    },
    /// Measure a heuristic's inference time per scene on one core (median and p95 over a split).
    Time {
        /// The heuristic file (an exported module or any file defining predict_trajectory).
        file: PathBuf,
        #[arg(long, default_value = "zara1", value_parser = parse_split)]
        split: Split,
        #[arg(long, default_value = "test", value_parser = parse_part)]
        part: Part,
        #[command(flatten)]
        data: DataDirArg,
        /// The CPU-time budget per scene, ms (limit: clamp(budget × scenes, 10 s, 600 s) of CPU; the
        /// wall-clock cap is 10 × that) [default: 200].
        #[arg(long, value_name = "MS")]
        time_ms_per_scene: Option<f64>,
        /// A fixed CPU-time limit, seconds, whatever the scene count (overrides the budget).
        #[arg(long, value_name = "SECONDS")]
        timeout_s: Option<f64>,
        #[arg(long)]
        json: bool,
    },
    /// Show what candidates run under here: sandbox protections, limits, Python, numpy, data.
    Doctor {
        #[command(flatten)]
        data: DataDirArg,
        #[arg(long)]
        json: bool,
        /// A run config: also show its `[evaluator] backend`, and with `ray` the cluster's nodes, CPUs
        /// and the sandbox layers active on each node.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// Download or verify the benchmark data.
    #[command(subcommand)]
    Data(DataCommand),
}

#[derive(Debug, Args)]
pub(crate) struct RunArgs {
    /// The run configuration (TOML); see configs/.
    pub config: PathBuf,
    /// Write the run folder here instead of the configured run.output_dir.
    #[arg(long, value_name = "DIR")]
    pub output_dir: Option<PathBuf>,
    /// Print the resolved config and what the budget implies, then stop.
    #[arg(long)]
    pub dry_run: bool,
}

#[derive(Debug, Args)]
pub(crate) struct AnalyzeArgs {
    /// A folder made by `trajevo-rs run`, finished.
    pub run_dir: PathBuf,
    #[command(flatten)]
    pub data: DataDirArg,
    /// A candidate's CPU-time budget per scene, ms (default: the run's evaluator.time_ms_per_scene).
    #[arg(long, value_name = "MS")]
    pub time_ms_per_scene: Option<f64>,
    /// A fixed CPU-time limit per candidate and scene group, seconds (default: the run's
    /// evaluator.timeout_s, if its config has one; else its per-scene budget).
    #[arg(long, value_name = "SECONDS")]
    pub timeout_s: Option<f64>,
    /// Candidates shown in the per-group table, best pooled fitness first (every pick is shown too).
    #[arg(long, default_value_t = 5)]
    pub top: usize,
    /// Print exactly one JSON object (the analysis.json written into the run folder).
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub(crate) struct SweepArgs {
    /// The run configuration; its run.split and run.seed are replaced by each sweep point.
    pub config: PathBuf,
    #[arg(long, value_delimiter = ',', default_value = "eth,hotel,univ,zara1,zara2", value_parser = parse_split)]
    pub splits: Vec<Split>,
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub seeds: Vec<u64>,
    /// Runs at once; the LLM concurrency and the cores are shared between them (default 2).
    #[arg(long, default_value_t = 2)]
    pub parallel: usize,
    /// The sweep folder (default: <run.output_dir>/sweep-<run.name>); rerun the command to resume.
    #[arg(long, value_name = "DIR")]
    pub output_dir: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
    /// Also write the tables as CSV to this file.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Where the points run: `local` (here, as child processes) or `ray` (each point's whole run one
    /// task on the config's `[evaluator.ray]` cluster, its evaluations on that node); default: the
    /// config's `evaluator.backend`.
    #[arg(long, value_parser = parse_backend)]
    pub backend: Option<trajevo_config::Backend>,
}

#[derive(Debug, Args)]
pub(crate) struct ResumeArgs {
    /// A folder made by `trajevo-rs run` (it holds config.toml, manifest.json and events.jsonl).
    pub run_dir: PathBuf,
    /// Go on although the config or data differ from the run's manifest (the change is journaled,
    /// and evaluations on other scenes are done again); without it such a resume is refused.
    #[arg(long)]
    pub allow_changed: bool,
    /// Go on although the journal is shorter than the run recorded (lines cut: their work is done
    /// again), or is not the one it recorded, or its high_water.json is missing; journaled. Without
    /// it such a resume is refused.
    #[arg(long)]
    pub allow_truncated: bool,
}

/// The mock's defaults, which its flags share with `[llm.mock]`.
fn mock() -> trajevo_config::MockConfig {
    trajevo_config::MockConfig::default()
}

/// Every fault of the mock has a flag (`[llm.mock]` has the same names); rates are shares of requests
/// (0 to 1), drawn independently per request from the seed.
#[derive(Debug, Args)]
pub(crate) struct MockArgs {
    /// Port on 127.0.0.1 (0: any free one; the URL is printed).
    #[arg(long, default_value_t = 8000)]
    pub port: u16,
    /// Seed of the answers and of the fault draws.
    #[arg(long, default_value_t = mock().seed)]
    pub seed: u64,
    /// Delay before every answer, milliseconds.
    #[arg(long, default_value_t = mock().latency_ms)]
    pub latency_ms: u64,
    /// Share answered 429; half of those carry `Retry-After: <--retry-after-s>`, half none.
    #[arg(long, default_value_t = mock().rate_429)]
    pub rate_429: f64,
    /// `Retry-After` seconds on half of the 429s; negative: never sent.
    #[arg(long, default_value_t = mock().retry_after_s, allow_negative_numbers = true)]
    pub retry_after_s: i64,
    /// Share answered 500, 502 and 503 (in turn).
    #[arg(long, default_value_t = mock().rate_500)]
    pub rate_500: f64,
    /// Share delayed by --slow-ms (a timeout when that exceeds the client's limit).
    #[arg(long, default_value_t = mock().rate_slow)]
    pub rate_slow: f64,
    /// Delay of the slow answers, milliseconds.
    #[arg(long, default_value_t = mock().slow_ms)]
    pub slow_ms: u64,
    /// Share of truncated (malformed) JSON bodies.
    #[arg(long, default_value_t = mock().rate_malformed)]
    pub rate_malformed: f64,
    /// Share whose connection drops in the middle of the body.
    #[arg(long, default_value_t = mock().rate_reset)]
    pub rate_reset: f64,
    /// Share answered with `"choices": []`.
    #[arg(long, default_value_t = mock().rate_empty_choices)]
    pub rate_empty_choices: f64,
    /// Share answered with a 2 MiB body.
    #[arg(long, default_value_t = mock().rate_oversize)]
    pub rate_oversize: f64,
    /// Share of code prompts answered without code.
    #[arg(long, default_value_t = mock().rate_no_code)]
    pub rate_no_code: f64,
}

#[derive(Debug, Args)]
pub(crate) struct DataDirArg {
    /// Benchmark folder (default: $TRAJEVO_DATA, else the checkout's data/ folder).
    #[arg(long, value_name = "DIR")]
    pub data_dir: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub(crate) struct EvaluatorArgs {
    /// Selection among the 20 samples: joint (the reference protocol; JADE/JFDE), single, mse (the
    /// published code's objective), per-agent (pooled over agents), per-agent-scene (scene-weighted).
    #[arg(long, default_value = "joint", value_parser = parse_metric)]
    pub metric: MetricMode,
    /// numpy's global RNG is reset to this before every scene (the reference uses 3).
    #[arg(long, default_value_t = defaults::RNG_SEED)]
    pub seed: u32,
    /// A candidate's CPU-time budget per scene, ms: its limit is clamp(budget × scenes, 10 s, 600 s) of
    /// CPU, with a wall-clock cap 10 × that [default: 200].
    #[arg(long, value_name = "MS")]
    pub time_ms_per_scene: Option<f64>,
    /// A fixed CPU-time limit per candidate and split, seconds, whatever its scene count (overrides
    /// the per-scene budget).
    #[arg(long, value_name = "SECONDS")]
    pub timeout_s: Option<f64>,
    /// Address-space cap per candidate, MiB.
    #[arg(long, default_value_t = defaults::MEMORY_MB, value_name = "MIB")]
    pub memory_mb: u64,
    /// Workers (default: one per core; `eval` splits its candidate's scenes across them).
    #[arg(long)]
    pub workers: Option<usize>,
    #[command(flatten)]
    pub data: DataDirArg,
}

#[derive(Debug, Args)]
pub(crate) struct EvalArgs {
    /// The heuristic: a Python file defining predict_trajectory(trajectory) -> [20, N, 12, 2] (12: the
    /// predicted frames; a custom dataset's pred_len with --config).
    #[arg(long, value_name = "FILE")]
    pub heuristic: PathBuf,
    #[arg(long, value_parser = parse_split, required_unless_present = "config", conflicts_with = "config")]
    pub split: Option<Split>,
    /// Score on the data of this run config instead of a benchmark split: a custom dataset's
    /// data.train / data.val / data.test (by --part) with its lengths, or the config's run.split.
    #[arg(long, value_name = "CONFIG")]
    pub config: Option<PathBuf>,
    #[arg(long, default_value = "test", value_parser = parse_part)]
    pub part: Part,
    #[command(flatten)]
    pub evaluator: EvaluatorArgs,
    /// Print exactly one JSON object.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub(crate) struct BaselinesArgs {
    #[arg(long, default_value = "test", value_parser = parse_part)]
    pub part: Part,
    #[command(flatten)]
    pub evaluator: EvaluatorArgs,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also write the table as CSV to this file.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
pub(crate) enum DataCommand {
    /// Download the benchmark files and verify their checksums.
    Fetch {
        #[command(flatten)]
        data: DataDirArg,
        /// Where the files are downloaded from (the pinned public copy by default).
        #[arg(long, default_value = crate::commands::data::DEFAULT_BASE_URL)]
        base_url: String,
    },
    /// Verify a data folder against the checksum manifest and print the scene counts; with
    /// --format, read a dataset of one's own (a folder or a file) and say what it holds and what was
    /// rejected, with file and line.
    Check {
        #[command(flatten)]
        data: DataDirArg,
        #[arg(long)]
        json: bool,
        /// Check DIR as a dataset of one's own in this format: social-gan, trajnet or csv.
        #[arg(long, value_parser = parse_format)]
        format: Option<trajevo_data::DataFormat>,
        /// Observed frames per scene (with --format).
        #[arg(long, default_value_t = trajevo_data::OBS_LEN, requires = "format")]
        obs_len: usize,
        /// Predicted frames per scene (with --format).
        #[arg(long, default_value_t = trajevo_data::FUT_LEN, requires = "format")]
        pred_len: usize,
        /// Frame-id difference of two time steps (with --format; default: any gap is one step,
        /// and gaps are reported against the most common step of each file).
        #[arg(long, requires = "format")]
        frame_step: Option<f64>,
        /// Every rejection, not only the first 20 of each file.
        #[arg(long)]
        all: bool,
    },
}

fn parse_format(s: &str) -> Result<trajevo_data::DataFormat, String> {
    s.parse().map_err(|e: trajevo_types::UnknownFormat| e.to_string())
}

fn parse_split(s: &str) -> Result<Split, String> {
    s.parse().map_err(|e: trajevo_data::UnknownName| e.to_string())
}

fn parse_backend(s: &str) -> Result<trajevo_config::Backend, String> {
    match s {
        "local" => Ok(trajevo_config::Backend::Local),
        "ray" => Ok(trajevo_config::Backend::Ray),
        _ => Err(format!("unknown backend {s:?} (local or ray)")),
    }
}

fn parse_part(s: &str) -> Result<Part, String> {
    s.parse().map_err(|e: trajevo_data::UnknownName| e.to_string())
}

fn parse_metric(s: &str) -> Result<MetricMode, String> {
    s.parse()
}

/// `5%` or `5` → 0.05.
fn parse_percent(s: &str) -> Result<f64, String> {
    let v: f64 =
        s.trim().trim_end_matches('%').trim().parse().map_err(|_| format!("not a percentage: {s:?} (e.g. 5%)"))?;
    if !(v.is_finite() && v >= 0.0) {
        return Err(format!("the margin must be a non-negative percentage, not {s:?}"));
    }
    Ok(v / 100.0)
}

#[cfg(test)]
mod tests {
    use clap::Parser;
    use trajevo_config::EvaluatorConfig;

    use super::*;

    /// A flag's default is the config's (both come from one place; this catches a literal).
    #[test]
    fn flag_defaults_are_the_config_defaults() {
        let config = EvaluatorConfig::default();
        let Command::Eval(eval) =
            Cli::parse_from(["trajevo-rs", "eval", "--heuristic", "h.py", "--split", "eth"]).command
        else {
            panic!("not eval")
        };
        assert_eq!((eval.evaluator.seed, eval.evaluator.memory_mb), (config.rng_seed, config.memory_mb));
        assert_eq!(eval.evaluator.metric, config.metric);
        let Command::MockLlm(m) = Cli::parse_from(["trajevo-rs", "mock-llm"]).command else { panic!("not mock-llm") };
        let d = mock();
        assert_eq!(
            (m.seed, m.latency_ms, m.retry_after_s, m.slow_ms),
            (d.seed, d.latency_ms, d.retry_after_s, d.slow_ms)
        );
        assert_eq!(
            [
                m.rate_429,
                m.rate_500,
                m.rate_slow,
                m.rate_malformed,
                m.rate_reset,
                m.rate_empty_choices,
                m.rate_oversize,
                m.rate_no_code
            ],
            [
                d.rate_429,
                d.rate_500,
                d.rate_slow,
                d.rate_malformed,
                d.rate_reset,
                d.rate_empty_choices,
                d.rate_oversize,
                d.rate_no_code
            ]
        );
    }
}
