//! The Rust stream over the real tiny graphs against the PyTorch reference's golden outputs.
//!
//! For every golden sequence: the same chosen slots, and max relative difference
//! (max |Δ| / max |reference|) ≤ 1e-4 on local points, confidence, poses and world points.

mod common;

use common::*;
use ndarray::s;

const TOL: f64 = 1e-4;

fn check(name: &str) {
    let model = open_tiny();
    let g = golden(name);
    let mut stream = model.stream().expect("stream");
    let mut results = Vec::new();
    for rgb in &g.inputs {
        let tensor = wint3r::preprocess::normalise(rgb.view());
        results.extend(stream.push(tensor.view()).expect("push"));
    }
    results.extend(stream.finish().expect("finish"));
    assert_eq!(results.len(), g.meta.frames, "{name}: frames out");
    assert_eq!(
        stream.stats().frames_encoded,
        g.meta.frames,
        "{name}: each frame encoded once"
    );

    let st = g.meta.pixel_stride;
    let mut worst = [(0f64, 0f64); 4];
    for (i, r) in results.iter().enumerate() {
        assert_eq!(r.index, i, "{name}: emission order");
        assert_eq!(
            [r.point_slot.window, r.point_slot.position],
            g.meta.point_slot[i],
            "{name} frame {i}: point slot"
        );
        assert_eq!(
            [r.pose_slot.window, r.pose_slot.position],
            g.meta.pose_slot[i],
            "{name} frame {i}: pose slot"
        );
        assert_eq!(
            r.conf.dim(),
            (g.meta.height, g.meta.width),
            "{name} frame {i}: size"
        );
        let local = r.points_local.slice(s![..;st, ..;st, ..]);
        let conf = r.conf.slice(s![..;st, ..;st]);
        let world = r.points_world.slice(s![..;st, ..;st, ..]);
        let pose: Vec<f32> = r.pose.t.iter().chain(&r.pose.q).copied().collect();
        let errs = [
            rel_err(local.iter(), g.points_local.slice(s![i, .., .., ..]).iter()),
            rel_err(conf.iter(), g.conf.slice(s![i, .., ..]).iter()),
            rel_err(pose.iter(), g.poses.row(i).iter()),
            rel_err(world.iter(), g.points_world.slice(s![i, .., .., ..]).iter()),
        ];
        for (w, e) in worst.iter_mut().zip(errs) {
            if e.1 > w.1 {
                *w = e;
            }
        }
    }
    // Relative to each output's largest value over the whole sequence would be looser; per frame
    // is the stricter reading and is what is printed and judged.
    let names = ["points_local", "conf", "poses", "points_world"];
    for (n, (abs, rel)) in names.iter().zip(worst) {
        println!("{name:<10} {n:<13} max_abs {abs:9.2e}  rel {rel:9.2e}  (tol {TOL:.0e})");
    }
    for (n, (_, rel)) in names.iter().zip(worst) {
        assert!(
            rel <= TOL,
            "{name}: {n} relative error {rel:.2e} > {TOL:.0e}"
        );
    }
}

#[test]
fn golden_small1() {
    check("small1");
}

#[test]
fn golden_small2() {
    check("small2");
}

#[test]
fn golden_small5() {
    check("small5");
}

#[test]
fn golden_scene7() {
    check("scene7");
}

#[test]
fn golden_portrait3() {
    check("portrait3");
}

#[test]
fn golden_room8() {
    check("room8");
}
