//! `analyze RUN_DIR`: a post-hoc study of a finished run (issue 17). Every candidate that scored, and
//! CVM, is scored again on each scene group of the run's fitness part and on the held-out test part;
//! each fitness aggregation's pick is shown with its test figures. It opens the sealed test part for
//! every candidate, which no decision of a search may do, so everything it prints or writes says it is
//! analysis.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use serde::{Deserialize, Serialize};
use trajevo_data::{Part, Split};
use trajevo_eval::{BASELINES, EVALUATOR_VERSION, EvalReport, EvalTarget, Evaluator, code_hash};
use trajevo_evolve::fitness::{self, Fitness, GroupFigures};
use trajevo_evolve::{CandidateRecord, Event, JOURNAL_FILE, fitness_scenes, is_hash_of};
use trajevo_metrics::MetricMode;
use trajevo_python::ForkServer;

use crate::ExitCode;
use crate::cli::AnalyzeArgs;
use crate::exit::usage;
use crate::render;

pub(crate) const ANALYSIS_FILE: &str = "analysis.json";

/// What every output of `analyze` starts with.
pub(crate) const LABEL: &str = "ANALYSIS (post-hoc, not a result of the search): every candidate was scored on the \
                                held-out test part, which no search decision may see";

/// A fitness J re-evaluated under the same evaluator, metric and seed agrees with the journal's to this.
const AGREEMENT: f64 = 1e-6;

/// Figures on a set of scenes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct Figures {
    pub scenes: usize,
    pub min_ade: f64,
    pub min_fde: f64,
    pub objective: f64,
}

/// A heuristic's figures: per fitness group, pooled over them, and on the test part.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct Row {
    pub id: String,
    pub origin: Option<String>,
    pub generation: Option<u32>,
    /// The J the journal recorded on the fitness part.
    pub journal_objective: Option<f64>,
    /// Pooled over the groups (present when every group scored).
    pub fitness: Option<Figures>,
    pub groups: Vec<GroupFigures>,
    /// Every aggregation of `groups` (with CVM as the reference).
    pub aggregations: BTreeMap<Fitness, f64>,
    pub test: Option<Figures>,
    /// Why it could not be scored somewhere in the analysis (then it is nobody's pick).
    pub failure: Option<String>,
}

