//! A path as the file system will take it, to compare two paths that name the same place
//! differently (relative, `.`, `..`, symlinks), whether or not all of it exists yet.

use std::path::{Component, Path, PathBuf};

/// `p` absolute, with symlinks, `.` and `..` resolved as far as it exists, and the rest taken as
/// written (`..` dropping the name before it, as creating the folders would).
pub fn resolve(p: &Path) -> PathBuf {
    let abs = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let mut r = PathBuf::new();
    for c in abs.components() {
        match c {
            Component::CurDir => {}
            // `r` has no symlink left where it exists, so dropping its last name is `..`.
            Component::ParentDir => {
                r.pop();
            }
            other => {
                r.push(other);
                if let Ok(real) = r.canonicalize() {
                    r = real;
                }
            }
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spellings_of_one_place_resolve_alike() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().canonicalize().unwrap();
        std::fs::create_dir_all(d.join("a/b")).unwrap();
        std::os::unix::fs::symlink(d.join("a/b"), d.join("link")).unwrap();
        assert_eq!(resolve(&d.join("link/../b/./new/x")), d.join("a/b/new/x"));
        assert_eq!(resolve(&d.join("a/new/../b")), d.join("a/b"));
        assert_eq!(resolve(&d.join("link")), d.join("a/b"));
    }
}
