//! Which image files a run reads: a folder, a glob, or a text file listing paths.
//!
//! Folders and globs are sorted naturally (`2.png` before `10.png`, folder by folder); a list
//! keeps its order. Globs are the `glob` crate's: `*`, `?`, `[...]` and `**`, in folder names
//! too; what they match is filtered to image names, as a folder's entries are.
//!
//! Every entry named like an image is listed, whatever it is: a dangling symlink or a file that
//! cannot be read reaches the frame loader and fails there as a bad frame (`--on-bad-frame`),
//! rather than silently shortening the sequence and so changing every later pose. Only a
//! folder named like an image, and a picture wint3r itself wrote (an output folder inside the
//! input: [`crate::sources::own_outputs`]), are left out, with a warning for the caller to show.

use std::cmp::Ordering;
use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// Extensions read from folders and globs (case-insensitive).
pub const EXTENSIONS: [&str; 3] = ["jpg", "jpeg", "png"];

/// The images of an input, in sequence order, and what was left out of it.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Listing {
    pub files: Vec<PathBuf>,
    /// One line per entry named like an image but left out (a folder, or what wint3r wrote:
    /// [`crate::sources::own_outputs`]), for stderr.
    pub warnings: Vec<String>,
}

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

/// Natural order component by component, so that a folder's files stay together.
fn path_cmp(a: &Path, b: &Path) -> Ordering {
    let (mut a, mut b) = (a.components(), b.components());
    loop {
        match (a.next(), b.next()) {
            (None, None) => return Ordering::Equal,
            (None, _) => return Ordering::Less,
            (_, None) => return Ordering::Greater,
            (Some(x), Some(y)) => {
                let ord = natural_cmp(
                    &x.as_os_str().to_string_lossy(),
                    &y.as_os_str().to_string_lossy(),
                );
                if ord != Ordering::Equal {
                    return ord;
                }
            }
        }
    }
}

/// Sorts and keeps the image-named paths; a folder among them becomes a warning.
fn images(paths: impl IntoIterator<Item = PathBuf>) -> (Listing, usize) {
    let (mut listing, mut others) = (Listing::default(), 0);
    for p in paths {
        if !is_image(&p) {
            others += 1;
        } else if p.is_dir() {
            listing.warnings.push(format!(
                "{}: a folder, not an image: left out of the sequence",
                p.display()
            ));
        } else {
            listing.files.push(p);
        }
    }
    // What wint3r wrote (an output folder inside the input) is never a frame.
    listing
        .warnings
        .extend(crate::sources::own_outputs::leave_out(&mut listing.files));
    listing.files.sort_by(|a, b| path_cmp(a, b));
    listing.warnings.sort();
    (listing, others)
}

fn folder(dir: &Path) -> Result<Listing> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let paths = entries
        .map(|e| e.map(|e| e.path()).map_err(|e| Error::io(dir, e)))
        .collect::<Result<Vec<_>>>()?;
    let (listing, others) = images(paths);
    if listing.files.is_empty() {
        let what = if others == 0 && listing.warnings.is_empty() {
            "is empty".to_string()
        } else {
            format!("has no .jpg, .jpeg or .png files{}", folders_note(&listing))
        };
        return Err(Error::Invalid(format!(
            "{}: the folder {what}",
            dir.display()
        )));
    }
    Ok(listing)
}

fn folders_note(listing: &Listing) -> String {
    match listing.warnings.len() {
        0 => String::new(),
        n => format!(" ({n} left out: {})", listing.warnings[0]),
    }
}

fn glob(pattern: &str) -> Result<Listing> {
    let matches = glob::glob(pattern)
        .map_err(|e| Error::Invalid(format!("{pattern}: not a valid glob: {e}")))?;
    // A folder the walk cannot read would silently drop its images: an error instead.
    let paths = matches
        .map(|m| m.map_err(|e| Error::io(e.path().to_path_buf(), std::io::Error::from(e))))
        .collect::<Result<Vec<_>>>()?;
    if let Some(p) = crate::sources::names::glob_passes_over(pattern) {
        return Err(Error::Invalid(format!(
            "{}: the name is not UTF-8, which a glob cannot match ({pattern} would pass it over \
             and shorten the sequence): give the folder, or a list of the files",
            p.display()
        )));
    }
    let (listing, others) = images(paths);
    if listing.files.is_empty() {
        let what = if others == 0 && listing.warnings.is_empty() {
            "no file matches".to_string()
        } else {
            format!(
                "no .jpg, .jpeg or .png file matches ({others} other file(s)){}",
                folders_note(&listing)
            )
        };
        return Err(Error::Invalid(format!("{pattern}: {what}")));
    }
    Ok(listing)
}

