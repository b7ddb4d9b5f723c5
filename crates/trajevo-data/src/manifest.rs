use std::io::Read;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::DataError;

/// One file of the benchmark: its path relative to the data folder and its sha256 (lowercase hex).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ManifestEntry {
    pub path: String,
    pub sha256: String,
}

/// The checksum list of the benchmark files, in `sha256sum` format (`<hex>  <path>` per line).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Manifest {
    pub entries: Vec<ManifestEntry>,
}

/// What [`Manifest::verify`] found for one file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FileStatus {
    Ok,
    Missing,
    Mismatch { actual: String },
}

/// The manifest committed in the repository's `data/` folder, compiled in.
const BUILTIN: &str = include_str!("../../../data/sha256sums.txt");

impl Manifest {
    /// The manifest shipped with this build.
    pub fn builtin() -> Manifest {
        Manifest::parse(BUILTIN, Path::new("data/sha256sums.txt")).expect("the committed manifest parses")
    }

    pub fn parse(text: &str, origin: &Path) -> Result<Manifest, DataError> {
        let mut entries = Vec::new();
        for (index, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let bad = || DataError::BadManifest { path: origin.to_path_buf(), line: index + 1 };
            let (hash, path) = line.split_once(char::is_whitespace).ok_or_else(bad)?;
            let path = path.trim_start().trim_start_matches('*');
            if hash.len() != 64 || !hash.bytes().all(|b| b.is_ascii_hexdigit()) || path.is_empty() {
                return Err(bad());
            }
            // Paths must stay inside the data folder.
            if path.starts_with('/') || path.split('/').any(|c| c == ".." || c.is_empty()) {
                return Err(bad());
            }
            entries.push(ManifestEntry { path: path.to_string(), sha256: hash.to_ascii_lowercase() });
        }
        Ok(Manifest { entries })
    }

    /// Checks every listed file under `root`.
    pub fn verify(&self, root: &Path) -> Result<Vec<(ManifestEntry, FileStatus)>, DataError> {
        self.entries
            .iter()
            .map(|entry| {
                let path = root.join(&entry.path);
                let status = match sha256_file(&path)? {
                    None => FileStatus::Missing,
                    Some(actual) if actual == entry.sha256 => FileStatus::Ok,
                    Some(actual) => FileStatus::Mismatch { actual },
                };
                Ok((entry.clone(), status))
            })
            .collect()
    }
}

pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(digest: &[u8]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// The sha256 (lowercase hex) of a file's bytes; `None` when the file does not exist.
pub fn sha256_file(path: &Path) -> Result<Option<String>, DataError> {
    let io = |source| DataError::Io { path: PathBuf::from(path), source };
    let mut file = match std::fs::File::open(path) {
        Ok(file) => file,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io(e)),
    };
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = file.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(Some(hex(&hasher.finalize())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_manifest_lists_every_benchmark_file() {
        let m = Manifest::builtin();
        assert_eq!(m.entries.len(), 103);
        assert_eq!(m.entries.iter().filter(|e| e.path.starts_with("sdd/test/")).count(), 29);
    }

    #[test]
    fn verify_reports_ok_missing_and_mismatch() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.txt"), b"hello").unwrap();
        std::fs::write(dir.path().join("b.txt"), b"tampered").unwrap();
        let text =
            format!("{}  a.txt\n{}  b.txt\n{}  c.txt\n", sha256_hex(b"hello"), sha256_hex(b"x"), sha256_hex(b"y"));
        let m = Manifest::parse(&text, Path::new("m")).unwrap();
        let statuses: Vec<FileStatus> = m.verify(dir.path()).unwrap().into_iter().map(|(_, s)| s).collect();
        assert_eq!(statuses[0], FileStatus::Ok);
        assert_eq!(statuses[1], FileStatus::Mismatch { actual: sha256_hex(b"tampered") });
        assert_eq!(statuses[2], FileStatus::Missing);
    }

    #[test]
    fn bad_lines_and_escaping_paths_are_rejected() {
        let h = sha256_hex(b"");
        for bad in ["nothash  a.txt".to_string(), format!("{h}  ../etc/passwd"), format!("{h}  /abs"), h.clone()] {
            assert!(
                matches!(Manifest::parse(&bad, Path::new("m")), Err(DataError::BadManifest { line: 1, .. })),
                "{bad}"
            );
        }
    }
}
