//! `reconstruct --masks` through the real binary: the masked pixels' points, and only those,
//! leave every point output (counted), the model still sees the whole frame (same poses),
//! and a missing or mis-sized mask is a bad frame under `--on-bad-frame`.

use crate::common;
use crate::common::scene_frames;

use common::cli::{read_json, reconstruct};

use std::path::Path;

/// A 640×480 mask: non-zero where `masked(x, y)`.
fn write_mask(path: &Path, masked: impl Fn(u32, u32) -> bool) {
    let img =
        image::GrayImage::from_fn(640, 480, |x, y| image::Luma([u8::from(masked(x, y)) * 200]));
    img.save(path).unwrap();
}

/// 640×480 frames at --size 128 become 128×96: each model pixel is a 5×5 block of the
/// original, so masks on 5-pixel boundaries give exact counts (of the per-frame cloud: a fused
/// point stands for several pixels).
const ARGS: [&str; 10] = [
    "--size",
    "128",
    "--no-fuse",
    "--no-edge-filter",
    "--max-depth",
    "0",
    "--outputs",
    "ply,colmap,tum,cameras,run",
    "--colmap-format",
    "text",
];

fn run(input: &Path, out: &Path, extra: &[&str]) -> common::cli::Run {
    let mut args: Vec<&str> = ARGS.to_vec();
    args.extend(extra);
    reconstruct(input, out, &args)
}

fn points(out: &Path) -> usize {
    wint3r::eval::ply::read(&out.join("points.ply"))
        .unwrap()
        .points
        .len()
}

#[test]
fn masks_remove_exactly_the_masked_pixels_points() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_frames(dir.path(), 3);
    let masks = dir.path().join("masks");
    std::fs::create_dir_all(&masks).unwrap();
    // Frame 0: the left half (64 of 128 columns); frame 1: the top-left quarter (64 × 48);
    // frame 2: one original pixel, which takes its whole model pixel.
    write_mask(&masks.join("000000.png"), |x, _| x < 320);
    write_mask(&masks.join("000001.png"), |x, y| x < 320 && y < 240);
    write_mask(&masks.join("000002.png"), |x, y| (x, y) == (101, 57));
    let masked = 64 * 96 + 64 * 48 + 1;

    let (plain, cut) = (dir.path().join("plain"), dir.path().join("cut"));
    run(&input, &plain, &[]).assert_ok();
    run(&input, &cut, &["--masks", masks.to_str().unwrap()]).assert_ok();
    // Every pixel of the plain run is a point, so the masks remove exactly `masked`.
    assert_eq!(points(&plain), 3 * 128 * 96);
    assert_eq!(points(&plain) - points(&cut), masked);
    let rec = &read_json(&cut.join("run.json"))["masks"];
    assert_eq!(rec["frames"], 3, "{rec}");
    assert_eq!(rec["masked_pixels"], masked, "{rec}");
    assert_eq!(rec["masked_points"], masked, "{rec}");
    let colmap = &read_json(&cut.join("run.json"))["colmap"];
    assert_eq!(colmap["points"], 3 * 128 * 96 - masked, "{colmap}");

    // No point left comes from a masked pixel: frame 0's observations (original-image
    // pixel centres) are all in the right half, and the one masked pixel of frame 2 is gone.
    let images = std::fs::read_to_string(cut.join("colmap/sparse/0/images.txt")).unwrap();
    let rows: Vec<&str> = images.lines().filter(|l| !l.starts_with('#')).collect();
    let obs = |row: &str| -> Vec<(f64, f64)> {
        let v: Vec<f64> = row.split_whitespace().map(|w| w.parse().unwrap()).collect();
        v.chunks(3).map(|c| (c[0], c[1])).collect()
    };
    let frame0 = obs(rows[1]);
    assert_eq!(frame0.len(), 64 * 96);
    assert!(frame0.iter().all(|&(x, _)| x > 320.0));
    let frame2 = obs(rows[5]);
    assert_eq!(frame2.len(), 128 * 96 - 1);
    // Model pixel (20, 11) holds original (101, 57); its centre is (102.5, 57.5).
    assert!(!frame2.contains(&(102.5, 57.5)));

    // The model saw the whole frames: the same poses, bit for bit.
    let tum = |d: &Path| std::fs::read(d.join("trajectory.tum")).unwrap();
    assert_eq!(tum(&plain), tum(&cut));
}

