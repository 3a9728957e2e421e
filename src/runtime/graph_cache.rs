//! The cache folder of a model: graphs ONNX Runtime optimised once for this CPU, and the sha256
//! digests of model files already verified, so that a model opens without redoing either.
//!
//! Most of the time to open a large model goes into ONNX Runtime building its sessions: copying
//! every weight out of the protobuf file, optimising the graph, pre-packing weights. A graph
//! optimised once and saved with its weights in a separate file (ONNX external data, which
//! ONNX Runtime memory-maps) opens with optimisation off and without those copies.
//!
//! An optimised graph is only valid for the runtime, CPU and optimisation level that made it
//! (the `All` level rewrites layouts for the CPU's vector width), so an entry is keyed by the
//! exported graph's sha256, the ONNX Runtime version and build, the CPU's feature flags, the
//! level and this layout's version. An entry is used only while its files are exactly as they
//! were written (same device, inode, size, mtime and ctime: any write through the file system
//! changes the ctime, and nobody can set it back). Anything else — no entry, an entry of another
//! runtime or CPU, files missing or changed, an entry ONNX Runtime refuses — falls back to the
//! exported graph, which is optimised again and the entry rewritten: never a wrong result, at
//! worst the first open's time again. Files are never rewritten in place (ONNX Runtime maps
//! them): each write goes to a new folder, and the small JSON entry naming it is replaced
//! atomically.
//!
//! The digests of the model's own files ([`crate::model::verify::Verified`]) are kept by the
//! same [`Stamp`], so a file that did not change since it was hashed is not hashed again; a
//! changed one always is.
//!
//! Layout: `CACHEDIR.TAG` and a `.gitignore` of `*` (backup tools and git leave the folder
//! alone), `verified.json`, and `graphs/<graph sha256, 16 hex>-<key, 16 hex>.json` naming the
//! folder `graphs/<same>-<random>/` that holds `graph.onnx` and `graph.onnx.data`.

use std::io;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::fs::atomic;
use crate::runtime::Optimization;

/// The layout of an entry; a new one makes every older entry stale.
pub(crate) const FORMAT_VERSION: u32 = 1;

/// A file hashed less than this after its last change may change again within the same
/// timestamp tick (2 s: FAT's granularity; local file systems tick in milliseconds) without its
/// stamp showing it: its digest is not kept, and the next open hashes it again.
pub(crate) const RACY: Duration = Duration::from_secs(2);

/// A folder of the same graph but another key, left by a write that died, is removed after this.
const ABANDONED: Duration = Duration::from_secs(3600);

/// Where the cache folder is.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum CacheLocation {
    /// The user's cache folder: `$XDG_CACHE_HOME/wint3r`, else `~/.cache/wint3r`; none, with a
    /// note, if there is none or it cannot be written. Model directories are never written to:
    /// they may be read-only, shared or under version control, and entries are keyed by
    /// content, so that copies of a model share one.
    #[default]
    Auto,
    /// This folder (created if needed); none, with a note, if it cannot be written.
    Dir(PathBuf),
    /// No cache: every open optimises every graph and hashes every file.
    Off,
}

/// What the cache keeps of a graph: the graph as ONNX Runtime optimised it for this CPU, its
/// weights in a separate file that ONNX Runtime memory-maps (not copied out of the protobuf at
/// each open).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CachedGraph {
    /// No graph: every open optimises the exported graphs (the cache keeps only digests).
    Off,
    /// The optimised graph and its weights (about the exported file's size on disk).
    Mapped,
    /// Also the weights as ONNX Runtime pre-packs them for its matrix kernels, so that an open
    /// maps them instead of packing them again (about twice the exported file's size).
    #[default]
    Prepacked,
}

/// A cache folder that exists and can be written.
#[derive(Clone, Debug)]
pub struct CacheDir {
    root: PathBuf,
}

const CACHEDIR_TAG: &str = "Signature: 8a477f597d28d172789f06886806bc55\n\
     # This file is a cache directory tag created by wint3r: graphs optimised for this CPU.\n\
     # For information about cache directory tags see https://bford.info/cachedir/\n";

