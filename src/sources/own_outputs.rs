//! The pictures wint3r itself writes, which a folder or glob never takes as frames.
//!
//! An output folder left inside an input (by an earlier run, an older version, `wint3r eval
//! --plot`) holds pictures named like frames. Read as frames they would lengthen the sequence
//! silently and move every pose after them, so the listing leaves them out, with a warning that
//! names them. They are known by name and place, as the writers make them (`src/writers/`):
//!
//! - `preview.png`: the rendered view of a run (anywhere);
//! - `depth/NNNNNN.png`: the depth previews, in a `depth/` folder that has a `conf/` beside it
//!   (the writers make both together; a dataset's own `depth/` without one is left alone);
//! - `images/frame_NNNNNN.png`: a video's frames written for transforms.json, in an `images/`
//!   folder that has transforms.json beside it;
//! - `trajectory_top.png` and `per_frame_error.png`: the plots of `wint3r eval --plot`.
//!
//! The other outputs (`.npy`, `.ply`, `.glb`, `.json`, `.txt`, `.tum`, `.html`) are not named
//! like images and so are never listed. A text file that lists frames is taken as written.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Digits then `.png`, as [`crate::writers`] names per-frame files (six or more digits).
fn numbered_png(name: &str, prefix: &str) -> bool {
    name.strip_prefix(prefix)
        .and_then(|n| n.strip_suffix(".png"))
        .is_some_and(|d| d.len() >= 6 && d.bytes().all(|b| b.is_ascii_digit()))
}

/// What `path` is, if wint3r wrote it.
pub fn written_by_wint3r(path: &Path) -> Option<&'static str> {
    let name = path.file_name()?.to_str()?;
    let folder = path.parent().unwrap_or(Path::new(""));
    let folder_name = folder.file_name().and_then(|n| n.to_str());
    let beside = |n: &str| folder.parent().unwrap_or(Path::new("")).join(n);
    match name {
        "preview.png" => Some("a run's preview"),
        "trajectory_top.png" | "per_frame_error.png" => Some("`wint3r eval --plot` plots"),
        _ if folder_name == Some("depth") && numbered_png(name, "") && beside("conf").is_dir() => {
            Some("a run's depth previews")
        }
        _ if folder_name == Some("images")
            && numbered_png(name, "frame_")
            && beside("transforms.json").is_file() =>
        {
            Some("a run's video frames for transforms.json")
        }
        _ => None,
    }
}

/// Takes what wint3r wrote out of `files`; returns one warning per folder and kind.
pub fn leave_out(files: &mut Vec<PathBuf>) -> Vec<String> {
    let mut found: BTreeMap<(PathBuf, &'static str), Vec<PathBuf>> = BTreeMap::new();
    files.retain(|f| match written_by_wint3r(f) {
        Some(what) => {
            let folder = f.parent().unwrap_or(Path::new("")).to_path_buf();
            found.entry((folder, what)).or_default().push(f.clone());
            false
        }
        None => true,
    });
    found
        .into_iter()
        .map(|((folder, what), mut paths)| {
            paths.sort();
            let first = paths[0].display();
            match paths.len() {
                1 => format!(
                    "{first}: written by wint3r ({what}), not a frame: left out of the sequence"
                ),
                n => format!(
                    "{}: {n} files written by wint3r ({what}: {first} …), not frames: left out \
                     of the sequence",
                    folder.display()
                ),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_writers_pictures_are_known_by_name_and_place() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        for sub in [
            "run/depth",
            "run/conf",
            "run/images",
            "data/depth",
            "vid/images",
        ] {
            std::fs::create_dir_all(d.join(sub)).unwrap();
        }
        std::fs::write(d.join("run/transforms.json"), "{}").unwrap();
        let mut files: Vec<PathBuf> = [
            "run/preview.png",
            "run/depth/000000.png",
            "run/depth/000001.png",
            "run/depth/1234567.png",
            "run/images/frame_000010.png",
            "plots/trajectory_top.png",
            // Not ours: a dataset's depth/ without conf/, images/ without transforms.json, other
            // names in our folders.
            "data/depth/000000.png",
            "vid/images/frame_000010.png",
            "run/depth/00001.png",
            "run/depth/000001.jpg",
            "run/images/000010.png",
            "run/preview2.png",
            "frames/000000.png",
        ]
        .iter()
        .map(|f| d.join(f))
        .collect();
        let warnings = leave_out(&mut files);
        let kept: Vec<String> = files
            .iter()
            .map(|f| f.strip_prefix(d).unwrap().display().to_string())
            .collect();
        assert_eq!(
            kept,
            [
                "data/depth/000000.png",
                "vid/images/frame_000010.png",
                "run/depth/00001.png",
                "run/depth/000001.jpg",
                "run/images/000010.png",
                "run/preview2.png",
                "frames/000000.png",
            ]
        );
        assert_eq!(warnings.len(), 4, "{warnings:#?}");
        let depth = warnings
            .iter()
            .find(|w| w.contains("depth previews"))
            .unwrap();
        assert!(
            depth.contains("3 files") && depth.contains("000000.png"),
            "{depth}"
        );
        assert!(
            warnings.iter().all(|w| w.contains("left out")),
            "{warnings:#?}"
        );
    }
}
