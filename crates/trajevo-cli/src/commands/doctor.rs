use serde_json::json;
use trajevo_data::{FileStatus, Manifest};
use trajevo_python::{Limits, probe};

use crate::ExitCode;

pub(crate) async fn run(data_dir: &std::path::Path, as_json: bool) -> anyhow::Result<ExitCode> {
    // A real worker: the versions and protections its candidates get.
    let worker = super::build_evaluator(1, 20.0, 4096, 3, Default::default())?.executor().warm_up().await;
    let protections = match &worker {
        Ok(info) => info.protections.clone(),
        Err(_) => probe(),
    };
    let userns = std::fs::read_to_string("/proc/sys/user/max_user_namespaces")
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
        .is_some_and(|n| n > 0);
    let limits = Limits::default();
    let rlimits = [
        ("RLIMIT_AS (memory)", format!("{} MiB (evaluator.memory_mb / --memory-mb)", limits.memory_bytes >> 20)),
        ("RLIMIT_CPU", "timeout + 1 s (SIGXCPU), then SIGKILL".to_string()),
        ("RLIMIT_FSIZE", "64 MiB per file".to_string()),
        ("RLIMIT_NOFILE", "256 open files".to_string()),
        ("RLIMIT_CORE", "0 (no core dumps)".to_string()),
        (
            "stdout/stderr",
            format!("{} KiB kept, killed past {} MiB", limits.max_capture_bytes >> 10, limits.max_output_bytes >> 20),
        ),
        ("wall clock", "SIGKILL to the process group at the timeout".to_string()),
    ];
    let data = Manifest::builtin().verify(data_dir);
    let data_state = match &data {
        Ok(statuses) => {
            let bad = statuses.iter().filter(|(_, s)| *s != FileStatus::Ok).count();
            if bad == 0 {
                format!("all {} files present and verified", statuses.len())
            } else {
                format!("{bad} of {} files missing or wrong: run `trajevo-rs data fetch`", statuses.len())
            }
        }
        Err(e) => format!("unreadable: {e}"),
    };

    if as_json {
        let object = json!({
            "python": worker.as_ref().ok().map(|w| w.python.clone()),
            "numpy": worker.as_ref().ok().map(|w| w.numpy.clone()),
            "worker_error": worker.as_ref().err().map(|e| e.to_string()),
            "protections": protections.describe().into_iter().map(|(name, active, what)| json!({"name": name, "active": active, "what": what})).collect::<Vec<_>>(),
            "landlock_abi": protections.landlock_abi,
            "user_namespaces_available": userns,
            "rlimits": rlimits.iter().map(|(k, v)| json!({"limit": k, "value": v})).collect::<Vec<_>>(),
            "data_dir": data_dir.display().to_string(),
            "data": data_state,
        });
        println!("{object}");
    } else {
        println!("trajevo-rs {}", env!("CARGO_PKG_VERSION"));
        match &worker {
            Ok(w) => println!(
                "python      {} with numpy {} (embedded; one forked copy per candidate)",
                w.python.split_whitespace().next().unwrap_or(""),
                w.numpy
            ),
            Err(e) => println!("python      the evaluator worker does not start: {}", crate::render::one_line(e)),
        }
        println!("\nsandbox of every candidate:");
        for (name, active, what) in protections.describe() {
            println!("  [{}] {name:<24} {what}", if active { "on " } else { "off" });
        }
        let namespaces = if userns {
            "unprivileged user namespaces are available but not used"
        } else {
            "unprivileged user namespaces are not available"
        };
        println!("  [n/a] {:<24} {namespaces}", "namespaces");
        if let Some(abi) = protections.landlock_abi {
            println!("  Landlock ABI {abi}");
        }
        println!("\nlimits of every candidate:");
        for (k, v) in &rlimits {
            println!("  {k:<20} {v}");
        }
        println!("  environment          scrubbed: no variables of this process (API keys included) reach candidates");
        println!("\ndata        {} ({data_state})", data_dir.display());
    }
    Ok(if worker.is_ok() { ExitCode::SUCCESS } else { ExitCode::from(3) })
}