impl CacheDir {
    /// The cache folder `location` names, and a note for the user when one was asked for and
    /// none can be used (the model then opens without it).
    pub fn resolve(location: &CacheLocation) -> (Option<CacheDir>, Option<String>) {
        let dir = match location {
            CacheLocation::Off => return (None, None),
            CacheLocation::Dir(d) => d.clone(),
            CacheLocation::Auto => match user_cache_dir() {
                Some(d) => d,
                None => {
                    return (
                        None,
                        Some(
                            "no cache folder: neither $XDG_CACHE_HOME nor $HOME is set (nor a \
                             home folder in the user database); the model opens without its \
                             optimised graphs (--cache-dir DIR names one)"
                                .into(),
                        ),
                    );
                }
            },
        };
        match CacheDir::prepare(&dir) {
            Ok(c) => (Some(c), None),
            Err(e) => (
                None,
                Some(format!(
                    "cache folder {}: {e}; the model opens without its optimised graphs \
                     (--cache-dir DIR names another, --no-cache opens without)",
                    dir.display()
                )),
            ),
        }
    }

    /// Creates the folder and its marks, and checks it can be written.
    pub fn prepare(root: &Path) -> Result<CacheDir, String> {
        std::fs::create_dir_all(root.join("graphs")).map_err(|e| e.to_string())?;
        for (name, text) in [("CACHEDIR.TAG", CACHEDIR_TAG), (".gitignore", "*\n")] {
            let p = root.join(name);
            if !p.exists() {
                atomic::write_bytes(&p, text.as_bytes()).map_err(|e| e.to_string())?;
            }
        }
        // The marks may predate a loss of write permission.
        tempfile::tempfile_in(root).map_err(|e| format!("cannot write there: {e}"))?;
        Ok(CacheDir { root: root.into() })
    }

    pub fn path(&self) -> &Path {
        &self.root
    }

    fn graphs(&self) -> PathBuf {
        self.root.join("graphs")
    }

    fn entry_path(&self, key: &Key) -> PathBuf {
        self.graphs().join(format!("{}.json", key.stem()))
    }

