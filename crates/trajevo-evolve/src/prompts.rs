//! The prompts, from the template files in `prompts/` (compiled in). Placeholders are `{name}`.

use trajevo_llm::Message;
use trajevo_metrics::Summary;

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

/// The statistics block of an evaluated heuristic, as the LLM sees it.
pub fn stats_block(summary: &Summary) -> String {
    // The histogram counts the MSE winner in `mse` mode (`Summary::best_index_counts`).
    let winner = if summary.mode == trajevo_metrics::MetricMode::Mse { "MSE" } else { "ADE" };
    format!(
        "minADE {:.4}, minFDE {:.4}, J {:.4}; how often each of the 20 prediction indices gave the lowest {winner}: {}",
        summary.min_ade,
        summary.min_fde,
        summary.objective,
        summary.best_index_text()
    )
}

pub fn init(seed_code: &str) -> Vec<Message> {
    messages(fill(INIT, &[("task", TASK.trim()), ("seed_code", seed_code.trim_end())]))
}

pub struct Parents<'a> {
    pub worse_code: &'a str,
    pub worse_stats: &'a str,
    pub better_code: &'a str,
    pub better_stats: &'a str,
}

impl Parents<'_> {
    fn values(&self) -> [(&'static str, &str); 4] {
        [
            ("worse_code", self.worse_code.trim_end()),
            ("worse_stats", self.worse_stats),
            ("better_code", self.better_code.trim_end()),
            ("better_stats", self.better_stats),
        ]
    }
}

pub fn reflection(parents: &Parents<'_>, max_words: usize) -> Vec<Message> {
    let words = max_words.to_string();
    let mut values = vec![("task", TASK.trim()), ("max_words", words.as_str())];
    values.extend(parents.values());
    messages(fill(REFLECTION, &values))
}

pub fn crossover(parents: &Parents<'_>, reflection: &str) -> Vec<Message> {
    let mut values = vec![("task", TASK.trim()), ("reflection", reflection.trim())];
    values.extend(parents.values());
    messages(fill(CROSSOVER, &values))
}

pub fn long_term(previous: &str, short_term: &[String], max_words: usize) -> Vec<Message> {
    let previous = if previous.trim().is_empty() { "(none yet)" } else { previous.trim() };
    let short: Vec<String> = short_term.iter().enumerate().map(|(i, r)| format!("{}. {}", i + 1, r.trim())).collect();
    let short = if short.is_empty() { "(none)".to_string() } else { short.join("\n") };
    let words = max_words.to_string();
    messages(fill(LONG_TERM, &[("previous", previous), ("short_term", &short), ("max_words", &words)]))
}

pub fn mutation(long_term: &str, code: &str, stats: &str) -> Vec<Message> {
    let long_term = if long_term.trim().is_empty() { "(none yet)" } else { long_term.trim() };
    messages(fill(
        MUTATION,
        &[("task", TASK.trim()), ("long_term", long_term), ("code", code.trim_end()), ("stats", stats)],
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use trajevo_metrics::MetricMode;

    #[test]
    fn the_time_budget_is_stated_in_the_models_terms() {
        let line = time_budget(200.0, &[3, 1, 89, 7, 7]);
        assert_eq!(
            line,
            "Time limit: 200 ms per scene on one CPU core, for scenes of 1 to 89 pedestrians (typically 7); code \
             over it is killed and scores nothing."
        );
        let m = with_time_budget(init("def predict_trajectory(t): pass"), Some(&line));
        assert!(m[0].content.ends_with(&line), "{}", m[0].content);
        let m = with_time_budget(init("x"), None);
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
        };
        let stats = stats_block(&summary);
        assert!(stats.contains("{0: 3, 1: 0}") && stats.contains("J 0.7000"), "{stats}");
        assert!(stats.contains("gave the lowest ADE"), "{stats}");
        let mse = stats_block(&Summary { mode: MetricMode::Mse, ..summary.clone() });
        assert!(mse.contains("gave the lowest MSE"), "{mse}");
        let parents = Parents { worse_code: "W", worse_stats: "ws", better_code: "B", better_stats: "bs" };
        let all = [
            init("SEED"),
            reflection(&parents, 200),
            crossover(&parents, "HINTS"),
            long_term("", &["r1".into()], 300),
            mutation("LT", "CODE", &stats),
        ];
        for m in &all {
            assert!(!m[1].content.contains('{') || m[1].content.contains("{0: 3"), "unfilled: {}", m[1].content);
        }
        // Reflection prompts ask for text; code prompts ask for a code block.
        assert!(all[1][1].content.contains("without code") && all[3][1].content.contains("without code"));
        for i in [0, 2, 4] {
            assert!(all[i][1].content.contains("```python code block") && !all[i][1].content.contains("without code"));
        }
        assert!(all[4][1].content.contains("how often each of the 20 prediction indices"));
    }
}
