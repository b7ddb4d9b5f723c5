//! One writer per folder: an exclusive `flock` on `<folder>/lock`, held for the life of the process
//! that writes the folder (`run`, `resume`, `sweep`). The kernel releases it when the process ends,
//! however it ends, so the lock and not the file is the truth: a file left by a killed process is
//! harmless. The file names the holder, so that a refusal can say who it is.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

use crate::EvolveError;

pub const LOCK_FILE: &str = "lock";

/// Who holds a lock, as its file records it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Holder {
    pub pid: u32,
    pub host: String,
    pub since: String,
    pub command: String,
}

impl std::fmt::Display for Holder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "pid {} on host {} since {} (trajevo-rs {})", self.pid, self.host, self.since, self.command)
    }
}

/// A held lock; released when dropped (or when the process ends).
#[derive(Debug)]
pub struct FolderLock {
    _file: File,
    pub path: PathBuf,
}

impl FolderLock {
    /// Takes the lock of `dir` for `command`, or says who holds it ([`EvolveError::Busy`]).
    pub fn acquire(dir: &Path, command: &str) -> Result<FolderLock, EvolveError> {
        let path = dir.join(LOCK_FILE);
        let io = |e| EvolveError::io(&path, e);
        let mut file =
            OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(io)?;
        // SAFETY: flock on a descriptor this function owns.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let err = std::io::Error::last_os_error();
            if err.raw_os_error() != Some(libc::EWOULDBLOCK) {
                return Err(io(err));
            }
            let mut text = String::new();
            let _ = file.read_to_string(&mut text);
            let holder = serde_json::from_str::<Holder>(&text)
                .map(|h| h.to_string())
                .unwrap_or_else(|_| "another process (it has not said who yet)".into());
            return Err(EvolveError::Busy { path: dir.to_path_buf(), holder });
        }
        let holder = Holder {
            pid: std::process::id(),
            host: hostname(),
            since: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
            command: command.to_string(),
        };
        let text = serde_json::to_string(&holder).expect("a holder serialises") + "\n";
        file.set_len(0)
            .and_then(|_| file.seek(SeekFrom::Start(0)))
            .and_then(|_| file.write_all(text.as_bytes()))
            .map_err(io)?;
        Ok(FolderLock { _file: file, path })
    }
}

impl FolderLock {
    /// The lock of `dir` if no one holds it, taken without writing a holder (`Ok(None)`: it is held;
    /// `NotFound`: `dir` has no lock file). For telling whether a folder's writer is gone.
    pub(crate) fn take_if_free(dir: &Path) -> std::io::Result<Option<FolderLock>> {
        let path = dir.join(LOCK_FILE);
        let file = OpenOptions::new().read(true).open(&path)?;
        // SAFETY: flock on a descriptor this function owns.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let err = std::io::Error::last_os_error();
            return if err.raw_os_error() == Some(libc::EWOULDBLOCK) { Ok(None) } else { Err(err) };
        }
        Ok(Some(FolderLock { _file: file, path }))
    }
}

pub(crate) fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is writable for its length.
    if unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } != 0 {
        return "?".into();
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_is_refused_with_its_holder_and_a_released_one_is_taken() {
        let dir = tempfile::tempdir().unwrap();
        let first = FolderLock::acquire(dir.path(), "run").unwrap();
        // flock locks belong to the open file: a second open, even in this process, is refused.
        match FolderLock::acquire(dir.path(), "resume") {
            Err(EvolveError::Busy { holder, .. }) => {
                assert!(holder.contains(&format!("pid {}", std::process::id())) && holder.contains("trajevo-rs run"))
            }
            other => panic!("{other:?}"),
        }
        drop(first);
        // The file stays behind; its lock is free.
        assert!(dir.path().join(LOCK_FILE).is_file());
        FolderLock::acquire(dir.path(), "resume").unwrap();
    }
}
