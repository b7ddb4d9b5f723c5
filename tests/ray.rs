//! The Ray backend (`[evaluator] backend = "ray"`, crates/trajevo-ray) against a local Ray head that
//! each test starts on 127.0.0.1 and stops: the same decisions and summary as the local backend, a
//! killed Ray worker retried without a repeat in the journal, no task left running after the
//! orchestrator is SIGKILLed (and `resume` finishing that run), and one clear error with exit 2 for
//! a bad address, a Python without ray and a binary missing on the node; and `sweep --backend ray`,
//! each point's run one Ray task (in place, or packed), with the local sweep's results.
//!
//! Needs ray in the venv (`TRAJEVO_EXTRAS=ray scripts/bootstrap`; CI installs it): fails, never skips,
//! without it.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

use common::{assert_nothing_repeated, journal, of_kind, quickstart, run_folder, summary};
use trajevo_ray::SERVE_BUSY;

/// The venv's `ray` command.
fn ray_command() -> PathBuf {
    let ray = Path::new(trajevo_python::BUILD_PYTHON).parent().expect("the venv's bin folder").join("ray");
    assert!(
        ray.is_file(),
        "{} not found: the Ray tests need the ray extra in the venv (run `TRAJEVO_EXTRAS=ray scripts/bootstrap`)",
        ray.display()
    );
    ray
}

