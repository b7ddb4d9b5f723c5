use std::path::{Path, PathBuf};

use futures_util::StreamExt;

use crate::manifest::{sha256_file, sha256_hex};
use crate::{DataError, Manifest, ManifestEntry};

/// Progress of [`fetch`], for a progress bar.
#[derive(Debug, Clone)]
pub enum FetchEvent {
    /// A file is already present with the right checksum.
    Present {
        path: String,
    },
    Downloaded {
        path: String,
        bytes: u64,
    },
    Failed {
        path: String,
        message: String,
    },
}

/// What [`fetch`] did.
#[derive(Debug, Default)]
pub struct FetchReport {
    pub present: usize,
    pub downloaded: usize,
    pub failed: Vec<DataError>,
}

/// Where a manifest path lives under the pinned public copy: ETH-UCY files sit at
/// `<scene>/<part>/<file>` (no `eth_ucy/` prefix), SDD at `sdd/test/<file>`.
fn url_for(base_url: &str, entry: &ManifestEntry) -> String {
    let rel = entry.path.strip_prefix("eth_ucy/").unwrap_or(&entry.path);
    format!("{}/{}", base_url.trim_end_matches('/'), rel)
}

/// Downloads every file of `manifest` that is missing or wrong under `dest`, verifying each sha256
/// before it is moved into place (a file with a wrong checksum is not kept). Files are fetched
/// four at a time; failures are collected, not fatal, so one bad file does not hide the others.
pub async fn fetch(
    base_url: &str,
    manifest: &Manifest,
    dest: &Path,
    mut on_event: impl FnMut(FetchEvent),
) -> Result<FetchReport, DataError> {
    let client = reqwest::Client::builder()
        .timeout(std::time::Duration::from_secs(120))
        .build()
        .map_err(|e| DataError::Download { url: base_url.to_string(), message: e.to_string() })?;
    let mut report = FetchReport::default();
    let jobs = manifest.entries.iter().map(|entry| {
        let client = &client;
        async move { (entry, fetch_one(client, base_url, entry, dest).await) }
    });
    let mut results = futures_util::stream::iter(jobs).buffer_unordered(4);
    while let Some((entry, result)) = results.next().await {
        let path = entry.path.clone();
        match result {
            Ok(None) => {
                report.present += 1;
                on_event(FetchEvent::Present { path });
            }
            Ok(Some(bytes)) => {
                report.downloaded += 1;
                on_event(FetchEvent::Downloaded { path, bytes });
            }
            Err(err) => {
                on_event(FetchEvent::Failed { path, message: err.to_string() });
                report.failed.push(err);
            }
        }
    }
    Ok(report)
}

/// `Ok(None)` when the file was already there and correct, else the number of bytes downloaded.
async fn fetch_one(
    client: &reqwest::Client,
    base_url: &str,
    entry: &ManifestEntry,
    dest: &Path,
) -> Result<Option<u64>, DataError> {
    let target = dest.join(&entry.path);
    let io = |path: &PathBuf, source| DataError::Io { path: path.clone(), source };
    if sha256_file(&target)?.as_deref() == Some(entry.sha256.as_str()) {
        return Ok(None);
    }
    let url = url_for(base_url, entry);
    let failed = |message: String| DataError::Download { url: url.clone(), message };
    let response = client.get(&url).send().await.map_err(|e| failed(e.to_string()))?;
    let status = response.status();
    if !status.is_success() {
        return Err(failed(format!("HTTP {status}")));
    }
    let body = response.bytes().await.map_err(|e| failed(e.to_string()))?;
    let actual = sha256_hex(&body);
    if actual != entry.sha256 {
        return Err(DataError::Checksum { path: target, expected: entry.sha256.clone(), actual });
    }
    let parent = target.parent().expect("manifest paths have a folder");
    tokio::fs::create_dir_all(parent).await.map_err(|e| io(&parent.to_path_buf(), e))?;
    // Write then rename, so an interrupted download never leaves a truncated file in place.
    let partial = target.with_extension("txt.partial");
    tokio::fs::write(&partial, &body).await.map_err(|e| io(&partial, e))?;
    tokio::fs::rename(&partial, &target).await.map_err(|e| io(&target, e))?;
    Ok(Some(body.len() as u64))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_follow_the_upstream_layout() {
        let e = |p: &str| ManifestEntry { path: p.into(), sha256: String::new() };
        assert_eq!(
            url_for("https://h/datasets/", &e("eth_ucy/eth/test/biwi_eth.txt")),
            "https://h/datasets/eth/test/biwi_eth.txt"
        );
        assert_eq!(
            url_for("https://h/datasets", &e("sdd/test/coupa_3.txt")),
            "https://h/datasets/sdd/test/coupa_3.txt"
        );
    }
}