    /// What the cache holds for `key`.
    pub fn lookup(&self, key: &Key) -> Lookup {
        let path = self.entry_path(key);
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                return if self.others(key).is_empty() {
                    Lookup::Miss
                } else {
                    Lookup::Stale
                };
            }
            Err(e) => return Lookup::Corrupt(format!("{}: {e}", path.display())),
        };
        let entry: Entry = match serde_json::from_slice(&bytes) {
            Ok(e) => e,
            Err(e) => return Lookup::Corrupt(format!("{}: {e}", path.display())),
        };
        if entry.format != ENTRY_FORMAT || entry.version != FORMAT_VERSION || entry.key != *key {
            return Lookup::Stale;
        }
        let Some(dir) = self.entry_dir(key, &entry.dir) else {
            return Lookup::Corrupt(format!("{}: bad folder name", path.display()));
        };
        let graph = dir.join(GRAPH_FILE);
        let data = dir.join(DATA_FILE);
        for (file, want) in [(&graph, Some(entry.graph)), (&data, entry.data)] {
            let got = Stamp::of(file);
            if got != want {
                let why = match (got, want) {
                    (None, Some(_)) => "is missing",
                    (Some(_), None) => "should not be there",
                    _ => "changed since it was written",
                };
                return Lookup::Corrupt(format!("{} {why}", file.display()));
            }
        }
        Lookup::Hit(graph)
    }

    /// The folder an entry of `key` names, if it is one of this key's.
    fn entry_dir(&self, key: &Key, name: &str) -> Option<PathBuf> {
        let ok = name.starts_with(&format!("{}-", key.stem()))
            && !name.contains(['/', '\\'])
            && name != "."
            && name != "..";
        ok.then(|| self.graphs().join(name))
    }

    /// Names in `graphs/` of the same exported graph under other keys.
    fn others(&self, key: &Key) -> Vec<String> {
        let (prefix, stem) = (format!("{}-", key.graph_prefix()), key.stem());
        let Ok(entries) = std::fs::read_dir(self.graphs()) else {
            return Vec::new();
        };
        entries
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&prefix) && !n.starts_with(&stem))
            .collect()
    }

    /// A fresh folder for ONNX Runtime to save `key`'s optimised graph into; it is removed
    /// unless [`Pending::commit`] makes it the entry.
    pub fn begin(&self, key: &Key) -> io::Result<Pending> {
        let dir = tempfile::Builder::new()
            .prefix(&format!("{}-", key.stem()))
            .tempdir_in(self.graphs())?;
        Ok(Pending {
            dir,
            key: key.clone(),
        })
    }

    /// Removes what a new entry of `key` replaces: the same graph's entries under other keys,
    /// and folders of this key that the entry does not name (older writes; those of a write
    /// still under way elsewhere are left alone for [`ABANDONED`]).
    fn clean(&self, key: &Key, keep: &str) {
        let graphs = self.graphs();
        let entry_name = format!("{}.json", key.stem());
        let Ok(entries) = std::fs::read_dir(&graphs) else {
            return;
        };
        let prefix = format!("{}-", key.graph_prefix());
        for e in entries.filter_map(|e| e.ok()) {
            let name = e.file_name().to_string_lossy().into_owned();
            if !name.starts_with(&prefix) || name == keep || name == entry_name {
                continue;
            }
            let path = e.path();
            let same_key = name.starts_with(&key.stem());
            if path.is_dir() {
                let old = e
                    .metadata()
                    .and_then(|m| m.modified())
                    .ok()
                    .and_then(|m| m.elapsed().ok())
                    .is_some_and(|age| age > ABANDONED);
                if !same_key || old {
                    let _ = std::fs::remove_dir_all(&path);
                }
            } else if !same_key {
                let _ = std::fs::remove_file(&path);
            }
        }
    }
}

const ENTRY_FORMAT: &str = "wint3r-optimized-graph";
const GRAPH_FILE: &str = "graph.onnx";
/// The external data ONNX Runtime writes beside the graph (`graph.onnx`), and maps when it loads it.
pub const DATA_FILE: &str = "graph.onnx.data";

#[derive(Serialize, Deserialize)]
struct Entry {
    format: String,
    version: u32,
    key: Key,
    /// The folder in `graphs/` holding the files.
    dir: String,
    graph: Stamp,
    /// None: ONNX Runtime wrote no external data (no weight large enough).
    data: Option<Stamp>,
}

/// What the cache holds for a key.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Lookup {
    /// The optimised graph, as written.
    Hit(PathBuf),
    /// Nothing for this graph.
    Miss,
    /// Entries for this graph, of another runtime, CPU, level or layout version.
    Stale,
    /// An entry for this key whose files are missing, changed or unreadable.
    Corrupt(String),
}

/// An optimised graph being written.
pub struct Pending {
    dir: tempfile::TempDir,
    key: Key,
}

impl Pending {
    /// Where ONNX Runtime is to save the optimised graph.
    pub fn graph_path(&self) -> PathBuf {
        self.dir.path().join(GRAPH_FILE)
    }

