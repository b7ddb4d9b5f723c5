//! The scoring process's side: a pool of worker processes (see `worker.rs`) behind the
//! [`CandidateExecutor`] trait.

use std::collections::VecDeque;
use std::ffi::OsString;
use std::future::Future;
use std::os::fd::{AsRawFd, OwnedFd};
use std::path::PathBuf;
use std::process::Stdio;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::process::{Child, ChildStdin, ChildStdout};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use crate::protocol::{self, Job, RunOutcome, RunRequest, TransformRequest, WorkerInfo};
use crate::sys::{self, OUTPUT_FD};
use crate::worker::MAX_DATASETS;
use crate::{Failure, FailureKind};
use trajevo_types::{TimeBudget, defaults};

/// Samples per prediction (K), re-exported from the shape in trajevo-types.
pub use trajevo_types::SAMPLES;
use trajevo_types::Shape;
/// Time a worker gets beyond the candidate's wall-clock cap to report before it is presumed hung.
const REPLY_GRACE: Duration = Duration::from_secs(10);
const STARTUP_TIMEOUT: Duration = Duration::from_secs(60);

/// Evaluator-side failures (not the candidate's fault): the run cannot go on without a fix.
#[derive(Debug, thiserror::Error)]
pub enum ExecutorError {
    #[error("cannot start the evaluator worker {program}: {source}")]
    Spawn { program: PathBuf, source: std::io::Error },
    #[error("the evaluator worker did not start: {0}")]
    Startup(String),
    #[error("evaluator worker error: {0}")]
    Worker(String),
    #[error("cannot create the worker's output buffer ({capacity} bytes): {source}")]
    OutputBuffer { capacity: u64, source: std::io::Error },
}

/// How to start workers.
#[derive(Debug, Clone)]
pub struct ExecutorConfig {
    /// The program to run as a worker: the `trajevo-rs` binary itself.
    pub program: PathBuf,
    /// Arguments that make it a worker.
    pub args: Vec<OsString>,
    /// Candidates run at once (one worker each).
    pub workers: usize,
    /// Bytes of each worker's shared output buffer (the largest split's predictions must fit).
    pub output_capacity: u64,
    /// `PYTHONPATH` for the embedded interpreter; `None` uses `TRAJEVO_PYTHONPATH`, else the
    /// site-packages of the Python this binary was built against. (`PYTHONHOME` likewise comes from
    /// `TRAJEVO_PYTHONHOME`, else the build interpreter's base prefix.)
    pub python_path: Option<OsString>,
    /// Host paths the worker's start-up probe tries to open from inside a candidate's sandbox
    /// (reported in [`WorkerInfo::candidate`]; `doctor` passes a data file).
    pub probe_paths: Vec<PathBuf>,
}

impl ExecutorConfig {
    /// Workers run `program __worker`, one per core.
    pub fn new(program: PathBuf) -> ExecutorConfig {
        ExecutorConfig {
            program,
            args: vec!["__worker".into()],
            workers: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
            output_capacity: 512 << 20,
            python_path: None,
            probe_paths: Vec::new(),
        }
    }
}

/// Per-candidate limits.
#[derive(Debug, Clone)]
pub struct Limits {
    /// CPU time of this run (the whole batch): what the candidate's process may use, user + system,
    /// every thread of it, its import included. With a `budget`, the evaluator sets it for each batch
    /// it runs from the batch's scene count ([`Limits::for_scenes`]).
    pub timeout: Duration,
    /// The wall-clock cap is this many times `timeout` ([`Limits::wall_timeout`]; default
    /// [`defaults::WALL_FACTOR`]): it stops a candidate that does not compute (sleeps, waits, hangs).
    pub wall_factor: f64,
    /// The per-scene budget the timeout is computed from; `None`: `timeout` is a fixed total (an
    /// explicit `--timeout-s` / `evaluator.timeout_s`, or a caller's own limit).
    pub budget: Option<TimeBudget>,
    /// How `timeout` came about (`25 ms/scene × 2322 scenes, floor 10 s`), quoted by a timeout's message.
    pub timeout_note: Option<String>,
    /// Address-space cap (RLIMIT_AS) of the candidate's process.
    pub memory_bytes: u64,
    /// stdout/stderr kept for the report; the rest is counted and dropped.
    pub max_capture_bytes: usize,
    /// stdout/stderr beyond this kills the candidate (output_limit).
    pub max_output_bytes: u64,
    /// numpy's global RNG is reset to this before every scene's call (the reference uses 3).
    pub seed: u32,
    /// Name of the function to call.
    pub entry: String,
    /// Deliver one scene per round and time each (`RunOutcome::scene_seconds`).
    pub time_scenes: bool,
}