/// The candidate an aggregation picks and its held-out figures.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct Pick {
    pub fitness: Fitness,
    pub id: String,
    pub value: f64,
    pub test: Option<Figures>,
    /// Test J of the pick / test J of CVM.
    pub test_ratio_to_cvm: Option<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct Agreement {
    pub checked: usize,
    pub tolerance: f64,
    pub max_abs_diff: f64,
    /// (id, journaled J, re-evaluated J) beyond the tolerance.
    pub disagreeing: Vec<(String, f64, f64)>,
    /// The journal's fingerprint of the fitness scenes differs from the scenes analysed.
    pub other_scenes: bool,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct Analysis {
    /// Always `analysis`: what reads this file can tell it from a run's own results.
    pub kind: String,
    pub label: String,
    pub trajevo_version: String,
    pub evaluator_version: String,
    pub run_dir: String,
    pub run_status: String,
    pub split: Split,
    pub fitness_part: Part,
    pub metric: MetricMode,
    pub seed: u32,
    pub groups: Vec<(String, usize)>,
    pub test_scenes: usize,
    /// CVM (the shipped baseline): the reference of the relative aggregations.
    pub reference: Row,
    pub candidates: Vec<Row>,
    pub picks: Vec<Pick>,
    /// The id the run itself picked (its last generation's best).
    pub run_best: Option<String>,
    pub agreement: Agreement,
    pub seconds: f64,
}

impl Analysis {
    /// Reads `analysis.json` of a run folder, if there is one.
    pub(crate) fn load(run_dir: &Path) -> anyhow::Result<Option<Analysis>> {
        let path = run_dir.join(ANALYSIS_FILE);
        match std::fs::read(&path) {
            Ok(bytes) => {
                let analysis: Analysis = serde_json::from_slice(&bytes)
                    .with_context(|| format!("{} is not an analysis of this version", path.display()))?;
                anyhow::ensure!(analysis.kind == "analysis", "{} is not labelled as an analysis", path.display());
                Ok(Some(analysis))
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e).with_context(|| format!("cannot read {}", path.display())),
        }
    }
}

pub(crate) async fn run(args: AnalyzeArgs) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let dir = &args.run_dir;
    let config = trajevo_config::Config::load(&dir.join("config.toml"))
        .map_err(|e| usage(format!("{e} (is {} a `trajevo-rs run` folder?)", dir.display())))?;
    // Read as `report` reads it: verified, and held to how far the run recorded it goes.
    let record = super::run_record(dir)?;
    let journal = &record.journal;
    if !journal.exists || journal.entries.is_empty() {
        return Err(usage(format!("{} has no journal ({JOURNAL_FILE}): nothing to analyse", dir.display())));
    }
    let Some(status) = journal.last_status().map(|s| s.to_string()) else {
        return Err(usage(format!(
            "{} has not finished (its last invocation has no end in {JOURNAL_FILE}); analyse a finished run, or \
             `trajevo-rs resume` it first",
            dir.display()
        )));
    };
    // Candidates in journal order; the last record of an id wins (a resume may have redone one).
    let replay = journal.replay();
    let mut order: Vec<String> = Vec::new();
    for entry in &journal.entries {
        if let Event::Candidate(c) = &entry.event {
            if !order.contains(&c.id) {
                order.push(c.id.clone());
            }
        }
    }
    let scored: Vec<&CandidateRecord> =
        order.iter().map(|id| &replay.candidates[id]).filter(|c| c.summary().is_some()).collect();
    if scored.is_empty() {
        return Err(usage(format!("{}: no candidate scored; nothing to analyse", dir.display())));
    }
    let run_best = trajevo_evolve::final_best_id(&journal.entries);
    let mut sources: Vec<String> = Vec::new();
    for c in &scored {
        let path = dir.join("candidates").join(format!("{}.py", c.id));
        let code = std::fs::read_to_string(&path).map_err(|e| {
            usage(format!("{}: {e}; the journal says {} scored (restore the file from the run)", path.display(), c.id))
        })?;
        let hash = code_hash(&code);
        if let Some(recorded) = &c.code_hash {
            if !is_hash_of(recorded, &code) {
                return Err(usage(format!(
                    "{} is not the code the run scored as {} (sha256 {hash}, journal {recorded})",
                    path.display(),
                    c.id
                )));
            }
        }
        sources.push(code);
    }

    let root = super::data_root(&config, args.data.data_dir.clone());
    let split = config.split();
    let fitness_set = fitness_scenes(&config, &root)?;
    let whole = EvalTarget::new(split, config.data.fitness_part, fitness_set.clone());
    let fingerprint = whole.fingerprint();
    let groups = fitness_set.groups();
    let targets: Vec<EvalTarget> = groups
        .iter()
        .map(|g| EvalTarget::new(split, config.data.fitness_part, fitness_set.select(&g.scenes)))
        .collect();
    let test = EvalTarget::new(split, Part::Test, trajevo_evolve::load_part(&config, &root, Part::Test)?);
    let ev = &config.evaluator;
    let time = super::TimeLimit::from_flags(args.time_ms_per_scene, args.timeout_s, ev.time_budget(), ev.timeout_s)?;
    let evaluator = super::build_evaluator(super::cores(), time, ev.memory_mb, ev.rng_seed, ev.metric)?;
    eprintln!(
        "analysis of {}: {} candidate(s) and CVM on {} group(s) of {} {} ({} scenes) and on {} test ({} scenes)",
        dir.display(),
        scored.len(),
        groups.len(),
        split,
        config.data.fitness_part,
        fitness_set.len(),
        split,
        test.scenes.len()
    );

    let cvm = BASELINES.iter().find(|b| b.name == "CVM").expect("CVM ships").source_for(fitness_set.shape);
    let cvm = cvm.as_ref();
    let names: Vec<&str> = groups.iter().map(|g| g.name.as_str()).collect();
    let reference = score(&evaluator, cvm, &names, &targets, &test).await?;
    let mut reference = row("CVM", None, reference);
    if let Some(f) = &reference.failure {
        anyhow::bail!("CVM, the reference, failed in the analysis ({f}); the relative aggregations need it");
    }
    eprintln!("  CVM: fitness J {}, test J {}", fmt(reference.fitness.as_ref()), fmt(reference.test.as_ref()));

    // Identical code is scored once.
    let mut done: HashMap<String, Scored> = HashMap::new();
    let mut candidates = Vec::new();
    for (i, (c, code)) in scored.iter().zip(&sources).enumerate() {
        let key = code_hash(code);
        let result = match done.get(&key) {
            Some(r) => r.clone(),
            None => {
                let r = score(&evaluator, code, &names, &targets, &test).await?;
                done.insert(key, r.clone());
                r
            }
        };
        let mut r = row(&c.id, Some(c), result);
        eprintln!(
            "  [{}/{}] {}: fitness J {} (journal {}), test J {}{}  ({:.0} s)",
            i + 1,
            scored.len(),
            c.id,
            fmt(r.fitness.as_ref()),
            c.summary().map_or("-".into(), |s| format!("{:.4}", s.objective)),
            fmt(r.test.as_ref()),
            r.failure.as_ref().map(|f| format!(", failed: {}", render::one_line(f))).unwrap_or_default(),
            started.elapsed().as_secs_f64()
        );
        aggregate(&mut r, &reference.groups);
        candidates.push(r);
    }
    let own = reference.groups.clone();
    aggregate(&mut reference, &own);

    let mut agreement = Agreement {
        checked: 0,
        tolerance: AGREEMENT,
        max_abs_diff: 0.0,
        disagreeing: Vec::new(),
        other_scenes: scored.iter().any(|c| c.scenes.as_ref().is_some_and(|s| *s != fingerprint)),
    };
    for r in &candidates {
        if let (Some(journal), Some(now)) = (r.journal_objective, r.fitness.as_ref().map(|f| f.objective)) {
            agreement.checked += 1;
            let diff = (journal - now).abs();
            agreement.max_abs_diff = agreement.max_abs_diff.max(diff);
            if diff > AGREEMENT {
                agreement.disagreeing.push((r.id.clone(), journal, now));
            }
        }
    }
    let cvm_test = reference.test.as_ref().map(|t| t.objective);
    let picks = Fitness::ALL
        .into_iter()
        .filter_map(|f| {
            let values: Vec<f64> =
                candidates.iter().map(|r| r.aggregations.get(&f).copied().unwrap_or(f64::INFINITY)).collect();
            let i = fitness::pick(&values)?;
            let test = candidates[i].test.clone();
            Some(Pick {
                fitness: f,
                id: candidates[i].id.clone(),
                value: values[i],
                test_ratio_to_cvm: test.as_ref().zip(cvm_test).map(|(t, c)| t.objective / c),
                test,
            })
        })
        .collect();
    let analysis = Analysis {
        kind: "analysis".into(),
        label: LABEL.into(),
        trajevo_version: env!("CARGO_PKG_VERSION").into(),
        evaluator_version: EVALUATOR_VERSION.into(),
        run_dir: dir.display().to_string(),
        run_status: status,
        split,
        fitness_part: config.data.fitness_part,
        metric: ev.metric,
        seed: ev.rng_seed,
        groups: groups.iter().map(|g| (g.name.clone(), g.scenes.len())).collect(),
        test_scenes: test.scenes.len(),
        reference,
        candidates,
        picks,
        run_best,
        agreement,
        seconds: started.elapsed().as_secs_f64(),
    };
    let json = serde_json::to_string_pretty(&analysis).expect("an analysis serialises");
    let out = dir.join(ANALYSIS_FILE);
    let tmp = dir.join(format!(".{ANALYSIS_FILE}.tmp"));
    std::fs::write(&tmp, format!("{json}\n"))
        .and_then(|_| std::fs::rename(&tmp, &out))
        .with_context(|| format!("cannot write {}", out.display()))?;
    eprintln!("wrote {} ({:.0} s)", out.display(), analysis.seconds);
    if args.json {
        println!("{}", serde_json::to_string(&analysis).expect("an analysis serialises"));
    } else {
        print!("{}", render::escape_untrusted(&text(&analysis, args.top), render::Shape::Lines));
    }
    Ok(ExitCode::SUCCESS)
}

