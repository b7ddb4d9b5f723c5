//! `run`, `resume` and `mock-llm`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use tokio::signal::unix::{Signal, SignalKind, signal};
use trajevo_config::{Config, Provider, Validation};
use trajevo_data::Part;
use trajevo_eval::{BASELINES, EvalTarget};
use trajevo_evolve::{
    AnyLlm, AnyVariation, EvolveError, LlmVariation, OfflineVariation, Progress, RunDir, RunManifest, RunSummary,
    Search, SearchSetup, fitness_scenes, part_scenes, plan,
};
use trajevo_llm::{AnthropicClient, ClientOptions, CommandClient, CostMeter, MockServer, OpenAiClient};

use crate::ExitCode;
use crate::cli::{MockArgs, ResumeArgs, RunArgs};
use crate::exit::{CANDIDATE_FAILED, LLM_UNAVAILABLE, internal, usage};
use crate::render;

/// The signals that stop a run the way Ctrl-C does: the invocation ends with a summary and a resume
/// hint, and the exit code is 128 + the signal's number, as a shell reports it.
struct Stops {
    int: Signal,
    term: Signal,
    hup: Signal,
}

impl Stops {
    /// Listens from now on (a signal that comes before the search is met as soon as it starts).
    fn listen() -> anyhow::Result<Stops> {
        let on = |kind| signal(kind).context("cannot listen for signals");
        Ok(Stops {
            int: on(SignalKind::interrupt())?,
            term: on(SignalKind::terminate())?,
            hup: on(SignalKind::hangup())?,
        })
    }

    async fn next(&mut self) -> (&'static str, i32) {
        tokio::select! {
            _ = self.int.recv() => ("SIGINT", libc::SIGINT),
            _ = self.term.recv() => ("SIGTERM", libc::SIGTERM),
            _ = self.hup.recv() => ("SIGHUP", libc::SIGHUP),
        }
    }
}

pub(crate) async fn run(args: RunArgs) -> anyhow::Result<ExitCode> {
    let stops = Stops::listen()?;
    // Relative paths in a config are relative to the config file (`Config::resolve`).
    let mut config = Config::load(&args.config).map_err(|e| usage(e.to_string()))?;
    if let Some(dir) = &args.output_dir {
        config.run.output_dir = std::path::absolute(dir).unwrap_or_else(|_| dir.clone());
    }
    if args.dry_run {
        print!("{}", dry_run(&config));
        if config.llm.provider == Provider::Command {
            println!("# command processes: {}", CommandClient::containment().await);
        }
        return Ok(ExitCode::SUCCESS);
    }
    // Everything that can be checked is checked before the run folder exists.
    let seed_code = seed_code(&config)?;
    let targets = targets(&config)?;
    let manifest = targets.manifest(&config, &seed_code)?;
    // The backend too (a Ray cluster that cannot run candidates is a config error).
    let evaluator = super::backend_evaluator(&config.evaluator).await?;
    let run_dir = RunDir::create(&config.run.output_dir, &config.run.name, &config.to_toml(), &manifest, "run")?;
    for path in run_dir.removed_abandoned() {
        eprintln!("removed {}: a run folder half-made by a run killed while creating it", path.display());
    }
    eprintln!("run folder: {}", run_dir.path.display());
    execute(config, seed_code, targets, run_dir, evaluator, stops).await
}

