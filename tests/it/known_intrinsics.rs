//! `reconstruct --intrinsics` through the real binary: the given camera, mapped through the
//! frames' resize and crop, is the camera of every output (cameras.json, COLMAP,
//! transforms.json, the GLB's frustums); with `--rays-from-intrinsics` every COLMAP point
//! projects onto its own pixel; bad values are refused naming the value.

use crate::common;

use common::cli::{read_json, reconstruct};

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::common::scene_frames;

/// The room frames and their intrinsics, beside the repository.
fn room() -> PathBuf {
    let d = common::repo().join("../shared/data/room");
    assert!(
        d.join("condition.npz").is_file() && d.join("rgb/0.png").is_file(),
        "{}: missing (the room frames and condition.npz live in shared/data/room)",
        d.display()
    );
    d
}

fn close(got: f64, want: f64, tol: f64, what: &str) {
    assert!(
        (got - want).abs() <= tol * want.abs().max(1.0),
        "{what}: {got} against {want}"
    );
}

/// A COLMAP text model: cameras (fx, fy, cx, cy, w, h), images (camera, R, t, name, 2D
/// points) and points (xyz, track).
struct Colmap {
    cameras: HashMap<u64, [f64; 6]>,
    images: HashMap<u64, Image>,
    points: Vec<([f64; 3], Track)>,
}

/// A point's observations: (IMAGE_ID, POINT2D_IDX).
type Track = Vec<(u64, usize)>;

struct Image {
    camera: u64,
    w2c_r: Matrix3<f64>,
    w2c_t: Vector3<f64>,
    points2d: Vec<[f64; 2]>,
}

fn data_lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(String::from)
        .collect()
}

fn nums(line: &str) -> Vec<f64> {
    line.split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect()
}

fn read_colmap(dir: &Path) -> Colmap {
    let mut cameras = HashMap::new();
    for l in data_lines(&dir.join("cameras.txt")) {
        let w: Vec<&str> = l.split_whitespace().collect();
        assert_eq!(w[1], "PINHOLE", "{l}");
        let v: Vec<f64> = w[2..].iter().map(|x| x.parse().unwrap()).collect();
        cameras.insert(w[0].parse().unwrap(), [v[2], v[3], v[4], v[5], v[0], v[1]]);
    }
    let mut images = HashMap::new();
    let lines = data_lines(&dir.join("images.txt"));
    for pair in lines.chunks(2) {
        let w: Vec<&str> = pair[0].split_whitespace().collect();
        let v: Vec<f64> = w[1..8].iter().map(|x| x.parse().unwrap()).collect();
        let q = UnitQuaternion::from_quaternion(Quaternion::new(v[0], v[1], v[2], v[3]));
        let p = nums(pair.get(1).map_or("", |s| s.as_str()));
        images.insert(
            w[0].parse().unwrap(),
            Image {
                camera: w[8].parse().unwrap(),
                w2c_r: *q.to_rotation_matrix().matrix(),
                w2c_t: Vector3::new(v[4], v[5], v[6]),
                points2d: p.chunks(3).map(|c| [c[0], c[1]]).collect(),
            },
        );
    }
    let points = data_lines(&dir.join("points3D.txt"))
        .iter()
        .map(|l| {
            let v = nums(l);
            let track = v[8..]
                .chunks(2)
                .map(|c| (c[0] as u64, c[1] as usize))
                .collect();
            ([v[1], v[2], v[3]], track)
        })
        .collect();
    Colmap {
        cameras,
        images,
        points,
    }
}

/// The largest distance, in pixels, of a point's projection from its observation.
fn worst_reprojection(m: &Colmap) -> (f64, usize) {
    let (mut worst, mut n) = (0f64, 0);
    for (xyz, track) in &m.points {
        for &(img, idx) in track {
            let im = &m.images[&img];
            let k = m.cameras[&im.camera];
            let c = im.w2c_r * Vector3::from(*xyz) + im.w2c_t;
            let (u, v) = (k[0] * c.x / c.z + k[2], k[1] * c.y / c.z + k[3]);
            let o = im.points2d[idx];
            worst = worst.max((u - o[0]).hypot(v - o[1]));
            n += 1;
        }
    }
    (worst, n)
}

