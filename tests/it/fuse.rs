//! The fused cloud over a fake graph set that renders a known scene: a wall, a box face and a
//! board (fronto-parallel, textured) seen by a camera that slides in x and y by steps that move
//! each plane by a whole number of pixels. The point maps and poses are exactly consistent, so
//! every pixel centre sees a surface point that other frames see at their pixel centres: the
//! tracks must be exactly those correspondences (occlusions included), the COLMAP model must
//! point both ways (POINT2D_IDX ↔ POINT3D_ID) at original-image pixels through the frames' crop,
//! and pycolmap must read it (mean track length > 1) and bundle-adjust it to ~0 px.

use std::collections::BTreeMap;
use std::path::Path;

use crate::common;
use ndarray::{Array2, Array3, Array4, ArrayView2, ArrayView4};
use wint3r::engine::camera_cache::CameraCache;
use wint3r::engine::graphs::{CameraOut, DecoderOut, Graphs, PointsOut};
use wint3r::engine::stream::{Stream, StreamSpec};
use wint3r::writers::{
    ColmapFormat, CropGeometry, FrameContext, OutputSelection, RunSummary, SequenceInfo, Sink,
    Writers,
};

const ROWS: usize = 2;
const COLS: usize = 3;
const P: usize = 16;
const H: usize = ROWS * P;
const W: usize = COLS * P;
/// Focal length in model pixels.
const F: f64 = 32.0;
const FRAMES: usize = 9;
/// The original image: twice the model's size, 8 rows cut off the resized image's top.
const CROP: CropGeometry = CropGeometry {
    resized_w: W as u32,
    resized_h: H as u32 + 8,
    crop_x: 0,
    crop_y: 4,
    orig_w: 2 * W as u32,
    orig_h: 2 * (H as u32 + 8),
};

/// (depth, x0, x1, y0, y1): the wall, a box face in front of it, a board in front of that.
const PLANES: [(f64, f64, f64, f64, f64); 3] = [
    (8.0, -1e3, 1e3, -1e3, 1e3),
    (4.0, -0.6, 0.9, -0.35, 0.3),
    (2.0, 0.1, 0.7, -0.15, 0.2),
];

/// Camera centre of frame `i` (no rotation): steps of 0.25 move the planes by 1, 2 and 4 px.
fn centre(i: usize) -> [f64; 3] {
    [0.25 * i as f64, 0.25 * (i % 2) as f64, 0.0]
}

/// What pixel (u, v) of frame `i` sees: the plane, the exact world point, its camera point.
fn cast(i: usize, u: usize, v: usize) -> (usize, [f64; 3], [f64; 3]) {
    let c = centre(i);
    let ray = [
        (u as f64 + 0.5 - W as f64 / 2.0) / F,
        (v as f64 + 0.5 - H as f64 / 2.0) / F,
    ];
    let (k, z) = PLANES
        .iter()
        .enumerate()
        .filter(|&(_, &(z, x0, x1, y0, y1))| {
            let (x, y) = (c[0] + z * ray[0], c[1] + z * ray[1]);
            x >= x0 && x < x1 && y >= y0 && y < y1
        })
        .map(|(k, p)| (k, p.0))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("the wall fills every view");
    let local = [z * ray[0], z * ray[1], z];
    (k, [0, 1, 2].map(|j| c[j] + local[j]), local)
}

/// The scene's colour at a world point: a checker per plane, so the texture is real.
fn texture(k: usize, p: [f64; 3]) -> [u8; 3] {
    let check = ((p[0] * 8.0).floor() + (p[1] * 8.0).floor()) as i64 & 1;
    [
        (60 * k + 40) as u8,
        (200 * check) as u8,
        ((p[0] * 50.0) as i64 & 255) as u8,
    ]
}

/// Graphs that pass the frame index through (as tests/it/orchestration.rs's fake does) and
/// answer the point head with the rendered point map and the camera head with the pose.
struct Scene;

impl Graphs for Scene {
    fn encode(&self, images: ArrayView4<'_, f32>) -> wint3r::Result<Array4<f32>> {
        let n = images.shape()[0];
        Ok(Array4::from_shape_fn((n, ROWS, COLS, 1), |(i, ..)| {
            images[[i, 0, 0, 0]]
        }))
    }

    fn decode(
        &self,
        tokens: ArrayView4<'_, f32>,
        state: ArrayView2<'_, f32>,
    ) -> wint3r::Result<DecoderOut> {
        let feat = Array4::from_shape_fn((4, ROWS, COLS, 1), |(j, ..)| tokens[[j, 0, 0, 0]]);
        let camera = Array2::from_shape_fn((4, 1), |(j, _)| tokens[[j, 0, 0, 0]]);
        Ok(DecoderOut {
            state: state.to_owned(),
            feat_final: feat.clone(),
            feat_global: feat,
            camera,
        })
    }

