//! The pictures of a run, read back by independent readers: scene.glb through the `gltf`
//! crate's validating reader, preview.png decoded, transforms.json reprojected, and view.html
//! opened in headless Chromium (`scripts/setup-chromium.sh` installs it; `make test` does).
//!
//! The scene: three cameras 0.6 apart along x, turning 0.15 rad each about y, each seeing a
//! plane 4–5.6 in front of it; the left half of every image is yellow, the right half magenta,
//! and confidence grows from left to right.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3, Vector4};
use ndarray::{Array2, Array3};
use wint3r::writers::{
    CropGeometry, FrameContext, OutputSelection, RunSummary, SequenceInfo, Sink, Writers,
};
use wint3r::{FrameResult, Pose, Slot};

const W: usize = 32;
const H: usize = 24;
/// Focal length in model pixels; the original image is twice the model's size.
const F: f64 = 30.0;
const FRAMES: usize = 3;
const YELLOW: [u8; 3] = [230, 230, 0];
const MAGENTA: [u8; 3] = [230, 0, 230];
/// The path colours of the first and last camera.
const BLUE: [u8; 3] = [0, 0, 255];
const RED: [u8; 3] = [255, 0, 0];

fn rotation(i: usize) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.15 * i as f64)
}

fn centre(i: usize) -> Vector3<f64> {
    Vector3::new(0.6 * i as f64, 0.0, 0.0)
}

fn local_point(u: usize, v: usize) -> Vector3<f64> {
    let z = 4.0 + 0.05 * u as f64;
    Vector3::new(
        (u as f64 + 0.5 - W as f64 / 2.0) / F * z,
        (v as f64 + 0.5 - H as f64 / 2.0) / F * z,
        z,
    )
}

fn frame(i: usize) -> (FrameResult, FrameContext) {
    let (q, t) = (rotation(i), centre(i));
    let local = Array3::from_shape_fn((H, W, 3), |(v, u, c)| local_point(u, v)[c] as f32);
    let world = Array3::from_shape_fn((H, W, 3), |(v, u, c)| (q * local_point(u, v) + t)[c] as f32);
    let c = q.quaternion().coords;
    let result = FrameResult {
        index: i,
        points_local: local,
        conf: Array2::from_shape_fn((H, W), |(_, u)| 1.0 + u as f32),
        points_world: world,
        pose: Pose {
            t: [t.x as f32, t.y as f32, t.z as f32],
            q: [c.x as f32, c.y as f32, c.z as f32, c.w as f32],
        },
        point_slot: Slot {
            window: 0,
            position: i,
        },
        pose_slot: Slot {
            window: 0,
            position: i,
        },
        tag: (),
    };
    let crop = CropGeometry {
        resized_w: W as u32,
        resized_h: H as u32,
        crop_x: 0,
        crop_y: 0,
        orig_w: 2 * W as u32,
        orig_h: 2 * H as u32,
    };
    let colours = Array3::from_shape_fn(
        (H, W, 3),
        |(_, u, c)| {
            if u < W / 2 { YELLOW[c] } else { MAGENTA[c] }
        },
    );
    let mut ctx = FrameContext::new(format!("{i:03}.png"), crop, colours);
    ctx.focal = Some(F);
    (result, ctx)
}

/// Writes the scene with `selection` into `out`.
fn write_scene(out: &Path, selection: &OutputSelection) {
    let mut w = Writers::new(out, selection).unwrap();
    w.begin(&SequenceInfo {
        model_width: W,
        model_height: H,
        expected_frames: Some(FRAMES),
    })
    .unwrap();
    for i in 0..FRAMES {
        let (f, ctx) = frame(i);
        w.frame(&f, &ctx).unwrap();
    }
    w.finish(&RunSummary {
        frames: FRAMES,
        complete: true,
        ..RunSummary::default()
    })
    .unwrap();
}

/// points.ply: (xyz, rgb) per vertex, after checking the header's layout.
fn read_ply(path: &Path) -> Vec<([f32; 3], [u8; 3])> {
    let bytes = std::fs::read(path).unwrap();
    let end = b"end_header\n";
    let at = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
    let head = std::str::from_utf8(&bytes[..at]).unwrap();
    let count: usize = head
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap();
    let body = &bytes[at..];
    assert_eq!(body.len(), 19 * count);
    body.chunks_exact(19)
        .map(|r| {
            let f = |i: usize| f32::from_le_bytes(r[i..i + 4].try_into().unwrap());
            ([f(0), f(4), f(8)], [r[12], r[13], r[14]])
        })
        .collect()
}

