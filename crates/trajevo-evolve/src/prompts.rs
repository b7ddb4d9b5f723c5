//! The prompts, from the template files in `prompts/` (compiled in). Placeholders are `{name}`.

use trajevo_llm::Message;
use trajevo_metrics::{Summary, histogram_text};

use trajevo_types::{Fitness, GroupFigures};

use crate::variation::{Context, FailureNote, Mark, Scenes, Standing};

const SYSTEM: &str = include_str!("../prompts/system.md");
const TASK: &str = include_str!("../prompts/task.md");
const INIT: &str = include_str!("../prompts/init.md");
const REFLECTION: &str = include_str!("../prompts/reflection.md");
const CROSSOVER: &str = include_str!("../prompts/crossover.md");
const LONG_TERM: &str = include_str!("../prompts/long_term.md");
const MUTATION: &str = include_str!("../prompts/mutation.md");

/// Each template's version: the first 16 hex digits of its sha256 (a run's manifest records them; a
/// changed template would ask a resumed run's calls differently).
pub fn template_versions() -> std::collections::BTreeMap<String, String> {
    use sha2::Digest;
    [
        ("system.md", SYSTEM),
        ("task.md", TASK),
        ("init.md", INIT),
        ("reflection.md", REFLECTION),
        ("crossover.md", CROSSOVER),
        ("long_term.md", LONG_TERM),
        ("mutation.md", MUTATION),
    ]
    .into_iter()
    .map(|(name, text)| {
        let digest = sha2::Sha256::digest(text.as_bytes());
        (name.to_string(), digest[..8].iter().map(|b| format!("{b:02x}")).collect())
    })
    .collect()
}

fn fill(template: &str, values: &[(&str, &str)]) -> String {
    let mut out = template.to_string();
    for (key, value) in values {
        out = out.replace(&format!("{{{key}}}"), value);
    }
    out
}

/// The system prompt's `{time_budget}`: the limit in the model's terms, per scene of up to N
/// pedestrians on one core, with N's range and median taken from the fitness scenes (`agents`: each
/// scene's pedestrian count), e.g. `Time limit: 200 ms per scene on one CPU core, for scenes of 1 to
/// 89 pedestrians (typically 7); code over it is killed and scores nothing.`
pub fn time_budget(ms_per_scene: f64, agents: &[u32]) -> String {
    let mut sorted = agents.to_vec();
    sorted.sort_unstable();
    let ms = if ms_per_scene >= 10.0 { format!("{ms_per_scene:.0}") } else { format!("{ms_per_scene:.1}") };
    let scenes = match (sorted.first(), sorted.last()) {
        (Some(min), Some(max)) => {
            format!(", for scenes of {min} to {max} pedestrians (typically {})", sorted[sorted.len() / 2])
        }
        _ => String::new(),
    };
    format!("Time limit: {ms} ms per scene on one CPU core{scenes}; code over it is killed and scores nothing.")
}

/// `messages` with the system prompt's `{time_budget}` filled (or the line dropped without one).
pub fn with_time_budget(mut messages: Vec<Message>, line: Option<&str>) -> Vec<Message> {
    for m in &mut messages {
        if m.content.contains("{time_budget}") {
            m.content = m.content.replace("{time_budget}", line.unwrap_or("")).trim_end().to_string();
        }
    }
    messages
}

fn messages(user: String) -> Vec<Message> {
    vec![Message::system(SYSTEM.trim()), Message::user(user.trim())]
}

/// The facts of the task template (`task.md`).
#[derive(Debug, Clone)]
pub struct Task {
    /// `evaluator.rng_seed`: what `np.random.seed` is called with before each scene.
    pub rng_seed: u64,
    /// Observed and predicted frames per scene (`data.obs_len`, `data.pred_len`).
    pub shape: trajevo_data::Shape,
    /// Frames per second (`data.frame_rate`).
    pub frame_rate: f64,
    /// The unit of positions (`data.units`; `m` is said as metres).
    pub units: String,
}

impl Task {
    /// The benchmark's task: 8 observed and 12 predicted frames at 2.5 fps, in metres.
    #[cfg(test)]
    pub fn eth_ucy(rng_seed: u64) -> Task {
        Task { rng_seed, shape: trajevo_data::Shape::ETH_UCY, frame_rate: trajevo_types::FRAME_RATE, units: "m".into() }
    }