impl Default for Limits {
    fn default() -> Limits {
        Limits {
            timeout: Duration::from_secs_f64(defaults::TIMEOUT_S),
            wall_factor: defaults::WALL_FACTOR,
            budget: None,
            timeout_note: None,
            memory_bytes: defaults::MEMORY_MB << 20,
            max_capture_bytes: defaults::MAX_CAPTURE_BYTES,
            max_output_bytes: defaults::MAX_OUTPUT_BYTES,
            seed: defaults::RNG_SEED,
            entry: defaults::ENTRY.into(),
            time_scenes: false,
        }
    }
}

impl Limits {
    /// The wall-clock cap: `wall_factor` × the CPU-time limit (at least the CPU-time limit).
    pub fn wall_timeout(&self) -> Duration {
        self.timeout.mul_f64(self.wall_factor.max(1.0))
    }

    /// These limits for a run on `scenes` scenes: with a budget, its CPU-time limit is the budget's
    /// limit there (`clamp(per_scene × scenes, floor, cap)`); without, the fixed timeout stands. The
    /// worker stops the candidate at that CPU time (and RLIMIT_CPU, a second later, should the
    /// worker fall behind), or at the wall-clock cap.
    pub fn for_scenes(&self, scenes: usize) -> Limits {
        match self.budget {
            Some(budget) => {
                let limit = budget.limit(scenes);
                Limits { timeout: limit.limit, timeout_note: Some(limit.explain()), ..self.clone() }
            }
            None => self.clone(),
        }
    }
}

/// The observations of a split, as candidates see them: `obs` is `[sum(agents), 8, 2]` float32.
/// Built once and loaded into each worker once (the id says which split a worker already has).
/// A candidate gets the scenes round by round: with `origins` (each scene's data file and start
/// index), scenes of one file are delivered in time order, each only after every scene whose future
/// it observes was committed; without, one scene per round (always safe, slower).
#[derive(Debug)]
pub struct ObsBatch {
    id: u64,
    /// Observed and predicted frames of every scene (the benchmark's 8 and 12 unless shaped).
    pub shape: Shape,
    pub agents: Vec<u32>,
    pub obs: Vec<f32>,
    pub origins: Option<Vec<(u32, u32)>>,
}

static NEXT_BATCH: AtomicU64 = AtomicU64::new(1);

impl ObsBatch {
    pub fn new(agents: Vec<u32>, obs: Vec<f32>) -> ObsBatch {
        ObsBatch::shaped(Shape::ETH_UCY, agents, obs, None)
    }

    /// With each scene's (file, start index among the file's distinct frames).
    pub fn with_origins(agents: Vec<u32>, obs: Vec<f32>, origins: Vec<(u32, u32)>) -> ObsBatch {
        ObsBatch::shaped(Shape::ETH_UCY, agents, obs, Some(origins))
    }

    /// Scenes of `shape` (a custom dataset's lengths): `obs` is `[sum(agents), obs_len, 2]`.
    pub fn shaped(shape: Shape, agents: Vec<u32>, obs: Vec<f32>, origins: Option<Vec<(u32, u32)>>) -> ObsBatch {
        let total: usize = agents.iter().map(|&a| a as usize).sum();
        assert_eq!(obs.len(), total * shape.obs_floats(), "observations must be [agents, obs_len, COORDS]");
        if let Some(origins) = &origins {
            assert_eq!(origins.len(), agents.len(), "one origin per scene");
        }
        ObsBatch { id: NEXT_BATCH.fetch_add(1, Ordering::Relaxed), shape, agents, obs, origins }
    }

    /// Which batch this is (a worker, or a cluster's object store, holds each one once).
    pub fn id(&self) -> u64 {
        self.id
    }

    pub fn total_agents(&self) -> usize {
        self.agents.iter().map(|&a| a as usize).sum()
    }

    /// Floats of a whole prediction: scene after scene, each `[20, agents, 12, 2]`.
    pub fn prediction_len(&self) -> usize {
        SAMPLES * self.shape.fut_floats() * self.total_agents()
    }
}

/// A candidate's run: what happened and, when it succeeded (`outcome.failure` is `None`), its
/// predictions (`P`: the executor's own type, [`Predictions`] for the fork-server).
pub struct Execution<P = Predictions> {
    pub outcome: RunOutcome,
    pub predictions: Option<P>,
}