/// Waits for `ray start --block` to say it started (its log), failing with its words if it exits.
fn wait_started(child: &mut Child, log: &Path, err: &Path) {
    let started = Instant::now();
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if text.contains("Ray runtime started") || text.contains("will now block forever") {
            return;
        }
        let err = std::fs::read_to_string(err).unwrap_or_default();
        if let Some(status) = child.try_wait().unwrap() {
            panic!("ray start exited ({status}):\n{text}\n{err}");
        }
        // Start-up takes about 5 s here; far longer means Ray cannot start on this machine.
        assert!(started.elapsed() < Duration::from_secs(180), "Ray did not start:\n{text}\n{err}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A Ray head on 127.0.0.1 (`ray start --head --block`), stopped by [`RayHead::stop`]: every
/// process it (or a node added to it) started is killed by its id, and none may be left.
struct RayHead {
    child: Child,
    address: String,
    /// The Ray Client server's port (`ray://127.0.0.1:PORT`).
    client_port: u16,
    log: PathBuf,
    /// Nodes added by [`RayHead::add_node_without`].
    nodes: Vec<Child>,
    dir: tempfile::TempDir,
}

impl RayHead {
    /// A one-machine cluster of 2 CPUs, on loopback only.
    fn start() -> RayHead {
        RayHead::start_on("127.0.0.1", 2)
    }

    /// A head of `cpus` CPUs that listens at `ip`. On 127.0.0.1 it is a one-machine cluster (Ray
    /// refuses other nodes there); on another loopback address (127.0.0.2) nodes may join it.
    fn start_on(ip: &str, cpus: u32) -> RayHead {
        // Ray's socket paths must stay short: a folder right under /tmp.
        let dir = tempfile::Builder::new().prefix("trr").tempdir_in("/tmp").unwrap();
        let log = dir.path().join("head.log");
        let port = free_port();
        let client_port = free_port();
        let mut command = Command::new(ray_command());
        command
            .args(["start", "--head", "--block", &format!("--node-ip-address={ip}"), &format!("--num-cpus={cpus}")])
            .arg(format!("--port={port}"))
            .arg(format!("--ray-client-server-port={client_port}"))
            .arg(format!("--temp-dir={}", dir.path().join("ray").display()))
            .args(["--include-dashboard=false", "--disable-usage-stats", "--object-store-memory=100000000"])
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&log).unwrap())
            .stderr(std::fs::File::create(dir.path().join("head.err")).unwrap());
        if ip == "127.0.0.1" {
            // A one-machine cluster: Ray advertises loopback, not the machine's outside address.
            command.env("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0");
        }
        let child = command.spawn().unwrap();
        let mut head = RayHead { child, address: format!("{ip}:{port}"), client_port, log, nodes: Vec::new(), dir };
        wait_started(&mut head.child, &head.log, &head.log.with_file_name("head.err"));
        head
    }

    /// A second node of 2 CPUs on this machine that does not see `hidden` (its own mount namespace,
    /// an empty tmpfs over that folder): a node without the sweep folder. Returns once the head
    /// counts it.
    fn add_node_without(&mut self, hidden: &Path) {
        let log = self.dir.path().join(format!("node{}.log", self.nodes.len()));
        let ip = self.address.rsplit_once(':').unwrap().0;
        let script = format!(
            "mount -t tmpfs none '{}' && exec '{}' start --block --address={} --node-ip-address={ip} --num-cpus=2 \
             --disable-usage-stats --object-store-memory=100000000",
            hidden.display(),
            ray_command().display(),
            self.address
        );
        let mut child = Command::new("unshare")
            .args(["--user", "--map-root-user", "--mount", "sh", "-c", &script])
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&log).unwrap())
            .stderr(std::fs::File::create(log.with_extension("err")).unwrap())
            .spawn()
            .expect("unshare (util-linux) runs the second node in a mount namespace of its own");
        wait_started(&mut child, &log, &log.with_extension("err"));
        self.nodes.push(child);
        let expected = self.nodes.len() + 1;
        let counted = wait_for(Duration::from_secs(60), || {
            let o = Command::new(ray_command()).args(["status", "--address", &self.address]).output().ok()?;
            let text = String::from_utf8_lossy(&o.stdout).to_string();
            let active = text.split("Pending:").next().unwrap_or("").matches(" node_").count();
            (active == expected).then_some(())
        });
        assert!(counted.is_some(), "the head never counted {expected} nodes");
    }

    /// Every live process the head (and its added nodes) started: raylet, GCS, workers and what they run.
    fn processes(&self) -> Vec<(u32, u32, String)> {
        let mut all = common::descendants(self.child.id());
        for node in &self.nodes {
            all.extend(common::descendants(node.id()));
        }
        all
    }

    /// What evaluates on the cluster now: `trajevo-rs __ray-task` (a task's evaluation) and
    /// `trajevo-rs __ray-serve` (an actor's warm worker) below the head.
    fn tasks(&self) -> Vec<(u32, u32, String)> {
        let program = common::worker_program().display().to_string();
        let task = format!("{program} __ray-task");
        let serve = format!("{program} __ray-serve");
        self.processes().into_iter().filter(|p| p.2.starts_with(&task) || p.2.starts_with(&serve)).collect()
    }

    /// What the head's Ray Client server logged (for a failed `ray://` run).
    fn client_logs(&self) -> String {
        let logs = self.dir.path().join("ray/session_latest/logs");
        let mut text = String::new();
        for entry in std::fs::read_dir(&logs).into_iter().flatten().flatten() {
            let name = entry.file_name().to_string_lossy().to_string();
            if name.starts_with("ray_client_server") && name.ends_with(".err") {
                let body = std::fs::read_to_string(entry.path()).unwrap_or_default();
                let cut =
                    (body.len().saturating_sub(3000)..body.len()).find(|&i| body.is_char_boundary(i)).unwrap_or(0);
                text.push_str(&format!("--- {name}\n{}\n", &body[cut..]));
            }
        }
        text
    }

    /// Warm workers in the middle of a job (they name themselves so: /proc/PID/comm).
    fn busy_warm_workers(&self) -> Vec<(u32, u32, String)> {
        let serve = format!("{} __ray-serve", common::worker_program().display());
        self.processes()
            .into_iter()
            .filter(|p| p.2.starts_with(&serve))
            .filter(|p| std::fs::read_to_string(format!("/proc/{}/comm", p.0)).unwrap_or_default().trim() == SERVE_BUSY)
            .collect()
    }

    fn stop(mut self) {
        let mut pids: Vec<u32> = self.processes().iter().map(|p| p.0).collect();
        pids.push(self.child.id());
        pids.extend(self.nodes.iter().map(|n| n.id()));
        for &pid in &pids {
            // SAFETY: kill(2) of a process this test started (found below the head it spawned).
            unsafe { libc::kill(pid as i32, libc::SIGKILL) };
        }
        self.child.wait().unwrap();
        for node in &mut self.nodes {
            node.wait().unwrap();
        }
        let deadline = Instant::now() + Duration::from_secs(30);
        while pids.iter().any(|&p| common::alive(p)) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(100));
        }
        let left: Vec<u32> = pids.into_iter().filter(|&p| common::alive(p)).collect();
        assert!(left.is_empty(), "Ray processes left after the head was stopped: {left:?}");
    }
}

/// A small mock run (the quickstart on 20 scenes per file, budget 12) on `backend`.
fn config(dir: &Path, backend: &str, ray: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    quickstart(
        dir,
        &[
            ("budget = 30 ", "budget = 12 "),
            ("max_scenes_per_file = 60", "max_scenes_per_file = 20"),
            ("[evaluator]\n", &format!("[evaluator]\nbackend = \"{backend}\"\n")),
            ("[llm]\n", &format!("[evaluator.ray]\n{ray}\n\n[llm]\n")),
        ],
    )
}

fn run(cfg: &Path, out: &Path) -> std::process::Output {
    common::command(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()]).output().unwrap()
}