    pub fn render(&self) -> String {
        // Durations as a person writes them: 3.2, 4.8, 1, 0.25.
        let seconds = |frames: usize| {
            let text = format!("{:.2}", frames as f64 / self.frame_rate);
            text.trim_end_matches('0').trim_end_matches('.').to_string()
        };
        let units = if self.units == "m" { "metres".to_string() } else { self.units.clone() };
        fill(
            TASK.trim(),
            &[
                ("rng_seed", &self.rng_seed.to_string()),
                ("obs_len", &self.shape.obs_len.to_string()),
                ("pred_len", &self.shape.fut_len.to_string()),
                ("obs_seconds", &seconds(self.shape.obs_len)),
                ("pred_seconds", &seconds(self.shape.fut_len)),
                ("frame_rate", &format!("{}", self.frame_rate)),
                ("units", &units),
            ],
        )
    }
}

/// Strategy families: each init slot and each mutant slot is given one (in turn), so that no two
/// calls of a phase get the same prompt, even from the same base.
pub const DIRECTIONS: [&str; 8] = [
    "Spread the 20 hypotheses over speed: some slower, some faster than the observed speed.",
    "Spread the 20 hypotheses over heading: gentle left and right turns around the observed direction.",
    "Estimate the velocity robustly (a fit over several observed frames) against the single-frame jitter.",
    "Make pedestrians avoid each other: push predicted paths apart where they would come too close.",
    "Model groups: neighbours walking side by side at similar velocity keep their formation.",
    "Mix motion models across the hypotheses: constant velocity, constant acceleration, turning, slowing.",
    "Handle stopping and starting: some hypotheses decelerate to a stop, standing pedestrians may start.",
    "Sample the scene jointly: each hypothesis is one coherent future for every pedestrian together.",
];

/// The direction of slot `slot`.
pub fn direction(slot: usize) -> &'static str {
    DIRECTIONS[slot % DIRECTIONS.len()]
}

/// Failures listed in one prompt, at most (the rest are counted).
pub const MAX_FAILURES: usize = 5;
/// Characters of one failure's message, at most.
pub const MAX_FAILURE_CHARS: usize = 240;

/// Text the project did not write (a failure message quoting a traceback or the model's answer) made
/// into one inert line of a prompt: control characters shown as escapes, runs of whitespace one
/// space, code fences broken (a message must not close the prompt's code block), and cut at `max`
/// characters. A traceback keeps its last line (the exception), which says most.
pub fn untrusted_line(text: &str, max: usize) -> String {
    let lines: Vec<&str> = text.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
    let text = match lines.as_slice() {
        [first, .., last] if first.starts_with("Traceback") => format!("… {last}"),
        _ => lines.join(" "),
    };
    let mut out = String::new();
    for c in text.chars() {
        match c {
            '\t' => out.push(' '),
            c if c.is_control() || matches!(c, '\u{2028}' | '\u{2029}' | '\u{202a}'..='\u{202e}') => {
                out.push_str(&format!("\\u{{{:x}}}", c as u32))
            }
            c => out.push(c),
        }
    }
    let mut out = out.split_whitespace().collect::<Vec<_>>().join(" ").replace("```", "'''");
    if out.chars().count() > max {
        out = out.chars().take(max).collect::<String>() + "…";
    }
    out
}

/// The ms per scene a timeout's message measured (`…: 10 of 60 scenes done, 12.34 ms/scene of CPU; …`,
/// or an older worker's `…, 12.34 ms per scene so far`), if it has it.
pub fn timeout_ms_per_scene(message: &str) -> Option<f64> {
    const DONE: &str = " scenes done, ";
    let cpu = message.find(DONE).map(|at| &message[at + DONE.len()..]).and_then(|rest| {
        let end = rest.find(" ms/scene of CPU")?;
        rest[..end].parse().ok()
    });
    if cpu.is_some() {
        return cpu;
    }
    let at = message.find(" ms per scene")?;
    message[..at].rsplit(|c: char| !(c.is_ascii_digit() || c == '.')).next()?.parse().ok()
}