/// The analysis for the report: each aggregation's pick and its test figures, under the label.
pub(crate) fn section(a: &Analysis) -> trajevo_report::Section {
    let opt = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.4}"));
    let mut rows: Vec<Vec<String>> = a
        .picks
        .iter()
        .map(|p| {
            let fit = a.candidates.iter().find(|c| c.id == p.id).and_then(|c| c.fitness.as_ref());
            vec![
                p.fitness.name().to_string(),
                p.id.clone(),
                format!("{:.4}", p.value),
                fmt(fit),
                ade_fde(p.test.as_ref()),
                fmt(p.test.as_ref()),
                opt(p.test_ratio_to_cvm),
            ]
        })
        .collect();
    let r = &a.reference;
    rows.push(vec![
        "(CVM)".into(),
        "-".into(),
        "-".into(),
        fmt(r.fitness.as_ref()),
        ade_fde(r.test.as_ref()),
        fmt(r.test.as_ref()),
        "1.0000".into(),
    ]);
    let groups: Vec<String> = a.groups.iter().map(|(n, k)| format!("{n} {k}")).collect();
    trajevo_report::Section {
        title: "Analysis: which candidate each fitness aggregation would have picked".into(),
        note: format!(
            "{LABEL}. Fitness groups: {}; {} of {} re-evaluated fitness J disagree with the journal (tolerance {:.0e}).",
            groups.join(", "),
            a.agreement.disagreeing.len(),
            a.agreement.checked,
            a.agreement.tolerance
        ),
        headers: ["fitness", "pick", "value", "fitness J", "test minADE/minFDE", "test J", "test J / CVM's"]
            .map(String::from)
            .to_vec(),
        rows,
    }
}