    /// Makes what ONNX Runtime saved the entry of its key, replacing any older one.
    pub fn commit(self, cache: &CacheDir) -> Result<(), String> {
        let (graph, data) = (self.graph_path(), self.dir.path().join(DATA_FILE));
        let graph_stamp = Stamp::of(&graph)
            .ok_or_else(|| format!("ONNX Runtime saved no {}", graph.display()))?;
        let data_stamp = Stamp::of(&data);
        let name = self
            .dir
            .path()
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let entry = Entry {
            format: ENTRY_FORMAT.into(),
            version: FORMAT_VERSION,
            key: self.key.clone(),
            dir: name.clone(),
            graph: graph_stamp,
            data: data_stamp,
        };
        let bytes = serde_json::to_vec_pretty(&entry).map_err(|e| e.to_string())?;
        // The files must be durable before an entry names them.
        for f in [&graph, &data] {
            if let Ok(file) = std::fs::File::open(f) {
                file.sync_all()
                    .map_err(|e| format!("{}: {e}", f.display()))?;
            }
        }
        let path = cache.entry_path(&self.key);
        // The folder the entry named before: replaced, so removed (a process that maps it
        // keeps its mapping; one about to open it falls back to the exported graph).
        let replaced = std::fs::read(&path)
            .ok()
            .and_then(|b| serde_json::from_slice::<Entry>(&b).ok())
            .and_then(|old| cache.entry_dir(&self.key, &old.dir));
        let _kept = self.dir.keep();
        if let Err(e) = atomic::write_bytes(&path, &bytes) {
            let _ = std::fs::remove_dir_all(cache.graphs().join(&name));
            return Err(e.to_string());
        }
        if let Some(old) = replaced.filter(|d| d.file_name() != Some(std::ffi::OsStr::new(&name))) {
            let _ = std::fs::remove_dir_all(old);
        }
        cache.clean(&self.key, &name);
        Ok(())
    }
}

/// What an optimised graph depends on.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Key {
    /// The exported graph's sha256 (64 hex digits).
    pub graph_sha256: String,
    /// The loaded library's version and build.
    pub onnxruntime: String,
    /// The architecture and a digest of the CPU's feature flags ([`cpu_signature`]).
    pub cpu: String,
    pub level: String,
    pub weights: CachedGraph,
    pub format: u32,
}

impl Key {
    /// The key of an exported graph with this sha256 under the loaded runtime, on this CPU;
    /// None for a digest that is not 64 hex digits (such a manifest names no real file), or when
    /// no graph is to be kept.
    pub fn new(graph_sha256: &str, level: Optimization, weights: CachedGraph) -> Option<Key> {
        let hex = graph_sha256.len() == 64 && graph_sha256.bytes().all(|b| b.is_ascii_hexdigit());
        (hex && weights != CachedGraph::Off).then(|| Key {
            graph_sha256: graph_sha256.to_ascii_lowercase(),
            onnxruntime: crate::runtime::version(),
            cpu: cpu_signature().to_string(),
            level: format!("{level:?}").to_ascii_lowercase(),
            weights,
            format: FORMAT_VERSION,
        })
    }

    fn graph_prefix(&self) -> &str {
        &self.graph_sha256[..16]
    }

    /// `<graph sha256, 16 hex>-<sha256 of the whole key, 16 hex>`.
    fn stem(&self) -> String {
        let json = serde_json::to_string(self).unwrap_or_default();
        format!(
            "{}-{}",
            self.graph_prefix(),
            &hex(&Sha256::digest(json))[..16]
        )
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The architecture and a digest of the CPU's feature flags as the kernel lists them
/// ([`crate::runtime::cpu::flags`]): ONNX Runtime picks layouts and kernels by these.
pub fn cpu_signature() -> &'static str {
    static SIG: OnceLock<String> = OnceLock::new();
    SIG.get_or_init(|| {
        let digest = hex(&Sha256::digest(
            crate::runtime::cpu::flags().join(" ").as_bytes(),
        ));
        format!("{} {}", std::env::consts::ARCH, &digest[..16])
    })
}

/// A file's identity and last change: equal stamps mean the file was not written to in
/// between (a write, truncate, rename over or chmod changes the ctime).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Stamp {
    len: u64,
    dev: u64,
    ino: u64,
    /// Seconds and nanoseconds since the epoch.
    mtime: (i64, i64),
    ctime: (i64, i64),
}

