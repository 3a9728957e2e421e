//! The name an image frame has in the outputs, and what the user must know about it.
//!
//! A frame is named by its file name (cameras.json, COLMAP's images.txt, scene.glb, view.html,
//! transforms.json, `--emit jsonl`; run.json names skipped frames by their path). The JSON
//! outputs and the page escape every name, so spaces, newlines, quotes, `<`, `&` and the like
//! come back exactly; trajectory.tum names no frame. What the formats cannot hold is said on
//! stderr before the run, never changed silently:
//!
//! - a name that is not UTF-8 is written with U+FFFD in place of each byte sequence that is not
//!   (JSON and COLMAP's text are UTF-8), so it no longer opens the file (transforms.json) and
//!   two such names may read the same;
//! - COLMAP's images.txt splits its lines at whitespace, so there each whitespace character of
//!   a name (space, tab, newline, …) is written as `_`;
//! - frames of several folders (a glob, a list) may share a file name, which the outputs then
//!   tell apart by frame index only (COLMAP wants unique image names).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::writers::colmap_name;

/// Lines of one kind shown before "… and N more".
const SHOWN: usize = 3;

/// The frame's name in the outputs: its file name (U+FFFD for bytes that are not UTF-8).
pub fn frame_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

/// What the outputs cannot say as the file names of `paths` do, one warning per case (at most
/// a few of each kind, then a count).
pub fn warnings(paths: &[PathBuf]) -> Vec<String> {
    let mut out = Vec::new();
    let mut not_utf8 = Vec::new();
    let mut spaced = Vec::new();
    let mut by_name: BTreeMap<String, Vec<&Path>> = BTreeMap::new();
    for p in paths {
        let name = frame_name(p);
        if p.file_name().is_some_and(|n| n.to_str().is_none()) {
            not_utf8.push(format!(
                "{}: the file name is not UTF-8: the outputs name the frame {name:?}, with \
                 U+FFFD for what is not (JSON and COLMAP's text are UTF-8), and \
                 transforms.json's file_path for it does not open it: rename the file to keep \
                 its name",
                p.display()
            ));
        }
        if name.chars().any(char::is_whitespace) {
            spaced.push(format!(
                "{}: COLMAP's images.txt names the frame {:?}, '_' for each whitespace \
                 character (the format splits its lines at whitespace); the other outputs keep \
                 the name",
                p.display(),
                colmap_name(&name)
            ));
        }
        by_name.entry(name).or_default().push(p);
    }
    let shared: Vec<String> = by_name
        .iter()
        .filter(|(_, ps)| ps.len() > 1)
        .map(|(name, ps)| {
            let list: Vec<String> = ps
                .iter()
                .take(SHOWN)
                .map(|p| p.display().to_string())
                .collect();
            format!(
                "{} frames are named {name:?} in the outputs ({}{}): cameras.json and the others \
                 tell them apart by frame index only, and COLMAP wants unique image names",
                ps.len(),
                list.join(", "),
                if ps.len() > SHOWN { ", …" } else { "" }
            )
        })
        .collect();
    for kind in [not_utf8, spaced, shared] {
        let more = kind.len().saturating_sub(SHOWN);
        out.extend(kind.into_iter().take(SHOWN));
        if more > 0 {
            out.push(format!("… and {more} more like the line above"));
        }
    }
    out
}