/// One heuristic's reports: per group (in group order) and on the test part.
#[derive(Debug, Clone)]
struct Scored {
    groups: Vec<(String, EvalReport)>,
    test: EvalReport,
}

async fn score(
    evaluator: &Evaluator<ForkServer>,
    code: &str,
    names: &[&str],
    targets: &[EvalTarget],
    test: &EvalTarget,
) -> anyhow::Result<Scored> {
    // All at once: the evaluator shares its workers between them.
    let groups = futures_util::future::join_all(targets.iter().map(|t| evaluator.evaluate(code, t)));
    let (groups, test) = tokio::join!(groups, evaluator.evaluate(code, test));
    let groups = names
        .iter()
        .zip(groups)
        .map(|(n, r)| Ok((n.to_string(), r.context("the evaluator failed")?)))
        .collect::<anyhow::Result<_>>()?;
    Ok(Scored { groups, test: test.context("the evaluator failed")? })
}

fn figures(report: &EvalReport) -> Option<Figures> {
    report.summary().map(|s| Figures {
        scenes: s.scenes,
        min_ade: s.min_ade,
        min_fde: s.min_fde,
        objective: s.objective,
    })
}

fn row(id: &str, record: Option<&CandidateRecord>, scored: Scored) -> Row {
    let mut failure = None;
    let mut groups = Vec::new();
    for (name, report) in &scored.groups {
        match (figures(report), report.failure()) {
            (Some(f), _) => groups.push(GroupFigures {
                group: name.clone(),
                scenes: f.scenes,
                min_ade: f.min_ade,
                min_fde: f.min_fde,
                objective: f.objective,
            }),
            (None, why) => {
                failure
                    .get_or_insert(format!("on group {name}: {}", why.as_ref().map_or("-".into(), |w| w.to_string())));
            }
        }
    }
    let fitness = (failure.is_none()).then(|| pooled(&groups)).flatten();
    let test = figures(&scored.test);
    if test.is_none() && failure.is_none() {
        failure = Some(format!("on the test part: {}", scored.test.failure().map_or("-".into(), |w| w.to_string())));
    }
    Row {
        id: id.into(),
        origin: record.map(|r| format!("{:?}", r.origin).to_lowercase()),
        generation: record.map(|r| r.generation),
        journal_objective: record.and_then(|r| r.summary()).map(|s| s.objective),
        fitness,
        groups,
        aggregations: BTreeMap::new(),
        test,
        failure,
    }
}

