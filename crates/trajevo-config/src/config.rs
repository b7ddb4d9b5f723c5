use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use trajevo_data::{Part, Split};
use trajevo_metrics::MetricMode;
use trajevo_types::{DataFormat, Fitness, Shape, defaults};

use crate::ConfigError;

/// A config file as the user wrote it (the wire form): every section and key is optional, relative
/// paths are as written. [`ConfigFile::parse`] validates it; [`Config::resolve`] turns it into the
/// [`Config`] a run uses. Defaults are below.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConfigFile {
    pub run: RunOptions,
    pub data: DataConfig,
    pub evolution: EvolutionConfig,
    pub evaluator: EvaluatorConfig,
    pub llm: LlmConfig,
}

/// A resolved run config: validated, `run.split` set, and every path absolute (the input paths
/// `data.dir`, `evolution.seed_heuristic` and `evaluator.cache_dir` were relative to the config's
/// folder, `run.output_dir` to the working directory). A path still `None` takes its documented
/// default where it is used. This is what a run folder's `config.toml` and `manifest.json` record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ConfigFile")]
pub struct Config {
    pub run: RunConfig,
    pub data: DataConfig,
    pub evolution: EvolutionConfig,
    pub evaluator: EvaluatorConfig,
    pub llm: LlmConfig,
}

/// `[run]` as written: `split` is the one key without a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunOptions {
    pub name: String,
    pub output_dir: PathBuf,
    pub seed: u64,
    pub budget: u32,
    pub split: Option<Split>,
}

/// `[run]`, resolved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Prefix of the run folder `<output_dir>/<name>-<timestamp>`.
    pub name: String,
    pub output_dir: PathBuf,
    /// Seed of every random decision of the search (selection, CGES).
    pub seed: u64,
    /// Candidates to evaluate (seed and failed ones included); checked before each generation.
    pub budget: u32,
    /// The held-out ETH-UCY split: fitness comes from its train (or val) part, its test part is scored
    /// once at the end.
    pub split: Split,
}

/// `[data]`. The keys after `max_scenes_per_file` describe a dataset of one's own and are written
/// out (in a run folder's config) only when they differ from the benchmark's, so the configs of
/// runs made before they existed read back the same.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// Benchmark folder; default: `$TRAJEVO_DATA`, else the checkout's `data/`. With
    /// `dataset = "custom"`: the folder relative `train` / `val` / `test` entries start from
    /// (default: the config's folder).
    pub dir: Option<PathBuf>,
    /// Which part of the held-out split gives the fitness: `train` (the other four scenes) or `val`.
    pub fitness_part: Part,
    /// Keep at most this many scenes per file (a seeded, deterministic subsample in sorted file order).
    pub max_scenes_per_file: Option<usize>,
    /// `benchmark` (ETH-UCY leave-one-out, `run.split`) or `custom` (the files below).
    #[serde(skip_serializing_if = "is_default")]
    pub dataset: Dataset,
    /// Files or folders of each part of a custom dataset (a folder gives its files of `format`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub train: Vec<PathBuf>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub val: Vec<PathBuf>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub test: Vec<PathBuf>,
    /// `social-gan` (`frame ped_id x y`), `trajnet` (TrajNet++ ndjson) or `csv` (`frame,agent,x,y`).
    #[serde(skip_serializing_if = "is_default")]
    pub format: DataFormat,
    /// Frame-id difference between two time steps; a window over a larger difference (a gap) is not
    /// a scene. Unset: any gap counts as one step (the Social-GAN rule).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_step: Option<f64>,
    /// Time steps per second (the prompts state the durations from it).
    #[serde(skip_serializing_if = "is_default_rate")]
    pub frame_rate: f64,
    /// Observed and predicted frames per scene.
    #[serde(skip_serializing_if = "is_default_obs")]
    pub obs_len: usize,
    #[serde(skip_serializing_if = "is_default_pred")]
    pub pred_len: usize,
    /// The unit of positions after `scale` (the prompts and the report name it).
    #[serde(skip_serializing_if = "is_default_units")]
    pub units: String,
    /// Positions are multiplied by this on reading (0.01 for centimetres to metres, say).
    #[serde(skip_serializing_if = "is_default_scale")]
    pub scale: f64,
}

/// Where a run's scenes come from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Dataset {
    /// ETH-UCY's leave-one-out splits (`run.split`), from `data.dir`.
    #[default]
    Benchmark,
    /// The files of `data.train` / `data.val` / `data.test`.
    Custom,
}

fn is_default<T: Default + PartialEq>(value: &T) -> bool {
    *value == T::default()
}
fn is_default_rate(v: &f64) -> bool {
    *v == DataConfig::default().frame_rate
}
fn is_default_obs(v: &usize) -> bool {
    *v == DataConfig::default().obs_len
}
fn is_default_pred(v: &usize) -> bool {
    *v == DataConfig::default().pred_len
}
fn is_default_units(v: &str) -> bool {
    v == DataConfig::default().units
}
fn is_default_scale(v: &f64) -> bool {
    *v == DataConfig::default().scale
}

impl DataConfig {
    /// The scene shape: `obs_len` observed, `pred_len` predicted frames.
    pub fn shape(&self) -> Shape {
        Shape::new(self.obs_len, self.pred_len)
    }