#[test]
fn the_given_camera_is_every_outputs_camera() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_frames(dir.path(), 3);
    let out = dir.path().join("out");
    let (fx, fy, cx, cy) = (520.5, 515.25, 318.75, 243.5);
    reconstruct(
        &input,
        &out,
        &[
            "--size",
            "128",
            "--intrinsics",
            &format!("{fx},{fy},{cx},{cy}"),
            "--outputs",
            "cameras,colmap,ply,nerfstudio,glb,run",
            "--colmap-format",
            "text",
        ],
    )
    .assert_ok();
    // 640×480 → 128×96: 0.2 model pixels per original pixel, no crop.
    let cams = read_json(&out.join("cameras.json"));
    let frames = cams["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 3);
    for f in frames {
        let k = &f["intrinsics"];
        let m = &f["model_intrinsics"];
        assert_eq!(f["focal_source"], "given");
        for (key, want, model) in [
            ("fx", fx, 0.2 * fx),
            ("fy", fy, 0.2 * fy),
            ("cx", cx, 0.2 * cx),
            ("cy", cy, 0.2 * cy),
        ] {
            close(k[key].as_f64().unwrap(), want, 1e-12, key);
            close(m[key].as_f64().unwrap(), model, 1e-12, key);
        }
        assert_eq!(
            (k["width"].as_u64(), k["height"].as_u64()),
            (Some(640), Some(480))
        );
    }
    let colmap = read_colmap(&out.join("colmap/sparse/0"));
    assert_eq!(colmap.cameras.len(), 3);
    for k in colmap.cameras.values() {
        assert_eq!(*k, [fx, fy, cx, cy, 640.0, 480.0]);
    }
    let t = read_json(&out.join("transforms.json"));
    for f in t["frames"].as_array().unwrap() {
        for (key, want) in [("fl_x", fx), ("fl_y", fy), ("cx", cx), ("cy", cy)] {
            close(f[key].as_f64().unwrap(), want, 1e-12, key);
        }
    }
    let run = read_json(&out.join("run.json"));
    assert_eq!(run["intrinsics"]["given"], "one camera (fx,fy,cx,cy)");
    assert_eq!(run["intrinsics"]["rays_from_intrinsics"], false);

    // The GLB's frustums: each far corner projects through the given camera onto a corner
    // of the original image.
    let bytes = std::fs::read(out.join("scene.glb")).unwrap();
    let gltf = gltf::Gltf::from_slice(&bytes).expect("valid glTF");
    let blob = gltf.blob.as_deref().expect("binary chunk");
    let k = Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0);
    let mut cameras = 0;
    for node in gltf.nodes().filter(|n| n.camera().is_some()) {
        cameras += 1;
        let prim = node.mesh().unwrap().primitives().next().unwrap();
        let pos: Vec<[f32; 3]> = prim
            .reader(|_| Some(blob))
            .read_positions()
            .unwrap()
            .collect();
        let mut corners: Vec<(i64, i64)> = pos
            .iter()
            .filter(|p| **p != [0.0; 3])
            .map(|p| {
                // glTF camera axes → OpenCV camera axes, then the pinhole.
                let x = Vector3::new(f64::from(p[0]), -f64::from(p[1]), -f64::from(p[2]));
                let px = k * (x / x.z);
                assert!(
                    (px.x - px.x.round()).abs() < 1e-3 && (px.y - px.y.round()).abs() < 1e-3,
                    "{px}"
                );
                (px.x.round() as i64, px.y.round() as i64)
            })
            .collect();
        corners.sort();
        corners.dedup();
        assert_eq!(corners, [(0, 0), (0, 480), (640, 0), (640, 480)]);
    }
    assert_eq!(cameras, 3);
}