    fn point_head(
        &self,
        fg: ArrayView4<'_, f32>,
        _ff: ArrayView4<'_, f32>,
    ) -> wint3r::Result<PointsOut> {
        let n = fg.shape()[0];
        let mut points = Array4::zeros((n, H, W, 3));
        let mut conf = Array3::zeros((n, H, W));
        for j in 0..n {
            let i = fg[[j, 0, 0, 0]] as usize;
            for v in 0..H {
                for u in 0..W {
                    let (_, _, local) = cast(i, u, v);
                    for c in 0..3 {
                        points[[j, v, u, c]] = local[c] as f32;
                    }
                    conf[[j, v, u]] = 1.0 + ((u * 7 + v * 3 + i) % 5) as f32;
                }
            }
        }
        Ok(PointsOut { points, conf })
    }

    fn camera_head(
        &self,
        camera: ArrayView2<'_, f32>,
        _cache: &CameraCache,
    ) -> wint3r::Result<CameraOut> {
        let poses = Array2::from_shape_fn((4, 7), |(j, k)| {
            let c = centre(camera[[j, 0]] as usize);
            [c[0] as f32, c[1] as f32, 0.0, 0.0, 0.0, 0.0, 1.0][k]
        });
        let keys = Array4::zeros((1, 1, 4, 1));
        Ok(CameraOut {
            poses,
            values: keys.clone(),
            keys,
        })
    }
}

fn spec() -> StreamSpec {
    StreamSpec {
        window: 4,
        stride: 2,
        patch_size: P,
        cache_layers: 1,
        cache_heads: 1,
        cache_head_dim: 1,
        cache_dtype: Default::default(),
        initial_state: Array2::zeros((1, 1)),
    }
}

/// Runs the scene through the stream into the writers (fused unless `fuse` is false), the
/// COLMAP model in `format`.
fn reconstruct(out: &Path, fuse: bool, format: ColmapFormat) {
    let graphs = Scene;
    let spec = spec();
    let mut stream: Stream<_, usize> = Stream::new(&graphs, &spec).unwrap();
    let mut selection = OutputSelection::all();
    selection.colmap_format = format;
    if !fuse {
        selection.fuse = None;
    }
    let mut writers = Writers::new(out, &selection).unwrap();
    writers
        .begin(&SequenceInfo {
            model_width: W,
            model_height: H,
            expected_frames: Some(FRAMES),
        })
        .unwrap();
    let mut write = |results: Vec<wint3r::FrameResult<usize>>| {
        for r in results {
            let (r, i) = r.split();
            let colors = Array3::from_shape_fn((H, W, 3), |(v, u, c)| {
                let (k, p, _) = cast(i, u, v);
                texture(k, p)[c]
            });
            let mut ctx = FrameContext::new(format!("frame_{i:03}.png"), CROP, colors);
            ctx.focal = Some(F);
            writers.frame(&r, &ctx).unwrap();
        }
    };
    for i in 0..FRAMES {
        let image = Array3::from_elem((3, H, W), i as f32);
        write(stream.push(image.view(), i).unwrap());
    }
    write(stream.finish().unwrap());
    writers
        .finish(&RunSummary {
            frames: FRAMES,
            complete: true,
            ..RunSummary::default()
        })
        .unwrap();
}

/// (frame, u, v) of a model pixel.
type Seen = (usize, usize, usize);

/// The exact correspondences: the pixels of all frames grouped by the surface point they see.
fn expected_tracks() -> Vec<Vec<Seen>> {
    let mut by_point: BTreeMap<(usize, i64, i64), Vec<Seen>> = BTreeMap::new();
    for i in 0..FRAMES {
        for v in 0..H {
            for u in 0..W {
                let (k, p, _) = cast(i, u, v);
                // Pixel centres fall on a 1/256 grid of each plane: exact keys.
                let key = (
                    k,
                    (p[0] * 256.0).round() as i64,
                    (p[1] * 256.0).round() as i64,
                );
                by_point.entry(key).or_default().push((i, u, v));
            }
        }
    }
    let mut tracks: Vec<_> = by_point.into_values().collect();
    tracks.sort();
    tracks
}