/// What a run decided: per candidate (by id; the journal's order is the order evaluations finished)
/// its generation, parents, code and outcome, and the summary's results.
fn decisions(run: &Path) -> (Vec<Value>, Vec<Value>) {
    let events = journal(run);
    let mut candidates: Vec<Value> = of_kind(&events, "candidate")
        .into_iter()
        .map(|c| {
            serde_json::json!([c["id"], c["generation"], c["parents"], c["code_hash"], c["summary"], c["failure"]])
        })
        .collect();
    candidates.sort_by_key(|c| c[0].as_str().unwrap().to_string());
    let s = summary(run);
    let results = [
        "status",
        "best_id",
        "best_objective",
        "best_min_ade",
        "best_min_fde",
        "seed_objective",
        "evaluations",
        "generations",
        "test_min_ade",
        "test_min_fde",
        "failures_by_kind",
    ]
    .iter()
    .map(|k| serde_json::json!([k, s[*k]]))
    .collect();
    (candidates, results)
}

#[test]
fn ray_backend_matches_local_survives_a_killed_worker_and_leaves_nothing_running() {
    let tmp = tempfile::tempdir().unwrap();
    let head = RayHead::start();
    let ray = format!("address = \"{}\"", head.address);

    // The reference: the same run on the local backend.
    let out = tmp.path().join("local");
    let o = run(&config(&tmp.path().join("l"), "local", &ray), &out);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let local = decisions(&run_folder(&out).unwrap());
    assert!(local.0.len() >= 12, "{:?}", local.0);

    // On Ray (warm workers, the default): the same decisions, the same figures, bit for bit.
    let cfg = config(&tmp.path().join("r"), "ray", &ray);
    let out = tmp.path().join("ray");
    let o = run(&cfg, &out);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    assert!(common::stderr(&o).contains("1 node(s), 2 CPUs"), "did it run on Ray? {}", common::stderr(&o));
    let on_ray = run_folder(&out).unwrap();
    assert_eq!(decisions(&on_ray), local);
    assert_nothing_repeated(&journal(&on_ray));
    assert!(head.tasks().is_empty(), "evaluations left after the run: {:?}", head.tasks());

    // A task per evaluation (warm_workers = false), a Ray Client address (ray://), and more warm
    // workers asked for than fit (an actor that fits nowhere would never start, and its jobs would
    // wait forever): the same, the last with the 2 that fit.
    let cold = format!("{ray}\nwarm_workers = false");
    let cfg_cold = config(&tmp.path().join("cold"), "ray", &cold);
    let client = format!("address = \"ray://127.0.0.1:{}\"", head.client_port);
    let too_many = format!("{ray}\nmax_in_flight = 5");
    for (what, cfg) in [
        ("cold", cfg_cold.clone()),
        ("client", config(&tmp.path().join("client"), "ray", &client)),
        ("too-many", config(&tmp.path().join("too-many"), "ray", &too_many)),
    ] {
        let out = tmp.path().join(what);
        let o = run(&cfg, &out);
        assert_eq!(
            o.status.code(),
            Some(0),
            "{what}: {}\nthe head's client server logs:\n{}",
            common::stderr(&o),
            head.client_logs()
        );
        let line = "1 node(s), 2 CPUs; 2 evaluation(s) in flight";
        assert!(common::stderr(&o).contains(line), "{what}: {}", common::stderr(&o));
        let done = run_folder(&out).unwrap();
        assert_eq!(decisions(&done), local, "{what}");
        assert_nothing_repeated(&journal(&done));
        assert!(head.tasks().is_empty(), "{what}: evaluations left after the run: {:?}", head.tasks());
    }

    // A dataset of one's own with 5 observed and 7 predicted frames: its lengths travel with each
    // batch to the nodes, and the Ray run decides as the local one.
    let data = common::synthetic();
    let own = |backend: &str| {
        let dir = tmp.path().join(format!("own-{backend}"));
        std::fs::create_dir_all(&dir).unwrap();
        let text = format!(
            "[run]\nname = \"own\"\nbudget = 8\n{}\n[evolution]\npop_size = 4\ninit_pop_size = 3\n[evaluator]\n\
             backend = \"{backend}\"\ncache = false\n[evaluator.ray]\n{ray}\n[llm]\nprovider = \"mock\"\n\
             [llm.mock]\nlatency_ms = 0\n",
            common::data_section(data.path(), "csv", 5, 7)
        );
        let cfg = dir.join("own.toml");
        std::fs::write(&cfg, text).unwrap();
        let o = run(&cfg, &dir.join("runs"));
        assert_eq!(o.status.code(), Some(0), "{backend}: {}", common::stderr(&o));
        decisions(&run_folder(&dir.join("runs")).unwrap())
    };
    let own_local = own("local");
    assert!(own_local.0.iter().filter(|c| c[4].is_object()).count() >= 3, "{:?}", own_local.0);
    assert_eq!(own("ray"), own_local);

    // A Ray worker killed while it evaluates, with warm workers (the actor's process, parent of a
    // busy `__ray-serve`) and with a task per evaluation (the parent of `__ray-task`): Ray restarts
    // the actor or reruns the task; the run completes with the same decisions and journals every
    // candidate once.
    for (what, cfg) in [("warm", &cfg), ("cold", &cfg_cold)] {
        let out = tmp.path().join(format!("killed-worker-{what}"));
        let child = common::command(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let busy = || if what == "warm" { head.busy_warm_workers() } else { head.tasks() };
        let worker = wait_for(Duration::from_secs(120), || busy().first().map(|t| t.1))
            .unwrap_or_else(|| panic!("{what}: no evaluation ever ran on the cluster"));
        // SAFETY: kill(2) of a Ray worker of the head this test started.
        assert_eq!(unsafe { libc::kill(worker as i32, libc::SIGKILL) }, 0, "{what}: the Ray worker {worker} was gone");
        let o = child.wait_with_output().unwrap();
        assert_eq!(o.status.code(), Some(0), "{what}: {}", common::stderr(&o));
        let survived = run_folder(&out).unwrap();
        assert_eq!(decisions(&survived), local, "{what}");
        assert_nothing_repeated(&journal(&survived));
        assert!(!common::alive(worker), "{what}: the killed worker lives");
    }

    // Ctrl-C (SIGINT) of the orchestrator while tasks run: it stops as locally (130, resumable) and
    // cancels its tasks.
    let out = tmp.path().join("interrupted");
    let child = common::command(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for(Duration::from_secs(120), || head.tasks().first().cloned()).expect("no evaluation ever ran");
    // SAFETY: kill(2) of the run this test started.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(130), "{}", common::stderr(&o));
    let gone = wait_for(Duration::from_secs(60), || head.tasks().is_empty().then_some(()));
    assert!(gone.is_some(), "tasks left running after Ctrl-C: {:?}", head.tasks());

    // The orchestrator SIGKILLed while tasks run: its bridge and every task it submitted end.
    let out = tmp.path().join("killed-orchestrator");
    let mut child = common::command(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for(Duration::from_secs(120), || head.tasks().first().cloned()).expect("no evaluation ever ran");
    let bridge = common::descendants(child.id())
        .into_iter()
        .find(|p| p.2.contains("trajevo_ray_bridge"))
        .expect("the orchestrator runs its Ray bridge");
    child.kill().unwrap();
    child.wait().unwrap();
    let gone = wait_for(Duration::from_secs(60), || {
        let running: Vec<_> = head.processes().into_iter().filter(|p| p.2.contains("evaluate_on_node")).collect();
        (head.tasks().is_empty() && running.is_empty() && !common::alive(bridge.0)).then_some(())
    });
    assert!(
        gone.is_some(),
        "left running after the orchestrator's SIGKILL: tasks {:?}, bridge alive {}",
        head.tasks(),
        common::alive(bridge.0)
    );
    // ... and `resume` finishes that run on Ray as it would locally.
    if let Some(killed) = run_folder(&out) {
        let o = common::command(&["resume", killed.to_str().unwrap()]).output().unwrap();
        assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
        assert_eq!(decisions(&killed), local);
        assert_nothing_repeated(&journal(&killed));
    }

    // `doctor --config`: the backend, the node, its CPUs and the sandbox layers active there.
    let o = common::command(&["doctor", "--config", cfg.to_str().unwrap()]).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let text = common::stdout(&o);
    assert!(text.contains("backend     ray ") && text.contains("1 node(s), 2 CPUs"), "{text}");
    let node = text.lines().find(|l| l.contains("can run candidates")).unwrap_or_else(|| panic!("{text}"));
    assert!(node.contains("seccomp allow-list") && node.contains("PID namespace") && !node.contains("OFF"), "{node}");

    // A node without the binary: one clear error before any run folder exists, exit 2.
    let cfg = config(&tmp.path().join("b"), "ray", &format!("{ray}\nbinary = \"/nonexistent/trajevo-rs\""));
    let out = tmp.path().join("no-binary");
    let o = run(&cfg, &out);
    assert_eq!(o.status.code(), Some(2), "{}", common::stderr(&o));
    let err = common::stderr(&o);
    assert!(err.contains("/nonexistent/trajevo-rs is not an executable file on node"), "{err}");
    assert_eq!(err.lines().filter(|l| l.starts_with("error:")).count(), 1, "{err}");
    assert!(run_folder(&out).is_none(), "a run folder was made for a run that cannot start");

    head.stop();
}

type Decisions = (Vec<Value>, Vec<Value>);

/// A sweep's results: its tables and each point's run decisions.
fn sweep_results(folder: &Path, points: &[&str]) -> (String, Vec<Decisions>) {
    let decided = points.iter().map(|p| decisions(&run_folder(&folder.join(p)).unwrap())).collect();
    (std::fs::read_to_string(folder.join("tables.md")).unwrap(), decided)
}

/// `trajevo-rs run` processes of sweep points below the Ray head (started by a Ray worker).
fn point_runs(head: &RayHead) -> Vec<(u32, u32, String)> {
    let program = common::worker_program().display().to_string();
    head.processes()
        .into_iter()
        .filter(|p| p.2.starts_with(&format!("{program} run ")) || p.2.starts_with(&format!("{program} resume ")))
        .collect()
}

/// Any process on this machine whose command line names `folder` (a point's run, wherever it was
/// reparented to: an orphan leaves the Ray head's tree).
fn runs_in(folder: &Path) -> Vec<(u32, u32, String)> {
    let name = folder.display().to_string();
    common::descendants(1).into_iter().filter(|p| p.2.contains(&name)).collect()
}

/// `sweep --backend ray`: each split x seed point's whole run is one Ray task (the run is a process
/// below the Ray head, not below the sweep, and the task's own record matches the run's journal),
/// its evaluations local to its node (its run.toml says backend = "local"); the same tables and
/// decisions as the local sweep; a rerun starts no task; a SIGKILLed sweep leaves no point running,
/// and its rerun resumes the killed points to the same results.
#[test]
fn sweep_points_run_as_ray_tasks_with_the_local_sweeps_results() {
    let tmp = tempfile::tempdir().unwrap();
    let head = RayHead::start();
    let cfg = config(&tmp.path().join("c"), "local", &format!("address = \"{}\"", head.address));
    let points = ["eth-s0", "zara1-s0"];
    let sweep = |backend: &str, folder: &Path| {
        let mut c = common::command(&["sweep", cfg.to_str().unwrap(), "--splits", "zara1,eth", "--seeds", "0"]);
        c.args(["--backend", backend, "--output-dir", folder.to_str().unwrap()]);
        c.stdout(Stdio::piped()).stderr(Stdio::piped());
        c
    };

    let local = tmp.path().join("sweep-local");
    let o = sweep("local", &local).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let reference = sweep_results(&local, &points);

    let folder = tmp.path().join("sweep-ray");
    let child = sweep("ray", &folder).spawn().unwrap();
    let sweep_pid = child.id();
    let seen = wait_for(Duration::from_secs(120), || point_runs(&head).first().cloned());
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let err = common::stderr(&o);
    assert!(err.contains("every run is a task on Ray") && err.contains("1 node(s), 2 CPUs"), "{err}");
    let (_, _, cmd) = seen.expect("no point's run ever ran below the Ray head");
    assert!(cmd.contains("/run.toml --output-dir "), "{cmd}");
    assert_eq!(sweep_results(&folder, &points), reference);
    for p in points {
        let point = folder.join(p);
        let recorded = std::fs::read_to_string(point.join("run.toml")).unwrap();
        // The default backend, local, is the one a config leaves out.
        assert!(!recorded.contains("backend = "), "a point's run would submit tasks itself: {recorded}");
        let task: Value = serde_json::from_str(&std::fs::read_to_string(point.join("ray-task.json")).unwrap()).unwrap();
        let events = journal(&run_folder(&point).unwrap());
        let started = of_kind(&events, "run_started");
        assert_eq!(started.len(), 1, "{started:?}");
        assert_eq!(started[0]["pid"], task["run_pid"], "the run the task started is not the run that journaled");
        assert_ne!(task["run_pid"], serde_json::json!(sweep_pid));
        assert_eq!(task["argv"][0], "run");
        let (split, seed) = p.split_once("-s").unwrap();
        let line = format!(
            "{split} seed {seed}: Ray task {} on node {} exited with exit status: 0",
            task["task"].as_str().unwrap(),
            task["host"].as_str().unwrap()
        );
        assert!(err.contains(&line), "no progress line {line:?}: {err}");
    }
    assert!(point_runs(&head).is_empty() && head.tasks().is_empty(), "left running: {:?}", head.processes());

    // Rerun: every point is finished, so no task starts (the task's record stays) and the tables stay.
    let before: Vec<String> =
        points.iter().map(|p| std::fs::read_to_string(folder.join(p).join("ray-task.json")).unwrap()).collect();
    let o = sweep("ray", &folder).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    assert!(!common::stderr(&o).contains("Ray task"), "{}", common::stderr(&o));
    let after: Vec<String> =
        points.iter().map(|p| std::fs::read_to_string(folder.join(p).join("ray-task.json")).unwrap()).collect();
    assert_eq!(after, before);
    assert_eq!(sweep_results(&folder, &points), reference);

    // No shared folder (forced): each point's folder goes packed through the object store, runs in a
    // folder of the node's own and is unpacked into the sweep folder, with the same results.
    let packed = tmp.path().join("sweep-packed");
    let o = sweep("ray", &packed).env("TRAJEVO_RAY_PACK_POINTS", "1").output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    assert_eq!(sweep_results(&packed, &points), reference);
    for p in points {
        let point = packed.join(p);
        let task: Value = serde_json::from_str(&std::fs::read_to_string(point.join("ray-task.json")).unwrap()).unwrap();
        let work = task["work"].as_str().unwrap();
        assert_eq!(task["packed"], true, "{task}");
        assert!(
            !Path::new(work).starts_with(&packed) && !Path::new(work).exists(),
            "{work}: not the node's own, or left"
        );
        // The run wrote its summary where it ran.
        let run_dir = summary(&run_folder(&point).unwrap())["run_dir"].as_str().unwrap().to_string();
        assert!(run_dir.starts_with(work), "it did not run in {work}: {run_dir}");
        assert!(!point.join(".ray-token").exists());
    }

    // The sweep SIGKILLed while its points run: no point's run goes on below the head, and the
    // rerun resumes the killed points (a `resume` task) to the local sweep's results.
    let killed = tmp.path().join("sweep-killed");
    let mut child = sweep("ray", &killed).spawn().unwrap();
    wait_for(Duration::from_secs(120), || {
        // Killed once a run has journaled something: that point is then resumed, not started again.
        points
            .iter()
            .any(|p| run_folder(&killed.join(p)).is_some_and(|r| r.join("events.jsonl").is_file()))
            .then_some(())
    })
    .expect("no point's run folder ever appeared");
    assert!(!point_runs(&head).is_empty(), "no point ran below the head");
    child.kill().unwrap();
    child.wait().unwrap();
    let gone =
        wait_for(Duration::from_secs(60), || (runs_in(&killed).is_empty() && head.tasks().is_empty()).then_some(()));
    assert!(gone.is_some(), "left running after the sweep's SIGKILL: {:?}", runs_in(&killed));
    // ... and none ran to its end after the sweep was gone (a run that outlived it would have).
    for p in points {
        let finished = run_folder(&killed.join(p)).is_some_and(|r| r.join("summary.json").exists());
        assert!(!finished, "{p} ran on after the sweep's SIGKILL");
    }
    let o = sweep("ray", &killed).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let resumed = points.iter().filter(|p| {
        let task: Value =
            serde_json::from_str(&std::fs::read_to_string(killed.join(p).join("ray-task.json")).unwrap()).unwrap();
        task["argv"][0] == "resume"
    });
    assert!(resumed.count() >= 1, "no killed point was resumed: {}", common::stderr(&o));
    assert_eq!(sweep_results(&killed, &points), reference);
    for p in points {
        assert_nothing_repeated(&journal(&run_folder(&killed.join(p)).unwrap()));
    }

    // Ctrl-C (SIGINT) of the sweep while its points run: nothing of it goes on below the head either.
    let interrupted = tmp.path().join("sweep-interrupted");
    let child = sweep("ray", &interrupted).spawn().unwrap();
    wait_for(Duration::from_secs(120), || (!point_runs(&head).is_empty()).then_some(())).expect("no point ever ran");
    // SAFETY: kill(2) of the sweep this test started.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let o = child.wait_with_output().unwrap();
    assert_ne!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let gone = wait_for(Duration::from_secs(60), || {
        (runs_in(&interrupted).is_empty() && head.tasks().is_empty()).then_some(())
    });
    assert!(gone.is_some(), "left running after the sweep's Ctrl-C: {:?}", runs_in(&interrupted));
    // ... and none ran to its end after the sweep was gone (a run that outlived it would have).
    for p in points {
        let finished = run_folder(&interrupted.join(p)).is_some_and(|r| r.join("summary.json").exists());
        assert!(!finished, "{p} ran on after the sweep's Ctrl-C");
    }

    // A point whose run fails on its node (here: a run folder that cannot be resumed) is reported
    // with its exit code and the end of its log, and the sweep fails.
    let broken = tmp.path().join("sweep-broken");
    std::fs::create_dir_all(broken.join("eth-s0/run")).unwrap();
    std::fs::write(broken.join("eth-s0/run/config.toml"), "not = [a config").unwrap();
    let o = sweep("ray", &broken).output().unwrap();
    let err = common::stderr(&o);
    assert_ne!(o.status.code(), Some(0), "{err}");
    let line = err.lines().find(|l| l.contains("eth seed 0: Ray task")).unwrap_or_else(|| panic!("{err}"));
    assert!(line.ends_with("exited with exit status: 2"), "{line}");
    assert!(err.contains("its log ends: ") && err.contains("config.toml"), "{err}");
    assert!(point_runs(&head).is_empty(), "left running: {:?}", point_runs(&head));
    head.stop();
}

/// Polls `probe` every 20 ms until it gives something, at most `limit`.
fn wait_for<T>(limit: Duration, mut probe: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        if let Some(x) = probe() {
            return Some(x);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

#[test]
fn a_bad_address_or_a_python_without_ray_is_one_clear_error_and_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    // Nothing listens on a port just freed.
    let cfg = config(&tmp.path().join("a"), "ray", &format!("address = \"127.0.0.1:{}\"", free_port()));
    let out = tmp.path().join("runs");
    let o = run(&cfg, &out);
    assert_eq!(o.status.code(), Some(2), "{}", common::stderr(&o));
    let err = common::stderr(&o);
    assert!(err.contains("no Ray head answers at evaluator.ray.address"), "{err}");
    assert_eq!(err.lines().filter(|l| l.starts_with("error:")).count(), 1, "{err}");
    assert!(run_folder(&out).is_none());

    // "auto" with no cluster recorded on this machine (an empty temp dir: no `ray start` file there).
    let cfg_auto = config(&tmp.path().join("auto"), "ray", "address = \"auto\"");
    let o = common::command(&["run", cfg_auto.to_str().unwrap(), "--output-dir", out.to_str().unwrap()])
        .env("TMPDIR", tmp.path())
        .env_remove("RAY_ADDRESS")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", common::stderr(&o));
    assert!(common::stderr(&o).contains("found no Ray cluster on this machine"), "{}", common::stderr(&o));

    // "auto" with a $RAY_ADDRESS that is not host:port: said as such, naming where it came from.
    let o = common::command(&["run", cfg_auto.to_str().unwrap(), "--output-dir", out.to_str().unwrap()])
        .env("RAY_ADDRESS", "notahost")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", common::stderr(&o));
    let err = common::stderr(&o);
    assert!(err.contains("$RAY_ADDRESS = 'notahost'") && err.contains("is not a head's host:port"), "{err}");
    assert!(!err.contains("Traceback"), "{err}");
    assert!(run_folder(&out).is_none());

    // A sweep on Ray that cannot reach its cluster: one error, exit 2, and no sweep folder.
    let folder = tmp.path().join("sweep-unreachable");
    let o = common::command(&["sweep", cfg.to_str().unwrap(), "--splits", "zara1", "--seeds", "0"])
        .args(["--backend", "ray", "--output-dir", folder.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", common::stderr(&o));
    assert!(common::stderr(&o).contains("no Ray head answers"), "{}", common::stderr(&o));
    assert!(!folder.exists(), "a sweep that could not start made {}", folder.display());

    // The annotated example resolves, on the Ray backend (a dry run connects to nothing).
    let o = common::trajevo(&["run", "configs/ray.toml", "--dry-run"]);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    assert!(
        common::stdout(&o).contains("backend = \"ray\"\n\n[evaluator.ray]\naddress = \"auto\""),
        "{}",
        common::stdout(&o)
    );

    // A Python without ray (a venv made here, without the extra).
    let venv = tmp.path().join("venv");
    let made = Command::new(trajevo_python::BUILD_PYTHON).args(["-m", "venv", "--without-pip"]).arg(&venv).status();
    assert!(made.unwrap().success(), "cannot make a venv");
    let o = common::command(&["run", cfg.to_str().unwrap(), "--output-dir", out.to_str().unwrap()])
        .env("TRAJEVO_RAY_PYTHON", venv.join("bin/python"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", common::stderr(&o));
    let err = common::stderr(&o);
    assert!(err.contains("ray is not installed in") && err.contains("TRAJEVO_EXTRAS=ray scripts/bootstrap"), "{err}");
    assert!(run_folder(&out).is_none());
}

/// A sweep point on a node that does not see the sweep folder (a second node in a mount namespace of
/// its own, and a head without CPUs, so every point goes there): its task finds no token, the
/// bridge sends the point again packed through the object store, and it comes back unpacked into
/// the sweep folder, with the local sweep's results. Nothing is forced.
#[test]
fn a_sweep_point_on_a_node_without_the_sweep_folder_goes_packed_with_the_local_results() {
    let tmp = tempfile::tempdir().unwrap();
    let mut head = RayHead::start_on("127.0.0.2", 0);
    head.add_node_without(tmp.path());
    let cfg = config(&tmp.path().join("c"), "local", &format!("address = \"{}\"", head.address));
    let sweep = |backend: &str, folder: &Path| {
        let mut c = common::command(&["sweep", cfg.to_str().unwrap(), "--splits", "zara1", "--seeds", "0"]);
        c.args(["--backend", backend, "--output-dir", folder.to_str().unwrap()]).env_remove("TRAJEVO_RAY_PACK_POINTS");
        c.output().unwrap()
    };
    let local = tmp.path().join("sweep-local");
    let o = sweep("local", &local);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    let reference = sweep_results(&local, &["zara1-s0"]);

    let folder = tmp.path().join("sweep-ray");
    let o = sweep("ray", &folder);
    assert_eq!(o.status.code(), Some(0), "{}", common::stderr(&o));
    assert!(common::stderr(&o).contains("2 node(s), 2 CPUs"), "{}", common::stderr(&o));
    assert_eq!(sweep_results(&folder, &["zara1-s0"]), reference);
    let point = folder.join("zara1-s0");
    let task: Value = serde_json::from_str(&std::fs::read_to_string(point.join("ray-task.json")).unwrap()).unwrap();
    assert_eq!(task["packed"], true, "the node saw the folder? {task}");
    let work = task["work"].as_str().unwrap();
    assert!(!Path::new(work).starts_with(tmp.path()), "{work}");
    let run_dir = summary(&run_folder(&point).unwrap())["run_dir"].as_str().unwrap().to_string();
    assert!(run_dir.starts_with(work), "it did not run in the node's own folder {work}: {run_dir}");
    assert!(!point.join(".ray-token").exists());
    head.stop();
}

/// A node's trajevo-rs (`__ray-task`, and an actor's `__ray-serve`) ends with the Ray worker process
/// that started it, and the candidate it runs with it: a killed worker or a cancelled task leaves
/// nothing running, whatever Ray's own clean-up does. Here the "worker" is a Python process that
/// starts the command, hands it an endless candidate and is SIGKILLed. No Ray needed.
#[test]
fn a_nodes_evaluation_ends_with_the_process_that_started_it() {
    let tmp = tempfile::tempdir().unwrap();
    let job = serde_json::json!({
        "source": "def predict_trajectory(*args, **kwargs):\n    while True:\n        pass\n",
        "timeout_ms": 600_000, "timeout_note": null, "memory_bytes": 1u64 << 30, "max_capture_bytes": 65536,
        "max_output_bytes": 1u64 << 20, "seed": 3, "entry": "predict_trajectory", "time_scenes": false, "batch": 1,
    });
    let mut bytes = format!(
        "{job}\n{}\n",
        serde_json::json!({"shape": {"obs_len": 8, "fut_len": 12}, "agents": [1], "origins": null, "floats": 16})
    )
    .into_bytes();
    bytes.extend_from_slice(&[0u8; 64]);
    let job_file = tmp.path().join("job.bin");
    std::fs::write(&job_file, &bytes).unwrap();
    let parent_script = r#"
import subprocess, sys
binary, mode, job = sys.argv[1:]
p = subprocess.Popen([binary, mode], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
print(p.pid, flush=True)
if mode == "__ray-serve":
    assert p.stdout.readline().startswith(b'{"ready"')
p.stdin.write(open(job, "rb").read())
p.stdin.flush()
print("sent", flush=True)
sys.stdin.read()
"#;
    for mode in ["__ray-task", "__ray-serve"] {
        let mut parent = Command::new(trajevo_python::BUILD_PYTHON)
            .args(["-c", parent_script])
            .arg(common::worker_program())
            .args([mode, job_file.to_str().unwrap()])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .env("TRAJEVO_DATA", common::data_dir())
            .spawn()
            .unwrap();
        let mut lines = std::io::BufRead::lines(std::io::BufReader::new(parent.stdout.take().unwrap()));
        let node: u32 = lines.next().unwrap().unwrap().parse().unwrap();
        assert_eq!(lines.next().unwrap().unwrap(), "sent", "{mode}");
        // The candidate runs once the sandboxed worker has forked it (a process two levels down).
        let running = wait_for(Duration::from_secs(60), || {
            let below = common::descendants(node);
            (below.len() >= 2).then_some(below)
        })
        .unwrap_or_else(|| panic!("{mode}: the candidate never ran"));
        if mode == "__ray-serve" {
            let comm = std::fs::read_to_string(format!("/proc/{node}/comm")).unwrap();
            assert_eq!(comm.trim(), SERVE_BUSY, "{mode}");
        }
        parent.kill().unwrap();
        parent.wait().unwrap();
        let gone = wait_for(Duration::from_secs(15), || {
            (!common::alive(node) && running.iter().all(|p| !common::alive(p.0))).then_some(())
        });
        let left: Vec<_> = running.iter().filter(|p| common::alive(p.0)).collect();
        if gone.is_none() {
            // Killed before the test fails: a leftover would hold the harness's output open.
            for pid in std::iter::once(node).chain(running.iter().map(|p| p.0)) {
                // SAFETY: kill(2) of processes this test started.
                unsafe { libc::kill(pid as i32, libc::SIGKILL) };
            }
        }
        assert!(gone.is_some(), "{mode}: left running after its parent died: node {} {left:?}", common::alive(node));
    }
}