    /// The entries of a custom dataset's part.
    pub fn part_entries(&self, part: Part) -> &[PathBuf] {
        match part {
            Part::Train => &self.train,
            Part::Val => &self.val,
            Part::Test => &self.test,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvolutionConfig {
    pub pop_size: usize,
    pub init_pop_size: usize,
    /// Mutants per generation = round(mutation_rate × pop_size).
    pub mutation_rate: f64,
    /// Probability that a parent pair is drawn uniformly; otherwise rank-biased towards the best.
    pub random_selection_prob: f64,
    /// Temperature of the CGES softmax over −J of the generation bests.
    pub cges_temperature: f64,
    /// Word limit asked of short-term reflections.
    pub reflection_max_words: usize,
    /// Word limit asked of the long-term reflection.
    pub long_term_max_words: usize,
    /// The seed heuristic (a Python file); default: the constant-velocity baseline.
    pub seed_heuristic: Option<PathBuf>,
    /// How a candidate's figures per scene group become the fitness that selection, CGES and the
    /// final pick compare: `pooled` (J over all fitness windows, the published fitness), `macro`,
    /// `relative`, `worst` or `upper` (`docs/method.md`, "Fitness aggregations").
    pub fitness: Fitness,
    /// The final pick: `val` scores the top `validation_top` candidates by fitness on the training
    /// scenes' `val` files, which the search never used, and keeps the best there; `none` keeps the
    /// best by fitness (the published protocol, whose fitness part is `val` itself).
    pub validation: Validation,
    pub validation_top: usize,
    /// What selection and CGES rank by: `j` (the fitness alone) or `pareto` (the front of fitness
    /// against measured ms per scene first, then fitness; `docs/method.md`, "Speed as an objective").
    pub objective: Objective,
}

/// `evolution.objective`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Objective {
    J,
    Pareto,
}

/// How the final best is chosen (`evolution.validation`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Validation {
    /// The best on the validation part among the top candidates by fitness.
    Val,
    /// The best by fitness.
    None,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvaluatorConfig {
    /// Candidates evaluated at once; default one per core.
    pub workers: Option<usize>,
    /// A candidate's CPU-time budget per scene it runs on, ms: its limit is
    /// `clamp(time_ms_per_scene × scenes, time_floor_s, time_cap_s)` of its own CPU time (every thread,
    /// its import included), per worker's share of the scenes; its wall-clock cap is `WALL_FACTOR` (10)
    /// times that.
    pub time_ms_per_scene: f64,
    /// The least limit, seconds (start-up, tiny sets).
    pub time_floor_s: f64,
    /// The most, seconds (a candidate that loops forever on a large set).
    pub time_cap_s: f64,
    /// A fixed total CPU-time limit per candidate, seconds, whatever its scene count: overrides the per-scene
    /// budget. The key of configs written before budgets existed (their run folders resume with
    /// the limit they ran under); new configs leave it out.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timeout_s: Option<f64>,
    pub memory_mb: u64,
    /// numpy's RNG is reset to this before every scene (the reference uses 3).
    pub rng_seed: u32,
    pub metric: MetricMode,
    /// Keep evaluation results on disk, so identical code is never scored twice (across runs too).
    pub cache: bool,
    /// Where; default `cache` beside the run folder (`<run.output_dir>/cache` for a new run), shared by
    /// the runs of that folder: a run folder copied elsewhere and resumed uses the one beside its copy.
    /// A path set here is kept as it is, copied or not.
    pub cache_dir: Option<PathBuf>,
    /// Early stop for hopeless candidates (off when absent): score this many scenes (a fixed, seeded
    /// subset) first, and stop a candidate whose partial J exceeds `early_stop_factor` × the worst J of
    /// the population it joins. It is journaled as `early_stopped` and never becomes an elite.
    pub early_stop_scenes: Option<usize>,
    pub early_stop_factor: f64,
    /// Where candidates run: `local` (worker processes on this machine, the default) or `ray` (each
    /// evaluation a Ray task that runs this binary's sandboxed worker on some node). Written out only
    /// when not local, so configs and run folders made before backends existed read the same.
    #[serde(skip_serializing_if = "Backend::is_local")]
    pub backend: Backend,
    /// `[evaluator.ray]`: the cluster, for `backend = "ray"`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ray: Option<RayConfig>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    #[default]
    Local,
    Ray,
}

impl Backend {
    pub fn is_local(&self) -> bool {
        *self == Backend::Local
    }
}

/// `[evaluator.ray]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RayConfig {
    /// "auto" (the cluster this machine joined), a head's `host:port`, or a `ray://host:port` client
    /// address (needs `ray[client]` in the venv).
    pub address: String,
    /// CPUs Ray reserves per evaluation task.
    pub cpus_per_task: f64,
    /// Evaluations in flight at once; default: the cluster's CPUs / cpus_per_task, read when it connects.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_in_flight: Option<usize>,
    /// Times Ray reruns a task lost with its node or worker process.
    pub max_retries: u32,
    /// Evaluations go to Ray actors that keep a sandboxed worker warm on their node; `false`: each
    /// evaluation is a Ray task that starts its own worker.
    pub warm_workers: bool,
    /// The trajevo-rs binary on the nodes; default: this binary's own path (the same checkout on every node).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub binary: Option<PathBuf>,
}

impl Default for RayConfig {
    fn default() -> Self {
        RayConfig {
            address: defaults::RAY_ADDRESS.into(),
            cpus_per_task: defaults::RAY_CPUS_PER_TASK,
            max_in_flight: None,
            max_retries: defaults::RAY_MAX_RETRIES,
            warm_workers: defaults::RAY_WARM_WORKERS,
            binary: None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Provider {
    /// Any OpenAI-compatible chat-completions endpoint: OpenAI, Gemini, Ollama, vLLM, llama.cpp, OpenRouter.
    Openai,
    /// Anthropic's Messages API (`{base_url}/messages`, `x-api-key`, `anthropic-version`).
    Anthropic,
    /// The built-in mock server, started in-process: a demo and test provider, not a real LLM.
    Mock,
    /// Any local program: the request as JSON on stdin, the answer on stdout (`[llm.command]`).
    Command,
    /// No LLM: constants of the parents are perturbed and mixed (an LLM-free control on the same loop).
    Offline,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LlmConfig {
    pub provider: Provider,
    /// Base URL of the API, up to and including the version (`.../v1`).
    pub base_url: String,
    pub model: String,
    /// Name of the environment variable holding the API key; empty for servers without keys.
    pub api_key_env: String,
    pub temperature: f64,
    /// LLM requests in flight at once.
    pub max_concurrency: usize,
    /// The whole of one request, streamed or not, from sending it to the last byte of its answer (for
    /// `provider = "command"`, the program's whole run).
    pub request_timeout_s: f64,
    /// The longest silence (no byte at all, keep-alives included) within a streamed answer.
    pub stream_idle_timeout_s: f64,
    /// Retries of a transient failure (429, 5xx, timeout, connection error) before it counts as failed.
    pub max_retries: u32,
    /// USD per million prompt tokens.
    pub price_input_per_mtok: f64,
    /// USD per million completion tokens.
    pub price_output_per_mtok: f64,
    /// No new call is made once this much was spent; the run then ends cleanly.
    pub max_cost_usd: Option<f64>,
    /// Largest accepted response body, bytes.
    pub max_response_bytes: usize,
    /// Ask for the answer as server-sent events and accumulate them: long answers keep the connection
    /// busy (proxies cut idle ones); `stream_idle_timeout_s` bounds the silence between two pieces,
    /// `request_timeout_s` still the whole answer.
    pub stream: bool,
    /// The answer's token limit (`max_tokens`); Anthropic requires one (4096 when unset), other
    /// providers use their own default when unset.
    pub max_tokens: Option<u32>,
    /// The longest `Retry-After` waited out; a provider asking for more (a daily quota used up) stops
    /// the run with that reason, to be resumed later.
    pub max_retry_after_s: f64,
    /// Calls failing in a row (each after all its retries) that stop the run: the provider is down.
    pub max_failed_calls_in_row: u32,
    /// Model and temperature for reflections, when they differ.
    pub reflector: Option<ReflectorConfig>,
    /// Settings of the mock server (provider = "mock").
    pub mock: MockConfig,
    /// The program to run (provider = "command").
    pub command: Option<CommandConfig>,
}

/// `provider = "command"`: each call runs `argv` with `env` added to this process's environment, writes
/// `{"key", "messages", "model", "temperature", "operator"}` as JSON to its stdin and takes its stdout as the
/// answer. `llm.request_timeout_s` bounds each run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandConfig {
    pub argv: Vec<String>,
    #[serde(default)]
    pub env: std::collections::BTreeMap<String, String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReflectorConfig {
    pub model: Option<String>,
    pub temperature: Option<f64>,
}

/// The mock LLM's behaviour: latency and the rate of each injected fault (0..1 per request).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MockConfig {
    pub seed: u64,
    pub latency_ms: u64,
    pub rate_429: f64,
    /// `Retry-After` seconds sent with half of the injected 429s (the other half have none); never
    /// when negative.
    pub retry_after_s: i64,
    /// 500, 502 and 503 in turn.
    pub rate_500: f64,
    /// Answers delayed by `slow_ms` (a timeout when that exceeds `llm.request_timeout_s`).
    pub rate_slow: f64,
    pub slow_ms: u64,
    /// Truncated JSON bodies.
    pub rate_malformed: f64,
    /// The connection is reset in the middle of the body.
    pub rate_reset: f64,
    /// `"choices": []`.
    pub rate_empty_choices: f64,
    /// Bodies of 2 MiB (over the default `llm.max_response_bytes`).
    pub rate_oversize: f64,
    /// Answers without code.
    pub rate_no_code: f64,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions { name: "trajevo".into(), output_dir: "runs".into(), seed: 0, budget: 50, split: None }
    }
}

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            dir: None,
            fitness_part: Part::Train,
            max_scenes_per_file: None,
            dataset: Dataset::Benchmark,
            train: Vec::new(),
            val: Vec::new(),
            test: Vec::new(),
            format: DataFormat::SocialGan,
            frame_step: None,
            frame_rate: trajevo_types::FRAME_RATE,
            obs_len: trajevo_types::OBS_LEN,
            pred_len: trajevo_types::FUT_LEN,
            units: "m".into(),
            scale: 1.0,
        }
    }
}