/// A finished candidate's predictions, read in place from the worker's shared buffer. Holding it
/// holds the worker; dropping it clears the buffer and gives the worker back to the pool.
pub struct Predictions {
    worker: Option<Worker>,
    pool: Arc<Pool>,
    len: usize,
    _permit: OwnedSemaphorePermit,
}

impl Predictions {
    /// Scene after scene, each `[20, agents, 12, 2]` float32, row-major.
    pub fn as_slice(&self) -> &[f32] {
        let worker = self.worker.as_ref().expect("present until drop");
        let bytes = &worker.output[..self.len * 4];
        // SAFETY: the mapping is page-aligned, and the child that wrote it has been reaped (nothing
        // writes to it while this lease lives: the worker is idle until it is returned).
        unsafe { std::slice::from_raw_parts(bytes.as_ptr().cast::<f32>(), self.len) }
    }
}

impl AsRef<[f32]> for Predictions {
    fn as_ref(&self) -> &[f32] {
        self.as_slice()
    }
}

impl Drop for Predictions {
    fn drop(&mut self) {
        // The buffer is not cleared: a candidate is scored only when the worker copied every one of
        // its scenes into it, and no child ever maps it. Keeping its pages saves faulting them in
        // again for every candidate.
        if let Some(worker) = self.worker.take() {
            self.pool.put(worker);
        }
    }
}

/// Runs candidate sources over a split's observations. The fork-server is the backend today; an
/// own-GIL subinterpreter backend can implement this trait once numpy and pyo3 support it, and tests
/// implement it in memory (scores from a table, no Python).
pub trait CandidateExecutor: Send + Sync {
    /// A completed run's predictions, scene after scene, each `[20, agents, 12, 2]` float32
    /// ([`ObsBatch::prediction_len`] floats in all). Moved to a blocking thread to be scored, then
    /// dropped there (the fork-server's lease gives its worker back on drop).
    type Predictions: AsRef<[f32]> + Send + 'static;

    /// Candidates this executor runs at once (an evaluator splits one candidate across them when
    /// it is alone).
    fn workers(&self) -> usize {
        1
    }

    fn execute(
        &self,
        source: &str,
        batch: &Arc<ObsBatch>,
        limits: &Limits,
    ) -> impl Future<Output = Result<Execution<Self::Predictions>, ExecutorError>> + Send;
}

/// A pool of warm embedded interpreters that fork one child per candidate.
#[derive(Clone)]
pub struct ForkServer {
    pool: Arc<Pool>,
}

struct Pool {
    config: ExecutorConfig,
    idle: Mutex<Vec<Worker>>,
    permits: Arc<Semaphore>,
}

impl Pool {
    fn put(&self, worker: Worker) {
        self.idle.lock().expect("pool lock").push(worker);
    }

    fn take(&self) -> Option<Worker> {
        self.idle.lock().expect("pool lock").pop()
    }
}

impl ForkServer {
    pub fn new(config: ExecutorConfig) -> ForkServer {
        let permits = Arc::new(Semaphore::new(config.workers.max(1)));
        ForkServer { pool: Arc::new(Pool { config, idle: Mutex::new(Vec::new()), permits }) }
    }

    pub fn workers(&self) -> usize {
        self.pool.config.workers.max(1)
    }

    /// Bytes of predictions a job may give (each worker's output buffer).
    pub fn output_capacity(&self) -> u64 {
        self.pool.config.output_capacity
    }

    /// Starts every worker now (instead of on first use) and returns their versions.
    pub async fn warm_up(&self) -> Result<WorkerInfo, ExecutorError> {
        let mut info = None;
        let mut started = Vec::new();
        for _ in 0..self.workers() {
            let worker = Worker::spawn(&self.pool.config).await?;
            info = Some(worker.info.clone());
            started.push(worker);
        }
        for worker in started {
            self.pool.put(worker);
        }
        Ok(info.expect("at least one worker"))
    }
}

impl CandidateExecutor for ForkServer {
    type Predictions = Predictions;

    fn workers(&self) -> usize {
        ForkServer::workers(self)
    }

