//! `manifest.json`: what a run is made of, written when it starts: the resolved config, the seed
//! heuristic, the versions of trajevo-rs, the evaluator and the prompt templates, the data folder and
//! the sha256 of every data file the run reads, and the fingerprints of its fitness and test scenes.
//! `resume` builds the same record from what it finds and refuses any difference, naming it (unless
//! the user accepts it with `--allow-changed`, which is journaled): candidates scored on different
//! scenes, or asked with different prompts, are never silently mixed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use trajevo_config::Config;
use trajevo_data::{Part, Split};
use trajevo_eval::{EVALUATOR_VERSION, EvalTarget};

use crate::EvolveError;
use crate::extract::code_hash;

/// The format of `manifest.json`.
const FORMAT: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunManifest {
    pub format: u32,
    /// When this manifest was written (not compared).
    pub written: String,
    pub trajevo_version: String,
    pub evaluator_version: String,
    pub config: Config,
    pub seed_heuristic: SourceRecord,
    /// Prompt template → the first 16 hex digits of its sha256.
    pub prompts: BTreeMap<String, String>,
    pub data: DataRecord,
    pub fitness: ScenesRecord,
    pub test: ScenesRecord,
    /// The validation part of the final pick (`evolution.validation = "val"`; absent in manifests
    /// written before it existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<ValidationPart>,
    /// How the journal is written and kept (absent in manifests written before it was recorded: such
    /// a folder's journal is still taken as chained, see [`crate::Chain`]). Not compared by `resume`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub journal: Option<JournalRecord>,
}

/// What `manifest.json` records of the journal beside it: the manifest's sha256 is in the journal's
/// `run_started` lines, so this record cannot be changed unseen any more than the journal can.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct JournalRecord {
    /// Every line after the first `legacy_lines` is hash-chained.
    pub chained: bool,
    /// Lines at the head of the journal written without checksums by a version before them: 0 for a
    /// run started by a version that chains its journal.
    pub legacy_lines: usize,
    /// The run keeps `high_water.json` (how far its journal goes) after every line it journals.
    pub high_water: bool,
}

impl JournalRecord {
    /// The record of a journal whose first `legacy_lines` are unchained.
    pub fn chained_after(legacy_lines: usize) -> JournalRecord {
        JournalRecord { chained: true, legacy_lines, high_water: true }
    }
}

