//! The node's side: `trajevo-rs __ray-task` (one evaluation), `__ray-serve` (a warm worker that
//! evaluates job after job for one Ray actor) and `__ray-probe`, started by the bridge's functions on
//! whichever node Ray picked.

use std::collections::VecDeque;
use std::io::{BufRead, Write};
use std::sync::Arc;
use std::time::Duration;

use trajevo_python::{CandidateExecutor, ExecutorConfig, ForkServer, Limits, ObsBatch};

use crate::wire::{NodeBatch, NodeJob, NodeResult, decode_f32, f32_bytes};

/// Ends this process when its parent (the Ray worker that runs the task) is gone: a cancelled task,
/// a killed worker or a lost driver leaves nothing running. The worker it started follows (PDEATHSIG).
fn die_with_parent() {
    // SAFETY: getppid has no preconditions.
    let parent = unsafe { libc::getppid() };
    std::thread::spawn(move || {
        loop {
            std::thread::sleep(Duration::from_millis(200));
            // SAFETY: as above.
            if unsafe { libc::getppid() } != parent {
                // SAFETY: _exit ends the process at once; nothing here needs unwinding.
                unsafe { libc::_exit(137) };
            }
        }
    });
}

/// What `ps -o comm` (and /proc/PID/comm) shows for a warm worker: whether a job runs now.
pub const SERVE_BUSY: &str = "trajevo-busy";
pub const SERVE_IDLE: &str = "trajevo-idle";

fn set_name(name: &str) {
    let name = std::ffi::CString::new(name).expect("no NUL");
    // SAFETY: PR_SET_NAME reads a NUL-terminated string of at most 16 bytes (longer is cut).
    unsafe { libc::prctl(libc::PR_SET_NAME, name.as_ptr()) };
}

fn runtime() -> tokio::runtime::Runtime {
    match tokio::runtime::Builder::new_current_thread().enable_all().build() {
        Ok(rt) => rt,
        Err(e) => fail(&format!("cannot start the async runtime: {e}")),
    }
}

fn fail(message: &str) -> ! {
    eprintln!("trajevo-rs __ray-task: {message}");
    std::process::exit(3)
}

/// A fork-server of one worker whose output buffer holds at least `output_bytes` (the local
/// backend's default size when that is enough: the buffer is sparse).
fn executor(output_bytes: u64) -> ForkServer {
    let program = std::env::current_exe().unwrap_or_else(|e| fail(&format!("cannot locate this binary: {e}")));
    let mut config = ExecutorConfig::new(program);
    config.workers = 1;
    config.output_capacity = config.output_capacity.max(output_bytes.next_multiple_of(1 << 20));
    ForkServer::new(config)
}

/// One job as the bridge writes it: a `NodeJob` line, a `NodeBatch` line and its observations.
/// `None`: the input ended before a job began.
fn read_job(input: &mut impl BufRead) -> Option<(NodeJob, NodeBatch, Vec<u8>)> {
    let mut line = Vec::new();
    let n = input.read_until(b'\n', &mut line).unwrap_or_else(|e| fail(&format!("cannot read the job: {e}")));
    if n == 0 {
        return None;
    }
    let job: NodeJob = serde_json::from_slice(&line).unwrap_or_else(|e| fail(&format!("bad job line: {e}")));
    line.clear();
    input.read_until(b'\n', &mut line).unwrap_or_else(|e| fail(&format!("cannot read the batch: {e}")));
    let header: NodeBatch = serde_json::from_slice(&line).unwrap_or_else(|e| fail(&format!("bad batch line: {e}")));
    let mut obs = vec![0u8; header.floats * 4];
    input.read_exact(&mut obs).unwrap_or_else(|e| fail(&format!("the observations are cut short: {e}")));
    Some((job, header, obs))
}

/// The batch a job line announced, checked against its own header (a malformed one ends this
/// process with a message, never a panic).
pub(crate) fn batch_of(header: NodeBatch, obs: &[u8]) -> Arc<ObsBatch> {
    let total: usize = header.agents.iter().map(|&a| a as usize).sum();
    if header.floats != total * header.shape.obs_floats() {
        fail(&format!("{} observation floats for {total} agents of shape {:?}", header.floats, header.shape));
    }
    if header.origins.as_ref().is_some_and(|o| o.len() != header.agents.len()) {
        fail("one origin per scene is needed");
    }
    Arc::new(ObsBatch::shaped(header.shape, header.agents, decode_f32(obs), header.origins))
}