impl Default for EvolutionConfig {
    fn default() -> Self {
        // The published TrajEvo hyperparameters.
        EvolutionConfig {
            pop_size: 10,
            init_pop_size: 8,
            mutation_rate: 0.5,
            random_selection_prob: 0.7,
            cges_temperature: 1.0,
            reflection_max_words: 200,
            long_term_max_words: 300,
            seed_heuristic: None,
            fitness: Fitness::Pooled,
            validation: Validation::Val,
            validation_top: 5,
            objective: Objective::J,
        }
    }
}

impl Default for EvaluatorConfig {
    fn default() -> Self {
        EvaluatorConfig {
            workers: None,
            time_ms_per_scene: defaults::TIME_MS_PER_SCENE,
            time_floor_s: defaults::TIME_FLOOR_S,
            time_cap_s: defaults::TIME_CAP_S,
            timeout_s: None,
            memory_mb: defaults::MEMORY_MB,
            rng_seed: defaults::RNG_SEED,
            metric: MetricMode::Joint,
            cache: true,
            cache_dir: None,
            early_stop_scenes: None,
            early_stop_factor: 2.0,
            backend: Backend::Local,
            ray: None,
        }
    }
}

impl Default for LlmConfig {
    fn default() -> Self {
        // The client's keys default to what the LLM crate's options do (src/llm.rs converts back).
        let client = trajevo_llm::ClientOptions::default();
        LlmConfig {
            provider: Provider::Openai,
            base_url: client.base_url,
            model: "gpt-4o-mini".into(),
            api_key_env: client.api_key_env,
            temperature: 1.0,
            max_concurrency: client.max_concurrency,
            request_timeout_s: client.request_timeout_s,
            stream_idle_timeout_s: client.stream_idle_timeout_s,
            max_retries: client.max_retries,
            price_input_per_mtok: 0.0,
            price_output_per_mtok: 0.0,
            max_cost_usd: None,
            max_response_bytes: client.max_response_bytes,
            stream: client.stream,
            max_tokens: client.max_tokens,
            max_retry_after_s: client.max_retry_after_s,
            max_failed_calls_in_row: client.max_failed_calls_in_row,
            reflector: None,
            mock: MockConfig::default(),
            command: None,
        }
    }
}

impl Default for MockConfig {
    fn default() -> Self {
        MockConfig::from(&trajevo_llm::MockOptions::default())
    }
}

