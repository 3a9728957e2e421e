//! Checks on where `wint3r eval` writes, before it reads anything: the report (`--out`) is a
//! file that replaces none of the files the evaluation reads, and `--plot` is a folder.
//!
//! The report is written atomically over whatever `--out` names, so `--out run/cameras.json`
//! would replace the reconstruction with its own score. Refused (a bad argument, exit code 2):
//! `--out` naming `--gt` or `--frame-times`, a file eval reads by name in the run folder or the
//! ground-truth folder (cameras.json, run.json, points.ply, trajectory.tum, groundtruth.txt,
//! intrinsics.txt, condition.npz), a file in their `depth/`, `conf/` or `poses/`, or a folder.
//! A report beside them (`run/eval.json`) is fine. `wint3r eval --plot` pictures are never
//! frames of a later reconstruction ([`crate::sources::own_outputs`]).

use std::path::Path;

use crate::fs::resolve::resolve;
use crate::{Error, Result};

/// Files a run folder or a ground-truth folder is read for, by name.
const READ: [&str; 7] = [
    "cameras.json",
    "run.json",
    "points.ply",
    "trajectory.tum",
    "groundtruth.txt",
    "intrinsics.txt",
    "condition.npz",
];

/// Folders of a run or ground-truth folder whose files are read.
const READ_FOLDERS: [&str; 3] = ["depth", "conf", "poses"];

/// Refuses a report path (`--out`) that is a folder or one of the files eval reads (see the
/// module docs), and a plot folder (`--plot`) that is not a folder.
pub fn check(
    out: Option<&Path>,
    plot: Option<&Path>,
    run: &Path,
    gt: &Path,
    frame_times: Option<&Path>,
) -> Result<()> {
    if let Some(dir) = plot {
        crate::writers::check_folder("--plot", dir)?;
    }
    let Some(out) = out else {
        return Ok(());
    };
    let bad = |what: String| {
        Err(Error::Invalid(format!(
            "--out {}: {what}: give another file for the report",
            out.display()
        )))
    };
    if out.is_dir() {
        return bad("a folder, not a file".into());
    }
    let target = resolve(out);
    for (flag, path) in [("--gt", Some(gt)), ("--frame-times", frame_times)] {
        if let Some(p) = path
            && resolve(p) == target
        {
            return bad(format!(
                "the same file as {flag} {}, which it would replace",
                p.display()
            ));
        }
    }
    for (flag, dir) in [("--run", run), ("--gt", gt)] {
        let dir = resolve(dir);
        let Some(parent) = target.parent() else {
            continue;
        };
        let name = target.file_name().and_then(|n| n.to_str()).unwrap_or("");
        let read_here = parent == dir && READ.contains(&name);
        let read_below = READ_FOLDERS.iter().any(|f| parent == dir.join(f));
        if read_here || read_below {
            return bad(format!(
                "a file of {flag} {} that eval reads, which the report would replace",
                dir.display()
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_replaces_nothing_eval_reads() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        for sub in ["run/depth", "gt/poses"] {
            std::fs::create_dir_all(d.join(sub)).unwrap();
        }
        std::fs::write(d.join("run/cameras.json"), "{}").unwrap();
        std::fs::write(d.join("times.txt"), "").unwrap();
        let (run, gt, times) = (d.join("run"), d.join("gt"), d.join("times.txt"));
        let check = |out: &str| check(Some(&d.join(out)), None, &run, &gt, Some(&times));
        for (out, needle) in [
            ("run/cameras.json", "a file of --run"),
            ("run/./trajectory.tum", "a file of --run"),
            ("run/depth/000000.npy", "a file of --run"),
            ("gt/poses/x.txt", "a file of --gt"),
            ("gt/groundtruth.txt", "a file of --gt"),
            ("times.txt", "the same file as --frame-times"),
            ("run", "a folder, not a file"),
        ] {
            let e = check(out).unwrap_err().to_string();
            assert!(e.starts_with("--out ") && e.contains(needle), "{out}: {e}");
        }
        for out in ["run/eval.json", "gt/report.json", "report.json"] {
            check(out).unwrap();
        }
        let gt_file = d.join("times.txt");
        let e = super::check(Some(&gt_file), None, &run, &gt_file, None).unwrap_err();
        assert!(e.to_string().contains("the same file as --gt"), "{e}");
        let e = super::check(None, Some(&times), &run, &gt, None).unwrap_err();
        assert!(e.to_string().contains("--plot"), "{e}");
    }
}