/// The room frames (434×350, resized and cropped to the model's 512×384 bucket) with their
/// own per-frame intrinsics, by name: cameras.json holds them exactly, and with the rays
/// taken from them every COLMAP point projects onto its own pixel (and without, not).
#[test]
fn rays_from_the_room_cameras_reproject_every_point_to_its_pixel() {
    let room = room();
    let gt = wint3r::eval::gt::GroundTruth::open(&room.join("condition.npz"), 1000.0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in");
    std::fs::create_dir_all(&input).unwrap();
    let frames = 3;
    let mut lines = String::from("# name fx fy cx cy (pixel centres at +0.5)\n");
    let mut want = Vec::new();
    for i in 0..frames {
        let name = format!("{i}.png");
        std::fs::copy(room.join("rgb").join(&name), input.join(&name)).unwrap();
        // condition.npz is OpenCV's (pixel centres at the integers): half a pixel on.
        let k = gt.intrinsics(i).unwrap();
        let row = [k[(0, 0)], k[(1, 1)], k[(0, 2)] + 0.5, k[(1, 2)] + 0.5];
        lines += &format!("{name} {} {} {} {}\n", row[0], row[1], row[2], row[3]);
        want.push(row);
    }
    let file = dir.path().join("intrinsics.txt");
    std::fs::write(&file, lines).unwrap();
    let run = |out: &Path, rays: bool| {
        let mut args = vec![
            "--size",
            "256",
            "--intrinsics",
            file.to_str().unwrap(),
            "--no-edge-filter",
            "--max-depth",
            "0",
            // Each pixel's own point: a fused point is the mean of its track's observations.
            "--no-fuse",
            "--outputs",
            "cameras,colmap,run",
            "--colmap-format",
            "text",
        ];
        if rays {
            args.push("--rays-from-intrinsics");
        }
        reconstruct(&input, out, &args).assert_ok();
        read_colmap(&out.join("colmap/sparse/0"))
    };
    let out = dir.path().join("rays");
    let model = run(&out, true);
    let cams = read_json(&out.join("cameras.json"));
    for (f, k) in cams["frames"].as_array().unwrap().iter().zip(&want) {
        let got = &f["intrinsics"];
        for (key, w) in ["fx", "fy", "cx", "cy"].iter().zip(k) {
            close(got[key].as_f64().unwrap(), *w, 1e-12, key);
        }
        assert_eq!(
            (got["width"].as_u64(), got["height"].as_u64()),
            (Some(434), Some(350))
        );
        // 434×350 → 256×206, cut to 256×192 from row 7: scaled by 256/434, 206/350, and
        // moved up by the crop.
        let m = &f["model_intrinsics"];
        assert_eq!(
            (m["width"].as_u64(), m["height"].as_u64()),
            (Some(256), Some(192))
        );
        close(
            m["fx"].as_f64().unwrap(),
            k[0] * 256.0 / 434.0,
            1e-12,
            "model fx",
        );
        close(
            m["fy"].as_f64().unwrap(),
            k[1] * 206.0 / 350.0,
            1e-12,
            "model fy",
        );
        close(
            m["cx"].as_f64().unwrap(),
            k[2] * 256.0 / 434.0,
            1e-12,
            "model cx",
        );
        close(
            m["cy"].as_f64().unwrap(),
            k[3] * 206.0 / 350.0 - 7.0,
            1e-12,
            "model cy",
        );
    }
    let (worst, n) = worst_reprojection(&model);
    assert_eq!(
        n,
        frames * 256 * 192,
        "every pixel is a point with its observation"
    );
    assert!(worst < 1e-3, "worst reprojection {worst} px");
    let mean = read_json(&out.join("run.json"))["colmap"]["mean_reprojection_error_px"]
        .as_f64()
        .unwrap();
    assert!(mean < 1e-4, "{mean}");

    // The model's own rays do not agree with the given camera: the check above can fail.
    let (worst, _) = worst_reprojection(&run(&dir.path().join("own"), false));
    assert!(
        worst > 0.5,
        "worst reprojection {worst} px without the rays"
    );
}

#[test]
fn bad_intrinsics_are_refused_naming_the_value() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_frames(dir.path(), 2);
    let out = dir.path().join("out");
    let three = dir.path().join("three.txt");
    std::fs::write(
        &three,
        "500 500 320 240\n500 500 320 240\n500 500 320 240\n",
    )
    .unwrap();
    let distorted = dir.path().join("cameras.txt");
    std::fs::write(&distorted, "1 OPENCV 640 480 500 500 320 240 0.2 0 0 0\n").unwrap();
    let other_size = dir.path().join("other.txt");
    std::fs::write(&other_size, "1 PINHOLE 1280 960 1000 1000 640 480\n").unwrap();
    let three = three.to_str().unwrap();
    for (value, needles) in [
        (
            "0,500,320,240",
            vec!["--intrinsics 0,500,320,240", "focal fx = 0 must be above 0"],
        ),
        ("500,-2,320,240", vec!["focal fy = -2 must be above 0"]),
        ("500,500,NaN,240", vec!["cx = NaN is not finite"]),
        ("500,500,320", vec!["3 numbers, expected fx,fy,cx,cy"]),
        (
            "500,500,2000,240",
            vec![
                "principal point (2000, 240) is far outside the 640×480 image",
                "frame 0",
            ],
        ),
        (three, vec!["3 cameras for 2 frames"]),
        (
            distorted.to_str().unwrap(),
            vec!["OPENCV has distortion 0.2"],
        ),
        (
            other_size.to_str().unwrap(),
            vec!["the camera is for 1280×960 images", "is 640×480"],
        ),
    ] {
        let run = reconstruct(&input, &out, &["--size", "64", "--intrinsics", value]);
        let mut needles = needles;
        needles.push("error");
        run.assert_fails(2, &needles);
    }
    let run = reconstruct(&input, &out, &["--rays-from-intrinsics"]);
    run.assert_fails(2, &["--rays-from-intrinsics", "--intrinsics"]);
}
