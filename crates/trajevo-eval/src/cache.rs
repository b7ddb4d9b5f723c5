use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use sha2::{Digest, Sha256};
use trajevo_data::{Part, Split};
use trajevo_metrics::MetricMode;
use trajevo_python::Limits;

use crate::{EvalReport, EvalTarget};

/// Changes whenever an evaluation of the same code could give another result (runner, kernel,
/// protocol) or the cache's format changes: cached results of other versions are never used.
/// Protocol 6: `per-agent` means pooled over the split's agents (it meant scene-weighted before, now
/// `per-agent-scene`), and reports carry JADE/JFDE, the minimum MSE and the collision rates. A run
/// folder of protocol 5 is refused by `resume` (its manifest names the change) unless accepted.
/// Protocol 7: tie-aware winner histograms. Protocol 8: reports carry the figures per scene group.
/// Protocol 9: time is the candidate's CPU time (its import and threads counted), a limit is CPU
/// time with a wall-clock cap; the scores are as before.
pub const EVALUATOR_VERSION: &str = concat!("trajevo-eval ", env!("CARGO_PKG_VERSION"), " protocol 9");

/// An entry larger than this is not one we wrote (reports are a few KiB; output is capped at 64 KiB).
const MAX_ENTRY_BYTES: u64 = 16 << 20;

/// A temp file of an entry being written is this old only if its writer died before renaming it.
const STALE_TEMP_AFTER: Duration = Duration::from_secs(3600);

/// The sha256 (hex) of exactly the source that runs. Nothing is normalised: a `#` line or trailing
/// spaces inside a string literal, or a `\r`, can change what the program does.
pub fn code_hash(code: &str) -> String {
    hex(&Sha256::digest(code.as_bytes()))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Every field that changes an outcome of an evaluation: two evaluations with equal keys give the
/// same report. A setting that can change a result belongs here (and [`EVALUATOR_VERSION`] is bumped).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CacheKey {
    pub evaluator: String,
    #[serde(flatten)]
    pub call: CallKey,
    #[serde(flatten)]
    pub limits: LimitsKey,
}

/// The part of a [`CacheKey`] that varies per call: the code, the scenes and the protocol.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CallKey {
    /// [`code_hash`] of the exact source.
    pub code_sha256: String,
    pub split: Split,
    pub part: Part,
    /// [`EvalTarget::fingerprint`]: the scenes themselves, not only their split's name.
    pub scenes: String,
    pub metric: MetricMode,
    pub seed: u32,
}

/// The [`Limits`] of the evaluation, field by field (the seed is in [`CallKey`]).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LimitsKey {
    pub timeout: Duration,
    /// The per-scene budget (absent with a fixed timeout, so keys made before budgets stay the same).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub budget: Option<trajevo_types::TimeBudget>,
    pub memory_bytes: u64,
    pub max_capture_bytes: u64,
    pub max_output_bytes: u64,
    pub entry: String,
    pub time_scenes: bool,
}

impl From<&Limits> for LimitsKey {
    fn from(limits: &Limits) -> LimitsKey {
        // No `..`: a new field of `Limits` does not compile until it is placed in the key.
        // The note only explains the timeout.
        let Limits {
            timeout,
            // The wall-clock cap stops only candidates that do not compute: a timeout, never cached.
            wall_factor: _,
            budget,
            timeout_note: _,
            memory_bytes,
            max_capture_bytes,
            max_output_bytes,
            seed: _,
            entry,
            time_scenes,
        } = limits;
        LimitsKey {
            timeout: *timeout,
            budget: *budget,
            memory_bytes: *memory_bytes,
            max_capture_bytes: *max_capture_bytes as u64,
            max_output_bytes: *max_output_bytes,
            entry: entry.clone(),
            time_scenes: *time_scenes,
        }
    }
}

impl CacheKey {
    pub fn new(code: &str, target: &EvalTarget, mode: MetricMode, limits: &Limits) -> CacheKey {
        CacheKey::from_parts(call_key(code, target, mode, limits.seed), limits.into())
    }

