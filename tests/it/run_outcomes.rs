//! What a run reports and keeps, through the real binary: the point filters' counts, a
//! trajectory-only run that skips the point head, and a failed checkpoint write mid-run.

use crate::common;

use common::cli::{read_json, reconstruct};
use common::scene_frames;

use std::path::Path;

fn tum_rows(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(String::from)
        .collect()
}

/// The tiny model's random weights give noise depth, whose every pixel the depth-edge filter
/// removes: the run says so on stderr, naming the flag, and records the counts.
#[test]
fn filters_that_keep_no_point_say_so_and_are_counted() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_frames(dir.path(), 3);
    let out = dir.path().join("out");
    let run = reconstruct(&input, &out, &["--outputs", "ply,run"]);
    run.assert_ok();
    assert!(
        run.stderr.contains("warning: the filters kept no point")
            && run.stderr.contains("--no-edge-filter keeps them"),
        "{}",
        run.describe()
    );
    let f = &read_json(&out.join("run.json"))["filtered"];
    let n = |k: &str| f[k].as_u64().unwrap_or_else(|| panic!("filtered.{k}: {f}"));
    assert_eq!(n("pixels"), 3 * 512 * 384);
    assert_eq!(n("kept"), 0);
    assert_eq!(
        n("non_finite") + n("max_depth") + n("conf_threshold") + n("depth_edge"),
        n("pixels")
    );
    assert!(n("depth_edge") > 0);

    // With the edge filter off the points are kept, the counts say so, and no warning.
    let out = dir.path().join("kept");
    let run = reconstruct(&input, &out, &["--outputs", "ply,run", "--no-edge-filter"]);
    run.assert_ok();
    assert!(!run.stderr.contains("kept no point"), "{}", run.describe());
    let f = &read_json(&out.join("run.json"))["filtered"];
    assert_eq!(f["depth_edge"], 0);
    assert_eq!(
        f["kept"].as_u64().unwrap()
            + f["non_finite"].as_u64().unwrap()
            + f["max_depth"].as_u64().unwrap(),
        3 * 512 * 384
    );
}

/// `--outputs tum,run` needs no point map: the point head does not run, and the trajectory is
/// the same as a full run's.
#[test]
fn a_trajectory_only_run_skips_the_point_head() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_frames(dir.path(), 6);
    let (full, poses) = (dir.path().join("full"), dir.path().join("poses"));
    reconstruct(&input, &full, &["--outputs", "tum,run,ply"]).assert_ok();
    reconstruct(&input, &poses, &["--outputs", "tum,run"]).assert_ok();
    assert_eq!(
        tum_rows(&full.join("trajectory.tum")),
        tum_rows(&poses.join("trajectory.tum"))
    );
    let stage = |dir: &Path, k: &str| {
        read_json(&dir.join("run.json"))["stage_seconds"][k]
            .as_f64()
            .unwrap()
    };
    assert!(stage(&full, "point_head") > 0.0);
    assert_eq!(stage(&poses, "point_head"), 0.0);
    assert!(stage(&poses, "decoder_step") > 0.0);
    assert!(read_json(&poses.join("run.json")).get("filtered").is_none());
}

/// A checkpoint that cannot be written (here run.json is a folder) fails the run, exit 1,
/// naming the file; the frames written before it still get complete outputs.
#[test]
fn a_failed_checkpoint_still_finishes_the_frames_written() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_frames(dir.path(), 6);
    let out = dir.path().join("out");
    std::fs::create_dir_all(out.join("run.json")).unwrap();
    let run = reconstruct(
        &input,
        &out,
        &["--outputs", "ply,cameras,tum,run", "--no-edge-filter"],
    );
    run.assert_fails(1, &["run.json"]);
    // The first checkpoint comes with the first window's frames, 0 and 1.
    let cams = read_json(&out.join("cameras.json"));
    assert_eq!(cams["frames"].as_array().unwrap().len(), 2, "{cams}");
    assert_eq!(tum_rows(&out.join("trajectory.tum")).len(), 2);
    let ply = std::fs::read(out.join("points.ply")).unwrap();
    let header = String::from_utf8_lossy(&ply[..ply.len().min(400)]).into_owned();
    assert!(
        header.contains(&format!("element vertex {}", 2 * 512 * 384)),
        "{header}"
    );
}