#[test]
fn a_missing_or_mis_sized_mask_is_a_bad_frame() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_frames(dir.path(), 3);
    let masks = dir.path().join("masks");
    std::fs::create_dir_all(&masks).unwrap();
    write_mask(&masks.join("000000.png"), |x, _| x < 320);
    // 000001.png is missing; 000002.png is the wrong size.
    image::GrayImage::new(320, 240)
        .save(masks.join("000002.png"))
        .unwrap();
    let m = masks.to_str().unwrap();
    let out = dir.path().join("fail");
    run(&input, &out, &["--masks", m])
        .assert_fails(2, &["000001.png", "mask of frame 000001.jpg: missing"]);

    let out = dir.path().join("skip");
    let r = run(&input, &out, &["--masks", m, "--on-bad-frame", "skip"]);
    r.assert_ok();
    let json = read_json(&out.join("run.json"));
    assert_eq!(json["frames"], 1, "{json}");
    let skipped = json["skipped_frames"].as_array().unwrap();
    assert_eq!(skipped.len(), 2, "{json}");
    assert_eq!(skipped[0]["index"], 1);
    assert!(
        skipped[0]["reason"].as_str().unwrap().contains("missing"),
        "{json}"
    );
    assert_eq!(skipped[1]["index"], 2);
    assert!(
        skipped[1]["reason"]
            .as_str()
            .unwrap()
            .contains("mask of frame 000002.jpg: 320×240, the frame is 640×480"),
        "{json}"
    );
    assert_eq!(points(&out), 128 * 96 - 64 * 96);

    run(&input, &out, &["--masks", "/no/such/folder"])
        .assert_fails(2, &["--masks", "not a folder"]);
}

/// `eval` scores the run's cloud, which holds no masked point, against a ground-truth cloud
/// whose pixels under the run's masks are left out too: counted to the pixel.
#[test]
fn eval_leaves_the_masked_pixels_out_of_the_ground_truth_cloud() {
    let room = common::repo().join("../shared/data/room");
    let npz = room.join("condition.npz");
    assert!(
        npz.is_file(),
        "{}: missing (shared/data/room)",
        npz.display()
    );
    let dir = tempfile::tempdir().unwrap();
    let (input, masks) = (dir.path().join("in"), dir.path().join("masks"));
    std::fs::create_dir_all(&input).unwrap();
    std::fs::create_dir_all(&masks).unwrap();
    let frames = 4;
    let gt = wint3r::eval::gt::GroundTruth::open(&npz, 1000.0).unwrap();
    let mut want = 0;
    for i in 0..frames {
        let name = format!("{i}.png");
        std::fs::copy(room.join("rgb").join(&name), input.join(&name)).unwrap();
        // 434×350: a band on the left, wider each frame.
        let band = 40 + 30 * i as u32;
        let img = image::GrayImage::from_fn(434, 350, |x, _| image::Luma([u8::from(x < band)]));
        img.save(masks.join(&name)).unwrap();
        let d = gt.depth(i).unwrap().unwrap();
        want += d
            .indexed_iter()
            .filter(|((_, u), z)| (*u as u32) < band && z.is_finite() && **z > 0.0)
            .count();
    }
    assert!(want > 0);
    let out = dir.path().join("out");
    run(&input, &out, &["--masks", masks.to_str().unwrap()]).assert_ok();
    let report = dir.path().join("report.json");
    let e = common::cli::wint3r([
        "eval",
        "--run",
        out.to_str().unwrap(),
        "--gt",
        npz.to_str().unwrap(),
        "--cloud-max-points",
        "2000",
        "--out",
        report.to_str().unwrap(),
    ]);
    assert_eq!(e.code, Some(0), "{}", e.describe());
    let r = read_json(&report);
    let notes: Vec<&str> = r["notes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    let note = format!("point cloud: {want} ground-truth pixels under the run's masks");
    assert!(
        notes.iter().any(|n| n.starts_with(&note)),
        "{notes:?}, want {note}"
    );
    assert!(
        r["point_cloud"]["chamfer"].as_f64().unwrap().is_finite(),
        "{r}"
    );
}
