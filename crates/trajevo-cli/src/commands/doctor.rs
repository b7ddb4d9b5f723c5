use serde_json::json;
use trajevo_data::{FileStatus, Manifest};
use trajevo_python::{ExecutorConfig, ForkServer, Limits, SandboxReport, caps, probe};

use crate::ExitCode;

pub(crate) async fn run(
    data_dir: &std::path::Path,
    as_json: bool,
    config: Option<&std::path::Path>,
) -> anyhow::Result<ExitCode> {
    // The backend first: a cluster that cannot be reached is said (exit 2) before anything else runs.
    let backend = match config {
        Some(path) => Some(backend(path).await?),
        None => None,
    };
    // A real worker: the versions and protections its candidates get, and what a candidate child
    // measured of itself (uid, capabilities, which host paths it can open).
    let program = std::env::current_exe()?;
    let mut config = ExecutorConfig::new(program);
    config.workers = 1;
    let data_probe = data_dir.join("eth_ucy/zara1/test/crowds_zara01.txt");
    config.probe_paths = vec![data_probe.clone()];
    let worker = ForkServer::new(config).warm_up().await;
    let protections = match &worker {
        Ok(info) => info.protections.clone(),
        Err(_) => probe(),
    };
    let candidate = worker.as_ref().ok().map(|w| w.candidate.clone());
    let limits = Limits::default();
    let budget = caps::MemoryBudget::split(limits.memory_bytes, protections.namespaces.mount);
    let rlimits = [
        (
            "memory",
            format!(
                "{} MiB in all (evaluator.memory_mb / --memory-mb): RLIMIT_AS {} MiB + tmpfs {} MiB + {} pipes of {} KiB",
                limits.memory_bytes >> 20,
                budget.address_space >> 20,
                budget.tmpfs >> 20,
                caps::PIPES,
                caps::PIPE_BYTES >> 10
            ),
        ),
        ("RLIMIT_CPU", "the wall limit + 1 s (SIGXCPU), then SIGKILL".to_string()),
        ("RLIMIT_FSIZE", format!("{} MiB per file", caps::MAX_FILE_BYTES >> 20)),
        ("RLIMIT_NOFILE", format!("{} open files", caps::MAX_OPEN_FILES)),
        ("RLIMIT_CORE", "0 (no core dumps)".to_string()),
        ("RLIMIT_NPROC", format!("{} tasks, counted in its own user namespace", caps::MAX_TASKS)),
        ("RLIMIT_SIGPENDING", format!("{} signals, counted in its own user namespace", caps::MAX_PENDING_SIGNALS)),
        ("RLIMIT_MEMLOCK / RLIMIT_MSGQUEUE", "0".to_string()),
        (
            "writable space",
            format!(
                "a private tmpfs of memory_mb / 8, at most {} MiB ({} inodes), in its mount namespace",
                caps::TMPFS_BYTES >> 20,
                caps::TMPFS_INODES
            ),
        ),
        (
            "stdout/stderr",
            format!("{} KiB kept, killed past {} MiB", limits.max_capture_bytes >> 10, limits.max_output_bytes >> 20),
        ),
        (
            "CPU time",
            "clamp(evaluator.time_ms_per_scene × scenes, time_floor_s, time_cap_s), or a fixed timeout_s, of the \
             candidate's own CPU (every thread, its import included; the worker reads its CPU clock, RLIMIT_CPU a second \
             later); SIGKILL to the process group at it"
                .to_string(),
        ),
        (
            "wall clock",
            format!(
                "{} × the CPU-time limit (for what does not compute: sleeps, waits); SIGKILL at it",
                trajevo_types::defaults::WALL_FACTOR
            ),
        ),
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
            "namespaces": protections.namespaces,
            "notes": protections.notes,
            "candidate": candidate,
            "rlimits": rlimits.iter().map(|(k, v)| json!({"limit": k, "value": v})).collect::<Vec<_>>(),
            "data_dir": data_dir.display().to_string(),
            "data": data_state,
            "backend": backend.as_ref().map(|(name, _)| name.clone()),
            "cluster": backend.as_ref().and_then(|(_, c)| c.clone()),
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
        for note in &protections.notes {
            println!("  note: {note}");
        }
        if let Some(abi) = protections.landlock_abi {
            println!("  Landlock ABI {abi}");
        }
        if let Some(c) = &candidate {
            print_candidate(c, &data_probe);
        }
        println!("\nlimits of every candidate:");
        for (k, v) in &rlimits {
            println!("  {k:<20} {v}");
        }
        println!("  environment          scrubbed: no variables of this process (API keys included) reach candidates");
        println!("\ndata        {} ({data_state})", data_dir.display());
        if let Some((name, cluster)) = &backend {
            print_backend(name, cluster.as_ref());
        }
    }
    Ok(if worker.is_ok() { ExitCode::SUCCESS } else { ExitCode::from(3) })
}

