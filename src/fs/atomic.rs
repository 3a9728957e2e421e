//! Atomic file replacement: write a temp file beside the target, fsync it, rename it over.
//!
//! A reader of an output path therefore sees either the previous complete file or the new
//! complete file, never a half-written one, and a failed write leaves the old file alone.
//! The temp file lives in the target's own directory because `rename` is only atomic within
//! one file system; `tempfile` names it uniquely and removes it unless it is persisted.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

use tempfile::NamedTempFile;

use crate::{Error, Result};

/// Writes `bytes` to `path` atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_with(path, |w| w.write_all(bytes))
}

/// Writes `path` atomically from a closure that fills a buffered writer. If the closure fails,
/// the temp file is removed and whatever was at `path` before is left untouched.
pub fn write_with<F>(path: &Path, fill: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<&mut File>) -> io::Result<()>,
{
    let mut file = AtomicFile::create(path)?;
    {
        let mut w = BufWriter::new(file.file());
        fill(&mut w).map_err(|e| Error::io(path, e))?;
        w.flush().map_err(|e| Error::io(path, e))?;
    }
    file.commit()
}

/// A file that becomes visible at `target` only when [`AtomicFile::commit`] succeeds.
/// Dropping it uncommitted removes the temp file and leaves `target` as it was.
#[derive(Debug)]
pub struct AtomicFile {
    temp: NamedTempFile,
    target: PathBuf,
}

impl AtomicFile {
    /// Creates `.<name>.<random>.tmp` beside `target` (the leading dot keeps it out of casual
    /// listings), readable too: the point store reads its body back at finish.
    pub fn create(target: &Path) -> Result<AtomicFile> {
        let name = target.file_name().ok_or_else(|| {
            Error::io(
                target,
                io::Error::new(io::ErrorKind::InvalidInput, "no file name"),
            )
        })?;
        let prefix = format!(".{}.", name.to_string_lossy());
        let mut builder = tempfile::Builder::new();
        builder.prefix(&prefix).suffix(".tmp");
        // The mode a plain `File::create` gives (0o666 less the umask), not tempfile's private
        // 0o600: outputs are for other users and programs to read.
        #[cfg(unix)]
        builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
        let temp = builder
            .tempfile_in(parent_dir(target))
            .map_err(|e| Error::io(target, e))?;
        Ok(AtomicFile {
            temp,
            target: target.to_path_buf(),
        })
    }

    pub fn target(&self) -> &Path {
        &self.target
    }

    pub fn file(&mut self) -> &mut File {
        self.temp.as_file_mut()
    }

    /// fsyncs the data, renames the temp file over the target, then fsyncs the directory so
    /// the rename itself survives a power cut. On failure the temp file is removed.
    pub fn commit(self) -> Result<()> {
        let target = self.target;
        self.temp
            .as_file()
            .sync_all()
            .map_err(|e| Error::io(&target, e))?;
        // A failed rename hands the temp file back inside the error, whose drop removes it.
        self.temp
            .persist(&target)
            .map_err(|e| Error::io(&target, e.error))?;
        sync_dir(parent_dir(&target));
        Ok(())
    }
}

/// The directory a bare file name lives in is the current one.
fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Best effort: some file systems refuse fsync on a directory, and by now the data file is
/// already durable and renamed, so a failure here is not worth failing the write for.
fn sync_dir(dir: &Path) {
    #[cfg(unix)]
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    #[cfg(not(unix))]
    let _ = dir;
}

#[cfg(test)]
mod tests {
    use super::*;

    use std::fs;

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn writes_and_leaves_no_temp_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_bytes(&p, b"one").unwrap();
        write_bytes(&p, b"two").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"two");
        assert_eq!(entries(dir.path()), vec!["a.txt"]);
    }

    #[test]
    fn failed_write_does_not_clobber() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_bytes(&p, b"old").unwrap();
        let err = write_with(&p, |w| {
            w.write_all(b"partial new content")?;
            Err(io::Error::other("disk on fire"))
        })
        .unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("a.txt") && msg.contains("disk on fire"),
            "{msg}"
        );
        assert_eq!(fs::read(&p).unwrap(), b"old");
        assert_eq!(entries(dir.path()), vec!["a.txt"]);
    }

    #[test]
    fn uncommitted_atomic_file_is_removed() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("b.bin");
        {
            let mut f = AtomicFile::create(&p).unwrap();
            f.file().write_all(b"x").unwrap();
            assert_eq!(entries(dir.path()).len(), 1);
        }
        assert!(entries(dir.path()).is_empty());
    }

    #[test]
    fn missing_directory_names_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("nope").join("c.txt");
        let err = write_bytes(&p, b"x").unwrap_err();
        assert!(err.to_string().contains("nope"), "{err}");
    }

    #[test]
    fn temp_file_is_hidden_beside_the_target() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.ply");
        let f = AtomicFile::create(&p).unwrap();
        let names = entries(dir.path());
        assert_eq!(names.len(), 1);
        assert!(
            names[0].starts_with(".d.ply.") && names[0].ends_with(".tmp"),
            "{names:?}"
        );
        f.commit().unwrap();
        assert_eq!(entries(dir.path()), vec!["d.ply"]);
    }

    /// Outputs get the mode a plain `File::create` would give them, not a private 0o600.
    #[cfg(unix)]
    #[test]
    fn output_mode_follows_the_umask_like_file_create() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let (ours, plain) = (dir.path().join("a"), dir.path().join("b"));
        write_bytes(&ours, b"x").unwrap();
        fs::write(&plain, b"x").unwrap();
        let mode = |p: &Path| fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&ours), mode(&plain));
        assert_ne!(
            mode(&ours),
            0o600,
            "the test needs a umask that leaves group/other read"
        );
    }

    #[test]
    fn failed_rename_removes_the_temp_file() {
        let dir = tempfile::tempdir().unwrap();
        // A non-empty directory at the target: rename(2) over it fails.
        let p = dir.path().join("taken");
        fs::create_dir(&p).unwrap();
        fs::write(p.join("inner"), b"x").unwrap();
        let err = write_bytes(&p, b"new").unwrap_err();
        assert!(err.to_string().contains("taken"), "{err}");
        assert_eq!(entries(dir.path()), vec!["taken"]);
    }
}