/// `- g1-x4 timeout (12.30 ms/scene measured; …)`, one per line, at most [`MAX_FAILURES`].
pub fn failures_block(failures: &[FailureNote]) -> String {
    if failures.is_empty() {
        return "(none)".into();
    }
    let mut lines: Vec<String> = failures
        .iter()
        .take(MAX_FAILURES)
        .map(|f| {
            let speed = match timeout_ms_per_scene(&f.message) {
                Some(ms) if f.kind == "timeout" => format!("{ms:.2} ms/scene measured; "),
                _ => String::new(),
            };
            format!("- {} {} ({speed}{})", f.id, f.kind, untrusted_line(&f.message, MAX_FAILURE_CHARS))
        })
        .collect();
    if failures.len() > MAX_FAILURES {
        lines.push(format!("- and {} more", failures.len() - MAX_FAILURES));
    }
    lines.join("\n")
}

/// The seed's and the best-so-far J (and fitness, when the run's aggregation is not J itself), then
/// the training scenes, the fitness rule and the held-out scene, as every generation prompt shows them.
pub fn standing_block(ctx: &Context) -> String {
    let pooled = ctx.scenes.as_ref().is_none_or(|s| s.fitness == Fitness::Pooled);
    let mark = |what: &str, m: &Option<Mark>| match m {
        Some(m) if pooled => format!("{what} {} scores J {:.4}", m.id, m.objective),
        Some(m) => format!("{what} {} scores J {:.4}, fitness {:.4}", m.id, m.objective, m.fitness),
        None => format!("{what}: not known yet"),
    };
    let mut out = format!("{}; {} (lower is better).", mark("The seed", &ctx.seed), mark("the best so far", &ctx.best));
    if let Some(scenes) = &ctx.scenes {
        out.push('\n');
        out.push_str(&scenes_block(scenes));
    }
    out
}

/// The training scenes with CVM's J on each, what the fitness is, and the held-out scene.
pub fn scenes_block(s: &Scenes) -> String {
    let names: Vec<String> =
        s.reference.iter().map(|g| format!("{} ({} scenes, CVM J {:.4})", g.group, g.scenes, g.objective)).collect();
    let rule = match s.fitness {
        Fitness::Pooled => "J over all windows of the training scenes (a scene with more windows weighs more)",
        Fitness::Macro => "the mean of J over the training scenes (each scene weighs the same)",
        Fitness::Relative => "the mean over the training scenes of J divided by CVM's J on that scene",
        Fitness::Worst => "the largest over the training scenes of J divided by CVM's J on that scene",
        Fitness::Upper => {
            "the mean over the training scenes of J divided by CVM's J on that scene, plus one standard deviation of \
             those ratios (a margin for a scene not seen)"
        }
    };
    format!(
        "Training scenes: {}. Fitness ({}): {rule}. The heuristic chosen at the end is tested on {}, a scene none of \
         these comes from: it must hold on a scene it has never seen, so prefer what works on every training scene \
         over what wins on one.",
        if names.is_empty() { "(not known)".to_string() } else { names.join(", ") },
        s.fitness,
        s.held_out
    )
}

/// A candidate's J on each training scene, beside CVM's.
pub fn groups_line(groups: &[GroupFigures], reference: &[GroupFigures]) -> String {
    let cells: Vec<String> = groups
        .iter()
        .map(|g| match reference.iter().find(|r| r.group == g.group) {
            Some(r) => format!("{} {:.4} (CVM {:.4})", g.group, g.objective, r.objective),
            None => format!("{} {:.4}", g.group, g.objective),
        })
        .collect();
    format!("J per training scene: {}", cells.join(", "))
}

/// The ranked population of the long-term reflection, at most `max` lines.
pub fn population_block(ranked: &[Standing], max: usize) -> String {
    if ranked.is_empty() {
        return "(none)".into();
    }
    let mut lines: Vec<String> = ranked
        .iter()
        .take(max)
        .enumerate()
        .map(|(i, s)| {
            format!(
                "{}. {} J {:.4}, minADE {:.4} / minFDE {:.4}, {}",
                i + 1,
                s.id,
                s.objective,
                s.min_ade,
                s.min_fde,
                s.origin
            )
        })
        .collect();
    if ranked.len() > max {
        lines.push(format!("(and {} more)", ranked.len() - max));
    }
    lines.join("\n")
}

