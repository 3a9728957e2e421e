//! `reconstruct --scale-distance` and `--scale-to` through the real binary: two cameras end up
//! METRES apart and every output scales with them; a reference that is a known Sim(3) of the
//! run's own trajectory is recovered (scale, and with `--align-to-reference` the world), with
//! a residual of ~0; bad values are refused naming them.

use crate::common;
use crate::common::scene_frames;

use common::cli::{read_json, reconstruct};

use std::path::Path;

use nalgebra::{Matrix4, Rotation3, UnitQuaternion, Vector3};

/// trajectory.tum's rows: (timestamp, centre, rotation).
fn tum(path: &Path) -> Vec<(f64, Vector3<f64>, UnitQuaternion<f64>)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|w| w.parse().unwrap()).collect();
            let q =
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(v[7], v[4], v[5], v[6]));
            (v[0], Vector3::new(v[1], v[2], v[3]), q)
        })
        .collect()
}

const ARGS: [&str; 5] = ["--size", "128", "--no-edge-filter", "--max-depth", "0"];

/// A small run writing `outputs`.
fn run_writing(input: &Path, out: &Path, outputs: &str, extra: &[&str]) -> common::cli::Run {
    let mut args: Vec<&str> = ARGS.to_vec();
    args.extend(["--outputs", outputs]);
    args.extend(extra);
    reconstruct(input, out, &args)
}

fn run(input: &Path, out: &Path, extra: &[&str]) -> common::cli::Run {
    run_writing(input, out, "tum,cameras,depth,ply,run", extra)
}

fn npy(path: &Path) -> ndarray::Array2<f32> {
    ndarray_npy::read_npy(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn two_cameras_end_up_metres_apart_and_every_output_scales_with_them() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_frames(dir.path(), 4);
    let (plain, scaled) = (dir.path().join("plain"), dir.path().join("scaled"));
    run(&input, &plain, &[]).assert_ok();
    run(&input, &scaled, &["--scale-distance", "0,3,2.5"]).assert_ok();
    let (a, b) = (
        tum(&plain.join("trajectory.tum")),
        tum(&scaled.join("trajectory.tum")),
    );
    assert_eq!(a.len(), 4);
    let d = (b[0].1 - b[3].1).norm();
    assert!((d - 2.5).abs() < 1e-5, "distance of cameras 0 and 3: {d}");
    let s = 2.5 / (a[0].1 - a[3].1).norm();
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.0, y.0);
        assert!(
            (y.1 - s * x.1).norm() < 1e-5 * s.max(1.0),
            "{} {}",
            x.1,
            y.1
        );
        assert!(x.2.angle_to(&y.2) < 1e-6, "the rotations stay");
    }
    let rec = &read_json(&scaled.join("run.json"))["scale"];
    assert_eq!(rec["method"], "distance", "{rec}");
    assert!(
        (rec["scale"].as_f64().unwrap() - s).abs() < 1e-6 * s,
        "{rec}"
    );
    assert!(rec["residual_m"].as_f64().unwrap() < 1e-5, "{rec}");
    assert_eq!(rec["frames"], serde_json::json!([0, 3]));
    let cams = |d: &Path| read_json(&d.join("cameras.json"));
    assert_eq!(cams(&scaled)["units"], "metres (run.json: scale)");
    assert_eq!(cams(&plain)["units"], "the model's own, of arbitrary scale");
    assert_eq!(cams(&scaled)["pose"], cams(&plain)["pose"]);
    // Depth maps and points in metres too.
    for i in 0..4 {
        let name = format!("depth/{i:06}.npy");
        let (x, y) = (npy(&plain.join(&name)), npy(&scaled.join(&name)));
        for (p, q) in x.iter().zip(y.iter()) {
            assert!(
                (f64::from(*q) - s * f64::from(*p)).abs()
                    <= 1e-5 * (s * f64::from(p.abs())).max(1e-6),
                "{name}: {q} against {s} × {p}"
            );
        }
    }
    let (pa, pb) = (
        wint3r::eval::ply::read(&plain.join("points.ply")).unwrap(),
        wint3r::eval::ply::read(&scaled.join("points.ply")).unwrap(),
    );
    assert_eq!(pa.points.len(), pb.points.len());
    assert!(!pa.points.is_empty());
    for (p, q) in pa.points.iter().zip(&pb.points) {
        let (p, q) = (Vector3::from(*p), Vector3::from(*q));
        // World points are made again from the scaled pose: f32 rounding of the whole point.
        assert!((q - s * p).norm() <= 1e-5 * s * p.norm() + 1e-6, "{p} {q}");
    }
}