/// An image-named file whose path is not UTF-8 and that `pattern` would match were it: the
/// `glob` crate passes such names (of files and of folders) over without a word, which would
/// shorten the sequence silently. Matched on the path with U+FFFD for what is not UTF-8; the
/// first found, if any.
pub fn glob_passes_over(pattern: &str) -> Option<PathBuf> {
    let pat = glob::Pattern::new(pattern).ok()?;
    let options = glob::MatchOptions {
        case_sensitive: true,
        require_literal_separator: true,
        require_literal_leading_dot: false,
    };
    let parts: Vec<&str> = pattern.split('/').collect();
    let first = parts.iter().position(|p| p.contains(['*', '?', '[']))?;
    let base = match parts[..first].join("/") {
        b if b.is_empty() && first > 0 => "/".to_string(),
        b => b,
    };
    // Folders below the literal start that the pattern may enter: all of them under `**`.
    let depth = if parts[first..].contains(&"**") {
        usize::MAX
    } else {
        parts.len() - first
    };
    let mut todo = vec![(PathBuf::from(&base), 0usize)];
    while let Some((dir, level)) = todo.pop() {
        let here = if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            &dir
        };
        let Ok(entries) = std::fs::read_dir(here) else {
            continue;
        };
        for e in entries.flatten() {
            let path = dir.join(e.file_name());
            let lossy = path.to_string_lossy();
            let image = Path::new(&*lossy)
                .extension()
                .and_then(|x| x.to_str())
                .is_some_and(|x| {
                    crate::sources::inputs::EXTENSIONS
                        .iter()
                        .any(|e| e.eq_ignore_ascii_case(x))
                });
            if image && path.to_str().is_none() && pat.matches_with(&lossy, options) {
                return Some(path);
            }
            if level + 1 < depth && e.file_type().is_ok_and(|t| t.is_dir()) {
                todo.push((path, level + 1));
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ffi::OsStr;
    use std::os::unix::ffi::OsStrExt;

    #[test]
    fn what_the_outputs_cannot_say_is_said() {
        let odd = PathBuf::from("a").join(OsStr::from_bytes(b"fr\xffme.png"));
        let paths = [
            PathBuf::from("a/1.png"),
            PathBuf::from("b/1.png"),
            PathBuf::from("a/two words\n.png"),
            PathBuf::from("a/\"quoted\"<&>.png"),
            odd.clone(),
        ];
        assert_eq!(frame_name(&odd), "fr\u{FFFD}me.png");
        assert_eq!(colmap_name("two words\n.png"), "two_words_.png");
        let w = warnings(&paths);
        assert_eq!(w.len(), 3, "{w:#?}");
        assert!(
            w[0].contains("not UTF-8") && w[0].contains("fr\u{FFFD}me.png"),
            "{}",
            w[0]
        );
        assert!(w[1].contains("\"two_words_.png\""), "{}", w[1]);
        assert!(w[2].starts_with("2 frames are named \"1.png\""), "{}", w[2]);
        assert!(w[2].contains("a/1.png, b/1.png"), "{}", w[2]);
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir_all(d.join(OsStr::from_bytes(b"f\xfeld"))).unwrap();
        std::fs::create_dir_all(d.join("ok")).unwrap();
        std::fs::write(d.join(OsStr::from_bytes(b"f\xfeld/1.png")), b"x").unwrap();
        std::fs::write(d.join(OsStr::from_bytes(b"ok/n\xf6tes.txt")), b"x").unwrap();
        std::fs::write(d.join("ok/1.png"), b"x").unwrap();
        let over = |p: &str| glob_passes_over(&format!("{}/{p}", d.display()));
        let skipped = d.join(OsStr::from_bytes(b"f\xfeld/1.png"));
        assert_eq!(over("*/1.png"), Some(skipped.clone()));
        assert_eq!(over("**/*.png"), Some(skipped));
        assert_eq!(over("ok/*"), None, "not named like an image");
        assert_eq!(over("o?/*.png"), None);
        let many: Vec<PathBuf> = (0..5)
            .map(|i| PathBuf::from(format!("{i}/x y.png")))
            .collect();
        let w = warnings(&many);
        // Three of five spaced names, the count of the rest, one line for the shared name.
        assert_eq!(w.len(), 5, "{w:#?}");
        assert_eq!(w[3], "… and 2 more like the line above");
        assert!(w[4].contains("5 frames") && w[4].ends_with("COLMAP wants unique image names"));
    }
}
