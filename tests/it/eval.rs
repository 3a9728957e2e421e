//! `wint3r eval` on run directories and ground truth written here: a case with a known answer
//! (a trajectory moved by a known Sim(3), depth scaled by 2, a point cloud moved with the
//! trajectory) and the bad inputs the command must name rather than score as zero.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use nalgebra::{Matrix4, Rotation3, Unit, Vector3, Vector4};
use ndarray::Array2;
use serde_json::{Value, json};

const W: usize = 16;
const H: usize = 12;
const FOCAL: f64 = 14.0;
const FRAMES: usize = 6;
/// The known map from the run's world to the ground truth's.
const SCALE: f64 = 2.5;

fn wint3r(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_wint3r"))
        .args(args)
        .output()
        .expect("run the wint3r binary")
}

fn known_sim3() -> (f64, Rotation3<f64>, Vector3<f64>) {
    let r = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(0.3, 1.0, -0.2)), 0.8);
    (SCALE, r, Vector3::new(1.0, -2.0, 0.5))
}

fn gt_pose(i: usize) -> Matrix4<f64> {
    let f = i as f64;
    let r = Rotation3::from_axis_angle(
        &Unit::new_normalize(Vector3::new(0.1, 1.0, 0.05 * f)),
        0.15 * f,
    );
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
    m.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&Vector3::new(0.4 * f, 0.1 * f.sin(), 0.2 * f * f));
    m
}

/// The ground-truth pose seen from the run's world: the inverse of the known Sim(3).
fn run_pose(i: usize) -> Matrix4<f64> {
    let (s, r, t) = known_sim3();
    let g = gt_pose(i);
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(r.inverse().matrix() * g.fixed_view::<3, 3>(0, 0)));
    let p = r.inverse() * (g.fixed_view::<3, 1>(0, 3) - t) / s;
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&p);
    m
}

fn gt_depth(i: usize) -> Array2<f32> {
    Array2::from_shape_fn((H, W), |(v, u)| {
        (2.0 + 0.1 * v as f64 + 0.05 * u as f64 + 0.3 * i as f64) as f32
    })
}

fn rows(m: &Matrix4<f64>) -> Value {
    json!(
        (0..4)
            .map(|r| (0..4).map(|c| m[(r, c)]).collect::<Vec<_>>())
            .collect::<Vec<_>>()
    )
}

fn intrinsics() -> Value {
    json!({"width": W, "height": H, "fx": FOCAL, "fy": FOCAL, "cx": W as f64 / 2.0, "cy": H as f64 / 2.0})
}

/// A run directory as `reconstruct` writes it: model image = original image, depth = 2 × the
/// truth (a scale median scaling removes), points = the ground-truth points in the run's world.
fn write_run(dir: &Path, frames: usize, complete: bool) {
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    std::fs::create_dir_all(dir.join("conf")).unwrap();
    let list: Vec<Value> = (0..frames)
        .map(|i| {
            json!({"index": i, "image": format!("{i}.png"), "c2w": rows(&run_pose(i)),
                   "intrinsics": intrinsics(), "model_intrinsics": intrinsics()})
        })
        .collect();
    let cameras = json!({"format": "wint3r-cameras", "version": 1, "frames": list});
    std::fs::write(dir.join("cameras.json"), cameras.to_string()).unwrap();
    std::fs::write(
        dir.join("run.json"),
        json!({"format": "wint3r-run", "complete": complete}).to_string(),
    )
    .unwrap();
    let (s, r, t) = known_sim3();
    let mut body = Vec::new();
    let mut count = 0;
    for i in 0..frames {
        let d = gt_depth(i);
        ndarray_npy::write_npy(
            dir.join("depth").join(format!("{i:06}.npy")),
            &d.mapv(|x| 2.0 * x),
        )
        .unwrap();
        let conf = Array2::from_shape_fn((H, W), |(v, _)| if v < H / 2 { 1.0f32 } else { 5.0 });
        ndarray_npy::write_npy(dir.join("conf").join(format!("{i:06}.npy")), &conf).unwrap();
        for p in world_points(&gt_pose(i), &d) {
            let q = r.inverse() * (p - t) / s;
            for x in [q.x, q.y, q.z] {
                body.extend_from_slice(&(x as f32).to_le_bytes());
            }
            body.extend_from_slice(&[9, 9, 9]);
            body.extend_from_slice(&3.0f32.to_le_bytes());
            count += 1;
        }
    }
    let header = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {count}\nproperty float x\nproperty float y\n\
property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nproperty float confidence\nend_header\n"
    );
    std::fs::write(dir.join("points.ply"), [header.as_bytes(), &body].concat()).unwrap();
}

