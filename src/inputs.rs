//! Which image files a run reads: a folder, a glob, or a text file listing paths.
//!
//! Folders and globs are sorted naturally (`2.png` before `10.png`); a list keeps its order.

use std::cmp::Ordering;
use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// Extensions read from folders and globs (case-insensitive).
pub const EXTENSIONS: [&str; 3] = ["jpg", "jpeg", "png"];

fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| EXTENSIONS.iter().any(|x| x.eq_ignore_ascii_case(e)))
}

/// Natural order: runs of digits compare as numbers, the rest bytewise.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (mut a, mut b) = (a.as_bytes(), b.as_bytes());
    loop {
        match (a.first(), b.first()) {
            (None, None) => return Ordering::Equal,
            (None, _) => return Ordering::Less,
            (_, None) => return Ordering::Greater,
            (Some(x), Some(y)) if x.is_ascii_digit() && y.is_ascii_digit() => {
                let da = a.iter().take_while(|c| c.is_ascii_digit()).count();
                let db = b.iter().take_while(|c| c.is_ascii_digit()).count();
                let (na, nb) = (trim_zeros(&a[..da]), trim_zeros(&b[..db]));
                let ord = na
                    .len()
                    .cmp(&nb.len())
                    .then_with(|| na.cmp(nb))
                    .then_with(|| da.cmp(&db));
                if ord != Ordering::Equal {
                    return ord;
                }
                a = &a[da..];
                b = &b[db..];
            }
            (Some(x), Some(y)) => {
                if x != y {
                    return x.cmp(y);
                }
                a = &a[1..];
                b = &b[1..];
            }
        }
    }
}

fn trim_zeros(d: &[u8]) -> &[u8] {
    let n = d.iter().take_while(|c| **c == b'0').count();
    &d[n.min(d.len().saturating_sub(1))..]
}

fn sort_natural(paths: &mut [PathBuf]) {
    paths.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
}

/// `*` (any run) and `?` (one character) over a file name.
fn glob_match(pattern: &[u8], name: &[u8]) -> bool {
    match (pattern.first(), name.first()) {
        (None, None) => true,
        (Some(b'*'), _) => {
            glob_match(&pattern[1..], name) || (!name.is_empty() && glob_match(pattern, &name[1..]))
        }
        (Some(b'?'), Some(_)) => glob_match(&pattern[1..], &name[1..]),
        (Some(p), Some(n)) if p == n => glob_match(&pattern[1..], &name[1..]),
        _ => false,
    }
}

fn read_dir_sorted(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut out = Vec::new();
    for e in entries {
        let e = e.map_err(|e| Error::io(dir, e))?;
        let p = e.path();
        if p.is_file() {
            out.push(p);
        }
    }
    sort_natural(&mut out);
    Ok(out)
}

/// The image files named by `input`, in sequence order.
pub fn list(input: &Path) -> Result<Vec<PathBuf>> {
    let text = input.to_string_lossy();
    if text.contains(['*', '?']) {
        let name = input
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let dir = input
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        if dir.to_string_lossy().contains(['*', '?']) {
            return Err(Error::Invalid(format!(
                "{text}: wildcards are only supported in the file name"
            )));
        }
        let files: Vec<PathBuf> = read_dir_sorted(dir)?
            .into_iter()
            .filter(|p| {
                p.file_name()
                    .is_some_and(|n| glob_match(name.as_bytes(), n.as_encoded_bytes()))
            })
            .collect();
        if files.is_empty() {
            return Err(Error::Invalid(format!("{text}: no file matches")));
        }
        return Ok(files);
    }
    if input.is_dir() {
        let all = read_dir_sorted(input)?;
        let files: Vec<PathBuf> = all.iter().filter(|p| is_image(p)).cloned().collect();
        if files.is_empty() {
            let what = if all.is_empty() {
                "is empty"
            } else {
                "has no .jpg, .jpeg or .png files"
            };
            return Err(Error::Invalid(format!(
                "{}: the folder {what}",
                input.display()
            )));
        }
        return Ok(files);
    }
    if input.is_file() && !is_image(input) {
        // A list: one path per line, relative to the list's folder; blank lines and # comments skipped.
        let body = std::fs::read_to_string(input).map_err(|e| Error::io(input, e))?;
        let base = input.parent().unwrap_or(Path::new("."));
        let files: Vec<PathBuf> = body
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'))
            .map(|l| base.join(l))
            .collect();
        if files.is_empty() {
            return Err(Error::Invalid(format!(
                "{}: the list names no files",
                input.display()
            )));
        }
        return Ok(files);
    }
    if input.is_file() {
        return Ok(vec![input.to_path_buf()]);
    }
    // Bad input (exit code 2), not a failed run.
    let what = if input.exists() {
        "not a regular file or a folder"
    } else {
        "no such file or folder"
    };
    Err(Error::Invalid(format!("{}: {what}", input.display())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order() {
        let mut v = vec![
            "10.png", "2.png", "1.png", "a02.png", "a1.png", "b.png", "01.png",
        ];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            v,
            [
                "1.png", "01.png", "2.png", "10.png", "a1.png", "a02.png", "b.png"
            ]
        );
    }

    #[test]
    fn globs() {
        assert!(glob_match(b"*.png", b"frame_001.png"));
        assert!(glob_match(b"frame_??1.*", b"frame_001.png"));
        assert!(!glob_match(b"*.png", b"frame.jpg"));
    }

    #[test]
    fn folders_globs_and_lists() {
        let dir = tempfile::tempdir().unwrap();
        for n in ["10.png", "2.PNG", "1.jpg", "notes.txt"] {
            std::fs::write(dir.path().join(n), b"x").unwrap();
        }
        let names = |v: Vec<PathBuf>| {
            v.iter()
                .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
                .collect::<Vec<_>>()
        };
        assert_eq!(
            names(list(dir.path()).unwrap()),
            ["1.jpg", "2.PNG", "10.png"]
        );
        assert_eq!(names(list(&dir.path().join("*.png")).unwrap()), ["10.png"]);
        std::fs::write(
            dir.path().join("list.txt"),
            "# order kept\n10.png\n\n1.jpg\n",
        )
        .unwrap();
        assert_eq!(
            names(list(&dir.path().join("list.txt")).unwrap()),
            ["10.png", "1.jpg"]
        );
        let empty = tempfile::tempdir().unwrap();
        assert!(
            list(empty.path())
                .unwrap_err()
                .to_string()
                .contains("is empty")
        );
        std::fs::write(empty.path().join("a.txt"), "").unwrap();
        assert!(
            list(empty.path())
                .unwrap_err()
                .to_string()
                .contains("no .jpg")
        );
        assert!(
            list(&dir.path().join("absent"))
                .unwrap_err()
                .to_string()
                .contains("no such file")
        );
    }
}