impl ConfigFile {
    /// Parses TOML text (unknown keys and wrong types are errors, with their line); `path` is for
    /// messages. Nothing is validated yet: [`Config::resolve`] does.
    pub fn from_toml(text: &str, path: &Path) -> Result<ConfigFile, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse { path: path.into(), message: e.to_string() })
    }

    /// Every rule a config must satisfy: `Err((key, what is wrong))`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |key: &str, message: String| Err((key.to_string(), message));
        let custom = self.data.dataset == Dataset::Custom;
        match self.run.split {
            None if custom => {}
            None => {
                return bad("run.split", "is required: the held-out split (eth, hotel, univ, zara1 or zara2)".into());
            }
            Some(Split::Sdd) => {
                return bad("run.split", "cannot be sdd: SDD is test-only; hold out an ETH-UCY split".into());
            }
            Some(Split::Custom) if !custom => {
                return bad("run.split", "is custom, but data.dataset is not: set data.dataset = \"custom\"".into());
            }
            Some(Split::Custom) => {}
            Some(split) if custom => {
                return bad(
                    "run.split",
                    format!("is {split}, a benchmark split, with data.dataset = \"custom\": leave run.split out"),
                );
            }
            Some(_) => {}
        }
        self.data.validate()?;
        if custom && self.evolution.validation == Validation::Val && self.data.val.is_empty() {
            return bad(
                "data.val",
                "is required with data.dataset = \"custom\" and evolution.validation = \"val\" (the default: the final \
                 pick scores the top candidates on it); list its files or folders, or set evolution.validation = \"none\""
                    .into(),
            );
        }
        if self.run.name.is_empty() || self.run.name.contains('/') {
            return bad("run.name", format!("must be a non-empty name without '/', not {:?}", self.run.name));
        }
        let e = &self.evolution;
        if e.pop_size < 2 {
            return bad(
                "evolution.pop_size",
                format!("must be at least 2 (crossover needs pairs), not {}", e.pop_size),
            );
        }
        if e.init_pop_size == 0 {
            return bad("evolution.init_pop_size", "must be at least 1".into());
        }
        // The seed and the initial population come first; a budget they use up leaves no generation.
        if self.run.budget <= e.init_pop_size as u32 + 1 {
            return bad(
                "run.budget",
                format!(
                    "must exceed 1 + init_pop_size ({}) to leave room for a generation, not {}",
                    e.init_pop_size + 1,
                    self.run.budget
                ),
            );
        }
        for (key, value) in
            [("evolution.mutation_rate", e.mutation_rate), ("evolution.random_selection_prob", e.random_selection_prob)]
        {
            if !(0.0..=1.0).contains(&value) {
                return bad(key, format!("must be between 0 and 1, not {value}"));
            }
        }
        if !(e.cges_temperature.is_finite() && e.cges_temperature > 0.0) {
            return bad("evolution.cges_temperature", format!("must be positive, not {}", e.cges_temperature));
        }
        if e.reflection_max_words == 0 || e.long_term_max_words == 0 {
            return bad("evolution.reflection_max_words", "word limits must be at least 1".into());
        }
        if self.data.fitness_part == Part::Test {
            return bad(
                "data.fitness_part",
                "cannot be test: the test part is scored once, at the end (use train or val)".into(),
            );
        }
        if e.validation == Validation::Val && self.data.fitness_part == Part::Val {
            return bad(
                "evolution.validation",
                "cannot be \"val\" when data.fitness_part is val: the validation part would be the fitness part; \
                 set evolution.validation = \"none\" (the published protocol) or data.fitness_part = \"train\""
                    .into(),
            );
        }
        if e.validation_top == 0 {
            return bad("evolution.validation_top", "must be at least 1".into());
        }
        if self.data.max_scenes_per_file == Some(0) {
            return bad("data.max_scenes_per_file", "must be at least 1 (or left out for all scenes)".into());
        }
        let v = &self.evaluator;
        if v.workers == Some(0) {
            return bad("evaluator.workers", "must be at least 1".into());
        }
        if let Some(t) = v.timeout_s.filter(|t| !(t.is_finite() && *t > 0.0)) {
            return bad("evaluator.timeout_s", format!("must be a positive number of seconds, not {t}"));
        }
        if !(v.time_ms_per_scene.is_finite() && v.time_ms_per_scene > 0.0) {
            return bad(
                "evaluator.time_ms_per_scene",
                format!("must be a positive number of milliseconds, not {}", v.time_ms_per_scene),
            );
        }
        if !(v.time_floor_s.is_finite() && v.time_floor_s > 0.0) {
            return bad(
                "evaluator.time_floor_s",
                format!("must be a positive number of seconds, not {}", v.time_floor_s),
            );
        }
        if !(v.time_cap_s.is_finite() && v.time_cap_s > 0.0) {
            return bad("evaluator.time_cap_s", format!("must be a positive number of seconds, not {}", v.time_cap_s));
        }
        if v.time_floor_s > v.time_cap_s {
            return bad(
                "evaluator.time_floor_s",
                format!("must be at most evaluator.time_cap_s ({} s), not {}", v.time_cap_s, v.time_floor_s),
            );
        }
        if v.early_stop_scenes == Some(0) {
            return bad(
                "evaluator.early_stop_scenes",
                "must be at least 1 (or left out to disable early stopping)".into(),
            );
        }
        if !(v.early_stop_factor.is_finite() && v.early_stop_factor > 1.0) {
            return bad("evaluator.early_stop_factor", format!("must be greater than 1, not {}", v.early_stop_factor));
        }
        if v.memory_mb < 256 {
            return bad(
                "evaluator.memory_mb",
                format!("must be at least 256 (numpy alone needs about that), not {}", v.memory_mb),
            );
        }
        if let Some(r) = &v.ray {
            let address = r.address.trim();
            let host_port = |a: &str| {
                a.rsplit_once(':')
                    .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok_and(|p| p > 0))
            };
            let valid = address == "auto"
                || address.strip_prefix("ray://").is_some_and(host_port)
                || (!address.contains("://") && host_port(address));
            if !valid {
                return bad(
                    "evaluator.ray.address",
                    format!("must be \"auto\", a head's host:port or ray://host:port, not {:?}", r.address),
                );
            }
            if !(r.cpus_per_task.is_finite() && r.cpus_per_task > 0.0) {
                return bad(
                    "evaluator.ray.cpus_per_task",
                    format!("must be a positive number, not {}", r.cpus_per_task),
                );
            }
            if r.max_in_flight == Some(0) {
                return bad(
                    "evaluator.ray.max_in_flight",
                    "must be at least 1 (or left out: the cluster's CPUs)".into(),
                );
            }
        }
        let l = &self.llm;
        if matches!(l.provider, Provider::Openai | Provider::Anthropic) {
            if !(l.base_url.starts_with("http://") || l.base_url.starts_with("https://")) {
                return bad("llm.base_url", format!("must be an http(s) URL, not {:?}", l.base_url));
            }
            if l.model.is_empty() {
                return bad("llm.model", "must name a model".into());
            }
        }
        if l.provider == Provider::Anthropic {
            if l.base_url.contains("api.openai.com") {
                return bad(
                    "llm.base_url",
                    "is OpenAI's with provider = \"anthropic\": set base_url = \"https://api.anthropic.com/v1\"".into(),
                );
            }
            // Anthropic's range is 0..1; the API refuses more with a 400 at the first call.
            if l.temperature > 1.0 {
                return bad(
                    "llm.temperature",
                    format!("must be between 0 and 1 with provider = \"anthropic\", not {}", l.temperature),
                );
            }
        }
        if l.max_tokens == Some(0) {
            return bad("llm.max_tokens", "must be at least 1 (or left out)".into());
        }
        if !(l.max_retry_after_s.is_finite() && l.max_retry_after_s > 0.0) {
            return bad(
                "llm.max_retry_after_s",
                format!("must be a positive number of seconds, not {}", l.max_retry_after_s),
            );
        }
        if l.max_failed_calls_in_row == 0 {
            return bad("llm.max_failed_calls_in_row", "must be at least 1".into());
        }
        if l.provider == Provider::Command && l.command.as_ref().is_none_or(|c| c.argv.is_empty()) {
            return bad(
                "llm.command",
                "is required with provider = \"command\": [llm.command] argv = [\"program\", \"arg\", ...]".into(),
            );
        }
        if !(0.0..=2.0).contains(&l.temperature) {
            return bad("llm.temperature", format!("must be between 0 and 2, not {}", l.temperature));
        }
        if l.max_concurrency == 0 {
            return bad("llm.max_concurrency", "must be at least 1".into());
        }
        if !(l.request_timeout_s.is_finite() && l.request_timeout_s > 0.0) {
            return bad("llm.request_timeout_s", format!("must be positive, not {}", l.request_timeout_s));
        }
        if !(l.stream_idle_timeout_s.is_finite() && l.stream_idle_timeout_s > 0.0) {
            return bad("llm.stream_idle_timeout_s", format!("must be positive, not {}", l.stream_idle_timeout_s));
        }
        for (key, value) in [
            ("llm.price_input_per_mtok", l.price_input_per_mtok),
            ("llm.price_output_per_mtok", l.price_output_per_mtok),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return bad(key, format!("must be zero or more, not {value}"));
            }
        }
        if let Some(cap) = l.max_cost_usd {
            if !(cap.is_finite() && cap > 0.0) {
                return bad("llm.max_cost_usd", format!("must be positive, not {cap}"));
            }
        }
        if let Some(t) = l.reflector.as_ref().and_then(|r| r.temperature) {
            if !(0.0..=2.0).contains(&t) {
                return bad("llm.reflector.temperature", format!("must be between 0 and 2, not {t}"));
            }
        }
        let m = &l.mock;
        for (key, value) in [
            ("llm.mock.rate_429", m.rate_429),
            ("llm.mock.rate_500", m.rate_500),
            ("llm.mock.rate_slow", m.rate_slow),
            ("llm.mock.rate_malformed", m.rate_malformed),
            ("llm.mock.rate_reset", m.rate_reset),
            ("llm.mock.rate_empty_choices", m.rate_empty_choices),
            ("llm.mock.rate_oversize", m.rate_oversize),
            ("llm.mock.rate_no_code", m.rate_no_code),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return bad(key, format!("must be between 0 and 1, not {value}"));
            }
        }
        Ok(())
    }
}