fn world_points(c2w: &Matrix4<f64>, d: &Array2<f32>) -> Vec<Vector3<f64>> {
    d.indexed_iter()
        .map(|((v, u), &z)| {
            let z = f64::from(z);
            let cam = Vector4::new(
                (u as f64 - W as f64 / 2.0) / FOCAL * z,
                (v as f64 - H as f64 / 2.0) / FOCAL * z,
                z,
                1.0,
            );
            (c2w * cam).xyz()
        })
        .collect()
}

/// Ground truth as a folder: poses/ (4×4 text), depth/ (.npy), intrinsics.txt.
fn write_gt_folder(dir: &Path, frames: usize) {
    std::fs::create_dir_all(dir.join("poses")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    for i in 0..frames {
        let m = gt_pose(i);
        let text: Vec<String> = (0..4)
            .map(|r| {
                (0..4)
                    .map(|c| format!("{:e}", m[(r, c)]))
                    .collect::<Vec<_>>()
                    .join(" ")
            })
            .collect();
        std::fs::write(dir.join("poses").join(format!("{i}.txt")), text.join("\n")).unwrap();
        ndarray_npy::write_npy(dir.join("depth").join(format!("{i}.npy")), &gt_depth(i)).unwrap();
    }
    // The principal point the run's points were made with (world_points).
    std::fs::write(
        dir.join("intrinsics.txt"),
        format!("{FOCAL} {FOCAL} {} {}", W as f64 / 2.0, H as f64 / 2.0),
    )
    .unwrap();
}

fn write_tum(path: &Path, frames: usize, offset: f64) {
    let mut text = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for i in 0..frames {
        let m = gt_pose(i);
        let r = Rotation3::from_matrix(&m.fixed_view::<3, 3>(0, 0).into_owned());
        let q = nalgebra::UnitQuaternion::from_rotation_matrix(&r);
        text += &format!(
            "{} {} {} {} {} {} {} {}\n",
            i as f64 + offset,
            m[(0, 3)],
            m[(1, 3)],
            m[(2, 3)],
            q.i,
            q.j,
            q.k,
            q.w
        );
    }
    std::fs::write(path, text).unwrap();
}

struct Case {
    _tmp: tempfile::TempDir,
    root: PathBuf,
}

impl Case {
    fn new(run_frames: usize, gt_frames: usize, complete: bool) -> Case {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().to_path_buf();
        write_run(&root.join("run"), run_frames, complete);
        write_gt_folder(&root.join("gt"), gt_frames);
        Case { _tmp: tmp, root }
    }

    fn p(&self, name: &str) -> String {
        self.root.join(name).to_string_lossy().into_owned()
    }

    /// Runs eval, expecting success; returns the report.
    fn report(&self, gt: &str, extra: &[&str]) -> Value {
        let (run, out) = (self.p("run"), self.p("report.json"));
        let mut args = vec!["eval", "--run", &run, "--gt", gt, "--out", &out];
        args.extend_from_slice(extra);
        let o = wint3r(&args);
        assert!(
            o.status.success(),
            "eval failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap()
    }

    /// Runs eval, expecting exit code 2; returns stderr.
    fn refused(&self, gt: &str, extra: &[&str]) -> String {
        let run = self.p("run");
        let mut args = vec!["eval", "--run", run.as_str(), "--gt", gt];
        args.extend_from_slice(extra);
        let o = wint3r(&args);
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(
            o.status.code(),
            Some(2),
            "expected exit code 2, stderr: {err}"
        );
        err
    }
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// Zero up to rounding, relative to the scene's size (about 10 here).
fn zero(v: &Value, what: &str) {
    let x = f(v);
    assert!(x.is_finite() && x.abs() <= 1e-6 * 10.0, "{what}: {x}");
}

#[test]
fn a_known_similarity_and_a_doubled_depth_score_zero() {
    let c = Case::new(FRAMES, FRAMES, true);
    // --allow-partial with nothing missing: not partial (a note on normals is no gap in the frames).
    let r = c.report(&c.p("gt"), &["--conf-threshold", "2", "--allow-partial"]);
    assert_eq!(r["format"], "wint3r-eval");
    assert_eq!(r["partial"], false);
    let sim = &r["trajectory"]["sim3"];
    assert!(
        (f(&sim["scale"]) - SCALE).abs() <= 1e-9 * SCALE,
        "scale {}",
        sim["scale"]
    );
    zero(&sim["ate"]["rmse"], "ATE");
    zero(&sim["rpe_translation"]["max"], "RPE translation");
    zero(&sim["rpe_rotation_deg"]["max"], "RPE rotation");
    assert!(
        f(&r["trajectory"]["se3"]["ate"]["rmse"]) > 0.1,
        "SE(3) cannot undo a scale of {SCALE}"
    );
    for scaling in ["per_frame_median", "per_sequence_median"] {
        let d = &r["depth"][scaling];
        zero(&d["abs_rel"], scaling);
        zero(&d["rmse"], scaling);
        assert_eq!(f(&d["delta_1_25"]), 1.0);
    }
    assert!((f(&r["depth"]["sequence_scale"]) - 0.5).abs() < 1e-12);
    assert_eq!(r["depth"]["pixels"], FRAMES * W * H);
    // The points are the ground truth's, moved with the trajectory: the Sim(3) brings them back
    // (up to the f32 of points.ply).
    zero(&r["point_cloud"]["accuracy_mean"], "accuracy");
    zero(&r["point_cloud"]["completeness_mean"], "completeness");
    // Normals estimated on both sides from the same points: parallel.
    let nc = f(&r["point_cloud"]["normal_consistency"]);
    assert!(
        nc > 1.0 - 1e-6 && nc <= 1.0 + 1e-12,
        "normal consistency {nc}"
    );
    // Confidence ≥ 2 keeps the lower half of each map.
    assert_eq!(r["confidence"]["depth"]["pixels"], FRAMES * W * H / 2);
    assert_eq!(f(&r["confidence"]["share_points_kept"]), 1.0);
}

#[test]
fn timestamps_match_within_the_tolerance() {
    let c = Case::new(FRAMES, FRAMES, true);
    write_tum(&c.root.join("gt.tum"), FRAMES, 0.01);
    let r = c.report(&c.p("gt.tum"), &[]);
    assert_eq!(r["association"]["by"], "timestamp");
    assert_eq!(r["frames"]["matched"], FRAMES);
    zero(&r["trajectory"]["sim3"]["ate"]["rmse"], "ATE");
    // Beyond the tolerance nothing matches: refused, not scored as zero.
    write_tum(&c.root.join("late.tum"), FRAMES, 0.5);
    let err = c.refused(&c.p("late.tum"), &[]);
    assert!(
        err.contains("6 of 6 frames have no ground-truth pose") && err.contains("0.02 s"),
        "{err}"
    );
    let err = c.refused(&c.p("late.tum"), &["--max-time-diff", "0.4"]);
    assert!(err.contains("0.4 s"), "{err}");
}

#[test]
fn fewer_ground_truth_frames_is_refused_or_a_stated_partial_score() {
    let c = Case::new(FRAMES, 4, true);
    let err = c.refused(&c.p("gt"), &[]);
    assert!(
        err.contains("2 of 6 frames have no ground-truth pose") && err.contains("frames 4, 5"),
        "{err}"
    );
    let r = c.report(&c.p("gt"), &["--allow-partial"]);
    assert_eq!(r["partial"], true);
    assert_eq!(r["frames"]["matched"], 4);
    assert_eq!(r["frames"]["unmatched"], json!([4, 5]));
    assert_eq!(r["depth"]["frames_scored"], 4);
    assert!(!r["notes"].as_array().unwrap().is_empty());
}

#[test]
fn an_incomplete_run_is_refused_or_a_stated_partial_score() {
    let c = Case::new(FRAMES, FRAMES, false);
    let err = c.refused(&c.p("gt"), &[]);
    assert!(
        err.contains("complete: true") && err.contains("--allow-partial"),
        "{err}"
    );
    let r = c.report(&c.p("gt"), &["--allow-partial"]);
    assert_eq!(
        (r["partial"].clone(), r["run_complete"].clone()),
        (json!(true), json!(false))
    );
}

#[test]
fn nan_poses_are_named() {
    let c = Case::new(FRAMES, FRAMES, true);
    std::fs::write(
        c.root.join("gt/poses/3.txt"),
        "1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n",
    )
    .unwrap();
    let err = c.refused(&c.p("gt"), &[]);
    assert!(err.contains("3.txt") && err.contains("not finite"), "{err}");
    write_tum(&c.root.join("gt.tum"), FRAMES, 0.0);
    let mut text = std::fs::read_to_string(c.root.join("gt.tum")).unwrap();
    text += "6 nan 0 0 0 0 0 1\n";
    std::fs::write(c.root.join("nan.tum"), text).unwrap();
    let err = c.refused(&c.p("nan.tum"), &[]);
    // Line 1 is the comment, lines 2-7 the six poses.
    assert!(
        err.contains("line 8") && err.contains("not finite"),
        "{err}"
    );
}

#[test]
fn depth_of_another_size_is_named() {
    let c = Case::new(FRAMES, FRAMES, true);
    let small = Array2::<f32>::from_elem((H - 1, W), 1.0);
    ndarray_npy::write_npy(c.root.join("gt/depth/2.npy"), &small).unwrap();
    let err = c.refused(&c.p("gt"), &[]);
    assert!(
        err.contains("frame 2") && err.contains("(11, 16)") && err.contains("(12, 16)"),
        "{err}"
    );
}

#[test]
fn missing_inputs_are_named() {
    let c = Case::new(FRAMES, FRAMES, true);
    let err = c.refused(&c.p("nowhere"), &[]);
    assert!(
        err.contains("nowhere") && err.contains("no such file"),
        "{err}"
    );
    std::fs::remove_file(c.root.join("run/cameras.json")).unwrap();
    let err = c.refused(&c.p("gt"), &[]);
    assert!(err.contains("no cameras.json"), "{err}");
}

#[test]
fn npz_ground_truth_in_the_shared_room_layout() {
    let c = Case::new(FRAMES, FRAMES, true);
    // np.savez's layout: a zip of poses.npy, intrinsics.npy and depths.npy (stored, not deflated).
    let npz = c.root.join("condition.npz");
    let mut zip = zip::ZipWriter::new(std::fs::File::create(&npz).unwrap());
    let stored =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let poses =
        ndarray::Array3::from_shape_fn((FRAMES, 4, 4), |(i, r, k)| gt_pose(i)[(r, k)] as f32);
    let k = ndarray::Array3::from_shape_fn((FRAMES, 3, 3), |(_, r, k)| {
        [
            [FOCAL, 0.0, W as f64 / 2.0],
            [0.0, FOCAL, H as f64 / 2.0],
            [0.0, 0.0, 1.0],
        ][r][k] as f32
    });
    let depths = ndarray::Array3::from_shape_fn((FRAMES, H, W), |(i, v, u)| gt_depth(i)[(v, u)]);
    for (name, a) in [
        ("poses.npy", poses),
        ("intrinsics.npy", k),
        ("depths.npy", depths),
    ] {
        zip.start_file(name, stored).unwrap();
        ndarray_npy::WriteNpyExt::write_npy(&a, &mut zip).unwrap();
    }
    zip.finish().unwrap();
    let r = c.report(&c.p("condition.npz"), &[]);
    assert_eq!(r["association"]["by"], "index");
    // f32 poses: zero up to their rounding.
    assert!(
        f(&r["trajectory"]["sim3"]["ate"]["rmse"]) < 1e-5,
        "{}",
        r["trajectory"]["sim3"]["ate"]
    );
    zero(&r["depth"]["per_frame_median"]["abs_rel"], "abs_rel");
}

#[test]
fn plots_are_pngs_with_both_trajectories() {
    let c = Case::new(FRAMES, FRAMES, true);
    let plots = c.p("plots");
    c.report(&c.p("gt"), &["--plot", &plots]);
    let open = |name: &str| {
        image::open(c.root.join("plots").join(name))
            .unwrap()
            .to_rgb8()
    };
    // The pixels of one colour, as (x, y).
    let ink = |img: &image::RgbImage, rgb: [u8; 3]| -> Vec<(u32, u32)> {
        img.enumerate_pixels()
            .filter(|(_, _, p)| p.0 == rgb)
            .map(|(x, y, _)| (x, y))
            .collect()
    };
    let bounds = |px: &[(u32, u32)]| {
        let xs = px.iter().map(|p| p.0);
        let ys = px.iter().map(|p| p.1);
        (
            xs.clone().min().unwrap(),
            xs.max().unwrap(),
            ys.clone().min().unwrap(),
            ys.max().unwrap(),
        )
    };

    let top = open("trajectory_top.png");
    assert_eq!(top.dimensions(), (900, 800));
    // The aligned estimate (red) lies on the ground truth (near black) and is drawn over it:
    // the truth shows in the legend. Red in the legend's corner is left out below.
    assert!(!ink(&top, [30, 30, 30]).is_empty());
    let path: Vec<(u32, u32)> = ink(&top, [220, 40, 30])
        .into_iter()
        .filter(|p| p.0 > 300 || p.1 > 200)
        .collect();
    assert!(path.len() > 50, "{} red pixels", path.len());
    // Seen from above at equal scales: x from 0 to 2 while z goes from 0 to 5 (x = 0.4 i,
    // z = 0.2 i²), the ends with 3-pixel dots.
    let (x0, x1, y0, y1) = bounds(&path);
    let aspect = f64::from(x1 - x0 - 6) / f64::from(y1 - y0 - 6);
    assert!((aspect - 0.4).abs() < 0.04, "x/z extent {aspect}");
    // Up (z) and to the right (x) together: the top end is the right one.
    let end = |y: u32| path.iter().filter(|p| p.1 == y).map(|p| p.0).sum::<u32>();
    let count = |y: u32| path.iter().filter(|p| p.1 == y).count() as u32;
    assert!(end(y0) / count(y0) > end(y1) / count(y1) + 100);

    let errors = open("per_frame_error.png");
    // Two panels (ATE and Abs Rel) of 380 pixels, each with its series in blue.
    assert_eq!(errors.dimensions(), (900, 2 * 380));
    let blue = ink(&errors, [30, 90, 200]);
    for panel in 0..2 {
        let own: Vec<(u32, u32)> = blue
            .iter()
            .copied()
            .filter(|p| p.1 / 380 == panel)
            .collect();
        assert!(own.len() > 50, "panel {panel}: {} blue pixels", own.len());
        let (x0, x1, _, y1) = bounds(&own);
        // Frames 0 to 5 across the 760-pixel plotting area, which spans 5.5 frames.
        let across = f64::from(x1 - x0 - 6) / 760.0;
        assert!((across - 5.0 / 5.5).abs() < 0.02, "panel {panel}: {across}");
        // Both errors are zero: the series lies on the x axis, the panel's lower edge.
        let depth = |y: u32| y - 380 * panel;
        assert!(own.iter().all(|p| depth(p.1) > 300), "panel {panel}");
        assert!(depth(y1) < 330, "panel {panel}");
    }
}

#[test]
fn depth_pngs_are_read_with_their_scale_and_zero_as_missing() {
    let c = Case::new(FRAMES, FRAMES, true);
    for i in 0..FRAMES {
        std::fs::remove_file(c.root.join(format!("gt/depth/{i}.npy"))).unwrap();
        let d = gt_depth(i);
        // Millimetres as TUM/ScanNet store them (5000 or 1000 per metre); pixel (0, 0) unmeasured.
        let png = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(W as u32, H as u32, |u, v| {
            let mm = (f64::from(d[(v as usize, u as usize)]) * 5000.0).round() as u16;
            image::Luma([if u == 0 && v == 0 { 0 } else { mm }])
        });
        png.save(c.root.join(format!("gt/depth/{i}.png"))).unwrap();
    }
    let r = c.report(&c.p("gt"), &["--depth-scale", "5000"]);
    assert_eq!(r["depth"]["pixels"], FRAMES * (W * H - 1));
    // The depths are multiples of 5 cm, whole numbers of 0.2 mm units: read back exactly.
    let a = f(&r["depth"]["per_frame_median"]["abs_rel"]);
    assert!(a < 1e-6, "abs_rel {a}");
    // The wrong scale is not silently fine: the median scaling absorbs a global factor, so
    // check the sequence scale, which must be 5× off.
    let wrong = c.report(&c.p("gt"), &["--depth-scale", "1000"]);
    let s = f(&wrong["depth"]["sequence_scale"]);
    assert!(
        (s / f(&r["depth"]["sequence_scale"]) - 5.0).abs() < 1e-3,
        "{s}"
    );
    // An 8-bit PNG cannot hold depth.
    image::GrayImage::new(W as u32, H as u32)
        .save(c.root.join("gt/depth/0.png"))
        .unwrap();
    let err = c.refused(&c.p("gt"), &[]);
    assert!(err.contains("0.png") && err.contains("16-bit"), "{err}");
}
