use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use sha2::{Digest, Sha256};
use trajevo_metrics::MetricMode;
use trajevo_python::FailureKind;

use crate::{EvalReport, EvalTarget};

/// Changes whenever an evaluation of the same code could give another result (runner, kernel,
/// protocol): cached results of other versions are never used.
pub const EVALUATOR_VERSION: &str = concat!("trajevo-eval ", env!("CARGO_PKG_VERSION"), " protocol 1");

/// A hash that ignores what cannot change behaviour: trailing spaces, blank lines, comment-only lines.
pub fn code_hash(code: &str) -> String {
    let normal: Vec<&str> =
        code.lines().map(str::trim_end).filter(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#')).collect();
    hex(&Sha256::digest(normal.join("\n").as_bytes())[..8])
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Evaluation results on disk, one JSON file per (normalised code, scenes, split and part, metric,
/// seed, evaluator version): an identical candidate is scored once, across runs sharing the folder.
#[derive(Debug, Clone)]
pub struct EvalCache {
    dir: PathBuf,
}

impl EvalCache {
    pub fn new(dir: &Path) -> std::io::Result<EvalCache> {
        std::fs::create_dir_all(dir)?;
        Ok(EvalCache { dir: dir.to_path_buf() })
    }

    pub fn key(code: &str, target: &EvalTarget, mode: MetricMode, seed: u32) -> String {
        let text = format!(
            "{EVALUATOR_VERSION}\n{}\n{}/{}\n{mode}\n{seed}\n{}",
            code_hash(code),
            target.split,
            target.part,
            target.fingerprint()
        );
        hex(&Sha256::digest(text.as_bytes())[..16])
    }

    pub fn get(&self, key: &str) -> Option<EvalReport> {
        let text = std::fs::read_to_string(self.dir.join(format!("{key}.json"))).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// Stores deterministic outcomes only: a timeout, a memory or CPU limit, a crash or a lost worker
    /// may come out differently next time.
    pub fn put(&self, key: &str, report: &EvalReport) {
        let deterministic = match &report.failure {
            None => true,
            Some(f) => matches!(
                f.kind,
                FailureKind::SyntaxError
                    | FailureKind::NoFunction
                    | FailureKind::ImportError
                    | FailureKind::PythonError
                    | FailureKind::BadOutput
                    | FailureKind::NonFinite
            ),
        };
        if !deterministic {
            return;
        }
        let path = self.dir.join(format!("{key}.json"));
        let tmp = self.dir.join(format!("{key}.json.{}.tmp", std::process::id()));
        if std::fs::write(&tmp, serde_json::to_vec(report).expect("report serialises")).is_ok() {
            let _ = std::fs::rename(&tmp, &path);
        }
    }
}

/// The fingerprint of a target's scenes, computed once.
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
        hex(&h.finalize()[..16])
    })
    .clone()
}
