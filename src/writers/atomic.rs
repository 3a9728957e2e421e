//! Atomic file replacement: write a temp file beside the target, fsync it, rename it over.
//!
//! A reader of an output path therefore sees either the previous complete file or the new
//! complete file, never a half-written one, and a failed write leaves the old file alone.
//! The temp file lives in the target's own directory because `rename` is only atomic within
//! one file system.

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::{Error, Result};

/// Makes temp names unique within the process; the pid makes them unique across processes.
static COUNTER: AtomicU64 = AtomicU64::new(0);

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

/// A uniquely named file in a given directory that is deleted when dropped.
#[derive(Debug)]
pub struct TempFile {
    path: PathBuf,
    file: Option<File>,
}

impl TempFile {
    /// Creates `.<stem>.<pid>.<n>.tmp` in `dir`. The leading dot keeps it out of casual listings.
    pub fn create_in(dir: &Path, stem: &str) -> Result<TempFile> {
        let pid = std::process::id();
        loop {
            let n = COUNTER.fetch_add(1, Ordering::Relaxed);
            let path = dir.join(format!(".{stem}.{pid}.{n}.tmp"));
            // Also readable: the point store reads its body back at finish.
            match OpenOptions::new()
                .read(true)
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(file) => {
                    return Ok(TempFile {
                        path,
                        file: Some(file),
                    });
                }
                // A leftover from a crashed run of a process that had the same pid.
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(Error::io(path, e)),
            }
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn file(&mut self) -> &mut File {
        // Only `into_parts` takes the file out, and it consumes `self`.
        self.file
            .as_mut()
            .expect("TempFile holds its file until consumed")
    }

    /// Hands over the open file and path; the caller becomes responsible for the file on disk.
    fn into_parts(mut self) -> (File, PathBuf) {
        let file = self
            .file
            .take()
            .expect("TempFile holds its file until consumed");
        let path = std::mem::take(&mut self.path);
        (file, path)
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            // Best effort: nothing useful can be done about a failure while dropping.
            let _ = fs::remove_file(&self.path);
        }
    }
}

/// A file that becomes visible at `target` only when [`AtomicFile::commit`] succeeds.
/// Dropping it uncommitted removes the temp file and leaves `target` as it was.
#[derive(Debug)]
pub struct AtomicFile {
    temp: TempFile,
    target: PathBuf,
}

impl AtomicFile {
    pub fn create(target: &Path) -> Result<AtomicFile> {
        let dir = parent_dir(target);
        let stem = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .ok_or_else(|| {
                Error::io(
                    target,
                    io::Error::new(io::ErrorKind::InvalidInput, "no file name"),
                )
            })?;
        let temp = TempFile::create_in(dir, &stem)?;
        Ok(AtomicFile {
            temp,
            target: target.to_path_buf(),
        })
    }

    pub fn target(&self) -> &Path {
        &self.target
    }

    pub fn file(&mut self) -> &mut File {
        self.temp.file()
    }

    /// fsyncs the data, renames the temp file over the target, then fsyncs the directory so
    /// the rename itself survives a power cut.
    pub fn commit(self) -> Result<()> {
        let target = self.target;
        let (file, temp_path) = self.temp.into_parts();
        let result = file
            .sync_all()
            .map_err(|e| Error::io(&target, e))
            .and_then(|()| fs::rename(&temp_path, &target).map_err(|e| Error::io(&target, e)));
        drop(file);
        if result.is_err() {
            let _ = fs::remove_file(&temp_path);
            return result;
        }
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
}
