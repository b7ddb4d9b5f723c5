//! The defaults that the crates below the config share with it, each written once: the config's
//! `Default`, the executor's `Limits::default`, the command line's flags and the commands that build
//! an evaluator of their own all take them from here. (Defaults only the config has, such as the
//! search's hyperparameters, are in `trajevo-config`'s `Default` impls.)

/// A candidate's CPU-time budget per scene it runs on, milliseconds (`evaluator.time_ms_per_scene`;
/// see `budget.rs`): the CPU its process spends (every thread, its import included), not the wall
/// clock, so that its verdict does not depend on what else the machine runs. Real heuristics cost
/// 0.2–10 ms per scene; `benches/budget_check.sh` checks every recorded and published heuristic
/// against it on every test part.
pub const TIME_MS_PER_SCENE: f64 = 200.0;
/// The least CPU-time limit of a candidate, seconds (`evaluator.time_floor_s`): the fixed start-up
/// and tiny sets.
pub const TIME_FLOOR_S: f64 = 10.0;
/// The most CPU time a candidate gets, seconds (`evaluator.time_cap_s`): what a candidate that loops
/// forever costs on a large set.
pub const TIME_CAP_S: f64 = 600.0;
/// CPU-time limit of a fixed-timeout evaluation, seconds: `Limits::default()` of the executor, when no
/// per-scene budget is given.
pub const TIMEOUT_S: f64 = 20.0;
/// A candidate's wall-clock cap is this many times its CPU-time limit: it stops what uses no CPU
/// (a sleep, a wait that never ends) and nothing that computes. A candidate that computes all the
/// time reaches its CPU limit first as long as it gets more than a tenth of a core: on this 2-core
/// machine that is a load average below 20 (the heaviest measured while tuning the budget was 14,
/// where CPU-bound work ran 5–15× slower on the wall than alone). Higher would let a hung candidate
/// hold a worker longer (10 × the 10 s floor: 100 s) for no gain.
pub const WALL_FACTOR: f64 = 10.0;
/// Address-space cap of a candidate, MiB (`evaluator.memory_mb`).
pub const MEMORY_MB: u64 = 4096;
/// numpy's global RNG is reset to this before every scene (`evaluator.rng_seed`; the reference's).
pub const RNG_SEED: u32 = 3;
/// The function a candidate defines.
pub const ENTRY: &str = "predict_trajectory";
/// A candidate's stdout/stderr kept for its report, bytes.
pub const MAX_CAPTURE_BYTES: usize = 64 << 10;
/// A candidate's stdout/stderr past this kills it (`output_limit`), bytes.
pub const MAX_OUTPUT_BYTES: u64 = 8 << 20;
/// The most characters of a failure's text (a candidate writes its own, of any length): a longer one
/// keeps its start and its end, with `… N characters cut …` between, wherever it is stored (journal,
/// summary, evaluation cache) or printed (`eval`, `analyze`, reports). See `Failure::cap_text`.
pub const MAX_FAILURE_CHARS: usize = 8 << 10;
/// The Ray cluster a `backend = "ray"` evaluator joins (`evaluator.ray.address`): "auto" finds the
/// cluster this machine belongs to (`ray start` ran here, or `RAY_ADDRESS`).
pub const RAY_ADDRESS: &str = "auto";
/// CPUs Ray reserves for each evaluation task (`evaluator.ray.cpus_per_task`): a candidate runs on one
/// core, as locally.
pub const RAY_CPUS_PER_TASK: f64 = 1.0;
/// Times Ray reruns a task whose node or worker process died (`evaluator.ray.max_retries`).
pub const RAY_MAX_RETRIES: u32 = 3;
/// Ray evaluations go to actors that keep a sandboxed worker warm on their node
/// (`evaluator.ray.warm_workers`): no worker start-up per evaluation.
pub const RAY_WARM_WORKERS: bool = true;
