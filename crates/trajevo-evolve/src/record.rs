//! A run folder read back, typed: the one way the commands that look at a finished (or stopped) run
//! read it (`report`, `export`, `sweep`), so none of them parses a file of the folder by itself.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use trajevo_config::Config;

use crate::journal::{CandidateRecord, Event, Folder, Journal, read_folder};
use crate::manifest::RunManifest;
use crate::{EvolveError, RunSummary};

pub const CONFIG_FILE: &str = "config.toml";
pub const SUMMARY_FILE: &str = "summary.json";
pub const BEST_FILE: &str = "best.py";

/// A run folder as it is on disk, read without its lock (nothing is written).
#[derive(Debug)]
pub struct RunRecord {
    pub path: PathBuf,
    /// `config.toml`, resolved.
    pub config: Config,
    /// `manifest.json`; absent in folders of versions before it.
    pub manifest: Option<RunManifest>,
    /// `summary.json`; absent until the first invocation ends.
    pub summary: Option<RunSummary>,
    /// `events.jsonl`, verified: typed events, a legacy journal's lines too.
    pub journal: Journal,
}

impl RunRecord {
    /// Reads the folder `dir`: [`EvolveError::NotARun`] without a `config.toml`; a file that is there
    /// but does not read is an error naming it. The journal is verified as its folder says it is
    /// written ([`crate::Chain`]) and held to the manifest the journal recorded and to how far the run
    /// recorded it goes (`high_water.json`, `summary.json`): as strictly as `resume` holds it.
    pub fn load(dir: &Path) -> Result<RunRecord, EvolveError> {
        let config_path = dir.join(CONFIG_FILE);
        if !config_path.is_file() {
            return Err(EvolveError::NotARun(dir.to_path_buf()));
        }
        // Resolved when it was written; a folder from before configs were resolved has paths relative
        // to the working directory, as `resume` reads them.
        let config = Config::load_relative_to(&config_path, Path::new(""))?;
        // The summary before the journal (see `read_folder`).
        let summary = read_json::<RunSummary>(&dir.join(SUMMARY_FILE))?;
        let Folder { journal, manifest, .. } =
            read_folder(dir, summary.as_ref().and_then(|s| s.journal.clone()), false)?;
        Ok(RunRecord { path: dir.to_path_buf(), config, manifest, summary, journal })
    }

    /// The journal's events, in order.
    pub fn events(&self) -> impl Iterator<Item = &Event> {
        self.journal.entries.iter().map(|e| &e.event)
    }

    /// Every candidate record, in journal order (a resumed run may record an id again: the last wins
    /// in [`crate::Replay`], here both are listed).
    pub fn candidates(&self) -> impl Iterator<Item = &CandidateRecord> {
        self.events().filter_map(|e| match e {
            Event::Candidate(record) => Some(record),
            _ => None,
        })
    }

    /// The ids CGES picked as bases, over every generation.
    pub fn cges_picks(&self) -> HashSet<&str> {
        self.events()
            .filter_map(|e| match e {
                Event::Cges { picks, .. } => Some(picks.iter().map(String::as_str)),
                _ => None,
            })
            .flatten()
            .collect()
    }

    /// `best.py`, the final best's code (written with every summary).
    pub fn best_code(&self) -> Result<String, EvolveError> {
        let path = self.path.join(BEST_FILE);
        std::fs::read_to_string(&path).map_err(|e| EvolveError::io(&path, e))
    }

    /// The run has its result: it completed, or the cost cap ended it (a rerun would not go on).
    pub fn is_finished(&self) -> bool {
        self.summary.as_ref().is_some_and(|s| matches!(s.status.as_str(), "completed" | "cost_cap"))
    }

    /// The run ended with a best that failed its test part: a result too, without test figures (a
    /// resume tries the test again).
    pub fn test_failed(&self) -> bool {
        self.summary.as_ref().is_some_and(|s| s.status == "test_failed")
    }
}

/// A JSON file of the folder, `None` when it is not there.
fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Option<T>, EvolveError> {
    match std::fs::read(path) {
        Ok(bytes) => serde_json::from_slice(&bytes)
            .map(Some)
            .map_err(|e| EvolveError::Unreadable { path: path.to_path_buf(), message: e.to_string() }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(EvolveError::io(path, e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::journal::{JOURNAL_FILE, Origin};

    fn candidate(id: &str) -> Event {
        Event::Candidate(CandidateRecord {
            id: id.into(),
            generation: 0,
            origin: Origin::Init,
            parents: vec![],
            code_hash: None,
            outcome: trajevo_types::Outcome::Failed(crate::CandidateFailure::new(
                crate::CandidateFailureKind::NoCode,
                "no code",
            )),
            cached: false,
            seconds: 0.0,
            scenes: None,
            queue_seconds: None,
            run_seconds: None,
            cpu_seconds: None,
            wall_seconds: None,
            ms_per_scene: None,
            groups: Vec::new(),
            fitness: Default::default(),
        })
    }

    #[test]
    fn a_folder_reads_back_typed_and_a_legacy_journal_too() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        assert!(matches!(RunRecord::load(dir), Err(EvolveError::NotARun(_))));
        std::fs::write(dir.join(CONFIG_FILE), "[run]\nsplit = \"eth\"\n[evaluator]\nrng_seed = 7\n").unwrap();
        // A journal of a version without checksums: plain event lines.
        let lines = [
            candidate("seed"),
            candidate("g1/0"),
            Event::Cges {
                generation: 1,
                archive: vec![Some("g1/0".into())],
                objectives: vec![Some(1.0)],
                probabilities: vec![1.0],
                picks: vec!["g1/0".into()],
            },
        ];
        let text: String = lines.iter().map(|e| serde_json::to_string(e).unwrap() + "\n").collect();
        std::fs::write(dir.join(JOURNAL_FILE), text).unwrap();
        let record = RunRecord::load(dir).unwrap();
        assert_eq!(record.config.evaluator.rng_seed, 7);
        assert!(record.manifest.is_none() && record.summary.is_none() && !record.is_finished());
        assert_eq!(record.journal.legacy_lines, 3);
        assert_eq!(record.candidates().map(|c| c.id.as_str()).collect::<Vec<_>>(), ["seed", "g1/0"]);
        assert_eq!(record.cges_picks(), HashSet::from(["g1/0"]));

        std::fs::write(dir.join(SUMMARY_FILE), "{\"status\": 1}").unwrap();
        let err = RunRecord::load(dir).unwrap_err();
        assert!(err.to_string().contains(SUMMARY_FILE), "{err}");
    }
}
