//! [`RayExecutor`]: evaluations and sweep points as Ray tasks, through the Python bridge.

use std::collections::{HashMap, HashSet};
use std::os::fd::{AsRawFd, FromRawFd};
use std::path::PathBuf;
use std::process::Stdio;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::sync::{Semaphore, mpsc, oneshot};
use trajevo_python::{CandidateExecutor, Execution, ExecutorError, Limits, ObsBatch, RunOutcome, WorkerInfo};

use crate::wire::{NodeJob, NodeResult, decode_f32, encode_batch};

const BRIDGE_SOURCE: &str = include_str!("../../../python/trajevo_ray_bridge.py");

/// How to reach the cluster (the resolved `[evaluator.ray]`).
#[derive(Debug, Clone)]
pub struct RayOptions {
    pub address: String,
    pub cpus_per_task: f64,
    /// `None`: the cluster's CPUs / `cpus_per_task`.
    pub max_in_flight: Option<usize>,
    pub max_retries: u32,
    /// Evaluations go to a pool of Ray actors, each keeping a sandboxed worker warm on its node
    /// (`__ray-serve`); `false`: each evaluation is a task that starts its own (`__ray-task`).
    pub warm_workers: bool,
    /// The trajevo-rs binary on the nodes.
    pub binary: PathBuf,
    /// The Python the bridge runs in: `$TRAJEVO_RAY_PYTHON`, else the venv this binary was built with.
    pub python: PathBuf,
}

impl RayOptions {
    pub fn new(address: impl Into<String>, binary: PathBuf) -> RayOptions {
        let python = std::env::var_os("TRAJEVO_RAY_PYTHON")
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from(trajevo_python::BUILD_PYTHON));
        RayOptions {
            address: address.into(),
            cpus_per_task: trajevo_types::defaults::RAY_CPUS_PER_TASK,
            max_in_flight: None,
            max_retries: trajevo_types::defaults::RAY_MAX_RETRIES,
            warm_workers: trajevo_types::defaults::RAY_WARM_WORKERS,
            binary,
            python,
        }
    }
}

/// Why the Ray backend cannot start or go on. Each is a fix for the user (the CLI exits 2 on them).
#[derive(Debug, thiserror::Error)]
pub enum RayError {
    #[error("cannot start the Ray bridge with {python}: {source} (run scripts/bootstrap, or set TRAJEVO_RAY_PYTHON)")]
    Spawn { python: PathBuf, source: std::io::Error },
    #[error("{0}")]
    RayMissing(String),
    #[error("{0}")]
    Address(String),
    #[error("{0}")]
    BinaryMissing(String),
    #[error("a Ray node cannot run candidates: {0}")]
    Node(String),
    #[error("the Ray bridge failed: {0}")]
    Bridge(String),
}

/// One node of the cluster, as its probe saw it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NodeInfo {
    pub node: String,
    pub address: String,
    pub host: String,
    pub cpus: f64,
    /// The sandboxed worker started there: its Python, numpy and active sandbox layers.
    pub worker: Option<WorkerInfo>,
}

/// The cluster when the bridge connected.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ClusterInfo {
    pub ray_version: String,
    pub cpus: f64,
    /// Evaluations in flight at once: `max_in_flight`, else the cluster's CPUs / `cpus_per_task`
    /// (with warm workers, the size of the actor pool).
    pub slots: usize,
    pub nodes: Vec<NodeInfo>,
}

#[derive(Deserialize)]
struct Header {
    op: String,
    #[serde(default)]
    id: u64,
    #[serde(default)]
    bytes: usize,
    #[serde(default)]
    kind: String,
    #[serde(default)]
    message: String,
    /// An `exited` point: the rest of its line.
    #[serde(flatten)]
    rest: serde_json::Map<String, serde_json::Value>,
}

/// What the bridge answered for one run.
enum Reply {
    Done(Vec<u8>),
    Exited(serde_json::Map<String, serde_json::Value>),
    Failed { kind: String, message: String },
}

type Waiting = Arc<Mutex<HashMap<u64, oneshot::Sender<Reply>>>>;