/// OpenCV → glTF axes: F = diag(1, −1, −1).
fn flip() -> Matrix4<f64> {
    Matrix4::from_diagonal(&Vector4::new(1.0, -1.0, -1.0, 1.0))
}

fn c2w(i: usize) -> Matrix4<f64> {
    let mut m = rotation(i).to_homogeneous();
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&centre(i));
    m
}

fn assert_close(got: f64, want: f64, scale: f64, what: &str) {
    let tol = 1e-5 * (scale + want.abs());
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got}, want {want} (tolerance {tol})"
    );
}

#[test]
fn scene_glb_is_valid_gltf_with_the_ply_points_and_a_frustum_per_camera() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    write_scene(&out, &OutputSelection::all());
    let bytes = std::fs::read(out.join("scene.glb")).unwrap();
    // The validating reader: every index, accessor type and buffer reference checked.
    let gltf = gltf::Gltf::from_slice(&bytes).expect("scene.glb is valid glTF");
    let blob = gltf.blob.as_deref().expect("binary chunk");
    for buffer in gltf.buffers() {
        assert!(buffer.length() <= blob.len() && blob.len() - buffer.length() < 4);
    }
    for a in gltf.accessors() {
        let view = a.view().expect("accessor has a buffer view");
        assert!(view.offset() + view.length() <= view.buffer().length());
        let stride = view.stride().unwrap_or(a.size());
        assert!(a.count() > 0, "accessor {}", a.index());
        assert!(
            a.offset() + stride * (a.count() - 1) + a.size() <= view.length(),
            "accessor {} overruns its view",
            a.index()
        );
    }
    // The validator runs: a node naming a mesh that does not exist is refused.
    let text = String::from_utf8_lossy(&bytes[20..20 + 64]).into_owned();
    assert!(text.starts_with('{'), "{text}");
    let mut bad = bytes.clone();
    let json_len = u32::from_le_bytes(bad[12..16].try_into().unwrap()) as usize;
    let json = std::str::from_utf8(&bad[20..20 + json_len]).unwrap();
    let at = 20 + json.find("\"mesh\":0").expect("a node with mesh 0") + "\"mesh\":".len();
    bad[at] = b'9';
    assert!(
        gltf::Gltf::from_slice(&bad).is_err(),
        "a dangling mesh index"
    );

    let read = |mesh: &gltf::Mesh| -> (Vec<[f32; 3]>, Vec<[u8; 4]>, gltf::mesh::Mode) {
        let p = mesh.primitives().next().unwrap();
        let r = p.reader(|_| Some(blob));
        let pos: Vec<[f32; 3]> = r.read_positions().unwrap().collect();
        let col: Vec<[u8; 4]> = r.read_colors(0).unwrap().into_rgba_u8().collect();
        assert_eq!(pos.len(), col.len());
        (pos, col, p.mode())
    };
    let nodes: Vec<gltf::Node> = gltf.nodes().collect();
    let named = |n: &str| nodes.iter().find(|x| x.name() == Some(n)).unwrap().clone();

    // Points: the PLY's, in glTF axes, with their colours and POSITION bounds.
    let ply = read_ply(&out.join("points.ply"));
    assert_eq!(ply.len(), FRAMES * W * H);
    let points = named("points");
    let mesh = points.mesh().unwrap();
    let (pos, col, mode) = read(&mesh);
    assert_eq!(mode, gltf::mesh::Mode::Points);
    assert_eq!(pos.len(), ply.len(), "point count = the PLY's");
    for (k, ((p, c), (xyz, rgb))) in pos.iter().zip(&col).zip(&ply).enumerate() {
        assert_eq!(*p, [xyz[0], -xyz[1], -xyz[2]], "point {k}");
        assert_eq!(c[..3], rgb[..], "point {k}");
    }
    let prim = mesh.primitives().next().unwrap();
    let bounds = prim.bounding_box();
    for axis in 0..3 {
        let sign = if axis == 0 { 1.0 } else { -1.0 };
        let vals = ply.iter().map(|(p, _)| sign * p[axis]);
        let lo = vals.clone().fold(f32::INFINITY, f32::min);
        let hi = vals.fold(f32::NEG_INFINITY, f32::max);
        assert_eq!(
            (bounds.min[axis], bounds.max[axis]),
            (lo, hi),
            "axis {axis}"
        );
    }
    assert!(
        prim.attributes()
            .any(|(s, _)| s == gltf::Semantic::Extras("CONFIDENCE".into())),
        "_CONFIDENCE attribute"
    );

    // One frustum per camera, at its pose: node matrix = F·c2w·F, apex at the centre, the
    // far corners reprojecting to the original image's corners.
    let cams: Vec<&gltf::Node> = nodes.iter().filter(|n| n.camera().is_some()).collect();
    assert_eq!(cams.len(), FRAMES);
    let k = Matrix3::new(
        2.0 * F,
        0.0,
        W as f64,
        0.0,
        2.0 * F,
        H as f64,
        0.0,
        0.0,
        1.0,
    );
    for (i, node) in cams.iter().enumerate() {
        assert_eq!(
            node.name(),
            Some(format!("frame {i:06}: {i:03}.png").as_str())
        );
        let m = Matrix4::from(node.transform().matrix()).map(f64::from);
        let want = flip() * c2w(i) * flip();
        for (g, w) in m.iter().zip(want.iter()) {
            assert_close(*g, *w, 1.0, &format!("camera {i} matrix"));
        }
        let (pos, col, mode) = read(&node.mesh().unwrap());
        assert_eq!(mode, gltf::mesh::Mode::Lines);
        assert_eq!(pos.len(), 16, "eight edges");
        let colour = [col[0][0], col[0][1], col[0][2]];
        if i == 0 {
            assert_eq!(colour, BLUE);
        }
        if i == FRAMES - 1 {
            assert_eq!(colour, RED);
        }
        let apex = m * Vector4::new(0.0, 0.0, 0.0, 1.0);
        let c = flip() * centre(i).push(1.0);
        for a in 0..3 {
            assert_close(apex[a], c[a], 1.0, &format!("camera {i} apex"));
        }
        let mut corners: Vec<(i64, i64)> = pos
            .iter()
            .filter(|p| **p != [0.0; 3])
            .map(|p| {
                // glTF camera axes → OpenCV camera axes, then the pinhole.
                let x = Vector3::new(f64::from(p[0]), -f64::from(p[1]), -f64::from(p[2]));
                let px = k * (x / x.z);
                (px.x.round() as i64, px.y.round() as i64)
            })
            .collect();
        corners.sort();
        corners.dedup();
        assert_eq!(corners, [(0, 0), (0, 48), (64, 0), (64, 48)], "camera {i}");
    }
    let (path, _, mode) = read(&named("trajectory").mesh().unwrap());
    assert_eq!(mode, gltf::mesh::Mode::LineStrip);
    assert_eq!(path.len(), FRAMES);
    for (i, p) in path.iter().enumerate() {
        assert_close(f64::from(p[0]), 0.6 * i as f64, 1.0, "path x");
    }
}