/// The statistics block of an evaluated heuristic, as the LLM sees it: its figures and which of
/// the 20 samples won the scenes (ties left out and counted), for minADE and for minFDE.
pub fn stats_block(summary: &Summary) -> String {
    let figures = format!("minADE {:.4}, minFDE {:.4}, J {:.4}", summary.min_ade, summary.min_fde, summary.objective);
    match &summary.winners {
        Some(w) => format!(
            "{figures}; over its {} scenes, the one sample (index 0-19) with the lowest ADE: {} ({} scenes tied for the lowest ADE and count for none); with the lowest FDE: {} ({} tied)",
            summary.scenes,
            histogram_text(&w.ade),
            w.ade_ties,
            histogram_text(&w.fde),
            w.fde_ties
        ),
        None => {
            // A record scored before the tie-aware counts: the old histogram (ties to index 0).
            let winner = if summary.mode == trajevo_metrics::MetricMode::Mse { "MSE" } else { "ADE" };
            format!(
                "{figures}; how often each of the 20 prediction indices gave the lowest {winner} (ties counted for the lowest index): {}",
                summary.best_index_text()
            )
        }
    }
}

/// The initial slot `ctx.slot`: the seed with its figures, a shipped baseline and a direction.
pub fn init(task: &Task, seed_code: &str, seed_stats: &str, baseline: (&str, &str), ctx: &Context) -> Vec<Message> {
    let task = task.render();
    let slot = ctx.slot.to_string();
    messages(fill(
        INIT,
        &[
            ("task", &task),
            ("seed_stats", seed_stats),
            ("seed_code", seed_code.trim_end()),
            ("baseline_name", baseline.0),
            ("baseline_code", baseline.1.trim_end()),
            ("slot", &slot),
            ("direction", direction(ctx.slot)),
        ],
    ))
}

pub struct Parents<'a> {
    pub worse_id: &'a str,
    pub worse_code: &'a str,
    pub worse_stats: &'a str,
    pub better_id: &'a str,
    pub better_code: &'a str,
    pub better_stats: &'a str,
}

impl Parents<'_> {
    fn values(&self) -> [(&'static str, &str); 6] {
        [
            ("worse_id", self.worse_id),
            ("worse_code", self.worse_code.trim_end()),
            ("worse_stats", self.worse_stats),
            ("better_id", self.better_id),
            ("better_code", self.better_code.trim_end()),
            ("better_stats", self.better_stats),
        ]
    }
}

pub fn reflection(task: &Task, parents: &Parents<'_>, ctx: &Context, max_words: usize) -> Vec<Message> {
    let (task, words, standing, failures) =
        (task.render(), max_words.to_string(), standing_block(ctx), failures_block(&ctx.failures));
    let mut values =
        vec![("task", task.as_str()), ("max_words", &words), ("standing", &standing), ("failures", &failures)];
    values.extend(parents.values());
    messages(fill(REFLECTION, &values))
}

pub fn crossover(task: &Task, parents: &Parents<'_>, reflection: &str, ctx: &Context) -> Vec<Message> {
    let (task, standing, failures) = (task.render(), standing_block(ctx), failures_block(&ctx.failures));
    let mut values = vec![
        ("task", task.as_str()),
        ("reflection", reflection.trim()),
        ("standing", &standing),
        ("failures", &failures),
    ];
    values.extend(parents.values());
    messages(fill(CROSSOVER, &values))
}

/// Individuals of the ranked population the long-term reflection lists, at most.
pub const MAX_RANKED: usize = 12;

pub fn long_term(previous: &str, short_term: &[String], ctx: &Context, max_words: usize) -> Vec<Message> {
    let previous = if previous.trim().is_empty() { "(none yet)" } else { previous.trim() };
    let short: Vec<String> = short_term.iter().enumerate().map(|(i, r)| format!("{}. {}", i + 1, r.trim())).collect();
    let short = if short.is_empty() { "(none)".to_string() } else { short.join("\n") };
    let words = max_words.to_string();
    let (standing, population, failures) =
        (standing_block(ctx), population_block(&ctx.ranked, MAX_RANKED), failures_block(&ctx.failures));
    messages(fill(
        LONG_TERM,
        &[
            ("previous", previous),
            ("short_term", &short),
            ("max_words", &words),
            ("standing", &standing),
            ("population", &population),
            ("failures", &failures),
        ],
    ))
}