/// Evaluations as Ray tasks. Cheap to share: clones talk to the same bridge.
pub struct RayExecutor {
    to_bridge: mpsc::UnboundedSender<Vec<u8>>,
    waiting: Waiting,
    /// Batches already in the cluster's object store (put once, then referenced by every task).
    stored: Mutex<HashSet<u64>>,
    permits: Arc<Semaphore>,
    in_flight: usize,
    max_retries: u32,
    next: AtomicU64,
    cluster: ClusterInfo,
    /// The bridge: when the executor is dropped it is told to end its actors and tasks, and waited
    /// for (when this process dies, PDEATHSIG ends it and Ray ends what its dead driver owned).
    bridge: tokio::process::Child,
    /// The bridge's last words, for errors.
    stderr_tail: Arc<Mutex<String>>,
}

impl RayExecutor {
    /// Starts the bridge, connects to the cluster and checks that every node can run candidates
    /// (the binary there starts a sandboxed worker).
    pub async fn connect(options: &RayOptions) -> Result<RayExecutor, RayError> {
        // The source in a memfd the bridge inherits and opens as /proc/self/fd/N: no file that a
        // process killed mid-connect would leave behind. Its name stays on the command line for `ps`.
        let source = bridge_source().map_err(|e| RayError::Bridge(format!("cannot hold the bridge's source: {e}")))?;
        let script = format!("/proc/self/fd/{}", source.as_raw_fd());
        let mut cmd = tokio::process::Command::new(&options.python);
        // -I: not the script's folder (/proc/self/fd; earlier a temp dir, where Ray keeps /tmp/ray) on
        // the path, nor the user's Python settings; the venv's own packages only.
        cmd.arg("-I")
            .arg(&script)
            .arg("trajevo_ray_bridge")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .env("PYTHONNOUSERSITE", "1")
            // Its own process group: a terminal's Ctrl-C reaches the run, which stops and then ends
            // the bridge in order, not the bridge first.
            .process_group(0);
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            cmd.pre_exec(|| {
                // The bridge dies with this process, so its stdin closes and it cancels every task.
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong);
                Ok(())
            });
        }
        let mut child = cmd.spawn().map_err(|source| RayError::Spawn { python: options.python.clone(), source })?;
        // The bridge holds its own copy (it reads the source before it answers).
        drop(source);
        let mut stdin = child.stdin.take().expect("piped");
        let mut stdout = BufReader::new(child.stdout.take().expect("piped"));
        let stderr_tail = Arc::new(Mutex::new(String::new()));
        let mut stderr = BufReader::new(child.stderr.take().expect("piped")).lines();
        let tail = stderr_tail.clone();
        tokio::spawn(async move {
            while let Ok(Some(line)) = stderr.next_line().await {
                let mut t = tail.lock().expect("tail lock");
                t.push_str(&line);
                t.push('\n');
                if t.len() > 8000 {
                    let cut = t.len() - 4000;
                    let cut = (cut..t.len()).find(|&i| t.is_char_boundary(i)).unwrap_or(t.len());
                    t.drain(..cut);
                }
            }
        });
        let hello = serde_json::json!({
            "op": "connect",
            "address": options.address,
            "cpus_per_task": options.cpus_per_task,
            "max_retries": options.max_retries,
            "max_in_flight": options.max_in_flight,
            "warm_workers": options.warm_workers,
            "binary": options.binary,
            "env": node_env(),
        });
        let bridge_gone = |what: String, tail: &Arc<Mutex<String>>| {
            RayError::Bridge(format!("{what}; its messages: {}", tail.lock().expect("tail lock").trim()))
        };
        stdin
            .write_all(format!("{hello}\n").as_bytes())
            .await
            .map_err(|e| bridge_gone(format!("cannot write to it: {e}"), &stderr_tail))?;
        let mut line = String::new();
        let n = stdout.read_line(&mut line).await.map_err(|e| bridge_gone(e.to_string(), &stderr_tail))?;
        if n == 0 {
            let status = child.wait().await.map(|s| s.to_string()).unwrap_or_default();
            return Err(bridge_gone(format!("it exited ({status}) before connecting"), &stderr_tail));
        }
        let first: serde_json::Value =
            serde_json::from_str(&line).map_err(|e| RayError::Bridge(format!("bad first line {line:?}: {e}")))?;
        if first["op"] == "error" {
            let message = first["message"].as_str().unwrap_or_default().to_string();
            return Err(match first["kind"].as_str().unwrap_or_default() {
                "ray_missing" => RayError::RayMissing(message),
                "address" => RayError::Address(message),
                "binary_missing" => RayError::BinaryMissing(message),
                "node" => RayError::Node(message),
                _ => RayError::Bridge(message),
            });
        }
        let cluster: ClusterInfo =
            serde_json::from_value(first).map_err(|e| RayError::Bridge(format!("bad ready message {line:?}: {e}")))?;
        let in_flight = cluster.slots.max(1);

        let (to_bridge, mut outbox) = mpsc::unbounded_channel::<Vec<u8>>();
        tokio::spawn(async move {
            while let Some(bytes) = outbox.recv().await {
                if stdin.write_all(&bytes).await.is_err() {
                    break;
                }
            }
        });
        let waiting: Waiting = Arc::default();
        let readers = waiting.clone();
        tokio::spawn(async move {
            let mut line = String::new();
            loop {
                line.clear();
                match stdout.read_line(&mut line).await {
                    Ok(0) | Err(_) => break,
                    Ok(_) => {}
                }
                let Ok(header) = serde_json::from_str::<Header>(&line) else { break };
                let mut payload = vec![0u8; header.bytes];
                if stdout.read_exact(&mut payload).await.is_err() {
                    break;
                }
                let reply = match header.op.as_str() {
                    "done" => Reply::Done(payload),
                    "exited" => Reply::Exited(header.rest),
                    _ => Reply::Failed { kind: header.kind, message: header.message },
                };
                if let Some(tx) = readers.lock().expect("waiting lock").remove(&header.id) {
                    let _ = tx.send(reply);
                }
            }
            // The bridge is gone: every waiting run learns it (its sender is dropped).
            readers.lock().expect("waiting lock").clear();
        });
        Ok(RayExecutor {
            to_bridge,
            waiting,
            stored: Mutex::default(),
            permits: Arc::new(Semaphore::new(in_flight)),
            in_flight,
            max_retries: options.max_retries,
            next: AtomicU64::new(1),
            cluster,
            bridge: child,
            stderr_tail,
        })
    }

    pub fn cluster(&self) -> &ClusterInfo {
        &self.cluster
    }

    fn send(&self, message: serde_json::Value, payload: &[u8]) {
        let mut bytes = format!("{message}\n").into_bytes();
        bytes.extend_from_slice(payload);
        // A closed channel means the bridge is gone: the run's reply says so.
        let _ = self.to_bridge.send(bytes);
    }

    fn bridge_error(&self, what: &str) -> ExecutorError {
        let tail = self.stderr_tail.lock().expect("tail lock");
        ExecutorError::Worker(format!("the Ray bridge {what}; its last messages: {}", tail.trim()))
    }
}

