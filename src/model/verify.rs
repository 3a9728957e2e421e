//! Checking a model directory's files against its manifest, in one place: the sha256 of each
//! file, the digests remembered for files that did not change since they were hashed
//! (`verified.json` in the cache folder), and the digests the cache of optimised graphs keys
//! each graph by.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::contract::Manifest;
use crate::fs::atomic;
use crate::runtime::graph_cache::{CacheDir, FORMAT_VERSION, Stamp, now};
use crate::{Error, Result};

/// The check of the files' sha256 against the manifest.
#[derive(Clone, Debug, Default, Serialize)]
pub struct HashReport {
    /// `before` the sessions, `while_building` them, or `skipped` (`--skip-hash-check`).
    pub mode: &'static str,
    /// Time spent hashing or looking digests up (it overlaps the builds `while_building`).
    pub seconds: f64,
    /// Files hashed, and files whose digest was remembered from an earlier open of the same,
    /// unchanged file.
    pub hashed: usize,
    pub remembered: usize,
}

/// Checks every file of `manifest` in `dir`, hashing only those `verified` does not remember;
/// the outcome, what it cost, and the new digests for [`Verified::record`].
pub fn check(
    manifest: &Manifest,
    dir: &Path,
    verified: &Verified,
) -> (Result<()>, HashReport, Vec<Hashed>) {
    let t = Instant::now();
    let (mut hashed, mut remembered, mut records) = (0, 0, Vec::new());
    let checked = verify_files(manifest, dir, &mut |p| {
        if let Some(sha) = verified.known(p) {
            remembered += 1;
            return Ok(sha.to_string());
        }
        hashed += 1;
        let (sha, record) = Verified::hash(p)?;
        records.push(record);
        Ok(sha)
    });
    let how = HashReport {
        mode: "",
        seconds: t.elapsed().as_secs_f64(),
        hashed,
        remembered,
    };
    (checked, how, records)
}

/// The digest each graph's optimised copy is keyed by, by graph name: the manifest's where the
/// files are verified (`verify`: a mismatch fails the open), else only one remembered for the
/// file as it is now; for a graph with its weights beside it, one digest of both files'. A graph
/// missing here is opened without the cache.
pub fn cache_digests(
    manifest: &Manifest,
    dir: &Path,
    verified: &Verified,
    verify: bool,
) -> BTreeMap<String, String> {
    let known = |file: &str, sha: &str| {
        if verify {
            Some(sha.to_string())
        } else {
            verified
                .known(&manifest.file(dir, file))
                .map(str::to_string)
        }
    };
    manifest
        .graphs
        .iter()
        .filter_map(|(name, g)| {
            let graph = known(&g.file, &g.sha256)?;
            let sha = match &g.data {
                None => graph,
                Some(d) => joint_sha256(&graph, &known(&d.file, &d.sha256)?),
            };
            Some((name.clone(), sha))
        })
        .collect()
}

/// Checks that every file the manifest names exists and has its sha256, as `digest` gives
/// it (a hash of the file, or one remembered for the file as it is now).
pub fn verify_files(
    manifest: &Manifest,
    dir: &Path,
    digest: &mut dyn FnMut(&Path) -> Result<String>,
) -> Result<()> {
    let path = dir.join("manifest.json");
    let files = std::iter::once((
        "initial_state".to_string(),
        &manifest.initial_state.file,
        &manifest.initial_state.sha256,
    ))
    .chain(manifest.graphs.iter().flat_map(|(n, g)| {
        std::iter::once((format!("graphs.{n}"), &g.file, &g.sha256)).chain(
            g.data
                .iter()
                .map(move |d| (format!("graphs.{n}.data"), &d.file, &d.sha256)),
        )
    }));
    for (field, file, sha) in files {
        let p = manifest.file(dir, file);
        if !p.is_file() {
            return Err(Error::ModelDir {
                dir: dir.into(),
                reason: format!("{field}: {} is missing", p.display()),
            });
        }
        let got = digest(&p)?;
        if &got != sha {
            return Err(Error::Manifest {
                path: path.clone(),
                field: format!("{field}.sha256"),
                expected: sha.clone(),
                found: format!("{got} (of {})", p.display()),
            });
        }
    }
    Ok(())
}