/// Pixels within 2 of `colour` (anti-aliasing is off, so drawn colours are exact).
fn count(img: &image::RgbImage, colour: [u8; 3]) -> usize {
    img.pixels()
        .filter(|p| p.0.iter().zip(colour).all(|(a, b)| a.abs_diff(b) <= 2))
        .count()
}

#[test]
fn preview_png_shows_the_points_and_the_camera_path() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let mut sel = OutputSelection::none();
    sel.preview = true;
    write_scene(&out, &sel);
    let names: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["preview.png"], "the cloud's temp files are gone");
    let img = image::open(out.join("preview.png")).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (1024, 768));
    let background = count(&img, [24, 24, 28]);
    let drawn = img.pixels().len() - background;
    assert!(drawn > img.pixels().len() / 100, "{drawn} pixels drawn");
    for (name, c, least) in [
        ("yellow points", YELLOW, 500),
        ("magenta points", MAGENTA, 500),
    ] {
        let n = count(&img, c);
        assert!(n >= least, "{name}: {n} pixels");
    }
    for (name, c) in [("first camera", BLUE), ("last camera", RED)] {
        let n = count(&img, c);
        assert!(n >= 20, "{name}'s frustum and path: {n} pixels");
    }
}

#[test]
fn transforms_json_reprojects_every_point_to_its_pixel() {
    let dir = tempfile::tempdir().unwrap();
    let (out, images) = (dir.path().join("out"), dir.path().join("frames"));
    std::fs::create_dir_all(&images).unwrap();
    for i in 0..FRAMES {
        std::fs::write(images.join(format!("{i:03}.png")), b"").unwrap();
    }
    let mut sel = OutputSelection::none();
    sel.points_ply = true;
    sel.nerfstudio = true;
    sel.images_dir = Some(images.clone());
    // Frame by frame, so that each point's pixel is known.
    sel.fuse = None;
    write_scene(&out, &sel);
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("transforms.json")).unwrap()).unwrap();
    assert_eq!(doc["ply_file_path"], "points.ply");
    let ply = read_ply(&out.join(doc["ply_file_path"].as_str().unwrap()));
    let frames = doc["frames"].as_array().unwrap();
    assert_eq!(frames.len(), FRAMES);
    for (i, fr) in frames.iter().enumerate() {
        let file = out.join(fr["file_path"].as_str().unwrap());
        assert_eq!(
            file.canonicalize().unwrap(),
            images.join(format!("{i:03}.png")).canonicalize().unwrap()
        );
        let num = |k: &str| fr[k].as_f64().unwrap();
        assert_eq!((num("w"), num("h")), (64.0, 48.0));
        let rows: Vec<Vec<f64>> = serde_json::from_value(fr["transform_matrix"].clone()).unwrap();
        assert_eq!(rows.len(), 4);
        let m = Matrix4::from_fn(|r, c| rows[r][c]);
        // nerfstudio's OpenGL camera axes back to OpenCV's.
        let cv = m * Matrix4::from_diagonal(&Vector4::new(1.0, -1.0, -1.0, 1.0));
        let r = Rotation3::from_matrix_unchecked(cv.fixed_view::<3, 3>(0, 0).into_owned());
        let t = cv.fixed_view::<3, 1>(0, 3).into_owned();
        // Frame i's points are records i·W·H … of points.ply, row-major.
        for v in 0..H {
            for u in 0..W {
                let p = ply[i * W * H + v * W + u].0;
                let x = r.inverse() * (Vector3::from(p.map(f64::from)) - t);
                let px = num("fl_x") * x.x / x.z + num("cx");
                let py = num("fl_y") * x.y / x.z + num("cy");
                assert!((0.0..=64.0).contains(&px) && (0.0..=48.0).contains(&py));
                let what = format!("frame {i} pixel ({u}, {v})");
                assert_close(px, 2.0 * (u as f64 + 0.5), 64.0, &what);
                assert_close(py, 2.0 * (v as f64 + 0.5), 48.0, &what);
            }
        }
    }
}