pub(crate) async fn resume(args: ResumeArgs) -> anyhow::Result<ExitCode> {
    let stops = Stops::listen()?;
    // The lock first: nothing is read for a decision while another process may write it.
    let existing = RunDir::open(&args.run_dir, "resume", args.allow_truncated)?;
    for notice in existing.notices() {
        eprintln!("warning: {}", render::one_line(notice));
    }
    if existing.is_complete() {
        let restored = existing.restore_files()?;
        for path in &restored {
            eprintln!("restored {} from the journal", path.display());
        }
        eprintln!(
            "{} is already complete; nothing to do (its summary.json and journal are left as they are)",
            existing.path.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    // A recorded config is resolved; one recorded before configs were has paths relative to the working
    // directory, as they were read then.
    let config = Config::load_relative_to(&existing.path.join("config.toml"), Path::new(""))
        .map_err(|e| usage(e.to_string()))?;
    let seed_code = seed_code(&config)?;
    let targets = targets(&config)?;
    let current = targets.manifest(&config, &seed_code)?;
    let changes = match &existing.manifest {
        Some(recorded) => {
            let comparison = recorded.compare(&current);
            for notice in &comparison.notices {
                eprintln!("note: {notice}");
            }
            if !comparison.changes.is_empty() && !args.allow_changed {
                return Err(EvolveError::Changed { path: existing.path.clone(), changes: comparison.changes }.into());
            }
            comparison.changes
        }
        None => {
            eprintln!(
                "note: {} was made by a version of trajevo-rs without run manifests: the config and data found now \
                 are recorded as its manifest",
                existing.path.display()
            );
            Vec::new()
        }
    };
    for change in &changes {
        eprintln!("going on with a change (journaled): {change}");
    }
    let evaluator = super::backend_evaluator(&config.evaluator).await?;
    let run_dir = existing.continue_run(&current, &changes, "resume")?;
    eprintln!("resuming {}", run_dir.path.display());
    execute(config, seed_code, targets, run_dir, evaluator, stops).await
}

pub(crate) async fn mock(args: MockArgs) -> anyhow::Result<ExitCode> {
    let config = trajevo_llm::MockOptions {
        seed: args.seed,
        latency_ms: args.latency_ms,
        rate_429: args.rate_429,
        retry_after_s: args.retry_after_s,
        rate_500: args.rate_500,
        rate_slow: args.rate_slow,
        slow_ms: args.slow_ms,
        rate_malformed: args.rate_malformed,
        rate_reset: args.rate_reset,
        rate_empty_choices: args.rate_empty_choices,
        rate_oversize: args.rate_oversize,
        rate_no_code: args.rate_no_code,
    };
    for (key, rate) in [
        ("rate_429", config.rate_429),
        ("rate_500", config.rate_500),
        ("rate_slow", config.rate_slow),
        ("rate_malformed", config.rate_malformed),
        ("rate_reset", config.rate_reset),
        ("rate_empty_choices", config.rate_empty_choices),
        ("rate_oversize", config.rate_oversize),
        ("rate_no_code", config.rate_no_code),
    ] {
        if !(0.0..=1.0).contains(&rate) {
            return Err(usage(format!("--{} must be between 0 and 1, not {rate}", key.replace('_', "-"))));
        }
    }
    let server =
        MockServer::start(config, args.port).await.with_context(|| format!("cannot listen on port {}", args.port))?;
    println!("mock LLM listening: base_url = \"{}\" (any model name; Ctrl-C stops)", server.base_url());
    tokio::select! {
        _ = server.wait() => {}
        _ = tokio::signal::ctrl_c() => {}
    }
    Ok(ExitCode::SUCCESS)
}

pub(crate) fn mock_answer(seed: Option<u64>) -> anyhow::Result<ExitCode> {
    let mut input = String::new();
    std::io::Read::read_to_string(&mut std::io::stdin(), &mut input)?;
    let request: serde_json::Value =
        serde_json::from_str(&input).map_err(|e| usage(format!("the request is not JSON: {e}")))?;
    let prompt: String = request["messages"]
        .as_array()
        .map(|m| m.iter().filter_map(|x| x["content"].as_str()).collect::<Vec<_>>().join("\n"))
        .unwrap_or_default();
    // Without a seed, vary answers from call to call.
    let seed = seed.unwrap_or_else(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
    });
    let key = request["key"].as_str().unwrap_or_default();
    print!("{}", trajevo_llm::mock_answer(&prompt, key, seed));
    Ok(ExitCode::SUCCESS)
}

fn seed_code(config: &Config) -> anyhow::Result<String> {
    // The runner drops a byte-order mark too; dropping it here keeps it out of the prompts.
    let text = seed_text(config)?;
    Ok(text.strip_prefix('\u{feff}').map(str::to_string).unwrap_or(text))
}

fn seed_text(config: &Config) -> anyhow::Result<String> {
    match &config.evolution.seed_heuristic {
        Some(path) => std::fs::read_to_string(path)
            .map_err(|e| usage(format!("cannot read evolution.seed_heuristic {}: {e}", path.display()))),
        // CVM, with the run's lengths (the shipped text itself on the benchmark).
        None => Ok(BASELINES
            .iter()
            .find(|b| b.name == "CVM")
            .expect("CVM ships")
            .source_for(config.data.shape())
            .into_owned()),
    }
}

/// The data folder, and the run's scenes from it.
struct Targets {
    root: PathBuf,
    fitness: EvalTarget,
    test: EvalTarget,
    /// With `evolution.validation = "val"`.
    validation: Option<EvalTarget>,
}

impl Targets {
    fn manifest(&self, config: &Config, seed_code: &str) -> anyhow::Result<RunManifest> {
        Ok(RunManifest::new(config, &self.root, &self.fitness, &self.test, self.validation.as_ref(), seed_code)?)
    }
}

fn targets(config: &Config) -> anyhow::Result<Targets> {
    let root = super::data_root(config, None);
    let split = config.split();
    let fitness = EvalTarget::new(split, config.data.fitness_part, fitness_scenes(config, &root)?);
    let test = EvalTarget::new(split, Part::Test, trajevo_evolve::load_part(config, &root, Part::Test)?);
    let validation = match config.evolution.validation {
        Validation::Val => {
            let scenes = part_scenes(config, &root, Part::Val).map_err(|e| {
                usage(format!(
                    "{e}\nthe final pick scores the top candidates on the {split} val part (evolution.validation = \
                     \"val\"); provide its files, or set evolution.validation = \"none\" to pick by fitness alone"
                ))
            })?;
            Some(EvalTarget::new(split, Part::Val, scenes))
        }
        Validation::None => None,
    };
    Ok(Targets { root, fitness, test, validation })
}

fn dry_run(config: &Config) -> String {
    let p = plan(config);
    let provider = match config.llm.provider {
        Provider::Mock => "the built-in mock LLM (a demo: no real model answers)".to_string(),
        Provider::Command => format!(
            "the command {:?} (request JSON on stdin, answer on stdout)",
            config.llm.command.as_ref().map(|c| c.argv.clone()).unwrap_or_default()
        ),
        Provider::Offline => {
            "no LLM: the offline control (constants perturbed and mixed, empty reflections)".to_string()
        }
        Provider::Openai | Provider::Anthropic => format!(
            "{} at {}{} (key from ${})",
            config.llm.model,
            config.llm.base_url,
            if config.llm.provider == Provider::Anthropic { ", Anthropic Messages API" } else { "" },
            if config.llm.api_key_env.is_empty() { "<none>" } else { &config.llm.api_key_env }
        ),
    };
    let pick = match p.validation_evaluations {
        0 => format!("the best by {} fitness is the final best", config.evolution.fitness),
        n => format!(
            "the top {n} by {} fitness scored on {} val, the best there is the final best (then the others on test, \
             for the table)",
            config.evolution.fitness,
            config.split()
        ),
    };
    format!(
        "{}\n# provider: {provider}\n# budget {} → {} generation(s): {} candidates evaluated on {} {}, {} LLM calls; \
         {pick}; the final best scored {} time on {} test\n",
        config.to_toml().trim_end(),
        config.run.budget,
        p.generations,
        p.evaluations,
        config.split(),
        config.data.fitness_part,
        p.llm_calls,
        p.test_evaluations,
        config.split()
    )
}

async fn execute(
    config: Config,
    seed_code: String,
    targets: Targets,
    run_dir: RunDir,
    mut evaluator: trajevo_eval::Evaluator<trajevo_ray::AnyExecutor>,
    mut stops: Stops,
) -> anyhow::Result<ExitCode> {
    let Targets { fitness, test, validation, .. } = targets;
    let llm_config = &config.llm;
    let meter = Arc::new(CostMeter::new(
        llm_config.price_input_per_mtok,
        llm_config.price_output_per_mtok,
        llm_config.max_cost_usd,
    ));
    // The config's `[llm]` as the clients' options (trajevo-config's `From`, the one conversion).
    let options = ClientOptions::from(llm_config);
    // The mock runs in-process, over real HTTP, and needs no key.
    // The model is told its time limit per scene on these fitness scenes (with a fixed timeout_s:
    // that total spread over them), and the pedestrian counts it will meet.
    let time = super::TimeLimit::of_config(&config.evaluator);
    let scenes = fitness.scenes.len().max(1);
    let limit_s = match time {
        super::TimeLimit::Budget(b) => b.limit(scenes).limit.as_secs_f64(),
        super::TimeLimit::Fixed(t) => t,
    };
    let budget_line = trajevo_evolve::time_budget(limit_s * 1000.0 / scenes as f64, &fitness.scenes.agent_counts());
    let llm =
        |client: AnyLlm| AnyVariation::Llm(LlmVariation::new(client, &config).with_time_budget(budget_line.clone()));
    let (_mock, variation) = match llm_config.provider {
        Provider::Mock => {
            let server = MockServer::start((&llm_config.mock).into(), 0).await.context("cannot start the mock LLM")?;
            eprintln!(
                "demo: answers come from the built-in mock LLM, not a real model (set [llm] provider = \"openai\")"
            );
            let keyless = ClientOptions { api_key_env: String::new(), ..options };
            let client = OpenAiClient::new(&keyless, &server.base_url(), meter.clone())?.with_call_headers();
            (Some(server), llm(AnyLlm::Http(client)))
        }
        Provider::Openai => {
            let client =
                OpenAiClient::new(&options, &options.base_url, meter.clone()).map_err(|e| usage(e.to_string()))?;
            (None, llm(AnyLlm::Http(client)))
        }
        Provider::Anthropic => {
            let client = AnthropicClient::new(&options, meter.clone()).map_err(|e| usage(e.to_string()))?;
            (None, llm(AnyLlm::Anthropic(client)))
        }
        Provider::Command => {
            let client = CommandClient::new(&options, meter.clone()).map_err(|e| usage(e.to_string()))?;
            (None, llm(AnyLlm::Command(client)))
        }
        Provider::Offline => {
            eprintln!("offline control: no LLM; the parents' constants are perturbed and mixed");
            let mut transforms = trajevo_python::ExecutorConfig::new(std::env::current_exe()?);
            transforms.workers = 1;
            let offline =
                OfflineVariation::new(trajevo_python::ForkServer::new(transforms), config.run.seed, &llm_config.model)
                    .with_shape(config.data.shape());
            (None, AnyVariation::Offline(offline))
        }
    };
    let ev = &config.evaluator;
    if ev.cache {
        // The default cache is the one beside the run folder, wherever the folder is now: a copied
        // folder resumed elsewhere writes beside its copy, not into the `output_dir` its config
        // recorded. An explicit `evaluator.cache_dir` is an intent (one cache shared by many runs):
        // kept as recorded.
        let beside = run_dir.path.parent().map(|p| p.join("cache"));
        let dir = ev.cache_dir.clone().or(beside).unwrap_or_else(|| config.run.output_dir.join("cache"));
        let cache = trajevo_eval::EvalCache::new(&dir, evaluator.limits())
            .with_context(|| format!("cannot create the cache folder {}", dir.display()))?;
        evaluator = evaluator.with_cache(cache);
    }
    let progress = progress_display();
    let dir = run_dir.path.clone();
    let search = Search::new(SearchSetup {
        config: config.clone(),
        variation,
        meter,
        evaluator,
        fitness,
        test,
        validation,
        run: run_dir,
        seed_code,
        progress: progress.clone(),
    })?;

    let result = tokio::select! {
        result = search.run() => Ok(result),
        stop = stops.next() => Err(stop),
    };
    progress(Progress::Phase { title: String::new(), candidates: 0 });
    let resume_hint = format!("trajevo-rs resume {}", dir.display());
    // The folder cannot be written (a full disk, a read-only folder): say so once, with what to do.
    let unwritable = |e: EvolveError| {
        internal(format!(
            "{e}\nfree some space or fix the folder (its permissions, a missing part), then continue with: {resume_hint}"
        ))
    };
    match result {
        Err((name, number)) => {
            let summary = search.write_interrupted(Some(name)).map_err(unwritable)?;
            // After SIGHUP the terminal may be gone: what cannot be shown is in summary.json.
            let _ = write!(
                std::io::stdout(),
                "{}",
                render::escape_untrusted(&render_summary(&summary), render::Shape::Lines)
            );
            let _ = writeln!(std::io::stderr(), "stopped by {name}; continue with: {resume_hint}");
            Ok(ExitCode::from(128 + number as u8))
        }
        Ok(Err(EvolveError::SeedFailed(f))) => {
            Err(usage(format!("the seed heuristic failed ({}); fix evolution.seed_heuristic", render::one_line(f))))
        }
        Ok(Err(e @ EvolveError::Io { .. })) => Err(unwritable(e)),
        Ok(Err(e)) => Err(e.into()),
        Ok(Ok(summary)) => {
            print!("{}", render::escape_untrusted(&render_summary(&summary), render::Shape::Lines));
            match summary.status.as_str() {
                "llm_error" => {
                    // The LLM endpoint's own words: on one line, under our hint.
                    let reason = render::one_line(summary.stop_reason.as_deref().unwrap_or_default());
                    Err(usage(format!("{reason}\nfix the [llm] section, then continue with: {resume_hint}")))
                }
                "test_failed" => {
                    eprintln!(
                        "the best heuristic failed on the test part; `{resume_hint}` tries the test again (with \
                         --allow-changed after a change of, e.g., evaluator.time_ms_per_scene)"
                    );
                    Ok(ExitCode::from(CANDIDATE_FAILED))
                }
                "llm_unavailable" => {
                    let reason = render::one_line(summary.stop_reason.as_deref().unwrap_or_default());
                    eprintln!(
                        "error: {reason}\nthe config needs no change: once the provider answers, continue with: \
                         {resume_hint}"
                    );
                    Ok(ExitCode::from(LLM_UNAVAILABLE))
                }
                _ => Ok(ExitCode::SUCCESS),
            }
        }
    }
}

/// One bar per phase of the search, with best J, evaluations, failures, tokens and cost.
fn progress_display() -> Arc<dyn Fn(Progress) + Send + Sync> {
    let bar: Mutex<Option<ProgressBar>> = Mutex::new(None);
    let failures = Mutex::new(0u64);
    Arc::new(move |event| {
        let mut bar = bar.lock().expect("bar lock");
        match event {
            Progress::Phase { title, candidates } => {
                if let Some(old) = bar.take() {
                    old.finish();
                }
                if title.is_empty() {
                    return;
                }
                let style = ProgressStyle::with_template("{prefix:>32} [{bar:20}] {pos}/{len} {msg}")
                    .expect("valid template")
                    .progress_chars("=> ");
                let b = ProgressBar::new(candidates as u64).with_style(style);
                b.set_prefix(title);
                *bar = Some(b);
            }
            Progress::Candidate { record, evaluations, budget, best, llm } => {
                let mut f = failures.lock().expect("failures lock");
                *f += u64::from(record.failure().is_some());
                if let Some(b) = bar.as_ref() {
                    b.inc(1);
                    b.set_message(format!(
                        "best J {} | evals {evaluations}/{budget} | failed {f} | {} tokens | ${:.4}",
                        best.map(|b| format!("{b:.4}")).unwrap_or_else(|| "-".into()),
                        llm.prompt_tokens + llm.completion_tokens,
                        llm.cost_usd
                    ));
                }
            }
            Progress::Notice(text) => {
                // A notice may quote an LLM endpoint's error.
                let text = render::one_line(&text);
                match bar.as_ref() {
                    Some(b) => b.println(text),
                    None => eprintln!("{text}"),
                }
            }
        }
    })
}

fn render_summary(s: &RunSummary) -> String {
    let opt = |v: Option<f64>| v.map(|v| format!("{v:.4}")).unwrap_or_else(|| "-".into());
    let failures = if s.failures_by_kind.is_empty() {
        "none".to_string()
    } else {
        s.failures_by_kind.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ")
    };
    let faults = if s.faults_by_kind.is_empty() {
        String::new()
    } else {
        format!(" ({})", s.faults_by_kind.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", "))
    };
    let best = match s.best_objective {
        Some(j) => {
            format!("{j:.4}  ({}; minADE {} / minFDE {})", s.best_id, opt(s.best_min_ade), opt(s.best_min_fde))
        }
        None => "-".into(),
    };
    let test = match &s.test_failure {
        Some(f) => format!("failed: {}  ({} test; resume tries again)", render::one_line(f), s.split),
        None => format!(
            "minADE {} / minFDE {}  ({} test, scored once at the end)",
            opt(s.test_min_ade),
            opt(s.test_min_fde),
            s.split
        ),
    };
    let mut test_more = String::new();
    if let (Some(a), Some(f)) = (s.test_jade, s.test_jfde) {
        test_more.push_str(&format!("\n            JADE/JFDE {a:.4} / {f:.4}"));
    }
    if let Some(c) = s.test_collision_rate {
        let at = s.test_collision_rate_selected.map(|x| format!(", {:.2}% at the selected sample", 100.0 * x));
        test_more.push_str(&format!("; collisions {:.2}% of (sample, pair)s{}", 100.0 * c, at.unwrap_or_default()));
    }
    // The final pick: the finalists' fitness, validation and test (the test figures were opened after
    // the pick), and the best's J per training scene beside CVM's.
    let mut pick = String::new();
    if let Some(rule) = &s.final_pick {
        let what = if rule == "validation" { "best on validation of the top by fitness" } else { "best by fitness" };
        pick.push_str(&format!("\nfinal pick  {} ({what}; fitness: {})", s.best_id, s.fitness));
        if s.finalists.len() > 1 {
            pick.push_str("\n            finalist     fitness J  fitness   val J     val       test J");
            for f in &s.finalists {
                pick.push_str(&format!(
                    "\n          {} {:<12} {:<10} {:<9} {:<9} {:<9} {}",
                    if f.picked { "*" } else { " " },
                    f.id,
                    opt(f.fitness_objective),
                    opt(f.fitness),
                    opt(f.validation_objective),
                    opt(f.validation),
                    opt(f.test_objective)
                ));
            }
        }
    }
    if !s.best_groups.is_empty() {
        let cells: Vec<String> = s
            .best_groups
            .iter()
            .map(|g| match s.reference_groups.iter().find(|r| r.group == g.group) {
                Some(r) => format!("{} {:.4} (CVM {:.4})", g.group, g.objective, r.objective),
                None => format!("{} {:.4}", g.group, g.objective),
            })
            .collect();
        pick.push_str(&format!("\nper scene   J of the best: {}", cells.join(", ")));
    }
    let estimated = match s.llm_calls_tokens_estimated {
        0 => String::new(),
        n => format!(" (estimated for {n} call(s): no usage reported)"),
    };
    format!(
        "\nrun         {} ({})\n\
         split       {} held out; fitness on {} ({} scenes), metric {}\n\
         seed J      {}\n\
         best J      {best}\n\
         test        {test}{test_more}{pick}\n\
         candidates  {} in {} generation(s); failures: {failures}\n\
         LLM         {} calls ({} failed), {} retries{faults}, {} tokens{estimated}, ${:.4}\n\
         time        {:.1} s\n",
        s.run_dir,
        s.status,
        s.split,
        s.fitness_part,
        s.fitness_scenes,
        s.metric,
        opt(s.seed_objective),
        s.evaluations,
        s.generations,
        s.llm_calls,
        s.llm_failed_calls,
        s.retries,
        s.prompt_tokens + s.completion_tokens,
        s.cost_usd,
        s.wall_seconds,
    )
}