    fn from_parts(call: CallKey, limits: LimitsKey) -> CacheKey {
        CacheKey { evaluator: EVALUATOR_VERSION.to_string(), call, limits }
    }

    /// The key as stored in its entry (JSON, fields in declaration order).
    pub fn text(&self) -> String {
        serde_json::to_string(self).expect("a cache key serialises")
    }

    /// The entry's file name, without `.json`: the sha256 of [`CacheKey::text`].
    pub fn file_stem(&self) -> String {
        hex(&Sha256::digest(self.text().as_bytes()))
    }
}

fn call_key(code: &str, target: &EvalTarget, mode: MetricMode, seed: u32) -> CallKey {
    CallKey {
        code_sha256: code_hash(code),
        split: target.split,
        part: target.part,
        scenes: target.fingerprint(),
        metric: mode,
        seed,
    }
}

/// Why an existing entry was not used (the evaluation runs again).
#[derive(Debug, thiserror::Error)]
pub enum CacheEntryError {
    #[error("cannot read {}: {source}", path.display())]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{} is over {MAX_ENTRY_BYTES} bytes", path.display())]
    TooLarge { path: PathBuf },
    #[error("{} is not a cache entry of {EVALUATOR_VERSION}: {source}", path.display())]
    Malformed { path: PathBuf, source: serde_json::Error },
    /// Copied or renamed: its own key is not the one its name stands for.
    #[error("{} was stored under another key (it differs in {})", path.display(), fields.join(", "))]
    WrongKey { path: PathBuf, fields: Vec<String> },
    /// The evaluator's seed is not the one of the limits the cache was made for.
    #[error("the cache was made for seed {cache} but is asked about seed {call}")]
    WrongLimits { cache: u32, call: u32 },
}

/// What a file of the cache holds: the key it was stored under, and the report.
#[derive(serde::Serialize, serde::Deserialize)]
struct Entry {
    key: CacheKey,
    report: EvalReport,
}

/// Evaluation results on disk, one JSON file per [`CacheKey`]: an identical candidate is scored
/// once, across runs sharing the folder. Each entry carries its key and is used only under it.
#[derive(Debug, Clone)]
pub struct EvalCache {
    dir: PathBuf,
    limits: LimitsKey,
    seed: u32,
    /// One warning per cache about ignored entries, not one per candidate.
    warned: Arc<AtomicBool>,
}

impl EvalCache {
    /// A cache for evaluations under `limits`, which must be those of the evaluator it is given to:
    /// they are part of every key ([`Evaluator`](crate::Evaluator) passes only the seed per call).
    /// Temp files that writers killed mid-write left are removed (see [`remove_stale_temps`]).
    pub fn new(dir: &Path, limits: &Limits) -> std::io::Result<EvalCache> {
        std::fs::create_dir_all(dir)?;
        remove_stale_temps(dir);
        Ok(EvalCache {
            dir: dir.to_path_buf(),
            limits: limits.into(),
            seed: limits.seed,
            warned: Arc::new(AtomicBool::new(false)),
        })
    }

    /// The per-call part of the key; [`EvalCache::get`] and [`EvalCache::put`] add this cache's limits.
    pub fn key(code: &str, target: &EvalTarget, mode: MetricMode, seed: u32) -> CallKey {
        call_key(code, target, mode, seed)
    }

    fn full_key(&self, call: &CallKey) -> Result<CacheKey, CacheEntryError> {
        if call.seed != self.seed {
            return Err(CacheEntryError::WrongLimits { cache: self.seed, call: call.seed });
        }
        Ok(CacheKey::from_parts(call.clone(), self.limits.clone()))
    }

    /// The stored report of `call`, if any; an entry that cannot be trusted is ignored with a
    /// warning on stderr (the first time).
    pub fn get(&self, call: &CallKey) -> Option<EvalReport> {
        match self.full_key(call).and_then(|key| self.lookup(&key)) {
            Ok(found) => found,
            Err(why) => {
                if !self.warned.swap(true, Ordering::Relaxed) {
                    eprintln!("warning: evaluation cache: {why}; ignored, the candidate is scored again");
                }
                None
            }
        }
    }