/// Beyond an evaluation's own timeouts, what Ray may take to schedule it and start its worker.
const RAY_GRACE: std::time::Duration = std::time::Duration::from_secs(120);

/// How long the end of a run waits for the bridge to end its actors and tasks and exit.
const BRIDGE_CLOSE: std::time::Duration = std::time::Duration::from_secs(20);

impl Drop for RayExecutor {
    /// The bridge kills its actors, cancels its tasks and closes its Ray session on SIGTERM. This
    /// process waits for that (the bridge dies with it), so a finished or stopped run leaves nothing
    /// on the cluster. Blocking, but only at the end of a run.
    fn drop(&mut self) {
        let Some(pid) = self.bridge.id() else { return };
        // SAFETY: kill(2) of the bridge this executor started and has not reaped.
        unsafe { libc::kill(pid as i32, libc::SIGTERM) };
        let deadline = Instant::now() + BRIDGE_CLOSE;
        while Instant::now() < deadline {
            match self.bridge.try_wait() {
                Ok(None) => std::thread::sleep(std::time::Duration::from_millis(20)),
                Ok(Some(_)) | Err(_) => return,
            }
        }
        // Hung: it must not hold the cluster's CPUs for as long as this process lives.
        let _ = self.bridge.start_kill();
    }
}

/// A memfd holding the bridge's source, without close-on-exec: the bridge inherits it.
fn bridge_source() -> std::io::Result<std::fs::File> {
    use std::io::Write;
    // SAFETY: a NUL-terminated name; flags 0 (no MFD_CLOEXEC, on purpose).
    let fd = unsafe { libc::memfd_create(c"trajevo_ray_bridge.py".as_ptr(), 0) };
    if fd < 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: a fresh descriptor that nothing else owns.
    let mut file = unsafe { std::fs::File::from_raw_fd(fd) };
    file.write_all(BRIDGE_SOURCE.as_bytes())?;
    Ok(file)
}