impl DataConfig {
    /// The `[data]` rules: `Err((key, what is wrong))`.
    fn validate(&self) -> Result<(), (String, String)> {
        let bad = |key: &str, message: String| Err((format!("data.{key}"), message));
        let custom = self.dataset == Dataset::Custom;
        if self.obs_len < 2 {
            return bad("obs_len", format!("must be at least 2 (a velocity needs two frames), not {}", self.obs_len));
        }
        if self.pred_len < 1 {
            return bad("pred_len", "must be at least 1".into());
        }
        if !(self.frame_rate.is_finite() && self.frame_rate > 0.0) {
            return bad(
                "frame_rate",
                format!("must be a positive number of frames per second, not {}", self.frame_rate),
            );
        }
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return bad("scale", format!("must be a positive factor, not {}", self.scale));
        }
        if let Some(step) = self.frame_step.filter(|s| !(s.is_finite() && *s > 0.0)) {
            return bad("frame_step", format!("must be a positive frame-id difference, not {step}"));
        }
        if self.units.trim().is_empty() {
            return bad("units", "must name the unit of positions (m, say)".into());
        }
        if !custom {
            // The benchmark has its own files, format and units: these keys would be ignored.
            let d = DataConfig::default();
            for (key, set) in [
                ("train", !self.train.is_empty()),
                ("val", !self.val.is_empty()),
                ("test", !self.test.is_empty()),
                ("format", self.format != d.format),
                ("frame_step", self.frame_step.is_some()),
                ("frame_rate", self.frame_rate != d.frame_rate),
                ("units", self.units != d.units),
                ("scale", self.scale != d.scale),
            ] {
                if set {
                    return bad(key, "applies to a dataset of one's own only: set data.dataset = \"custom\"".into());
                }
            }
            return Ok(());
        }
        let fitness = self.fitness_part.name();
        if self.part_entries(self.fitness_part).is_empty() {
            return bad(
                fitness,
                format!(
                    "is required with data.dataset = \"custom\" and data.fitness_part = \"{fitness}\": a list of files or folders"
                ),
            );
        }
        if self.test.is_empty() {
            return bad(
                "test",
                "is required with data.dataset = \"custom\": a list of files or folders (scored once, at the end)"
                    .into(),
            );
        }
        Ok(())
    }
}

impl EvaluatorConfig {
    /// The per-scene budget of `time_ms_per_scene`, `time_floor_s` and `time_cap_s` (which an explicit
    /// `timeout_s` overrides: see [`EvaluatorConfig::timeout_s`]).
    pub fn time_budget(&self) -> trajevo_types::TimeBudget {
        trajevo_types::TimeBudget::from_secs(self.time_ms_per_scene / 1000.0, self.time_floor_s, self.time_cap_s)
    }

    /// `[evaluator.ray]`, its defaults where the section is absent.
    pub fn ray_or_default(&self) -> RayConfig {
        self.ray.clone().unwrap_or_default()
    }
}