    /// The stored report of `key`: `Ok(None)` when there is none, `Err` when there is one that is
    /// not to be trusted.
    pub fn lookup(&self, key: &CacheKey) -> Result<Option<EvalReport>, CacheEntryError> {
        let path = self.path(key);
        let file = match std::fs::File::open(&path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(CacheEntryError::Read { path, source }),
        };
        let mut bytes = Vec::new();
        if let Err(source) = file.take(MAX_ENTRY_BYTES + 1).read_to_end(&mut bytes) {
            return Err(CacheEntryError::Read { path, source });
        }
        if bytes.len() as u64 > MAX_ENTRY_BYTES {
            return Err(CacheEntryError::TooLarge { path });
        }
        let entry: Entry = match serde_json::from_slice(&bytes) {
            Ok(e) => e,
            Err(source) => return Err(CacheEntryError::Malformed { path, source }),
        };
        if entry.key != *key {
            return Err(CacheEntryError::WrongKey { path, fields: differing_fields(key, &entry.key) });
        }
        Ok(Some(entry.report))
    }

    /// Stores `report` under `call` with this cache's limits (deterministic outcomes only).
    pub fn put(&self, call: &CallKey, report: &EvalReport) {
        if let Ok(key) = self.full_key(call) {
            self.store(&key, report);
        }
    }

    /// Stores deterministic outcomes only ([`trajevo_python::FailureKind::is_deterministic`]): a timeout, a memory or
    /// CPU limit, a crash or a lost worker may come out differently next time.
    pub fn store(&self, key: &CacheKey, report: &EvalReport) {
        let deterministic = report.failure().is_none_or(|f| f.kind.is_deterministic());
        if !deterministic {
            return;
        }
        let path = self.path(key);
        let stem = key.file_stem();
        let tmp = self.dir.join(format!("{stem}.json.{}.tmp", std::process::id()));
        let entry = Entry { key: key.clone(), report: report.clone() };
        // Best effort (the candidate is scored again without it); a write or rename that fails (a
        // full disk) takes its temp file with it.
        let stored = std::fs::write(&tmp, serde_json::to_vec(&entry).expect("an entry serialises"))
            .and_then(|_| std::fs::rename(&tmp, &path));
        if stored.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
    }

    fn path(&self, key: &CacheKey) -> PathBuf {
        self.dir.join(format!("{}.json", key.file_stem()))
    }
}