/// The figures over all groups (scene-weighted means).
fn pooled(groups: &[GroupFigures]) -> Option<Figures> {
    let scenes: usize = groups.iter().map(|g| g.scenes).sum();
    if scenes == 0 {
        return None;
    }
    let mean = |f: fn(&GroupFigures) -> f64| groups.iter().map(|g| g.scenes as f64 * f(g)).sum::<f64>() / scenes as f64;
    Some(Figures {
        scenes,
        min_ade: mean(|g| g.min_ade),
        min_fde: mean(|g| g.min_fde),
        objective: fitness::pooled(groups).ok()?,
    })
}

/// Every aggregation of a row that scored on every group (a failed one is nobody's pick).
fn aggregate(row: &mut Row, reference: &[GroupFigures]) {
    if row.fitness.is_none() {
        return;
    }
    for f in Fitness::ALL {
        if let Ok(v) = f.aggregate(&row.groups, reference) {
            row.aggregations.insert(f, v);
        }
    }
}

fn fmt(f: Option<&Figures>) -> String {
    f.map_or("-".into(), |f| format!("{:.4}", f.objective))
}

fn ade_fde(f: Option<&Figures>) -> String {
    f.map_or("-".into(), |f| format!("{:.4}/{:.4}", f.min_ade, f.min_fde))
}