fn limits_of(job: &NodeJob) -> Limits {
    Limits {
        timeout: Duration::from_millis(job.timeout_ms),
        wall_factor: job.wall_factor,
        // The orchestrator turned its budget into this timeout already (`Limits::for_scenes`).
        budget: None,
        timeout_note: job.timeout_note.clone(),
        memory_bytes: job.memory_bytes,
        max_capture_bytes: job.max_capture_bytes,
        max_output_bytes: job.max_output_bytes,
        seed: job.seed,
        entry: job.entry.clone(),
        time_scenes: job.time_scenes,
    }
}

/// Runs one job and writes its `NodeResult` line and predictions.
fn evaluate(rt: &tokio::runtime::Runtime, executor: &ForkServer, job: &NodeJob, batch: &Arc<ObsBatch>) {
    let execution = rt
        .block_on(executor.execute(&job.source, batch, &limits_of(job)))
        .unwrap_or_else(|e| fail(&format!("the evaluator could not work: {e}")));
    let floats = execution.predictions.as_ref().map_or(0, |p| p.as_ref().len());
    let mut out = serde_json::to_vec(&NodeResult { outcome: execution.outcome, floats }).expect("serialises");
    out.push(b'\n');
    let predictions = execution.predictions.as_ref().map_or(&[][..], |p| f32_bytes(p.as_ref()));
    let mut stdout = std::io::stdout().lock();
    if let Err(e) = stdout.write_all(&out).and_then(|()| stdout.write_all(predictions)).and_then(|()| stdout.flush()) {
        fail(&format!("cannot write the result: {e}"));
    }
}

/// `__ray-task`: reads one job on stdin, runs it through a local fork-server of one worker, prints
/// a `NodeResult` line and the predictions. Exits 0 whatever the candidate did; non-zero only
/// when it could not evaluate.
pub fn task_main() -> ! {
    die_with_parent();
    let Some((job, header, obs)) = read_job(&mut std::io::stdin().lock()) else { fail("no job on stdin") };
    let batch = batch_of(header, &obs);
    let executor = executor(batch.prediction_len() as u64 * 4);
    evaluate(&runtime(), &executor, &job, &batch);
    std::process::exit(0)
}

/// Batches a warm worker keeps decoded (and its interpreter loaded) between jobs: a run has its
/// fitness shards, validation and test.
const KEPT_BATCHES: usize = 8;

/// `__ray-serve`: the warm worker of a Ray actor. Starts its sandboxed worker at once and prints a
/// `{"ready": WorkerInfo}` line, then runs jobs as `__ray-task` does, one after another, until its
/// input ends. A batch the orchestrator sent before (same id) is not decoded or loaded again; a job
/// whose predictions outgrow the output buffer gets a new worker with a larger one.
pub fn serve_main() -> ! {
    die_with_parent();
    let rt = runtime();
    let mut server = executor(0);
    let info = rt
        .block_on(server.warm_up())
        .unwrap_or_else(|e| fail(&format!("the sandboxed worker does not start on this node: {e}")));
    set_name(SERVE_IDLE);
    println!("{}", serde_json::json!({ "ready": info }));
    let _ = std::io::stdout().flush();
    let mut kept: VecDeque<(u64, Arc<ObsBatch>)> = VecDeque::new();
    let mut input = std::io::stdin().lock();
    while let Some((job, header, obs)) = read_job(&mut input) {
        let batch = match job.batch.and_then(|id| kept.iter().find(|(k, _)| *k == id)) {
            Some((_, batch)) => batch.clone(),
            None => {
                let batch = batch_of(header, &obs);
                if let Some(id) = job.batch {
                    kept.push_front((id, batch.clone()));
                    kept.truncate(KEPT_BATCHES);
                }
                batch
            }
        };
        let needed = batch.prediction_len() as u64 * 4;
        if needed > server.output_capacity() {
            server = executor(needed);
        }
        set_name(SERVE_BUSY);
        evaluate(&rt, &server, &job, &batch);
        set_name(SERVE_IDLE);
    }
    std::process::exit(0)
}

/// `__ray-probe`: starts a sandboxed worker on this node and prints its [`WorkerInfo`]
/// (Python, numpy, the sandbox layers active here) as JSON.
///
/// [`WorkerInfo`]: trajevo_python::WorkerInfo
pub fn probe_main() -> ! {
    die_with_parent();
    let info = runtime()
        .block_on(executor(1 << 20).warm_up())
        .unwrap_or_else(|e| fail(&format!("the sandboxed worker does not start on this node: {e}")));
    println!("{}", serde_json::to_string(&info).expect("serialises"));
    std::process::exit(0)
}