impl Config {
    /// Reads, parses, validates and resolves a config file; its relative input paths are relative to
    /// its folder.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        Config::load_relative_to(path, path.parent().unwrap_or(Path::new("")))
    }

    /// [`Config::load`] with relative input paths taken from `config_dir` (a run folder's recorded
    /// `config.toml` has absolute paths; one written before configs were resolved has paths relative
    /// to the working directory, which `Path::new("")` keeps).
    pub fn load_relative_to(path: &Path, config_dir: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.into(), source })?;
        Config::parse_relative_to(&text, path, config_dir)
    }

    /// Parses, validates and resolves TOML text, relative to `path`'s folder; `path` is for messages.
    pub fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
        Config::parse_relative_to(text, path, path.parent().unwrap_or(Path::new("")))
    }

    /// [`Config::parse`] relative to `config_dir`.
    pub fn parse_relative_to(text: &str, path: &Path, config_dir: &Path) -> Result<Config, ConfigError> {
        let file = ConfigFile::from_toml(text, path)?;
        Config::resolve(file, config_dir).map_err(|(key, message)| ConfigError::Invalid {
            path: path.into(),
            line: line_of(text, &key),
            key,
            message,
        })
    }

    /// The one way from what the user wrote to what a run uses: validates `file` (`Err((key, what is
    /// wrong))`), then makes `run.split` required and every path absolute: `data.dir`,
    /// `evolution.seed_heuristic` and `evaluator.cache_dir` relative to `config_dir`, `run.output_dir`
    /// relative to the working directory (where a `--output-dir` would be). Resolving a resolved config
    /// again changes nothing, so a config written by [`Config::to_toml`] (a sweep point's `run.toml`, a
    /// run folder's `config.toml`) means the same wherever it is read from.
    pub fn resolve(file: ConfigFile, config_dir: &Path) -> Result<Config, (String, String)> {
        file.validate()?;
        let config = Config::try_from(file).map_err(|message| ("run.split".to_string(), message))?;
        Ok(config.relative_to(config_dir))
    }

    /// Every relative path made absolute: input paths against `config_dir`, `run.output_dir` against
    /// the working directory. Absolute paths are left as they are.
    pub fn relative_to(mut self, config_dir: &Path) -> Config {
        fn absolute(path: &Path) -> PathBuf {
            // Fails only for an empty path (or no working directory): then it stays as written.
            std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf())
        }
        for input in [&mut self.data.dir, &mut self.evolution.seed_heuristic, &mut self.evaluator.cache_dir]
            .into_iter()
            .flatten()
        {
            *input = absolute(&config_dir.join(&*input));
        }
        // A custom dataset's entries start from data.dir when it is set (now absolute).
        let base = self.data.dir.clone().unwrap_or_else(|| config_dir.to_path_buf());
        for entry in self.data.train.iter_mut().chain(&mut self.data.val).chain(&mut self.data.test) {
            *entry = absolute(&base.join(&*entry));
        }
        self.run.output_dir = absolute(&self.run.output_dir);
        self
    }

    /// The resolved config, as TOML (what a run directory records).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("config serialises")
    }

    pub fn split(&self) -> Split {
        self.run.split
    }

    /// Mutants per generation.
    pub fn mutants(&self) -> usize {
        (self.evolution.mutation_rate * self.evolution.pop_size as f64).round() as usize
    }
}

/// A recorded config as it was written (a manifest's, a run folder's): only `run.split` is required;
/// paths are taken as recorded. [`Config::resolve`] is the way from a user's file.
impl TryFrom<ConfigFile> for Config {
    type Error = String;

    fn try_from(file: ConfigFile) -> Result<Config, String> {
        let ConfigFile { run, data, evolution, evaluator, llm } = file;
        let split = match (run.split, data.dataset) {
            (Some(split), _) => split,
            (None, Dataset::Custom) => Split::Custom,
            (None, Dataset::Benchmark) => {
                return Err("is required: the held-out split (eth, hotel, univ, zara1 or zara2)".to_string());
            }
        };
        let run = RunConfig { name: run.name, output_dir: run.output_dir, seed: run.seed, budget: run.budget, split };
        Ok(Config { run, data, evolution, evaluator, llm })
    }
}