/// The image files named by `input`, in sequence order. A path that exists is taken as it is
/// (a folder, an image or a list, even if its name holds `*`, `?` or `[`); anything else with
/// those characters is a glob.
pub fn list(input: &Path) -> Result<Listing> {
    if input.is_dir() {
        return folder(input);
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
        return Ok(Listing {
            files,
            warnings: Vec::new(),
        });
    }
    if input.is_file() {
        return Ok(Listing {
            files: vec![input.to_path_buf()],
            warnings: Vec::new(),
        });
    }
    let text = input.to_string_lossy();
    if !input.exists() && text.contains(['*', '?', '[']) {
        return glob(&text);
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

    fn names(l: &Listing, root: &Path) -> Vec<String> {
        l.files
            .iter()
            .map(|p| p.strip_prefix(root).unwrap().to_string_lossy().into_owned())
            .collect()
    }

    fn touch(root: &Path, names: &[&str]) {
        for n in names {
            let p = root.join(n);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, b"x").unwrap();
        }
    }

    #[test]
    fn folders_globs_and_lists() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        touch(d, &["10.png", "2.PNG", "1.jpg", "notes.txt"]);
        assert_eq!(names(&list(d).unwrap(), d), ["1.jpg", "2.PNG", "10.png"]);
        assert_eq!(names(&list(&d.join("*.png")).unwrap(), d), ["10.png"]);
        std::fs::write(d.join("list.txt"), "# order kept\n10.png\n\n1.jpg\n").unwrap();
        assert_eq!(
            names(&list(&d.join("list.txt")).unwrap(), d),
            ["10.png", "1.jpg"]
        );
        let empty = tempfile::tempdir().unwrap();
        let err = |p: &Path| list(p).unwrap_err().to_string();
        assert!(err(empty.path()).contains("is empty"));
        std::fs::write(empty.path().join("a.txt"), "").unwrap();
        assert!(err(empty.path()).contains("no .jpg"));
        assert!(err(&d.join("absent")).contains("no such file"));
    }

    #[test]
    fn glob_forms() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        touch(
            d,
            &[
                "seq_a/2.png",
                "seq_a/10.png",
                "seq_a/notes.txt",
                "seq_b/1.jpg",
                "seq_b/deep/3.png",
                "other/1.png",
                "f1.png",
                "f2.png",
                "f3.png",
            ],
        );
        let g = |pattern: &str| names(&list(&d.join(pattern)).unwrap(), d);
        // Wildcards in the folder, natural order within each folder, folder by folder.
        assert_eq!(
            g("seq_*/*"),
            ["seq_a/2.png", "seq_a/10.png", "seq_b/1.jpg"],
            "non-images (notes.txt) and folders (deep) left out"
        );
        assert_eq!(g("seq_?/1*.*"), ["seq_a/10.png", "seq_b/1.jpg"]);
        assert_eq!(g("f[13].png"), ["f1.png", "f3.png"]);
        assert_eq!(g("f[!1].png"), ["f2.png", "f3.png"]);
        assert_eq!(
            g("**/*.png"),
            [
                "f1.png",
                "f2.png",
                "f3.png",
                "other/1.png",
                "seq_a/2.png",
                "seq_a/10.png",
                "seq_b/deep/3.png"
            ]
        );
        let err = |pattern: &str| list(&d.join(pattern)).unwrap_err().to_string();
        assert!(
            err("f[1.png").contains("not a valid glob"),
            "{}",
            err("f[1.png")
        );
        assert!(err("*.gif").contains("no file matches"));
        assert!(err("seq_a/*.txt").contains("no .jpg, .jpeg or .png file matches"));
    }

    /// The matcher this replaced backtracked exponentially on repeated `*`.
    #[test]
    fn many_stars_match_in_linear_time() {
        let dir = tempfile::tempdir().unwrap();
        let name = format!("{}.png", "a".repeat(200));
        touch(dir.path(), &[&name]);
        let pattern = dir.path().join(format!("{}b*.png", "*a".repeat(12)));
        let started = std::time::Instant::now();
        assert!(list(&pattern).is_err());
        assert!(started.elapsed().as_secs() < 10, "{:?}", started.elapsed());
        let hit = dir.path().join(format!("{}*.png", "*a".repeat(12)));
        assert_eq!(list(&hit).unwrap().files.len(), 1);
    }

    /// A folder named with glob characters is a folder, not a pattern.
    #[test]
    fn existing_paths_with_glob_characters_are_literal() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        touch(d, &["take[1]/0.png", "take1/9.png"]);
        assert_eq!(
            names(&list(&d.join("take[1]")).unwrap(), d),
            ["take[1]/0.png"]
        );
    }

    /// An image-named entry that cannot be read is listed (the loader fails on it as a bad
    /// frame); a folder named like an image is left out with a warning.
    #[cfg(unix)]
    #[test]
    fn dangling_links_are_listed_and_folders_warned_about() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        touch(d, &["001.png", "003.png"]);
        std::os::unix::fs::symlink(d.join("gone.png"), d.join("002.png")).unwrap();
        std::os::unix::fs::symlink(d.join("loop.png"), d.join("loop.png")).unwrap();
        std::fs::create_dir(d.join("x.jpg")).unwrap();
        for listing in [list(d).unwrap(), list(&d.join("*")).unwrap()] {
            assert_eq!(
                names(&listing, d),
                ["001.png", "002.png", "003.png", "loop.png"]
            );
            assert_eq!(listing.warnings.len(), 1, "{:?}", listing.warnings);
            let w = &listing.warnings[0];
            assert!(w.contains("x.jpg") && w.contains("a folder"), "{w}");
        }
        let only = tempfile::tempdir().unwrap();
        std::fs::create_dir(only.path().join("x.jpg")).unwrap();
        let err = list(only.path()).unwrap_err().to_string();
        assert!(err.contains("no .jpg") && err.contains("x.jpg"), "{err}");
    }
}