    async fn execute(&self, source: &str, batch: &Arc<ObsBatch>, limits: &Limits) -> Result<Execution, ExecutorError> {
        // The queue wait: from the submission to a worker slot taken (a worker started, if none
        // was idle, counts as the candidate's own time).
        let submitted = std::time::Instant::now();
        let (permit, mut worker, queue_seconds) = self.checkout(submitted).await?;
        let len = batch.prediction_len();
        let capacity = self.pool.config.output_capacity;
        if (len * 4) as u64 > capacity {
            self.pool.put(worker);
            return Err(ExecutorError::Worker(format!(
                "the predictions of this split need {} MiB but the output buffer holds {} MiB; raise the output capacity",
                (len * 4) >> 20,
                capacity >> 20
            )));
        }
        let request = RunRequest {
            job: Job::Candidate {
                dataset: batch.id,
                source: source.to_string(),
                entry: limits.entry.clone(),
                seed: limits.seed,
                samples: SAMPLES as u32,
                one_scene_per_round: limits.time_scenes,
            },
            timeout_ms: limits.timeout.as_millis() as u64,
            wall_timeout_ms: limits.wall_timeout().as_millis() as u64,
            timeout_note: limits.timeout_note.clone(),
            memory_bytes: limits.memory_bytes,
            max_capture_bytes: limits.max_capture_bytes,
            max_output_bytes: limits.max_output_bytes,
        };
        let reply =
            tokio::time::timeout(limits.wall_timeout() + REPLY_GRACE, worker.run_request(Some(batch), &request)).await;
        let reply = reply.map(|r| r.map(|outcome| RunOutcome { queue_seconds, ..outcome }));
        match reply {
            Ok(Ok(outcome)) if outcome.failure.is_none() => Ok(Execution {
                outcome,
                predictions: Some(Predictions { worker: Some(worker), pool: self.pool.clone(), len, _permit: permit }),
            }),
            Ok(Ok(outcome)) => {
                self.pool.put(worker);
                Ok(Execution { outcome, predictions: None })
            }
            Ok(Err(WorkerFault::Refused(message))) => {
                self.pool.put(worker);
                Err(ExecutorError::Worker(message))
            }
            // The worker died or hung (a candidate may kill its parent): drop it (kill_on_drop) and
            // report the candidate as failed; the next candidate gets a fresh worker.
            Ok(Err(WorkerFault::Lost(message))) => Ok(lost(message, queue_seconds)),
            Err(_) => Ok(lost(
                format!(
                    "the evaluator worker did not answer within {:.0} s of the timeout; it was killed",
                    REPLY_GRACE.as_secs_f64()
                ),
                queue_seconds,
            )),
        }
    }
}

impl ForkServer {
    /// A slot and an idle worker (a new one when none is idle).
    /// Also the seconds since `submitted` until the slot was free: the time the job queued.
    async fn checkout(
        &self,
        submitted: std::time::Instant,
    ) -> Result<(OwnedSemaphorePermit, Worker, f64), ExecutorError> {
        let permit = self.pool.permits.clone().acquire_owned().await.expect("semaphore never closed");
        let queued = submitted.elapsed().as_secs_f64();
        let worker = match self.pool.take() {
            Some(worker) => worker,
            None => Worker::spawn(&self.pool.config).await?,
        };
        Ok((permit, worker, queued))
    }

    /// Runs `trajevo_offline.transform` on `request` in a sandboxed child (the sources are tokenized,
    /// never executed) and returns the new source.
    pub async fn transform(&self, request: &TransformRequest, timeout: Duration) -> Result<String, ExecutorError> {
        let (_permit, mut worker, _) = self.checkout(std::time::Instant::now()).await?;
        let limits = Limits::default();
        let request = RunRequest {
            job: Job::Transform(request.clone()),
            timeout_ms: timeout.as_millis() as u64,
            wall_timeout_ms: Limits { timeout, ..limits.clone() }.wall_timeout().as_millis() as u64,
            timeout_note: None,
            memory_bytes: limits.memory_bytes,
            max_capture_bytes: limits.max_capture_bytes,
            max_output_bytes: limits.max_output_bytes,
        };
        let patience = Duration::from_millis(request.wall_timeout_ms) + REPLY_GRACE;
        match tokio::time::timeout(patience, worker.run_request(None, &request)).await {
            Ok(Ok(outcome)) => {
                self.pool.put(worker);
                match (outcome.source, outcome.failure) {
                    (Some(source), None) => Ok(source),
                    (_, failure) => Err(ExecutorError::Worker(format!(
                        "transform failed: {}",
                        failure.map(|f| f.to_string()).unwrap_or_else(|| "no result".into())
                    ))),
                }
            }
            Ok(Err(WorkerFault::Refused(m) | WorkerFault::Lost(m))) => Err(ExecutorError::Worker(m)),
            Err(_) => Err(ExecutorError::Worker("the worker did not answer a transform request".into())),
        }
    }
}