/// images.txt → image id → its POINTS2D as (x, y, POINT3D_ID).
fn points2d(text: &str) -> BTreeMap<usize, Vec<(f64, f64, usize)>> {
    let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    lines
        .chunks(2)
        .map(|pair| {
            let id = pair[0].split(' ').next().unwrap().parse().unwrap();
            let t: Vec<&str> = pair[1].split(' ').filter(|s| !s.is_empty()).collect();
            let pts = t
                .chunks(3)
                .map(|c| {
                    (
                        c[0].parse().unwrap(),
                        c[1].parse().unwrap(),
                        c[2].parse().unwrap(),
                    )
                })
                .collect();
            (id, pts)
        })
        .collect()
}

/// A points3D.txt line: id, error, track of (IMAGE_ID, POINT2D_IDX).
type Point3d = (usize, f64, Vec<(usize, usize)>);

fn points3d(text: &str) -> Vec<Point3d> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| {
            let t: Vec<&str> = l.split(' ').collect();
            let n = |j: usize| t[j].parse::<usize>().unwrap();
            let track = (8..t.len()).step_by(2).map(|j| (n(j), n(j + 1))).collect();
            (n(0), t[7].parse().unwrap(), track)
        })
        .collect()
}

/// The model's tracks as model pixels, checking that each observation points back.
fn model_tracks(dir: &Path) -> (Vec<Vec<Seen>>, Vec<f64>) {
    let read = |n: &str| std::fs::read_to_string(dir.join(n)).unwrap();
    let images = points2d(&read("images.txt"));
    let mut tracks = Vec::new();
    let mut errors = Vec::new();
    let mut listed = 0;
    for (id, error, track) in points3d(&read("points3D.txt")) {
        let mut seen = Vec::new();
        for (image, idx) in track {
            let (x, y, back) = images[&image][idx];
            assert_eq!(back, id, "POINTS2D {idx} of image {image} points back");
            // Original pixel → model pixel through the crop: x = 2 (u + ½), y = 2 (v + ½ + 4).
            let (u, v) = (x / 2.0 - 0.5, y / 2.0 - 4.5);
            assert_eq!(
                (u.fract(), v.fract()),
                (0.0, 0.0),
                "a pixel centre: {x} {y}"
            );
            seen.push((image - 1, u as usize, v as usize));
            listed += 1;
        }
        seen.sort();
        tracks.push(seen);
        errors.push(error);
    }
    let total: usize = images.values().map(Vec::len).sum();
    assert_eq!(
        total, listed,
        "images.txt lists exactly the tracks' observations"
    );
    tracks.sort();
    (tracks, errors)
}

#[test]
fn fused_tracks_are_exactly_the_scene_correspondences() {
    let dir = tempfile::tempdir().unwrap();
    reconstruct(dir.path(), true, ColmapFormat::Text);
    let want = expected_tracks();
    let (got, errors) = model_tracks(&dir.path().join("colmap/sparse/0"));
    assert_eq!(got.len(), want.len());
    assert_eq!(got, want);
    // Each plane hides part of the one behind in some frames and not in others: a hidden
    // point's track skips those frames, and points seen throughout have tracks of all frames.
    // (Here the two-way test alone already rejects a hidden point, as the planes move by
    // different steps; src/fuse/tests.rs has the depth test reject what the pixels accept.)
    assert!(want.iter().any(|t| t.len() == FRAMES));
    assert!(want.iter().any(|t| {
        let frames: Vec<usize> = t.iter().map(|s| s.0).collect();
        frames.windows(2).any(|w| w[1] > w[0] + 1)
    }));
    assert!(errors.iter().all(|e| *e >= 0.0 && *e < 1e-3), "{errors:?}");
    // The PLY and the GLB hold the fused points too.
    let ply = std::fs::read(dir.path().join("points.ply")).unwrap();
    let head = String::from_utf8_lossy(&ply[..512]);
    assert!(
        head.contains(&format!("element vertex {}\n", want.len())),
        "{head}"
    );
    let run: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("run.json")).unwrap()).unwrap();
    let fused = &run["colmap"]["fused"];
    assert_eq!(fused["pixels"], (FRAMES * H * W) as u64);
    assert_eq!(fused["points"], want.len() as u64);
    let lengths: Vec<u64> = serde_json::from_value(fused["track_lengths"].clone()).unwrap();
    let mut want_lengths = vec![0u64; FRAMES + 1];
    for t in &want {
        want_lengths[t.len()] += 1;
    }
    assert_eq!(lengths, want_lengths);
    eprintln!(
        "scene: {} pixels fused into {} points; tracks by length {lengths:?}",
        FRAMES * H * W,
        want.len()
    );
}