/// A sweep point's run, as its Ray task answered: where it ran and how it exited.
#[derive(Debug, Clone, Deserialize)]
pub struct PointExit {
    /// The run's exit code (`None`: it was ended by a signal; Python reports that as a negative code).
    pub code: Option<i32>,
    pub host: String,
    pub node: String,
    /// Ray's id of the task.
    pub task: String,
    /// The last lines of the run's log.
    pub tail: String,
}

/// Why a sweep point's task gave no exit code.
#[derive(Debug, thiserror::Error)]
#[error("the point's Ray task failed ({kind}): {message}")]
pub struct PointError {
    /// `binary_missing`, `not_shared` (the node does not see the sweep folder), `task`, `cancelled`, `bridge`.
    pub kind: String,
    pub message: String,
}

impl RayExecutor {
    /// Runs `binary argv..` (a whole `trajevo-rs run` or `resume`) as one Ray task, in `folder` when
    /// the node sees it at the same path (the task checks a token written there), else packed through
    /// the object store and unpacked back into `folder` by the bridge. Its log goes to
    /// `folder/log.txt`, and `folder/ray-task.json` says where it ran. Waits for one of
    /// the executor's permits (`max_in_flight`). Dropped before the answer, the task is cancelled
    /// and the run with it.
    pub async fn run_point(
        &self,
        argv: &[String],
        folder: &std::path::Path,
        env: HashMap<String, String>,
    ) -> Result<PointExit, PointError> {
        let _permit = self.permits.acquire().await.expect("semaphore never closed");
        let id = self.next.fetch_add(1, Ordering::Relaxed);
        let token = format!("{}-{id}-{:?}", std::process::id(), std::time::SystemTime::now());
        std::fs::write(folder.join(".ray-token"), &token).map_err(|e| PointError {
            kind: "bridge".into(),
            message: format!("cannot write {}: {e}", folder.join(".ray-token").display()),
        })?;
        let mut node_env = node_env();
        node_env.extend(env);
        let (tx, rx) = oneshot::channel();
        self.waiting.lock().expect("waiting lock").insert(id, tx);
        let mut guard = CancelOnDrop { executor: self, id, armed: true };
        self.send(
            serde_json::json!({"op": "point", "id": id, "argv": argv, "folder": folder, "token": token, "env": node_env}),
            &[],
        );
        let reply = rx.await;
        guard.armed = false;
        let _ = std::fs::remove_file(folder.join(".ray-token"));
        match reply {
            Ok(Reply::Exited(fields)) => {
                let mut exit: PointExit = serde_json::from_value(serde_json::Value::Object(fields))
                    .map_err(|e| PointError { kind: "bridge".into(), message: format!("a point's answer: {e}") })?;
                exit.code = exit.code.filter(|&c| c >= 0);
                Ok(exit)
            }
            Ok(Reply::Failed { kind, message }) => Err(PointError { kind, message }),
            Ok(Reply::Done(_)) => {
                Err(PointError { kind: "bridge".into(), message: "answered a point as an evaluation".into() })
            }
            Err(_) => Err(PointError {
                kind: "bridge".into(),
                message: format!(
                    "the Ray bridge exited while the point ran; its last messages: {}",
                    self.stderr_tail.lock().expect("tail lock").trim()
                ),
            }),
        }
    }
}

/// Cancels a run's task when its evaluation is dropped before the answer (a stopped run).
struct CancelOnDrop<'a> {
    executor: &'a RayExecutor,
    id: u64,
    armed: bool,
}

impl Drop for CancelOnDrop<'_> {
    fn drop(&mut self) {
        if self.armed {
            self.executor.waiting.lock().expect("waiting lock").remove(&self.id);
            self.executor.send(serde_json::json!({"op": "cancel", "id": self.id}), &[]);
        }
    }
}

/// What the node's trajevo-rs needs of this environment (its worker clears the rest).
fn node_env() -> HashMap<String, String> {
    let mut env: HashMap<String, String> = HashMap::new();
    env.insert("PATH".into(), "/usr/bin:/bin".into());
    env.insert("LANG".into(), "C.UTF-8".into());
    for key in ["TRAJEVO_PYTHONPATH", "TRAJEVO_PYTHONHOME", "OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "TMPDIR"] {
        if let Ok(value) = std::env::var(key) {
            env.insert(key.into(), value);
        }
    }
    env
}