/// Runs `scripts/chromium-headless.sh` with `args`, failing after two minutes.
fn chromium(args: &[String]) -> String {
    let script = common::repo().join("scripts/chromium-headless.sh");
    common::chromium_installed();
    // To files, not pipes: a page's DOM outgrows a pipe's buffer while we wait.
    let logs = tempfile::tempdir().unwrap();
    let (stdout, stderr) = (logs.path().join("stdout"), logs.path().join("stderr"));
    let file = |p: &Path| Stdio::from(std::fs::File::create(p).unwrap());
    let mut child = Command::new(&script)
        .args(args)
        .stdout(file(&stdout))
        .stderr(file(&stderr))
        .spawn()
        .unwrap_or_else(|e| panic!("{}: {e}", script.display()));
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("chromium {args:?} ran past two minutes");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let read = |p: &Path| String::from_utf8_lossy(&std::fs::read(p).unwrap()).into_owned();
    assert!(
        status.success(),
        "chromium {args:?}: {status}\n{}",
        read(&stderr)
    );
    read(&stdout)
}

fn screenshot(page: &Path, hash: &str, png: &Path) -> image::RgbImage {
    chromium(&[
        format!("--screenshot={}", png.display()),
        "--window-size=1024,768".into(),
        format!("file://{}{hash}", page.display()),
    ]);
    image::open(png).unwrap().to_rgb8()
}