fn lost(message: String, queue_seconds: f64) -> Execution {
    Execution {
        outcome: RunOutcome {
            failure: Some(Failure { kind: FailureKind::WorkerLost, message }),
            queue_seconds,
            ..RunOutcome::default()
        },
        predictions: None,
    }
}

enum WorkerFault {
    /// The worker is fine but refused the request (an evaluator configuration problem).
    Refused(String),
    /// The worker is gone.
    Lost(String),
}

struct Worker {
    child: Child,
    stdin: ChildStdin,
    stdout: ChildStdout,
    /// The output buffer the worker writes (kept open for the worker's whole life).
    _memfd: OwnedFd,
    output: memmap2::Mmap,
    /// Batches loaded in the worker, oldest first (the worker keeps the same MAX_DATASETS).
    loaded: VecDeque<u64>,
    info: WorkerInfo,
    /// Removed when the worker is dropped: candidates' temp dirs live inside.
    _tmp: TempDir,
}

impl Worker {
    async fn spawn(config: &ExecutorConfig) -> Result<Worker, ExecutorError> {
        let memfd = sys::sealed_memfd(config.output_capacity)
            .map_err(|source| ExecutorError::OutputBuffer { capacity: config.output_capacity, source })?;
        // SAFETY: a read-only shared mapping of a memfd that cannot shrink (sealed).
        let output = unsafe { memmap2::MmapOptions::new().len(config.output_capacity as usize).map(&memfd) }
            .map_err(|source| ExecutorError::OutputBuffer { capacity: config.output_capacity, source })?;
        let tmp = TempDir::new().map_err(|source| ExecutorError::Spawn { program: config.program.clone(), source })?;

        let mut cmd = tokio::process::Command::new(&config.program);
        cmd.args(&config.args)
            .env_clear()
            .envs(worker_env(config, &tmp.0))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .kill_on_drop(true);
        let fd = memfd.as_raw_fd();
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            cmd.pre_exec(move || {
                if fd == OUTPUT_FD {
                    sys::check(libc::fcntl(fd, libc::F_SETFD, 0))?;
                } else {
                    sys::check(libc::dup2(fd, OUTPUT_FD))?;
                }
                // The worker dies with this process. PDEATHSIG follows the spawning *thread*: spawn
                // only from async code (runtime threads live as long as the runtime), never from
                // spawn_blocking.
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong);
                // Own process group: a terminal's Ctrl-C reaches us, and we stop workers ourselves.
                libc::setpgid(0, 0);
                Ok(())
            });
        }
        let mut child =
            cmd.spawn().map_err(|source| ExecutorError::Spawn { program: config.program.clone(), source })?;
        let stdin = child.stdin.take().expect("piped");
        let mut stdout = child.stdout.take().expect("piped");
        let first = tokio::time::timeout(STARTUP_TIMEOUT, protocol::read_frame_async(&mut stdout)).await;
        let info = match first {
            Ok(Ok((protocol::READY, payload))) => serde_json::from_slice::<WorkerInfo>(&payload)
                .map_err(|e| ExecutorError::Startup(format!("bad READY message: {e}")))?,
            Ok(Ok((protocol::ERROR, payload))) => {
                return Err(ExecutorError::Startup(String::from_utf8_lossy(&payload).into_owned()));
            }
            Ok(Ok((kind, _))) => return Err(ExecutorError::Startup(format!("unexpected frame {kind}"))),
            Ok(Err(e)) => {
                let status = child.wait().await.map(|s| s.to_string()).unwrap_or_default();
                return Err(ExecutorError::Startup(format!(
                    "{e}; the worker exited ({status}); see its messages above (is {} a trajevo-rs binary?)",
                    config.program.display()
                )));
            }
            Err(_) => return Err(ExecutorError::Startup(format!("no answer within {STARTUP_TIMEOUT:?}"))),
        };
        Ok(Worker { child, stdin, stdout, _memfd: memfd, output, loaded: VecDeque::new(), info, _tmp: tmp })
    }

    /// Sends `request`, loading `batch` first unless it is loaded (a transform needs none).
    async fn run_request(&mut self, batch: Option<&ObsBatch>, request: &RunRequest) -> Result<RunOutcome, WorkerFault> {
        let lost =
            |what: &str, e: std::io::Error| WorkerFault::Lost(format!("the evaluator worker died ({what}: {e})"));
        if let Some(batch) = batch.filter(|b| !self.loaded.contains(&b.id)) {
            let header = protocol::encode_load_header(batch.id, batch.shape, &batch.agents, batch.origins.as_deref());
            protocol::write_frame_async(&mut self.stdin, protocol::LOAD, &[&header, protocol::f32_bytes(&batch.obs)])
                .await
                .map_err(|e| lost("load", e))?;
            match protocol::read_frame_async(&mut self.stdout).await.map_err(|e| lost("load", e))? {
                (protocol::LOADED, _) => {}
                (kind, _) => return Err(WorkerFault::Lost(format!("unexpected reply {kind} to LOAD"))),
            }
            if self.loaded.len() == MAX_DATASETS {
                self.loaded.pop_front();
            }
            self.loaded.push_back(batch.id);
        }
        let body = serde_json::to_vec(request).expect("request serialises");
        protocol::write_frame_async(&mut self.stdin, protocol::RUN, &[&body]).await.map_err(|e| lost("run", e))?;
        match protocol::read_frame_async(&mut self.stdout).await.map_err(|e| lost("run", e))? {
            (protocol::RESULT, payload) => serde_json::from_slice(&payload)
                .map_err(|e| WorkerFault::Lost(format!("bad RESULT from the worker: {e}"))),
            (protocol::ERROR, payload) => Err(WorkerFault::Refused(String::from_utf8_lossy(&payload).into_owned())),
            (kind, _) => Err(WorkerFault::Lost(format!("unexpected reply {kind} to RUN"))),
        }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        let _ = self.child.start_kill();
    }
}