#[test]
fn no_fuse_keeps_one_point_per_pixel_with_its_own_observation() {
    let dir = tempfile::tempdir().unwrap();
    reconstruct(dir.path(), false, ColmapFormat::Text);
    let (got, _) = model_tracks(&dir.path().join("colmap/sparse/0"));
    assert_eq!(got.len(), FRAMES * H * W);
    assert!(got.iter().all(|t| t.len() == 1));
}

#[test]
fn pycolmap_reads_the_fused_model_and_its_bundle_adjustment_converges_at_zero_error() {
    let dir = tempfile::tempdir().unwrap();
    reconstruct(dir.path(), true, ColmapFormat::Binary);
    let python = common::repo().join(".venv/bin/python");
    assert!(
        python.is_file(),
        "{} is missing: run scripts/setup-python.sh (or `make test`)",
        python.display()
    );
    let out = std::process::Command::new(&python)
        .arg(common::repo().join("tests/it/fuse_ba.py"))
        .arg(dir.path().join("colmap/sparse/0"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "pycolmap failed: {stderr}");
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    eprintln!("pycolmap: {r}");
    let f = |k: &str| r[k].as_f64().unwrap();
    assert_eq!(r["images"], FRAMES);
    let want = expected_tracks();
    assert_eq!(r["points"], want.len());
    let multi = want.iter().filter(|t| t.len() > 1);
    assert_eq!(r["points_adjusted"], multi.clone().count());
    assert_eq!(
        r["observations_adjusted"],
        multi.map(Vec::len).sum::<usize>()
    );
    assert!(f("mean_track_length") > 1.0, "{r}");
    assert!(f("error_before") < 1e-3, "{r}");
    assert!(f("error_perturbed") > 0.5, "{r}");
    assert!(f("error_after") < 1e-3, "{r}");
    assert_eq!(
        r["termination"], "BundleAdjustmentTerminationType.CONVERGENCE",
        "{r}"
    );
    assert_eq!(r["usable"], true);
}

/// The CLI on the tiny model, fused (the default) and `--no-fuse`: the fusion takes exactly the
/// per-frame cloud's points, every one of them ends in one track, and points.ply, points3D.txt
/// and run.json agree on the counts. (The tiny model's random weights make point maps that no
/// pinhole describes, so next to nothing fuses there: the counts, not the merging, are checked.)
#[test]
fn the_cli_fuses_the_per_frame_cloud_and_reports_its_counts() {
    let dir = tempfile::tempdir().unwrap();
    let input = common::repo().join("samples/scene");
    let args = [
        "--size",
        "128",
        "--max-frames",
        "5",
        "--no-edge-filter",
        "--colmap-format",
        "text",
    ];
    let fused = dir.path().join("fused");
    common::cli::reconstruct(&input, &fused, &args).assert_ok();
    let per_frame = dir.path().join("per-frame");
    let no_fuse = [&args[..], &["--no-fuse"]].concat();
    common::cli::reconstruct(&input, &per_frame, &no_fuse).assert_ok();
    let count = |out: &Path| {
        let ply = std::fs::read(out.join("points.ply")).unwrap();
        let head = String::from_utf8_lossy(&ply[..512]).into_owned();
        let n = head
            .lines()
            .find_map(|l| l.strip_prefix("element vertex "))
            .unwrap();
        n.parse::<u64>().unwrap()
    };
    let run = common::cli::read_json(&fused.join("run.json"));
    let f = &run["colmap"]["fused"];
    let pixels = f["pixels"].as_u64().unwrap();
    assert_eq!(pixels, count(&per_frame));
    assert_eq!(f["points"].as_u64().unwrap(), count(&fused));
    let lengths: Vec<u64> = serde_json::from_value(f["track_lengths"].clone()).unwrap();
    assert_eq!(lengths.iter().sum::<u64>(), count(&fused));
    let observations: u64 = lengths.iter().enumerate().map(|(n, c)| n as u64 * c).sum();
    assert_eq!(observations, pixels);
    let p3d = std::fs::read_to_string(fused.join("colmap/sparse/0/points3D.txt")).unwrap();
    let tracks = points3d(&p3d);
    assert_eq!(tracks.len() as u64, count(&fused));
    let listed: usize = tracks.iter().map(|t| t.2.len()).sum();
    assert_eq!(
        listed as u64,
        run["colmap"]["observations"].as_u64().unwrap()
    );
    let per_frame_run = common::cli::read_json(&per_frame.join("run.json"));
    assert!(per_frame_run["colmap"].get("fused").is_none());
    eprintln!(
        "tiny model: {pixels} pixels fused into {} points; {lengths:?}",
        count(&fused)
    );
}