/// A finished Ray run's predictions, copied off the node's answer.
pub struct RayPredictions(Vec<f32>);

impl AsRef<[f32]> for RayPredictions {
    fn as_ref(&self) -> &[f32] {
        &self.0
    }
}

impl CandidateExecutor for RayExecutor {
    type Predictions = RayPredictions;

    fn workers(&self) -> usize {
        self.in_flight
    }

    async fn execute(
        &self,
        source: &str,
        batch: &Arc<ObsBatch>,
        limits: &Limits,
    ) -> Result<Execution<RayPredictions>, ExecutorError> {
        let submitted = Instant::now();
        let _permit = self.permits.acquire().await.expect("semaphore never closed");
        let queue_seconds = submitted.elapsed().as_secs_f64();
        if self.stored.lock().expect("stored lock").insert(batch.id()) {
            // Sent before any run that needs it: the channel keeps the order.
            let blob = encode_batch(batch);
            self.send(serde_json::json!({"op": "put", "batch": batch.id(), "bytes": blob.len()}), &blob);
        }
        let id = self.next.fetch_add(1, Ordering::Relaxed);
        let (tx, rx) = oneshot::channel();
        self.waiting.lock().expect("waiting lock").insert(id, tx);
        let job = NodeJob {
            source: source.to_string(),
            timeout_ms: limits.timeout.as_millis() as u64,
            wall_factor: limits.wall_factor,
            timeout_note: limits.timeout_note.clone(),
            memory_bytes: limits.memory_bytes,
            max_capture_bytes: limits.max_capture_bytes,
            max_output_bytes: limits.max_output_bytes,
            seed: limits.seed,
            entry: limits.entry.clone(),
            time_scenes: limits.time_scenes,
            batch: Some(batch.id()),
        };
        let mut guard = CancelOnDrop { executor: self, id, armed: true };
        self.send(serde_json::json!({"op": "run", "id": id, "batch": batch.id(), "job": job}), &[]);
        // Ray reruns a lost evaluation up to max_retries times, each within its timeout; beyond
        // that (a restarted actor with no room on any node, a cluster that stopped answering) the
        // run stops with a message instead of waiting forever.
        let patience = limits.wall_timeout() * (self.max_retries + 1) + RAY_GRACE;
        let Ok(reply) = tokio::time::timeout(patience, rx).await else {
            return Err(ExecutorError::Worker(format!(
                "the Ray cluster gave no answer within {:.0} s (the wall-clock cap, its {} retries and {} s to \
                 schedule and start); has a node gone with no room left for its work? `ray status` shows it",
                patience.as_secs_f64(),
                self.max_retries,
                RAY_GRACE.as_secs()
            )));
        };
        guard.armed = false;
        let payload = match reply {
            Ok(Reply::Done(payload)) => payload,
            Ok(Reply::Exited(_)) => {
                return Err(ExecutorError::Worker("a node answered an evaluation as a point".into()));
            }
            Ok(Reply::Failed { kind, message }) => {
                return Err(ExecutorError::Worker(format!("Ray task ({kind}): {message}")));
            }
            Err(_) => return Err(self.bridge_error("exited while a task ran")),
        };
        let newline = payload
            .iter()
            .position(|&b| b == b'\n')
            .ok_or_else(|| ExecutorError::Worker("a node's answer has no header line".into()))?;
        let result: NodeResult = serde_json::from_slice(&payload[..newline])
            .map_err(|e| ExecutorError::Worker(format!("a node's answer is not understood: {e}")))?;
        let body = &payload[newline + 1..];
        let outcome = RunOutcome { queue_seconds, ..result.outcome };
        if outcome.failure.is_some() {
            return Ok(Execution { outcome, predictions: None });
        }
        if result.floats != batch.prediction_len() || body.len() != result.floats * 4 {
            return Err(ExecutorError::Worker(format!(
                "a node answered {} bytes of predictions for {} floats; {} were expected",
                body.len(),
                result.floats,
                batch.prediction_len()
            )));
        }
        Ok(Execution { outcome, predictions: Some(RayPredictions(decode_f32(body))) })
    }
}