/// A mutation of `base` (id, code, statistics block).
pub fn mutation(task: &Task, long_term: &str, base: (&str, &str, &str), ctx: &Context) -> Vec<Message> {
    let long_term = if long_term.trim().is_empty() { "(none yet)" } else { long_term.trim() };
    let (id, code, stats) = base;
    let (task, standing, failures, slot) =
        (task.render(), standing_block(ctx), failures_block(&ctx.failures), ctx.slot.to_string());
    messages(fill(
        MUTATION,
        &[
            ("task", &task),
            ("long_term", long_term),
            ("id", id),
            ("code", code.trim_end()),
            ("stats", stats),
            ("standing", &standing),
            ("failures", &failures),
            ("slot", &slot),
            ("direction", direction(ctx.slot)),
        ],
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use trajevo_metrics::MetricMode;

    /// Issue 14, 5: the task states the dataset's real lengths, durations, rate and units.
    #[test]
    fn the_task_states_the_real_lengths_and_rate() {
        let eth = Task::eth_ucy(3).render();
        for want in [
            "observed for 8 frames\n(3.2 s at 2.5 frames per second); predict their next 12 frames (4.8 s)",
            "shape [N, 8, 2], absolute positions in metres",
            "shape [20, N, 12, 2]",
        ] {
            assert!(eth.contains(want), "{want:?} not in:\n{eth}");
        }
        let own = Task { rng_seed: 3, shape: trajevo_data::Shape::new(5, 7), frame_rate: 10.0, units: "cm".into() };
        let own = own.render();
        for want in [
            "observed for 5 frames\n(0.5 s at 10 frames per second); predict their next 7 frames (0.7 s)",
            "shape [N, 5, 2], absolute positions in cm",
            "shape [20, N, 7, 2]",
        ] {
            assert!(own.contains(want), "{want:?} not in:\n{own}");
        }
        assert!(!own.contains("12") && !own.contains('{'), "{own}");
    }

    #[test]
    fn the_time_budget_is_stated_in_the_models_terms() {
        let line = time_budget(200.0, &[3, 1, 89, 7, 7]);
        assert_eq!(
            line,
            "Time limit: 200 ms per scene on one CPU core, for scenes of 1 to 89 pedestrians (typically 7); code \
             over it is killed and scores nothing."
        );
        let (task, ctx) = (Task::eth_ucy(3), Context::default());
        let m = with_time_budget(init(&task, "def predict_trajectory(t): pass", "s", ("CVM", "c"), &ctx), Some(&line));
        assert!(m[0].content.ends_with(&line), "{}", m[0].content);
        let m = with_time_budget(init(&task, "x", "s", ("CVM", "c"), &ctx), None);
        assert!(!m[0].content.contains('{'), "{}", m[0].content);
    }

    #[test]
    fn every_placeholder_is_filled() {
        let summary = Summary {
            mode: MetricMode::Joint,
            scenes: 3,
            agents: 9,
            min_ade: 0.5,
            min_fde: 1.0,
            objective: 0.7,
            best_index_counts: vec![3, 0],
            jade: None,
            jfde: None,
            min_mse: None,
            collision_rate: None,
            collision_rate_selected: None,
            winners: None,
        };
        let old = stats_block(&summary);
        assert!(old.contains("{0: 3, 1: 0}") && old.contains("J 0.7000") && old.contains("lowest ADE"), "{old}");
        let mse = stats_block(&Summary { mode: MetricMode::Mse, ..summary.clone() });
        assert!(mse.contains("gave the lowest MSE"), "{mse}");
        let winners = trajevo_metrics::Winners { ade: vec![1, 0], ade_ties: 2, fde: vec![0, 1], fde_ties: 2 };
        let stats = stats_block(&Summary { winners: Some(winners), ..summary.clone() });
        assert!(
            stats.contains("lowest ADE: {0: 1, 1: 0} (2 scenes tied") && stats.contains("lowest FDE: {0: 0, 1: 1}")
        );
        let parents = Parents {
            worse_id: "a",
            worse_code: "W",
            worse_stats: "ws",
            better_id: "b",
            better_code: "B",
            better_stats: "bs",
        };
        let task = Task::eth_ucy(3);
        let ctx = Context {
            slot: 1,
            seed: Some(Mark { id: "seed".into(), objective: 0.9, fitness: 0.9 }),
            best: Some(Mark { id: "g1-x2".into(), objective: 0.5, fitness: 0.5 }),
            failures: vec![FailureNote {
                id: "g1-x4".into(),
                kind: "timeout".into(),
                message: "no result within the 20.0 s timeout (10 of 60 scenes done, 12.345 ms per scene so far)"
                    .into(),
            }],
            ranked: vec![Standing {
                id: "g1-x2".into(),
                objective: 0.5,
                fitness: 0.5,
                min_ade: 0.4,
                min_fde: 0.65,
                origin: "crossover of a × b".into(),
            }],
            scenes: None,
        };
        let all = [
            init(&task, "SEED", &stats, ("CTRV", "CTRV CODE"), &ctx),
            reflection(&task, &parents, &ctx, 200),
            crossover(&task, &parents, "HINTS", &ctx),
            long_term("", &["r1".into()], &ctx, 300),
            mutation(&task, "LT", ("g1-x2", "CODE", &stats), &ctx),
        ];
        for m in &all {
            let open = m[1].content.replace("{0: ", "").matches('{').count();
            assert_eq!(open, 0, "unfilled: {}", m[1].content);
        }
        // Reflection prompts ask for text; code prompts ask for a code block.
        assert!(all[1][1].content.contains("without code") && all[3][1].content.contains("without code"));
        for i in [0, 2, 4] {
            assert!(all[i][1].content.contains("```python code block") && !all[i][1].content.contains("without code"));
            assert!(all[i][1].content.contains("np.random.seed(3)"), "the RNG contract names the seed");
        }
        for m in &all[1..] {
            assert!(m[1].content.contains("The seed seed scores J 0.9000; the best so far g1-x2 scores J 0.5000"));
        }
        for i in [1, 2, 3, 4] {
            assert!(
                all[i][1].content.contains("- g1-x4 timeout (12.35 ms/scene measured; no result"),
                "{}",
                all[i][1].content
            );
        }
        assert!(all[3][1].content.contains("1. g1-x2 J 0.5000, minADE 0.4000 / minFDE 0.6500, crossover of a × b"));
        assert!(all[0][1].content.contains("CTRV CODE") && all[0][1].content.contains(direction(1)));
        assert!(all[4][1].content.contains(direction(1)) && all[4][1].content.contains("lowest FDE"));
    }

    #[test]
    fn untrusted_text_is_one_bounded_inert_line() {
        let traceback = "Traceback (most recent call last):\n  File \"x\", line 3\nValueError: boom\x1b[2J";
        assert_eq!(untrusted_line(traceback, 100), "… ValueError: boom\\u{1b}[2J");
        let long = format!("```python\n{}\n```", "x".repeat(1000));
        let line = untrusted_line(&long, 50);
        assert!(!line.contains("```") && !line.contains('\n') && line.chars().count() == 51, "{line}");
        assert_eq!(timeout_ms_per_scene("done, 7.50 ms per scene so far)"), Some(7.5));
        let now = "timeout: CPU limit reached (10.0 s of CPU in 12.0 s; limit 10.0 s of CPU = 200 ms/scene × 40 \
                   scenes, floor 10 s): 12 of 40 scenes done, 812.5 ms/scene of CPU; the process was killed";
        assert_eq!(timeout_ms_per_scene(now), Some(812.5));
        assert_eq!(timeout_ms_per_scene("timeout: ...: 0 of 40 scenes done (round 1 in flight for 9.0 s); ..."), None);
        // A wall-clock message of an earlier worker is not read (its prompts did not quote it).
        assert_eq!(
            timeout_ms_per_scene("timeout after 61.2 s (limit 60.0 s): 1204 of 2322 scenes done, 50.8 ms/scene;"),
            None
        );
        assert_eq!(timeout_ms_per_scene("no result within 20 s"), None);
        let many: Vec<FailureNote> = (0..9)
            .map(|i| FailureNote { id: format!("g1-x{i}"), kind: "python_error".into(), message: "y".repeat(5000) })
            .collect();
        let block = failures_block(&many);
        assert!(block.lines().count() == MAX_FAILURES + 1 && block.ends_with("- and 4 more"), "{block}");
        assert!(block.len() < 2000, "{}", block.len());
    }
}