/// The analysis as text: the picks, then the per-group table of the top candidates.
pub(crate) fn text(a: &Analysis, top: usize) -> String {
    let mut s = format!("{LABEL}.\n\n");
    let groups: Vec<String> = a.groups.iter().map(|(n, k)| format!("{n} {k}")).collect();
    s += &format!(
        "run       {} ({})\nsplit     {} held out; fitness on {} ({} scenes: {}); metric {}, seed {}\n",
        a.run_dir,
        a.run_status,
        a.split,
        a.fitness_part,
        a.groups.iter().map(|g| g.1).sum::<usize>(),
        groups.join(", "),
        a.metric,
        a.seed
    );
    let g = &a.agreement;
    s += &format!(
        "check     fitness J of {} candidate(s) re-evaluated; largest |difference| from the journal {:.1e} \
         (tolerance {:.0e}): {}\n",
        g.checked,
        g.max_abs_diff,
        g.tolerance,
        if g.disagreeing.is_empty() {
            "they agree".to_string()
        } else {
            format!(
                "{} DISAGREE ({})",
                g.disagreeing.len(),
                g.disagreeing.iter().map(|d| d.0.as_str()).collect::<Vec<_>>().join(", ")
            )
        }
    );
    if g.other_scenes {
        s += "warning   the journal's fitness scenes are not the scenes analysed (the data or the config changed)\n";
    }
    s += &format!("test      {} {} scenes\n\n", a.split, a.test_scenes);
    s += &format!(
        "{:<10} {:<10} {:>8} {:>10} {:>17} {:>8} {:>10}\n",
        "fitness", "pick", "value", "fitness J", "test ADE/FDE", "test J", "J / CVM's"
    );
    for p in &a.picks {
        let fit = a.candidates.iter().find(|c| c.id == p.id).and_then(|c| c.fitness.as_ref());
        s += &format!(
            "{:<10} {:<10} {:>8.4} {:>10} {:>17} {:>8} {:>10}{}\n",
            p.fitness.name(),
            p.id,
            p.value,
            fmt(fit),
            ade_fde(p.test.as_ref()),
            fmt(p.test.as_ref()),
            p.test_ratio_to_cvm.map_or("-".into(), |r| format!("{r:.4}")),
            if a.run_best.as_deref() == Some(p.id.as_str()) { "  (the run's pick)" } else { "" }
        );
    }
    let r = &a.reference;
    s += &format!(
        "{:<10} {:<10} {:>8} {:>10} {:>17} {:>8} {:>10}\n",
        "(CVM)",
        "-",
        "-",
        fmt(r.fitness.as_ref()),
        ade_fde(r.test.as_ref()),
        fmt(r.test.as_ref()),
        "1.0000"
    );

    // The top candidates by pooled fitness, and every pick.
    let mut ranked: Vec<&Row> = a.candidates.iter().filter(|c| c.fitness.is_some()).collect();
    ranked.sort_by(|x, y| x.fitness.as_ref().unwrap().objective.total_cmp(&y.fitness.as_ref().unwrap().objective));
    let mut shown: Vec<&Row> = ranked.iter().take(top).copied().collect();
    for p in &a.picks {
        if !shown.iter().any(|c| c.id == p.id) {
            if let Some(c) = a.candidates.iter().find(|c| c.id == p.id) {
                shown.push(c);
            }
        }
    }
    s += &format!("\nJ per group (ratio to CVM's J on the group) of the top {top} by pooled fitness and every pick:\n");
    s += &format!("{:<10}", "heuristic");
    for (n, _) in &a.groups {
        s += &format!(" {:>15}", n);
    }
    s += &format!(" {:>8} {:>8}\n", "pooled", "test J");
    for c in std::iter::once(r).chain(shown) {
        s += &format!("{:<10}", c.id);
        for (n, _) in &a.groups {
            let cell = match (c.groups.iter().find(|g| &g.group == n), r.groups.iter().find(|g| &g.group == n)) {
                (Some(g), Some(cvm)) => format!("{:.4} ({:.3})", g.objective, g.objective / cvm.objective),
                _ => "-".into(),
            };
            s += &format!(" {cell:>15}");
        }
        s += &format!(" {:>8} {:>8}\n", fmt(c.fitness.as_ref()), fmt(c.test.as_ref()));
    }
    let failed: Vec<String> = a
        .candidates
        .iter()
        .filter_map(|c| c.failure.as_ref().map(|f| format!("{}: {}", c.id, render::one_line(f))))
        .collect();
    if !failed.is_empty() {
        s += &format!(
            "\nfailed in the analysis (on a group: nobody's pick; on the test part: a pick without test figures):\n  {}\n",
            failed.join("\n  ")
        );
        // Every one of them scored in the run. The limit is CPU time, which load does not change: a
        // timeout here is a slower machine (or, at the wall-clock cap, one starved of CPU).
        if a.candidates.iter().any(|c| c.failure.as_ref().is_some_and(|f| f.contains("timeout"))) {
            s += "  (each scored in the run: a timeout here is a slower machine, or at the wall-clock cap one too loaded \
                  to give it a tenth of a core; rerun with a larger --time-ms-per-scene or --timeout-s)\n";
        }
        let pooled = a.picks.iter().find(|p| p.fitness == Fitness::Pooled).map(|p| p.id.as_str());
        if a.run_best.is_some() && pooled != a.run_best.as_deref() {
            s += &format!(
                "  the run's own pick, {}, is not the pooled pick here (see the failures above)\n",
                a.run_best.as_deref().unwrap_or_default()
            );
        }
    }
    s
}