/// What a candidate child measured of itself, as `doctor` prints it.
fn print_candidate(c: &SandboxReport, data_probe: &std::path::Path) {
    let can_read = |p: &str| c.readable.iter().any(|r| r == p);
    println!("\na candidate, as measured from inside its sandbox:");
    println!("  uid {} (euid {}), gid {}, supplementary groups {:?}", c.uid, c.euid, c.gid, c.groups);
    println!(
        "  capabilities: effective {:#x}, permitted {:#x}, inheritable {:#x}, bounding {:#x}",
        c.effective, c.permitted, c.inheritable, c.bounding
    );
    println!(
        "  securebits {:#x}, no_new_privs {}, seccomp mode {} ({})",
        c.securebits,
        c.no_new_privs,
        c.seccomp_mode,
        if c.seccomp_mode == 2 { "filter: the allow-list" } else { "none" }
    );
    println!("  pid {} (1 = alone in its PID namespace), hostname {:?}, works in {}", c.pid, c.hostname, c.workdir);
    for (what, path) in [
        ("/proc", "/proc/self/status".to_string()),
        ("/etc/shadow", "/etc/shadow".to_string()),
        ("the benchmark data", data_probe.display().to_string()),
    ] {
        println!("  {what:<20} {}", if can_read(&path) { "READABLE" } else { "out of reach" });
    }
}

/// The config's backend, and with Ray the cluster as its probe saw it (each node started a sandboxed
/// worker with the binary there).
async fn backend(path: &std::path::Path) -> anyhow::Result<(String, Option<trajevo_ray::ClusterInfo>)> {
    let config = trajevo_config::Config::load(path).map_err(|e| crate::exit::usage(e.to_string()))?;
    match config.evaluator.backend {
        trajevo_config::Backend::Local => Ok(("local".into(), None)),
        trajevo_config::Backend::Ray => {
            let ray = super::ray_executor(&config.evaluator.ray_or_default()).await?;
            Ok(("ray".into(), Some(ray.cluster().clone())))
        }
    }
}

fn print_backend(name: &str, cluster: Option<&trajevo_ray::ClusterInfo>) {
    let Some(c) = cluster else {
        println!("backend     {name} (worker processes on this machine)");
        return;
    };
    println!("backend     ray {}: {} node(s), {} CPUs", c.ray_version, c.nodes.len(), c.cpus);
    for node in &c.nodes {
        println!("  node {} ({}, {} CPUs)", node.host, node.address, node.cpus);
        match &node.worker {
            Some(w) => {
                let layers = w.protections.describe();
                let on: Vec<&str> = layers.iter().filter(|l| l.1).map(|l| l.0.as_str()).collect();
                let off: Vec<&str> = layers.iter().filter(|l| !l.1).map(|l| l.0.as_str()).collect();
                println!(
                    "    can run candidates: python {} with numpy {}; sandbox on: {}{}",
                    w.python.split_whitespace().next().unwrap_or(""),
                    w.numpy,
                    on.join(", "),
                    if off.is_empty() { String::new() } else { format!("; OFF: {}", off.join(", ")) }
                );
            }
            None => println!("    no sandboxed worker started there"),
        }
    }
}