/// One digest of two (a graph's and its data file's): either changing changes it.
pub fn joint_sha256(graph: &str, data: &str) -> String {
    let mut h = Sha256::new();
    h.update(graph.as_bytes());
    h.update(b"+");
    h.update(data.as_bytes());
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

pub fn sha256_file(path: &Path) -> Result<String> {
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(|e| Error::io(path, e))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// The sha256 digests of files already hashed, by their [`Stamp`]: `verified.json`.
#[derive(Debug, Default)]
pub struct Verified {
    /// None: not kept (no cache folder).
    path: Option<PathBuf>,
    files: BTreeMap<String, Known>,
    changed: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct Known {
    sha256: String,
    stamp: Stamp,
}

#[derive(Serialize, Deserialize)]
struct VerifiedFile {
    format: String,
    version: u32,
    files: BTreeMap<String, Known>,
}

const VERIFIED_FORMAT: &str = "wint3r-verified";

/// A digest just computed, for [`Verified::record`].
#[derive(Clone, Debug)]
pub struct Hashed {
    key: String,
    known: Option<Known>,
}

impl Verified {
    /// The digests kept in `cache` (none if there is none, or it is unreadable).
    pub fn load(cache: Option<&CacheDir>) -> Verified {
        let Some(cache) = cache else {
            return Verified::default();
        };
        let path = cache.path().join("verified.json");
        let files = std::fs::read(&path)
            .ok()
            .and_then(|b| serde_json::from_slice::<VerifiedFile>(&b).ok())
            .filter(|f| f.format == VERIFIED_FORMAT && f.version == FORMAT_VERSION)
            .map(|f| f.files)
            .unwrap_or_default();
        Verified {
            path: Some(path),
            files,
            changed: false,
        }
    }

    fn key(path: &Path) -> Option<String> {
        std::fs::canonicalize(path)
            .ok()
            .map(|p| p.to_string_lossy().into_owned())
    }

    /// The digest of `path` if it was hashed and has not changed since.
    pub fn known(&self, path: &Path) -> Option<&str> {
        let k = self.files.get(&Verified::key(path)?)?;
        (Stamp::of(path) == Some(k.stamp)).then_some(k.sha256.as_str())
    }

    /// Hashes `path`; what [`Verified::record`] keeps of it, if the file held still while it
    /// was read and had settled before.
    pub fn hash(path: &Path) -> crate::Result<(String, Hashed)> {
        let started = now();
        let before = Stamp::of(path);
        let sha = sha256_file(path)?;
        let after = Stamp::of(path);
        let known = match (before, after) {
            (Some(b), Some(a)) if a == b && b.settled_before(started) => Some(Known {
                sha256: sha.clone(),
                stamp: b,
            }),
            _ => None,
        };
        let key = Verified::key(path).unwrap_or_default();
        Ok((sha, Hashed { key, known }))
    }

    pub fn record(&mut self, h: Hashed) {
        if self.path.is_none() || h.key.is_empty() {
            return;
        }
        match h.known {
            Some(k) => {
                self.files.insert(h.key, k);
            }
            None => {
                self.files.remove(&h.key);
            }
        }
        self.changed = true;
    }

    /// Writes the digests back if any changed; entries of files gone are dropped. Best effort:
    /// an unwritten file only costs the next open a hash.
    pub fn save(&mut self) {
        let Some(path) = &self.path else { return };
        if !self.changed {
            return;
        }
        self.files.retain(|k, _| Path::new(k).is_file());
        let file = VerifiedFile {
            format: VERIFIED_FORMAT.into(),
            version: FORMAT_VERSION,
            files: std::mem::take(&mut self.files),
        };
        if let Ok(bytes) = serde_json::to_vec_pretty(&file) {
            let _ = atomic::write_bytes(path, &bytes);
        }
        self.files = file.files;
        self.changed = false;
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::runtime::graph_cache::RACY;

    #[test]
    fn a_digest_is_kept_only_for_a_settled_unchanged_file() {
        let dir = tempfile::tempdir().unwrap();
        let cache = CacheDir::prepare(&dir.path().join("c")).unwrap();
        let f = dir.path().join("g.onnx");
        std::fs::write(&f, b"abc").unwrap();
        let mut v = Verified::load(Some(&cache));
        // Just written: hashed, not kept.
        let (sha, h) = Verified::hash(&f).unwrap();
        assert_eq!(
            sha,
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        v.record(h);
        assert_eq!(v.known(&f), None);
        // Settled: kept, and read back by the next open.
        std::thread::sleep(RACY + Duration::from_millis(100));
        let (_, h) = Verified::hash(&f).unwrap();
        v.record(h);
        assert_eq!(v.known(&f), Some(sha.as_str()));
        v.save();
        let mut v = Verified::load(Some(&cache));
        assert_eq!(v.known(&f), Some(sha.as_str()));
        // Any write forgets it, even one that keeps the length and the mtime.
        let mtime = std::fs::metadata(&f).unwrap().modified().unwrap();
        std::fs::write(&f, b"abd").unwrap();
        std::fs::File::options()
            .write(true)
            .open(&f)
            .unwrap()
            .set_modified(mtime)
            .unwrap();
        assert_eq!(v.known(&f), None);
        // Without a cache folder nothing is kept.
        let mut none = Verified::load(None);
        let (_, h) = Verified::hash(&f).unwrap();
        none.record(h);
        none.save();
        assert!(none.files.is_empty());
        v.save();
    }

    #[test]
    fn a_joint_digest_changes_with_either_file() {
        let (a, b) = ("a".repeat(64), "b".repeat(64));
        let j = joint_sha256(&a, &b);
        assert_eq!(j.len(), 64);
        assert_ne!(j, joint_sha256(&b, &a));
        assert_ne!(j, joint_sha256(&a, &a));
        assert_eq!(j, joint_sha256(&a, &b));
    }
}
