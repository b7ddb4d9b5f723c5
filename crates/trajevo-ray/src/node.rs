//! The node's side of a Ray task: `trajevo-rs __ray-task` and `trajevo-rs __ray-probe`, started by
//! the bridge's task function on whichever node Ray picked.

use std::io::{BufRead, Read, Write};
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

fn executor(output_bytes: u64) -> ForkServer {
    let program = std::env::current_exe().unwrap_or_else(|e| fail(&format!("cannot locate this binary: {e}")));
    let mut config = ExecutorConfig::new(program);
    config.workers = 1;
    // The buffer is sparse: its size only has to hold this job's predictions.
    config.output_capacity = output_bytes.max(1 << 20).next_multiple_of(1 << 20);
    ForkServer::new(config)
}

/// `__ray-task`: reads one job (a [`NodeJob`] line, then a [`NodeBatch`] line and its observations)
/// on stdin, runs it through a local fork-server of one worker, prints a [`NodeResult`] line and
/// the predictions. Exits 0 whatever the candidate did; non-zero only when it could not evaluate.
pub fn task_main() -> ! {
    die_with_parent();
    let mut input = std::io::stdin().lock();
    let mut line = Vec::new();
    let read_line = |input: &mut std::io::StdinLock, line: &mut Vec<u8>| {
        line.clear();
        input.read_until(b'\n', line).unwrap_or_else(|e| fail(&format!("cannot read the job: {e}")));
    };
    read_line(&mut input, &mut line);
    let job: NodeJob = serde_json::from_slice(&line).unwrap_or_else(|e| fail(&format!("bad job line: {e}")));
    read_line(&mut input, &mut line);
    let header: NodeBatch = serde_json::from_slice(&line).unwrap_or_else(|e| fail(&format!("bad batch line: {e}")));
    let mut obs = vec![0u8; header.floats * 4];
    input.read_exact(&mut obs).unwrap_or_else(|e| fail(&format!("the observations are cut short: {e}")));
    let obs = decode_f32(&obs);
    let batch = match header.origins {
        Some(origins) if origins.len() == header.agents.len() => ObsBatch::with_origins(header.agents, obs, origins),
        Some(_) => fail("one origin per scene is needed"),
        None => ObsBatch::new(header.agents, obs),
    };
    let batch = Arc::new(batch);
    let limits = Limits {
        timeout: Duration::from_millis(job.timeout_ms),
        // The orchestrator turned its budget into this timeout already (`Limits::for_scenes`).
        budget: None,
        timeout_note: job.timeout_note,
        memory_bytes: job.memory_bytes,
        max_capture_bytes: job.max_capture_bytes,
        max_output_bytes: job.max_output_bytes,
        seed: job.seed,
        entry: job.entry,
        time_scenes: job.time_scenes,
    };
    let executor = executor(batch.prediction_len() as u64 * 4);
    let execution = runtime()
        .block_on(executor.execute(&job.source, &batch, &limits))
        .unwrap_or_else(|e| fail(&format!("the evaluator could not work: {e}")));
    let floats = execution.predictions.as_ref().map_or(0, |p| p.as_ref().len());
    let mut out = serde_json::to_vec(&NodeResult { outcome: execution.outcome, floats }).expect("serialises");
    out.push(b'\n');
    let predictions = execution.predictions.as_ref().map_or(&[][..], |p| f32_bytes(p.as_ref()));
    let mut stdout = std::io::stdout().lock();
    if let Err(e) = stdout.write_all(&out).and_then(|()| stdout.write_all(predictions)).and_then(|()| stdout.flush()) {
        fail(&format!("cannot write the result: {e}"));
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