/// The `data-` attributes of the page's body after its scripts ran.
fn body_data(dom: &str, key: &str) -> Option<String> {
    let body = &dom[dom.find("<body")?..];
    let body = &body[..body.find('>')?];
    let at = body.find(&format!("data-{key}=\""))? + key.len() + 7;
    let value = &body[at..];
    Some(
        value[..value.find('"')?]
            .replace("&quot;", "\"")
            .replace("&amp;", "&"),
    )
}

#[test]
fn view_html_draws_the_scene_in_headless_chromium() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let mut sel = OutputSelection::none();
    sel.html = true;
    write_scene(&out, &sel);
    let page: PathBuf = out.join("view.html").canonicalize().unwrap();

    // Page-side: it ran without errors, the slider changed the drawn count, a click on
    // camera 0 named it.
    let dom = chromium(&[
        "--dump-dom".into(),
        format!("file://{}#selftest", page.display()),
    ]);
    assert_eq!(
        body_data(&dom, "ready").as_deref(),
        Some("1"),
        "the page's script finished"
    );
    let check: serde_json::Value =
        serde_json::from_str(&body_data(&dom, "selftest").expect("self-check ran")).unwrap();
    assert_eq!(check["errors"], serde_json::json!([]), "console errors");
    let total = (FRAMES * W * H) as u64;
    assert_eq!(check["before"].as_u64(), Some(total));
    let after = check["after"].as_u64().unwrap();
    assert!(after < total / 5, "slider at 90%: {after} of {total} drawn");
    assert_eq!(check["picked"], "frame 0: 000.png");

    // The picture: points in both colours, the first and last frustum, fewer points when the
    // confidence slider is up (the left, yellow half has the lowest confidence).
    let all = screenshot(&page, "", &dir.path().join("all.png"));
    assert_eq!(all.dimensions(), (1024, 768));
    let distinct: std::collections::HashSet<[u8; 3]> = all.pixels().map(|p| p.0).collect();
    assert!(
        distinct.len() > 5,
        "the canvas is not blank: {} colours",
        distinct.len()
    );
    let (yellow, magenta) = (count(&all, YELLOW), count(&all, MAGENTA));
    assert!(
        yellow > 300 && magenta > 300,
        "points: {yellow} yellow, {magenta} magenta"
    );
    for (name, c) in [("first camera", BLUE), ("last camera", RED)] {
        let n = count(&all, c);
        assert!(n >= 10, "{name}'s frustum: {n} pixels");
    }
    let few = screenshot(&page, "#conf=0.6", &dir.path().join("few.png"));
    let (y2, m2) = (count(&few, YELLOW), count(&few, MAGENTA));
    assert!(
        y2 * 10 < yellow,
        "slider up: {y2} yellow pixels left of {yellow}"
    );
    assert!(m2 > 0, "the most confident points stay");
}

/// No frames, or one camera whose points were all filtered out: still valid files (glTF
/// without a point mesh or trajectory, a background-only preview), no panic.
#[test]
fn empty_and_pointless_runs_give_valid_pictures() {
    for frames in [0, 1] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out");
        let mut w = Writers::new(&out, &OutputSelection::all()).unwrap();
        w.begin(&SequenceInfo::default()).unwrap();
        for i in 0..frames {
            let (f, mut ctx) = frame(i);
            ctx.keep = Some(Array2::from_elem((H, W), false));
            w.frame(&f, &ctx).unwrap();
        }
        w.finish(&RunSummary::default()).unwrap();
        let bytes = std::fs::read(out.join("scene.glb")).unwrap();
        let gltf = gltf::Gltf::from_slice(&bytes).expect("valid glTF");
        assert_eq!(
            gltf.meshes().len(),
            frames,
            "{frames} frames: one frustum each"
        );
        assert_eq!(gltf.cameras().len(), frames);
        let img = image::open(out.join("preview.png")).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (1024, 768));
        let html = std::fs::read_to_string(out.join("view.html")).unwrap();
        assert!(html.contains("<script type=\"application/octet-stream\" id=\"points\"></script>"));
        let transforms: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("transforms.json")).unwrap()).unwrap();
        assert_eq!(transforms["frames"].as_array().unwrap().len(), frames);
    }
}
