//! Checks on the output folder before a run writes anything: `--out` is a folder (or nothing
//! yet, under a folder), and no file the run writes is read as a frame of its input.
//!
//! A run writes pictures into `--out` itself (`preview.png`), into `--out/depth` (the depth
//! previews) and into `--out/images` (a video's frames, for transforms.json). Were one of those
//! folders read by the input, the next run on the same input would take the previous run's
//! pictures as frames, silently, and every pose after them would move. So `--out` is refused
//! (a bad argument, exit code 2, naming both) when one of them is:
//!
//! - the input folder (a folder's sub-folders are not read, so `--out` inside it is fine);
//! - a folder a glob reads (`'data/**/*.png'` with `--out data/out`, `'data/*.png'` with
//!   `--out data`): one its folder part matches, whatever its file part;
//! - the folder of a file a list, or an image argument, names.
//!
//! Paths are compared after resolving symlinks, `.` and `..`. What earlier runs (or older
//! versions) left in an input folder is left out of the sequence by the listing instead
//! ([`crate::sources::own_outputs`]).

use std::fs::Metadata;
use std::path::{Component, Path, PathBuf};

use crate::fs::resolve::resolve;
use crate::sources::{self, InputKind};
use crate::{Error, Result};

/// The folders of `out` that a run writes pictures into, and what it writes there.
fn picture_folders(out: &Path) -> [(PathBuf, &'static str); 3] {
    [
        (
            out.to_path_buf(),
            "the output folder, where preview.png is written",
        ),
        (out.join("depth"), "where the depth previews are written"),
        (
            out.join("images"),
            "where a video's frames are written for transforms.json",
        ),
    ]
}

/// `--out` for a run on `input`: a folder or nothing yet, and none of its picture folders read
/// by the input (see the module docs). Nothing is created.
pub fn check_out_dir(input: &Path, out: &Path) -> Result<()> {
    check_folder("--out", out)?;
    let out_resolved = resolve(out);
    let folders = picture_folders(&out_resolved);
    let refuse = |what: String, folder: &Path| {
        let role = folders
            .iter()
            .find(|(f, _)| f == folder)
            .map_or("", |(_, r)| *r);
        Err(Error::Invalid(format!(
            "--out {}: the input {} {what} {} ({role}): what the run writes there would be \
             read as frames, by the next run on this input if not by this one; give --out a \
             folder the input does not read (one inside the input folder is fine: its \
             sub-folders are not read)",
            out.display(),
            input.display(),
            folder.display(),
        )))
    };
    if sources::input_kind(input) != InputKind::Images {
        return Ok(());
    }
    if input.is_dir() {
        let dir = resolve(input);
        if let Some((f, _)) = folders.iter().find(|(f, _)| *f == dir) {
            return refuse("is the folder".into(), f);
        }
        return Ok(());
    }
    if input.is_file() {
        // A list, or one image. One that cannot be read is reported by the source.
        let Ok(listing) = crate::sources::inputs::list(input) else {
            return Ok(());
        };
        for file in &listing.files {
            let parent = resolve(file).parent().map(Path::to_path_buf);
            if let Some((f, _)) = folders.iter().find(|(f, _)| Some(f) == parent.as_ref()) {
                return refuse(format!("names {}, in", file.display()), f);
            }
        }
        return Ok(());
    }
    if let Some(pattern) = glob_folders(input) {
        for (f, _) in &folders {
            if pattern.matches_path_with(&f.join(PROBE), glob_options()) {
                return refuse("reads the folder".into(), f);
            }
        }
    }
    Ok(())
}

/// The matching the `glob` crate's walk does: `*` never crosses a `/`.
fn glob_options() -> glob::MatchOptions {
    glob::MatchOptions {
        case_sensitive: true,
        require_literal_separator: true,
        require_literal_leading_dot: false,
    }
}

/// A file name no folder holds, put in place of a glob's file part.
const PROBE: &str = "\u{1}";

/// For a glob (an input that does not exist and holds `*`, `?` or `[`, as [`crate::sources::inputs`]
/// decides): a pattern that matches `FOLDER/PROBE` for every folder whose files the glob
/// reads, its literal start resolved. `None` for anything else, or a glob that reads nothing.
fn glob_folders(input: &Path) -> Option<glob::Pattern> {
    let text = input.to_str()?;
    let wild = |c: &Component| c.as_os_str().to_string_lossy().contains(['*', '?', '[']);
    if input.exists() || !text.contains(['*', '?', '[']) {
        return None;
    }
    let abs = std::path::absolute(input).ok()?;
    let parts: Vec<Component> = abs.components().collect();
    let first = parts.iter().position(wild)?;
    let base = parts[..first]
        .iter()
        .collect::<PathBuf>()
        .canonicalize()
        .ok()?;
    let mut pattern = glob::Pattern::escape(base.to_str()?);
    let last = parts.len() - 1;
    // The file part gives way to the probe; a last `**` reads every folder below.
    let folder_parts = if parts[last].as_os_str() == "**" {
        &parts[first..]
    } else {
        &parts[first.min(last)..last]
    };
    for c in folder_parts {
        pattern.push('/');
        pattern.push_str(c.as_os_str().to_str()?);
    }
    pattern.push('/');
    pattern.push_str(PROBE);
    glob::Pattern::new(&pattern).ok()
}

/// `dir` (named by `flag` in messages) can be written into: a folder, a symlink to one, or
/// nothing yet under a folder. A file, a dangling symlink or a file among its parents is a bad
/// argument (exit code 2) that says which.
pub fn check_folder(flag: &str, dir: &Path) -> Result<()> {
    let bad = |what: String| {
        Err(Error::Invalid(format!(
            "{flag} {}: {what}: give a folder (it is created if needed)",
            dir.display()
        )))
    };
    match non_folder(dir) {
        Some(None) => Ok(()),
        Some(Some(what)) => bad(what),
        None => {
            for a in dir.ancestors().skip(1) {
                if a.as_os_str().is_empty() {
                    break;
                }
                match non_folder(a) {
                    None => continue,
                    Some(None) => return Ok(()),
                    Some(Some(what)) => return bad(format!("{} is {what}", a.display())),
                }
            }
            Ok(())
        }
    }
}

/// `None`: nothing at `p` (or it cannot be looked at); `Some(None)`: a folder or a symlink to
/// one; `Some(Some(what))`: something else, described.
fn non_folder(p: &Path) -> Option<Option<String>> {
    let md = std::fs::symlink_metadata(p).ok()?;
    if md.file_type().is_symlink() {
        let target = std::fs::read_link(p).map_or_else(|_| "?".into(), |t| t.display().to_string());
        return Some(match std::fs::metadata(p) {
            Ok(t) if t.is_dir() => None,
            Ok(t) => Some(format!(
                "a symlink to {target}, which is {}, not a folder",
                kind(&t)
            )),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Some(format!(
                "a dangling symlink: it points to {target}, which does not exist"
            )),
            Err(e) => Some(format!(
                "a symlink to {target} that cannot be followed: {e}"
            )),
        });
    }
    if md.is_dir() {
        return Some(None);
    }
    Some(Some(format!("{}, not a folder", kind(&md))))
}

fn kind(md: &Metadata) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        let t = md.file_type();
        if t.is_fifo() {
            return "a named pipe";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if md.is_file() {
        "a file"
    } else {
        "not a folder"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refused(input: &Path, out: &Path) -> String {
        match check_out_dir(input, out) {
            Err(Error::Invalid(m)) => m,
            other => panic!("{} --out {}: {other:?}", input.display(), out.display()),
        }
    }

    #[test]
    fn outputs_read_by_the_input_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let data = d.join("data");
        std::fs::create_dir_all(data.join("sub")).unwrap();
        std::fs::write(data.join("0.png"), b"x").unwrap();
        // The input folder itself, also by another spelling or through a symlink.
        let m = refused(&data, &data);
        assert!(
            m.contains("preview.png") && m.contains(&data.display().to_string()),
            "{m}"
        );
        refused(&data, &data.join("sub/.."));
        std::os::unix::fs::symlink(&data, d.join("link")).unwrap();
        refused(&d.join("link"), &data);
        // The input folder is one the run writes pictures into.
        let m = refused(&data.join("sub"), &data.join("sub/../sub"));
        assert!(m.contains("preview.png"), "{m}");
        std::fs::create_dir_all(d.join("run/depth")).unwrap();
        let m = refused(&d.join("run/depth"), &d.join("run"));
        assert!(m.contains("depth previews"), "{m}");
        // Inside the input folder, beside it, or anywhere else: fine.
        for out in [data.join("out"), d.join("out"), data.join("sub")] {
            check_out_dir(&data, &out).unwrap();
        }
        // Globs: any folder their folder part reaches.
        for (pattern, out) in [
            ("data/**/*.png", "data/out"),
            ("data/**/*.png", "data"),
            ("data/**", "data/x/y"),
            ("data/*.png", "data"),
            ("data/*/*.jpg", "data/new"),
            ("da?a/[0-9]*.png", "data"),
            ("data/*/*.png", "data/out/x/.."),
            ("data/*/*.png", "run/../data/x/y/.."),
        ] {
            let m = refused(&d.join(pattern), &d.join(out));
            assert!(m.contains("reads the folder"), "{pattern} {out}: {m}");
        }
        for (pattern, out) in [
            ("data/*.png", "data/out"),
            ("data/*/*.png", "data/out/deeper"),
            ("data/sub/*.png", "data/other"),
            ("other/**/*.png", "data"),
        ] {
            check_out_dir(&d.join(pattern), &d.join(out))
                .unwrap_or_else(|e| panic!("{pattern} {out}: {e}"));
        }
        // A list, or an image, in a folder the run writes pictures into.
        std::fs::write(d.join("list.txt"), "data/0.png\n").unwrap();
        let m = refused(&d.join("list.txt"), &data);
        assert!(m.contains("names") && m.contains("0.png"), "{m}");
        check_out_dir(&d.join("list.txt"), &d.join("out")).unwrap();
        refused(&data.join("0.png"), &data);
        check_out_dir(&data.join("0.png"), &data.join("out")).unwrap();
    }

    #[test]
    fn out_must_be_a_folder_or_nothing_under_one() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let input = d.join("in");
        std::fs::create_dir(&input).unwrap();
        std::fs::write(d.join("file"), b"x").unwrap();
        std::os::unix::fs::symlink(d.join("gone"), d.join("dangling")).unwrap();
        std::os::unix::fs::symlink(d.join("file"), d.join("to-file")).unwrap();
        std::os::unix::fs::symlink(&input, d.join("to-dir")).unwrap();
        for (out, needle) in [
            ("file", "a file, not a folder"),
            ("dangling", "dangling symlink"),
            ("to-file", "which is a file"),
            ("file/out", "is a file, not a folder"),
            ("file/a/b", "is a file, not a folder"),
            ("dangling/out", "dangling symlink"),
        ] {
            let m = refused(&input, &d.join(out));
            assert!(m.contains(needle) && m.starts_with("--out "), "{out}: {m}");
        }
        for out in ["to-dir/x", "new/deeper", "in/out"] {
            check_out_dir(&input, &d.join(out)).unwrap();
        }
    }
}