#[test]
fn a_reference_that_is_a_known_similarity_of_the_run_is_recovered() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_frames(dir.path(), 5);
    let plain = dir.path().join("plain");
    run_writing(&input, &plain, "tum,run", &[]).assert_ok();
    let own = tum(&plain.join("trajectory.tum"));
    // The reference: the run's trajectory under a known Sim(3), its clock 4 ms off.
    let (s, r, t) = (
        3.7,
        Rotation3::from_euler_angles(0.4, -0.9, 2.1),
        Vector3::new(10.0, -4.0, 1.5),
    );
    let rq = UnitQuaternion::from_rotation_matrix(&r);
    let mut text = String::from("# timestamp tx ty tz qx qy qz qw\n");
    let mut want = Vec::new();
    for (time, c, q) in &own {
        let (c, q) = (s * (r * c) + t, rq * q);
        text += &format!(
            "{} {} {} {} {} {} {} {}\n",
            time + 0.004,
            c.x,
            c.y,
            c.z,
            q.i,
            q.j,
            q.k,
            q.w
        );
        want.push((c, q));
    }
    let reference = dir.path().join("reference.tum");
    std::fs::write(&reference, text).unwrap();
    let reference = reference.to_str().unwrap();

    let scaled = dir.path().join("scaled");
    run_writing(&input, &scaled, "tum,run", &["--scale-to", reference]).assert_ok();
    let rec = &read_json(&scaled.join("run.json"))["scale"];
    assert_eq!(rec["method"], "reference_sim3", "{rec}");
    assert_eq!(rec["matched"], 5, "{rec}");
    assert_eq!(rec["moved_world"], false, "{rec}");
    assert!((rec["scale"].as_f64().unwrap() - s).abs() < 1e-4, "{rec}");
    assert!(rec["residual_m"].as_f64().unwrap() < 1e-4, "{rec}");
    let got = tum(&scaled.join("trajectory.tum"));
    for (x, y) in own.iter().zip(&got) {
        assert!(
            (y.1 - s * x.1).norm() < 1e-4,
            "only scaled: {} {}",
            x.1,
            y.1
        );
    }

    let moved = dir.path().join("moved");
    run_writing(
        &input,
        &moved,
        "tum,cameras,run",
        &["--scale-to", reference, "--align-to-reference"],
    )
    .assert_ok();
    let rec = &read_json(&moved.join("run.json"))["scale"];
    assert_eq!(rec["moved_world"], true, "{rec}");
    let pose = &read_json(&moved.join("cameras.json"))["pose"];
    assert_eq!(
        pose,
        "camera-to-world; world = the reference trajectory's (run.json: scale)"
    );
    let rot: Vec<f64> = rec["rotation"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|row| row.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()))
        .collect();
    let fitted = Matrix4::new(
        rot[0], rot[1], rot[2], 0.0, rot[3], rot[4], rot[5], 0.0, rot[6], rot[7], rot[8], 0.0, 0.0,
        0.0, 0.0, 1.0,
    );
    let truth = r.to_homogeneous();
    assert!((fitted - truth).norm() < 1e-4, "{fitted} against {truth}");
    for ((_, c, q), (wc, wq)) in tum(&moved.join("trajectory.tum")).iter().zip(&want) {
        assert!((c - wc).norm() < 1e-3, "{c} against {wc}");
        assert!(q.angle_to(wq) < 1e-4, "rotation off by {}", q.angle_to(wq));
    }
}

#[test]
fn bad_scale_values_are_refused_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let input = scene_frames(dir.path(), 3);
    let out = dir.path().join("out");
    for (value, needle) in [
        (
            "0,7,2",
            "frame 7 is out of range: the input has 3 frames (0 to 2)",
        ),
        ("1,1,2", "I and J are both frame 1"),
        ("0,1,-2", "distance -2 must be finite and above 0"),
        ("0,1", "2 values, expected I,J,METRES"),
        ("0,a,1", "\"a\" is not a frame index"),
    ] {
        run(&input, &out, &["--scale-distance", value])
            .assert_fails(2, &[&format!("--scale-distance {value}"), needle]);
    }
    // Two reference poses match: too few for a Sim(3); the run's frames are still written.
    let two = dir.path().join("two.tum");
    std::fs::write(&two, "0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n7 2 0 0 0 0 0 1\n").unwrap();
    let r = run(&input, &out, &["--scale-to", two.to_str().unwrap()]);
    r.assert_fails(
        2,
        &["2 of the run's 3 frames matched", "at least 3 are needed"],
    );
    assert_eq!(tum(&out.join("trajectory.tum")).len(), 3);
    let json = read_json(&out.join("run.json"));
    assert_eq!(json["complete"], false);
    assert_eq!(json["scale"]["scale"], serde_json::Value::Null);
    let bad = dir.path().join("bad.tum");
    std::fs::write(&bad, "0 0 0 0 0 0 0\n").unwrap();
    run(&input, &out, &["--scale-to", bad.to_str().unwrap()])
        .assert_fails(2, &["--scale-to", "line 1: 7 values, expected 8"]);
    run(&input, &out, &["--align-to-reference"]).assert_fails(2, &["--scale-to"]);
    run(
        &input,
        &out,
        &["--scale-to", "/no/such.tum", "--scale-distance", "0,1,1"],
    )
    .assert_fails(2, &["cannot be used with"]);
}