fn worker_env(config: &ExecutorConfig, tmp: &std::path::Path) -> Vec<(OsString, OsString)> {
    let python_path = config
        .python_path
        .clone()
        .or_else(|| std::env::var_os("TRAJEVO_PYTHONPATH"))
        .unwrap_or_else(|| env!("TRAJEVO_BUILD_SITE_PACKAGES").into());
    let python_home = std::env::var_os("TRAJEVO_PYTHONHOME").unwrap_or_else(|| env!("TRAJEVO_BUILD_PYTHONHOME").into());
    // A scrubbed environment: no API keys or tokens reach the worker or its children.
    let mut env: Vec<(OsString, OsString)> = vec![
        ("PYTHONHOME".into(), python_home),
        ("PYTHONPATH".into(), python_path),
        ("PYTHONNOUSERSITE".into(), "1".into()),
        ("PYTHONDONTWRITEBYTECODE".into(), "1".into()),
        ("PYTHONHASHSEED".into(), "0".into()),
        // The worker must stay single-threaded to fork safely, and one candidate = one core.
        ("OPENBLAS_NUM_THREADS".into(), "1".into()),
        ("OMP_NUM_THREADS".into(), "1".into()),
        ("MKL_NUM_THREADS".into(), "1".into()),
        ("LANG".into(), "C.UTF-8".into()),
        ("PATH".into(), "/usr/bin:/bin".into()),
        ("HOME".into(), tmp.into()),
        ("TMPDIR".into(), tmp.into()),
        ("TRAJEVO_WORKER_TMP".into(), tmp.into()),
    ];
    if !config.probe_paths.is_empty() {
        let joined = std::env::join_paths(&config.probe_paths).unwrap_or_default();
        env.push(("TRAJEVO_PROBE_PATHS".into(), joined));
    }
    // Machine-specific OpenBLAS settings that keep numpy correct on some CPUs.
    for key in ["OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE"] {
        if let Some(value) = std::env::var_os(key) {
            env.push((key.into(), value));
        }
    }
    env
}

/// A private temp folder, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> std::io::Result<TempDir> {
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let base = std::env::temp_dir();
        loop {
            let n = NEXT.fetch_add(1, Ordering::Relaxed);
            let path = base.join(format!("trajevo-worker-{}-{n}", std::process::id()));
            match std::fs::DirBuilder::new().mode_0700().create(&path) {
                Ok(()) => return Ok(TempDir(path)),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(e),
            }
        }
    }
}

trait Mode0700 {
    fn mode_0700(&mut self) -> &mut Self;
}

impl Mode0700 for std::fs::DirBuilder {
    fn mode_0700(&mut self) -> &mut Self {
        use std::os::unix::fs::DirBuilderExt;
        self.mode(0o700)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