/// The line where `section.key` is set in `text`, if it is (for messages about valid TOML with a bad
/// value).
fn line_of(text: &str, dotted: &str) -> Option<usize> {
    let (section, key) = dotted.rsplit_once('.')?;
    let mut current = String::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if let Some(header) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            current = header.trim().to_string();
        } else if current == section {
            if let Some((k, _)) = line.split_once('=') {
                if k.trim() == key {
                    return Some(i + 1);
                }
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::parse(text, Path::new("c.toml"))
    }

    /// Issue 14, 5: a dataset of one's own from the config, resolved once, its errors naming the key.
    #[test]
    fn a_custom_dataset_resolves_with_its_lengths_and_paths() {
        let text = "[data]\ndataset = \"custom\"\nformat = \"csv\"\ntrain = [\"own/train\"]\nval = [\"own/val\"]\ntest = [\"own/test.csv\"]\n\
                    obs_len = 6\npred_len = 9\nframe_rate = 10.0\nframe_step = 1\nunits = \"cm\"\nscale = 0.5\n";
        let c = Config::parse(text, Path::new("/cfg/c.toml")).unwrap();
        assert_eq!(c.split(), Split::Custom);
        assert_eq!((c.data.shape(), c.data.format), (Shape::new(6, 9), DataFormat::Csv));
        assert_eq!(c.data.train, vec![PathBuf::from("/cfg/own/train")]);
        assert_eq!(c.data.test, vec![PathBuf::from("/cfg/own/test.csv")]);
        // What a run folder records reads back the same.
        assert_eq!(Config::parse(&c.to_toml(), Path::new("/elsewhere/config.toml")).unwrap(), c);
        // data.dir is the base of relative entries.
        let c = Config::parse(&format!("{text}dir = \"/data\"\n"), Path::new("/cfg/c.toml")).unwrap();
        assert_eq!(c.data.train, vec![PathBuf::from("/data/own/train")]);
        // A benchmark config records none of the new keys (old run folders compare equal).
        let bench = parse("[run]\nsplit = \"eth\"\n").unwrap();
        assert!(!bench.to_toml().contains("obs_len") && !bench.to_toml().contains("dataset"), "{}", bench.to_toml());
        assert_eq!(bench.data.shape(), Shape::ETH_UCY);
    }

    #[test]
    fn custom_dataset_errors_name_the_key_and_its_line() {
        let head = "[data]\ndataset = \"custom\"\ntrain = [\"a\"]\ntest = [\"b\"]\n";
        for (extra, key, word) in [
            ("obs_len = 1\n", "data.obs_len", "at least 2"),
            ("pred_len = 0\n", "data.pred_len", "at least 1"),
            ("frame_rate = 0\n", "data.frame_rate", "positive"),
            ("scale = -1\n", "data.scale", "positive"),
            ("frame_step = 0\n", "data.frame_step", "positive"),
            ("fitness_part = \"val\"\n", "data.val", "required"),
        ] {
            let err = parse(&format!("{head}{extra}")).unwrap_err();
            let msg = err.to_string();
            assert!(
                msg.contains(key) && msg.contains(word) && (msg.contains(":5") || key == "data.val"),
                "{extra}: {msg}"
            );
        }
        let err = parse("[data]\ndataset = \"custom\"\ntrain = [\"a\"]\n").unwrap_err().to_string();
        assert!(err.contains("data.test") && err.contains("required"), "{err}");
        // The final pick's validation part (evolution.validation = "val", the default) is required too.
        let err = parse(head).unwrap_err().to_string();
        assert!(err.contains("data.val") && err.contains("evolution.validation"), "{err}");
        assert!(parse(&format!("{head}[evolution]\nvalidation = \"none\"\n")).is_ok());
        let err = parse("[run]\nsplit = \"eth\"\n[data]\ndataset = \"custom\"\ntrain = [\"a\"]\ntest = [\"b\"]\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("run.split") && err.contains("leave run.split out"), "{err}");
        let err = parse("[run]\nsplit = \"eth\"\n[data]\nformat = \"csv\"\n").unwrap_err().to_string();
        assert!(err.contains("data.format") && err.contains("dataset = \"custom\""), "{err}");
        let err = parse("[data]\ndataset = \"custom\"\nformat = \"xml\"\n").unwrap_err().to_string();
        assert!(err.contains("xml"), "{err}");
    }

    #[test]
    fn minimal_config_gets_the_published_defaults() {
        let c = parse("[run]\nsplit = \"zara1\"\n").unwrap();
        assert_eq!(c.split(), Split::Zara1);
        assert_eq!((c.evolution.pop_size, c.evolution.init_pop_size, c.mutants()), (10, 8, 5));
        assert_eq!((c.run.budget, c.evaluator.rng_seed, c.llm.temperature), (50, 3, 1.0));
        assert_eq!(c.data.fitness_part, Part::Train);
    }

    #[test]
    fn ray_backend_keys_are_checked_and_local_stays_unwritten() {
        let c = parse("[run]\nsplit = \"eth\"\n").unwrap();
        assert_eq!(c.evaluator.backend, Backend::Local);
        assert!(!c.to_toml().contains("backend") && !c.to_toml().contains("[evaluator.ray]"), "{}", c.to_toml());
        let text = "[run]\nsplit = \"eth\"\n[evaluator]\nbackend = \"ray\"\n[evaluator.ray]\naddress = \"127.0.0.1:6379\"\nmax_in_flight = 4\n";
        let c = parse(text).unwrap();
        assert_eq!(c.evaluator.backend, Backend::Ray);
        let ray = c.evaluator.ray_or_default();
        assert_eq!((ray.address.as_str(), ray.max_in_flight, ray.cpus_per_task), ("127.0.0.1:6379", Some(4), 1.0));
        // A resolved config written out reads back the same.
        assert_eq!(Config::parse(&c.to_toml(), Path::new("c.toml")).unwrap(), c);
        for (value, key) in [
            ("address = \"http://h:1\"", "evaluator.ray.address"),
            ("address = \"headnode\"", "evaluator.ray.address"),
            ("address = \"ray://h:99999\"", "evaluator.ray.address"),
            ("cpus_per_task = 0", "evaluator.ray.cpus_per_task"),
            ("max_in_flight = 0", "evaluator.ray.max_in_flight"),
        ] {
            let text = format!("[run]\nsplit = \"eth\"\n[evaluator]\nbackend = \"ray\"\n[evaluator.ray]\n{value}\n");
            match parse(&text).unwrap_err() {
                ConfigError::Invalid { key: k, line, .. } => assert_eq!((k.as_str(), line), (key, Some(6)), "{value}"),
                other => panic!("{value}: {other:?}"),
            }
        }
        assert!(parse("[run]\nsplit = \"eth\"\n[evaluator]\nbackend = \"slurm\"\n").is_err());
        assert!(parse("[run]\nsplit = \"eth\"\n[evaluator.ray]\nadress = \"auto\"\n").is_err());
    }

    #[test]
    fn unknown_key_is_an_error_with_its_line() {
        let err = parse("[run]\nsplit = \"zara1\"\n\n[evolution]\npop_sise = 4\n").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("pop_sise") && msg.contains("line 5"), "{msg}");
    }

    #[test]
    fn wrong_type_and_negative_budget_are_parse_errors_with_lines() {
        let msg = parse("[run]\nsplit = \"zara1\"\nbudget = -5\n").unwrap_err().to_string();
        assert!(msg.contains("budget") && msg.contains("line 3"), "{msg}");
        let msg = parse("[run]\nsplit = \"zara1\"\n[evolution]\npop_size = \"ten\"\n").unwrap_err().to_string();
        assert!(msg.contains("line 4"), "{msg}");
    }

    #[test]
    fn invalid_values_name_the_key_and_line() {
        let err = parse("[run]\nsplit = \"eth\"\n\n[evolution]\npop_size = 0\n").unwrap_err();
        match &err {
            ConfigError::Invalid { key, line, .. } => {
                assert_eq!((key.as_str(), *line), ("evolution.pop_size", Some(5)))
            }
            other => panic!("{other:?}"),
        }
        assert!(err.to_string().starts_with("config c.toml:5: `evolution.pop_size`"), "{err}");
        for (text, key) in [
            ("[run]\n", "run.split"),
            ("[run]\nsplit = \"sdd\"\n", "run.split"),
            ("[run]\nsplit = \"eth\"\nbudget = 5\n", "run.budget"),
            // 1 + init_pop_size (8) = 9 leaves no room for a generation.
            ("[run]\nsplit = \"eth\"\nbudget = 9\n", "run.budget"),
            ("[run]\nsplit = \"eth\"\n[data]\nfitness_part = \"test\"\n", "data.fitness_part"),
            ("[run]\nsplit = \"eth\"\n[data]\nfitness_part = \"val\"\n", "evolution.validation"),
            ("[run]\nsplit = \"eth\"\n[evolution]\nvalidation_top = 0\n", "evolution.validation_top"),
            ("[run]\nsplit = \"eth\"\n[llm]\ntemperature = 3.0\n", "llm.temperature"),
            ("[run]\nsplit = \"eth\"\n[llm]\nbase_url = \"api.openai.com\"\n", "llm.base_url"),
            ("[run]\nsplit = \"eth\"\n[llm.mock]\nrate_429 = 2\n", "llm.mock.rate_429"),
            ("[run]\nsplit = \"eth\"\n[evaluator]\nworkers = 0\n", "evaluator.workers"),
            ("[run]\nsplit = \"eth\"\n[llm]\nprovider = \"anthropic\"\n", "llm.base_url"),
            (
                "[run]\nsplit = \"eth\"\n[llm]\nprovider = \"anthropic\"\nbase_url = \"https://api.anthropic.com/v1\"\ntemperature = 1.5\n",
                "llm.temperature",
            ),
            ("[run]\nsplit = \"eth\"\n[llm]\nmax_retry_after_s = 0\n", "llm.max_retry_after_s"),
            ("[run]\nsplit = \"eth\"\n[llm]\nmax_failed_calls_in_row = 0\n", "llm.max_failed_calls_in_row"),
        ] {
            match parse(text) {
                Err(ConfigError::Invalid { key: k, .. }) => assert_eq!(k, key, "{text}"),
                other => panic!("{text}: {other:?}"),
            }
        }
    }

    #[test]
    fn resolved_config_round_trips() {
        let c = parse("[run]\nsplit = \"hotel\"\n[llm]\nprovider = \"mock\"\n[llm.reflector]\nmodel = \"small\"\n")
            .unwrap();
        let again = parse(&c.to_toml()).unwrap();
        assert_eq!(c, again);
    }

    #[test]
    fn relative_paths_are_resolved_once_against_the_config_folder() {
        let text = "[run]\nsplit = \"eth\"\noutput_dir = \"out\"\n[data]\ndir = \"../data\"\n\
                    [evolution]\nseed_heuristic = \"seed.py\"\n[evaluator]\ncache_dir = \"/abs/cache\"\n";
        let c = Config::parse(text, Path::new("/configs/c.toml")).unwrap();
        assert_eq!(c.data.dir.as_deref(), Some(Path::new("/configs/../data")));
        assert_eq!(c.evolution.seed_heuristic.as_deref(), Some(Path::new("/configs/seed.py")));
        assert_eq!(c.evaluator.cache_dir.as_deref(), Some(Path::new("/abs/cache")));
        // The output folder is where the command was given, like --output-dir.
        assert_eq!(c.run.output_dir, std::env::current_dir().unwrap().join("out"));
        // What a run (or a sweep point) records means the same read from anywhere.
        let again = Config::parse(&c.to_toml(), Path::new("/elsewhere/run.toml")).unwrap();
        assert_eq!(again, c);
    }

    #[test]
    fn a_recorded_config_needs_its_split() {
        let file = ConfigFile::from_toml("[run]\nbudget = 20\n", Path::new("c.toml")).unwrap();
        assert!(Config::try_from(file.clone()).is_err());
        let err = Config::resolve(file, Path::new("")).unwrap_err();
        assert_eq!(err.0, "run.split");
        let recorded: Config = toml::from_str("[run]\nsplit = \"univ\"\noutput_dir = \"runs\"\n").unwrap();
        assert_eq!((recorded.split(), recorded.run.output_dir.as_path()), (Split::Univ, Path::new("runs")));
    }

    #[test]
    fn missing_file_is_a_read_error() {
        let err = Config::load(Path::new("/nonexistent/run.toml")).unwrap_err();
        assert!(matches!(err, ConfigError::Read { .. }), "{err:?}");
        assert!(err.to_string().contains("/nonexistent/run.toml"));
    }
}