/// The validation part's scenes and its files' sha256 (kept apart from `data.files`, so that a
/// manifest written before validation existed still compares equal on those).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidationPart {
    #[serde(flatten)]
    pub scenes: ScenesRecord,
    pub files: BTreeMap<String, String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SourceRecord {
    pub sha256: String,
    pub code: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DataRecord {
    /// The folder the data was read from (not compared: the same files elsewhere are the same data).
    pub dir: PathBuf,
    /// Path (relative to `dir`) → sha256, for every file the run's scenes come from.
    pub files: BTreeMap<String, String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenesRecord {
    pub split: Split,
    pub part: Part,
    pub scenes: usize,
    pub agents: usize,
    /// [`EvalTarget::fingerprint`]: the scenes themselves.
    pub fingerprint: String,
}

impl ScenesRecord {
    fn of(target: &EvalTarget) -> ScenesRecord {
        ScenesRecord {
            split: target.split,
            part: target.part,
            scenes: target.scenes.len(),
            agents: target.scenes.total_agents(),
            fingerprint: target.fingerprint(),
        }
    }
}

/// What differs between a recorded manifest and the present state.
#[derive(Debug, Default, PartialEq)]
pub struct Comparison {
    /// Differences that change what the run computes: refused unless accepted.
    pub changes: Vec<String>,
    /// Differences that do not (the data folder moved, with the same files).
    pub notices: Vec<String>,
}

impl RunManifest {
    /// The manifest of a run of `config` with these scenes (read from `data_dir`) and seed code.
    pub fn new(
        config: &Config,
        data_dir: &Path,
        fitness: &EvalTarget,
        test: &EvalTarget,
        validation: Option<&EvalTarget>,
        seed_code: &str,
    ) -> Result<RunManifest, EvolveError> {
        let checksums = |paths: &mut dyn Iterator<Item = &PathBuf>| -> Result<BTreeMap<String, String>, EvolveError> {
            let mut files = BTreeMap::new();
            for path in paths {
                let name = path.strip_prefix(data_dir).unwrap_or(path).to_string_lossy().into_owned();
                let sha = trajevo_data::sha256_file(path)?
                    .ok_or_else(|| EvolveError::io(path, std::io::ErrorKind::NotFound.into()))?;
                files.insert(name, sha);
            }
            Ok(files)
        };
        let files = checksums(&mut fitness.scenes.files.iter().chain(&test.scenes.files))?;
        let validation = match validation {
            Some(v) => {
                Some(ValidationPart { scenes: ScenesRecord::of(v), files: checksums(&mut v.scenes.files.iter())? })
            }
            None => None,
        };
        Ok(RunManifest {
            format: FORMAT,
            written: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
            trajevo_version: env!("CARGO_PKG_VERSION").into(),
            evaluator_version: EVALUATOR_VERSION.into(),
            config: config.clone(),
            seed_heuristic: SourceRecord { sha256: code_hash(seed_code), code: seed_code.to_string() },
            prompts: crate::prompts::template_versions(),
            data: DataRecord { dir: std::fs::canonicalize(data_dir).unwrap_or_else(|_| data_dir.into()), files },
            fitness: ScenesRecord::of(fitness),
            test: ScenesRecord::of(test),
            validation,
            journal: Some(JournalRecord::chained_after(0)),
        })
    }

    pub fn to_json(&self) -> Vec<u8> {
        let mut bytes = serde_json::to_vec_pretty(self).expect("a manifest serialises");
        bytes.push(b'\n');
        bytes
    }

    /// What differs in `now` from this (recorded) manifest, each as `what: recorded → now`.
    pub fn compare(&self, now: &RunManifest) -> Comparison {
        let mut c = Comparison::default();
        let mut change = |what: &str, was: &dyn std::fmt::Display, is: &dyn std::fmt::Display| {
            c.changes.push(format!("{what}: {was} → {is}"))
        };
        // A manifest written before configs were resolved records paths as written, relative to the
        // working directory: read so, an old run still compares equal to itself (resolved paths are left
        // as they are).
        let resolved = |c: &Config| c.clone().relative_to(Path::new(""));
        let (was, is) = (flatten(&resolved(&self.config)), flatten(&resolved(&now.config)));
        for key in was.keys().chain(is.keys().filter(|k| !was.contains_key(*k))) {
            let (a, b) =
                (was.get(key).map_or("(absent)", String::as_str), is.get(key).map_or("(absent)", String::as_str));
            if a != b {
                change(key, &a, &b);
            }
        }
        if self.seed_heuristic.sha256 != now.seed_heuristic.sha256 {
            change(
                "the seed heuristic's code (sha256)",
                &short(&self.seed_heuristic.sha256),
                &short(&now.seed_heuristic.sha256),
            );
        }
        if self.trajevo_version != now.trajevo_version {
            change("trajevo-rs version", &self.trajevo_version, &now.trajevo_version);
        }
        if self.evaluator_version != now.evaluator_version {
            if scores_unchanged(&self.evaluator_version, &now.evaluator_version, now.config.evaluator.metric) {
                let timing = if protocol(&self.evaluator_version).is_some_and(|p| p < 9) {
                    "; time limits and ms per scene are now the candidate's CPU time, its import included \
                     (the candidates journaled before hold the wall time of their calls)"
                } else {
                    ""
                };
                c.notices.push(format!(
                    "evaluator version {} → {}: the run's metric ({}) scores as before (summaries gain figures{timing})",
                    self.evaluator_version, now.evaluator_version, now.config.evaluator.metric
                ));
            } else {
                change("evaluator version", &self.evaluator_version, &now.evaluator_version);
            }
        }
        for name in self.prompts.keys().chain(now.prompts.keys().filter(|k| !self.prompts.contains_key(*k))) {
            let (a, b) = (self.prompts.get(name), now.prompts.get(name));
            if a != b {
                change(&format!("prompt template {name} (version)"), &opt(a), &opt(b));
            }
        }
        let (was, is) = (&self.data.files, &now.data.files);
        for name in was.keys().chain(is.keys().filter(|k| !was.contains_key(*k))) {
            match (was.get(name), is.get(name)) {
                (Some(a), Some(b)) if a != b => change(&format!("data file {name} (sha256)"), &short(a), &short(b)),
                (Some(_), None) => change(&format!("data file {name}"), &"read", &"not read (missing?)"),
                (None, Some(_)) => change(&format!("data file {name}"), &"not read", &"read"),
                _ => {}
            }
        }
        for (what, a, b) in [("fitness scenes", &self.fitness, &now.fitness), ("test scenes", &self.test, &now.test)] {
            if a != b {
                let show = |s: &ScenesRecord| {
                    format!(
                        "{} {} ({} scenes, {} agents, {})",
                        s.split,
                        s.part,
                        s.scenes,
                        s.agents,
                        short(&s.fingerprint)
                    )
                };
                change(what, &show(a), &show(b));
            }
        }
        match (&self.validation, &now.validation) {
            // A run started before the final pick by validation existed: its end is new, what it
            // computed so far is not. Said, not refused.
            (None, Some(_)) => c.notices.push(
                "the run was started before the final pick by validation: it ends by scoring its top candidates on the \
                 val part (evolution.validation = \"val\")"
                    .into(),
            ),
            (Some(_), None) => change("validation part", &"scored", &"not scored"),
            (Some(a), Some(b)) => {
                if a.scenes != b.scenes {
                    change("validation scenes", &a.scenes.fingerprint, &b.scenes.fingerprint);
                }
                for name in a.files.keys().chain(b.files.keys().filter(|k| !a.files.contains_key(*k))) {
                    if a.files.get(name) != b.files.get(name) {
                        change(&format!("validation data file {name} (sha256)"), &opt(a.files.get(name)), &opt(b.files.get(name)));
                    }
                }
            }
            _ => {}
        }
        if self.data.dir != now.data.dir && self.data.files == now.data.files {
            c.notices.push(format!(
                "the data is read from {} now ({} when the run started): the same files",
                now.data.dir.display(),
                self.data.dir.display()
            ));
        }
        c
    }
}

fn short(hash: &str) -> String {
    hash.chars().take(12).collect()
}

fn opt(v: Option<&String>) -> String {
    v.cloned().unwrap_or_else(|| "(absent)".into())
}

/// A config as `section.key` → its JSON value.
fn flatten(config: &Config) -> BTreeMap<String, String> {
    fn walk(prefix: &str, value: &serde_json::Value, out: &mut BTreeMap<String, String>) {
        match value {
            serde_json::Value::Object(map) if !map.is_empty() => {
                for (k, v) in map {
                    let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                    walk(&key, v, out);
                }
            }
            other => {
                out.insert(prefix.to_string(), other.to_string());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk("", &serde_json::to_value(config).expect("a config serialises"), &mut out);
    out
}

#[cfg(test)]
impl RunManifest {
    /// A manifest of made-up scenes, for tests of the run folder.
    pub(crate) fn sample() -> RunManifest {
        tests::manifest("[run]\nsplit = \"zara1\"\n")
    }
}

/// The protocol number of an evaluator version (`trajevo-eval 0.1.0 protocol 9` → 9).
fn protocol(version: &str) -> Option<u32> {
    version.rsplit_once(" protocol ").and_then(|(_, n)| n.parse().ok())
}

/// Whether a run recorded under evaluator version `was` scores exactly as under `is` with `metric`.
/// Protocols 6 and 7 only added figures beside J (JADE/JFDE, MSE, collisions, tie-aware winners) and
/// the `mse` mode, but 6 changed what `per-agent` means (scene-weighted → pooled): so a run of
/// protocol 5 or later resumes unchanged, except a protocol-5 `per-agent` one. Protocol 9 changed
/// how time is counted (CPU time, the import included), not a score.
fn scores_unchanged(was: &str, is: &str, metric: trajevo_metrics::MetricMode) -> bool {
    let split = |v: &str| v.rsplit_once(" protocol ").and_then(|(p, n)| Some((p.to_string(), n.parse::<u32>().ok()?)));
    let (Some((a, old)), Some((b, new))) = (split(was), split(is)) else { return false };
    a == b && (5..=new).contains(&old) && (old >= 6 || metric != trajevo_metrics::MetricMode::PerAgent)
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(super) fn manifest(text: &str) -> RunManifest {
        let config = Config::parse(text, Path::new("c.toml")).unwrap();
        RunManifest {
            format: FORMAT,
            written: "t".into(),
            trajevo_version: "1".into(),
            evaluator_version: "e".into(),
            config,
            seed_heuristic: SourceRecord { sha256: code_hash("x"), code: "x".into() },
            validation: None,
            prompts: crate::prompts::template_versions(),
            data: DataRecord { dir: "/d".into(), files: BTreeMap::from([("a.txt".into(), "aa".into())]) },
            fitness: ScenesRecord {
                split: Split::Zara1,
                part: Part::Train,
                scenes: 4,
                agents: 9,
                fingerprint: "f".into(),
            },
            test: ScenesRecord { split: Split::Zara1, part: Part::Test, scenes: 2, agents: 5, fingerprint: "t".into() },
            journal: Some(JournalRecord::chained_after(0)),
        }
    }

    #[test]
    fn every_difference_is_named_and_a_moved_folder_is_only_noticed() {
        let a = manifest("[run]\nsplit = \"zara1\"\n");
        assert_eq!(a.compare(&a), Comparison::default());
        let mut b = manifest("[run]\nsplit = \"eth\"\nseed = 3\n[data]\nmax_scenes_per_file = 30\n");
        b.data.files.insert("a.txt".into(), "bb".into());
        b.fitness.scenes = 3;
        let c = a.compare(&b);
        let text = c.changes.join("\n");
        for what in [
            "run.split: \"zara1\" → \"eth\"",
            "run.seed: 0 → 3",
            "data.max_scenes_per_file: null → 30",
            "data file a.txt",
            "fitness scenes",
        ] {
            assert!(text.contains(what), "{what} not in:\n{text}");
        }
        // A manifest of a run made before configs were resolved: its paths are as written.
        let mut old = a.clone();
        old.config.run.output_dir = "runs".into();
        let mut now = a.clone();
        now.config.run.output_dir = std::env::current_dir().unwrap().join("runs");
        assert_eq!(old.compare(&now), Comparison::default());
        now.config.run.output_dir = "/elsewhere/runs".into();
        assert_eq!(old.compare(&now).changes.len(), 1);
        let mut moved = a.clone();
        moved.data.dir = "/elsewhere".into();
        let c = a.compare(&moved);
        assert!(c.changes.is_empty() && c.notices.len() == 1, "{c:?}");
    }

    #[test]
    fn a_per_agent_run_of_evaluator_protocol_5_does_not_resume_silently() {
        // `per-agent` was scene-weighted in protocol 5 and is pooled since: the same config text, so
        // only the recorded evaluator version tells the two apart.
        let text = "[run]\nsplit = \"zara1\"\n[evaluator]\nmetric = \"per-agent\"\n";
        let mut old = manifest(text);
        old.evaluator_version = format!("trajevo-eval {} protocol 5", env!("CARGO_PKG_VERSION"));
        let mut now = manifest(text);
        now.evaluator_version = EVALUATOR_VERSION.into();
        assert_eq!(now.config.evaluator.metric, trajevo_metrics::MetricMode::PerAgent);
        let changes = old.compare(&now).changes.join("\n");
        assert!(changes.contains("evaluator version: trajevo-eval") && changes.contains("protocol 5 →"), "{changes}");
    }

    #[test]
    fn a_joint_run_of_evaluator_protocol_5_resumes_with_a_notice() {
        let text = "[run]\nsplit = \"zara1\"\n";
        let mut old = manifest(text);
        old.evaluator_version = format!("trajevo-eval {} protocol 5", env!("CARGO_PKG_VERSION"));
        let mut now = manifest(text);
        now.evaluator_version = EVALUATOR_VERSION.into();
        let c = old.compare(&now);
        assert!(c.changes.is_empty(), "{c:?}");
        assert!(c.notices.iter().any(|n| n.contains("protocol 5") && n.contains("scores as before")), "{c:?}");
        assert!(c.notices.iter().any(|n| n.contains("the candidate's CPU time")), "{c:?}");
        // Any other version change is still a change.
        old.evaluator_version = format!("trajevo-eval {} protocol 4", env!("CARGO_PKG_VERSION"));
        assert_eq!(old.compare(&now).changes.len(), 1);
    }
}