/// Removes the temp files (`<stem>.json.<pid>.tmp`) in `dir` whose writer is gone: its process no
/// longer exists here, or the file is an hour old (a write takes milliseconds). A wrong guess costs
/// nothing but one entry (a writer whose temp file went finds its rename failing, and stores nothing).
fn remove_stale_temps(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = name.strip_suffix(".tmp") else { continue };
        let pid = rest.rsplit_once('.').and_then(|(_, pid)| pid.parse::<u32>().ok());
        let writer_gone = pid.is_none_or(|pid| !Path::new("/proc").join(pid.to_string()).exists());
        let old = || entry.metadata().and_then(|m| m.modified()).ok().and_then(|t| t.elapsed().ok());
        if writer_gone || old().is_some_and(|age| age >= STALE_TEMP_AFTER) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// Names of the fields where `stored` differs from `expected` (names only: the stored values are
/// whatever the file holds and are not printed).
fn differing_fields(expected: &CacheKey, stored: &CacheKey) -> Vec<String> {
    let as_map = |k: &CacheKey| match serde_json::to_value(k).expect("a cache key serialises") {
        serde_json::Value::Object(map) => map,
        _ => unreachable!("a struct serialises to an object"),
    };
    let (expected, stored) = (as_map(expected), as_map(stored));
    expected.iter().filter(|(name, value)| stored.get(*name) != Some(value)).map(|(name, _)| name.clone()).collect()
}

/// The fingerprint (sha256 hex) of a target's scenes, computed once.
pub(crate) fn fingerprint(cell: &OnceLock<String>, obs: &[f32], fut: &[f32], agents: &[u32]) -> String {
    cell.get_or_init(|| {
        let mut h = Sha256::new();
        for v in [obs, fut] {
            for x in v {
                h.update(x.to_le_bytes());
            }
        }
        for a in agents {
            h.update(a.to_le_bytes());
        }
        hex(&h.finalize())
    })
    .clone()
}

#[cfg(test)]
mod tests {
    use super::*;
    use trajevo_data::SceneSet;
    use trajevo_python::FailureKind;
    use trajevo_types::Outcome;

    fn target() -> EvalTarget {
        EvalTarget::new(Split::Eth, Part::Test, SceneSet::default())
    }

    const CODE: &str = "def predict_trajectory(t):\n    return t\n";

    #[test]
    fn the_hash_is_of_the_exact_source() {
        let a = "def predict_trajectory(t):\n    s = \"\"\"\n# 1\n\"\"\"\n    return t\n";
        let b = "def predict_trajectory(t):\n    s = \"\"\"\n# 2\n\"\"\"\n    return t\n";
        assert_ne!(code_hash(a), code_hash(b), "a # line inside a string is code");
        assert_ne!(code_hash("s = '''x  \n'''\n"), code_hash("s = '''x\n'''\n"), "trailing spaces in a string");
        assert_ne!(code_hash("s = '''\r\n'''\n"), code_hash("s = '''\n'''\n"));
        assert_eq!(code_hash(a), code_hash(a));
        assert_eq!(code_hash(a).len(), 64, "a full sha256");
    }

    #[test]
    fn every_limit_is_in_the_key() {
        let base = Limits::default();
        let key = |limits: &Limits| CacheKey::new(CODE, &target(), MetricMode::Joint, limits).file_stem();
        let others = [
            Limits { timeout: Duration::from_secs(2), ..base.clone() },
            Limits { timeout: base.timeout + Duration::from_nanos(1), ..base.clone() },
            Limits { memory_bytes: 1 << 30, ..base.clone() },
            Limits { max_capture_bytes: 1 << 10, ..base.clone() },
            Limits { max_output_bytes: 1 << 10, ..base.clone() },
            Limits { seed: 4, ..base.clone() },
            Limits { entry: "forecast".into(), ..base.clone() },
            Limits { time_scenes: true, ..base.clone() },
        ];
        for other in &others {
            assert_ne!(key(&base), key(other), "{other:?}");
        }
        assert_eq!(key(&base), key(&base.clone()));
        let text = CacheKey::new(CODE, &target(), MetricMode::Joint, &base).text();
        assert!(text.contains(EVALUATOR_VERSION) && text.contains(&code_hash(CODE)), "{text}");
        let single = CacheKey::new(CODE, &target(), MetricMode::Single, &base).file_stem();
        assert_ne!(key(&base), single);
    }

    #[test]
    fn the_cache_adds_its_limits_to_the_evaluators_key() {
        let dir = tempfile::tempdir().unwrap();
        let limits = Limits { timeout: Duration::from_secs(2), ..Limits::default() };
        let cache = EvalCache::new(dir.path(), &limits).unwrap();
        let call = EvalCache::key(CODE, &target(), MetricMode::Joint, limits.seed);
        assert_eq!(cache.full_key(&call).unwrap(), CacheKey::new(CODE, &target(), MetricMode::Joint, &limits));
        let other_seed = EvalCache::key(CODE, &target(), MetricMode::Joint, limits.seed + 1);
        assert!(matches!(cache.full_key(&other_seed), Err(CacheEntryError::WrongLimits { .. })));
    }

    fn report() -> EvalReport {
        EvalReport {
            split: Split::Eth,
            part: Part::Test,
            metric: MetricMode::Joint,
            seed: 3,
            scenes: 0,
            agents: 0,
            outcome: Outcome::Failed(trajevo_python::Failure { kind: FailureKind::PythonError, message: "no".into() }),
            groups: Vec::new(),
            seconds: 0.1,
            queue_seconds: 0.0,
            ms_per_scene: None,
            cpu_seconds: None,
            import_cpu_seconds: None,
            wall_seconds: 0.0,
            output: String::new(),
            output_bytes: 0,
            max_rss_kb: 0,
            from_cache: false,
            scene_seconds: Vec::new(),
            scene_cpu_seconds: Vec::new(),
            rounds: 0,
        }
    }

    #[test]
    fn an_entry_is_used_only_under_its_own_key() {
        let dir = tempfile::tempdir().unwrap();
        let cache = EvalCache::new(dir.path(), &Limits::default()).unwrap();
        let a = CacheKey::new(CODE, &target(), MetricMode::Joint, &Limits::default());
        let b = CacheKey::new("x = 1\n", &target(), MetricMode::Joint, &Limits::default());
        assert!(cache.lookup(&a).unwrap().is_none());
        cache.store(&a, &report());
        assert_eq!(cache.lookup(&a).unwrap().unwrap().failure().unwrap().message, "no");
        std::fs::copy(cache.path(&a), cache.path(&b)).unwrap();
        match cache.lookup(&b) {
            Err(CacheEntryError::WrongKey { fields, .. }) => assert_eq!(fields, ["code_sha256"]),
            other => panic!("{other:?}"),
        }
        std::fs::write(cache.path(&b), "{\"report\": 1}").unwrap();
        assert!(matches!(cache.lookup(&b), Err(CacheEntryError::Malformed { .. })));
        // The evaluator's path ignores it too.
        assert!(cache.get(&EvalCache::key("x = 1\n", &target(), MetricMode::Joint, 3)).is_none());
    }

    fn temps(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp"))
            .collect();
        names.sort();
        names
    }

    /// Issue 23, 10: an entry that cannot be stored (here its rename fails: a folder is in the way)
    /// leaves no temp file behind.
    #[test]
    fn a_failed_store_leaves_no_temp_file() {
        let dir = tempfile::tempdir().unwrap();
        let cache = EvalCache::new(dir.path(), &Limits::default()).unwrap();
        let key = CacheKey::new(CODE, &target(), MetricMode::Joint, &Limits::default());
        std::fs::create_dir(cache.path(&key)).unwrap();
        cache.store(&key, &report());
        assert_eq!(temps(dir.path()), Vec::<String>::new());
    }

    /// Temp files of writers that are gone (a pid that no longer runs, or an hour old) are removed
    /// when a cache opens the folder; a live writer's is left.
    #[test]
    fn stale_temp_files_go_and_a_live_writers_stays() {
        let dir = tempfile::tempdir().unwrap();
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let me = std::process::id();
        let touch = |name: &str| std::fs::write(dir.path().join(name), b"{").unwrap();
        touch(&format!("a.json.{dead}.tmp"));
        touch(&format!("b.json.{me}.tmp"));
        touch(&format!("c.json.{me}.tmp"));
        let old = std::time::SystemTime::now() - Duration::from_secs(7200);
        std::fs::File::options()
            .write(true)
            .open(dir.path().join(format!("c.json.{me}.tmp")))
            .unwrap()
            .set_modified(old)
            .unwrap();
        EvalCache::new(dir.path(), &Limits::default()).unwrap();
        assert_eq!(temps(dir.path()), [format!("b.json.{me}.tmp")]);
    }

    #[test]
    fn outcomes_that_may_change_are_not_stored() {
        let dir = tempfile::tempdir().unwrap();
        let cache = EvalCache::new(dir.path(), &Limits::default()).unwrap();
        let key = CacheKey::new(CODE, &target(), MetricMode::Joint, &Limits::default());
        let mut timed_out = report();
        timed_out.outcome =
            Outcome::Failed(trajevo_python::Failure { kind: FailureKind::Timeout, message: "slow".into() });
        cache.store(&key, &timed_out);
        assert!(cache.lookup(&key).unwrap().is_none());
    }
}