impl Stamp {
    /// The stamp of a regular file; None if it is not one, or off Unix (nothing is cached).
    pub fn of(path: &Path) -> Option<Stamp> {
        #[cfg(unix)]
        {
            use std::os::unix::fs::MetadataExt;
            let m = std::fs::metadata(path).ok().filter(|m| m.is_file())?;
            Some(Stamp {
                len: m.len(),
                dev: m.dev(),
                ino: m.ino(),
                mtime: (m.mtime(), m.mtime_nsec()),
                ctime: (m.ctime(), m.ctime_nsec()),
            })
        }
        #[cfg(not(unix))]
        {
            let _ = path;
            None
        }
    }

    /// Whether the file last changed at least [`RACY`] before `t`.
    pub(crate) fn settled_before(&self, t: (i64, i64)) -> bool {
        let last = self.mtime.max(self.ctime);
        let margin = RACY.as_secs() as i64;
        (last.0.saturating_add(margin), last.1) <= t
    }
}

pub(crate) fn now() -> (i64, i64) {
    let d = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default();
    (
        i64::try_from(d.as_secs()).unwrap_or(i64::MAX),
        i64::from(d.subsec_nanos()),
    )
}

/// The user's cache folder for wint3r: `$XDG_CACHE_HOME/wint3r`, else `~/.cache/wint3r` (the
/// home folder from `$HOME`, else the user database); none where that is not an absolute path.
fn user_cache_dir() -> Option<PathBuf> {
    dirs::cache_dir()
        .filter(|c| c.is_absolute())
        .map(|c| c.join("wint3r"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(sha: &str) -> Key {
        Key {
            graph_sha256: sha.into(),
            onnxruntime: "1.31.1 (commit x)".into(),
            cpu: "x86_64 0123".into(),
            level: "all".into(),
            weights: CachedGraph::Prepacked,
            format: FORMAT_VERSION,
        }
    }

    const SHA_A: &str = "aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa";

    /// Writes what ONNX Runtime would: a graph and its data.
    fn write_entry(cache: &CacheDir, k: &Key, body: &[u8]) -> PathBuf {
        let p = cache.begin(k).unwrap();
        let g = p.graph_path();
        std::fs::write(&g, body).unwrap();
        std::fs::write(g.with_file_name(DATA_FILE), b"weights").unwrap();
        p.commit(cache).unwrap();
        match cache.lookup(k) {
            Lookup::Hit(path) => path,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn key_needs_a_real_digest() {
        let p = CachedGraph::Prepacked;
        assert!(Key::new("0", Optimization::All, p).is_none());
        assert!(Key::new(&"g".repeat(64), Optimization::All, p).is_none());
        assert!(Key::new(SHA_A, Optimization::All, CachedGraph::Off).is_none());
        let k = Key::new(&SHA_A.to_uppercase(), Optimization::All, p).unwrap();
        assert_eq!(k.graph_sha256, SHA_A);
        assert_eq!(k.level, "all");
        let d = Key::new(SHA_A, Optimization::Disable, p).unwrap();
        let m = Key::new(SHA_A, Optimization::All, CachedGraph::Mapped).unwrap();
        assert_ne!(k.stem(), d.stem());
        assert_ne!(k.stem(), m.stem());
        assert_eq!(k.graph_prefix(), d.graph_prefix());
    }

    #[test]
    fn cpu_signature_names_the_architecture() {
        let s = cpu_signature();
        assert!(s.starts_with(std::env::consts::ARCH), "{s}");
        assert_eq!(s.len(), std::env::consts::ARCH.len() + 17, "{s}");
    }

    #[test]
    fn hit_miss_stale_and_corrupt() {
        let dir = tempfile::tempdir().unwrap();
        let cache = CacheDir::prepare(dir.path()).unwrap();
        let k = key(SHA_A);
        assert_eq!(cache.lookup(&k), Lookup::Miss);
        let graph = write_entry(&cache, &k, b"graph");
        assert_eq!(std::fs::read(&graph).unwrap(), b"graph");

        // Another runtime: stale until its own entry is written, which removes the old one.
        let mut other = k.clone();
        other.onnxruntime = "1.32.0 (commit y)".into();
        assert_eq!(cache.lookup(&other), Lookup::Stale);
        let graph2 = write_entry(&cache, &other, b"graph 2");
        assert!(!graph.exists(), "the stale entry's files are removed");
        assert_eq!(cache.lookup(&k), Lookup::Stale);

        // Changed in place (even to the same length): not used.
        std::fs::write(&graph2, b"graph 3").unwrap();
        assert!(matches!(cache.lookup(&other), Lookup::Corrupt(why) if why.contains("changed")));
        // Rewritten: used again, and the folder it replaces is gone.
        let graph3 = write_entry(&cache, &other, b"graph 4");
        assert!(!graph2.exists());
        std::fs::remove_file(graph3.with_file_name(DATA_FILE)).unwrap();
        assert!(matches!(cache.lookup(&other), Lookup::Corrupt(why) if why.contains("missing")));
        // An entry that is not JSON, or whose key is not the one asked for.
        let entry = cache.entry_path(&other);
        std::fs::write(&entry, b"{not json").unwrap();
        assert!(matches!(cache.lookup(&other), Lookup::Corrupt(_)));
        write_entry(&cache, &other, b"graph 5");
        let text = std::fs::read_to_string(&entry).unwrap();
        std::fs::write(&entry, text.replace("1.32.0", "1.33.0")).unwrap();
        assert_eq!(cache.lookup(&other), Lookup::Stale);
        // A folder name that leaves graphs/.
        let text = text.replace(&format!("\"dir\": \"{}", other.stem()), "\"dir\": \"../x");
        std::fs::write(&entry, text).unwrap();
        assert!(matches!(cache.lookup(&other), Lookup::Corrupt(why) if why.contains("folder")));
    }

    #[test]
    fn an_uncommitted_write_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let cache = CacheDir::prepare(dir.path()).unwrap();
        let k = key(SHA_A);
        {
            let p = cache.begin(&k).unwrap();
            std::fs::write(p.graph_path(), b"half").unwrap();
        }
        assert_eq!(cache.lookup(&k), Lookup::Miss);
        assert_eq!(std::fs::read_dir(cache.graphs()).unwrap().count(), 0);
        // ONNX Runtime saved nothing: no entry.
        let p = cache.begin(&k).unwrap();
        assert!(p.commit(&cache).is_err());
        assert_eq!(cache.lookup(&k), Lookup::Miss);
    }

    #[test]
    fn prepare_marks_the_folder_for_git_and_backups() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("a/b");
        let cache = CacheDir::prepare(&root).unwrap();
        assert_eq!(cache.path(), root);
        let tag = std::fs::read_to_string(root.join("CACHEDIR.TAG")).unwrap();
        assert!(tag.starts_with("Signature: 8a477f597d28d172789f06886806bc55"));
        assert_eq!(
            std::fs::read_to_string(root.join(".gitignore")).unwrap(),
            "*\n"
        );
    }

    #[test]
    fn resolve_says_why_a_folder_cannot_be_used() {
        let dir = tempfile::tempdir().unwrap();
        let (c, note) = CacheDir::resolve(&CacheLocation::Off);
        assert!(c.is_none() && note.is_none());
        let want = dir.path().join("c");
        let (c, note) = CacheDir::resolve(&CacheLocation::Dir(want.clone()));
        assert_eq!(c.unwrap().path(), want);
        assert!(note.is_none());
        // A file where the folder should be.
        let file = dir.path().join("f");
        std::fs::write(&file, b"x").unwrap();
        let (c, note) = CacheDir::resolve(&CacheLocation::Dir(file.clone()));
        assert!(c.is_none());
        assert!(note.unwrap().contains(&file.display().to_string()));
    }

    #[test]
    fn settled_means_older_than_the_margin() {
        let s = Stamp {
            len: 1,
            dev: 1,
            ino: 1,
            mtime: (100, 0),
            ctime: (101, 5),
        };
        assert!(s.settled_before((103, 5)));
        assert!(!s.settled_before((103, 4)));
        assert!(!s.settled_before((102, 0)));
    }
}