#[cfg(test)]
mod properties {
    use proptest::prelude::*;

    use super::*;

    proptest! {
        /// Any text is a config or an error, never a panic.
        #[test]
        fn arbitrary_text_never_panics(text in "\\PC{0,300}") {
            let _ = Config::parse(&text, Path::new("c.toml"));
        }

        /// Any value of a known key is accepted or rejected with that key named.
        #[test]
        fn bad_values_name_their_key(
            key in prop::sample::select(vec![
                ("evolution", "pop_size"), ("evolution", "mutation_rate"), ("evolution", "cges_temperature"),
                ("run", "budget"), ("evaluator", "timeout_s"), ("evaluator", "time_ms_per_scene"),
                ("evaluator", "time_floor_s"), ("llm", "temperature"), ("llm", "max_concurrency"),
                ("llm", "request_timeout_s"), ("llm", "stream_idle_timeout_s"),
            ]),
            value in prop_oneof![(-1000i64..1000).prop_map(|v| v.to_string()), (-10.0f64..10.0).prop_map(|v| format!("{v:.3}"))],
        ) {
            let (text, at) = if key.0 == "run" {
                (format!("[run]\nsplit = \"eth\"\n{} = {value}\n", key.1), 3)
            } else {
                (format!("[run]\nsplit = \"eth\"\n[{}]\n{} = {value}\n", key.0, key.1), 4)
            };
            match Config::parse(&text, Path::new("c.toml")) {
                Ok(_) => {}
                Err(ConfigError::Invalid { key: k, line, .. }) => {
                    prop_assert_eq!(k, format!("{}.{}", key.0, key.1));
                    prop_assert_eq!(line, Some(at));
                }
                Err(ConfigError::Parse { message, .. }) => {
                    let here = format!("line {at}");
                    prop_assert!(message.contains(&here), "{}", message)
                }
                Err(other) => prop_assert!(false, "{other}"),
            }
        }
    }
}
