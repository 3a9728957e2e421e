//! The Rust stream over the real tiny graphs against the PyTorch reference's golden outputs.
//!
//! For every golden sequence: the same chosen slots, and max relative difference
//! (max |Δ| / max |reference|) ≤ 1e-4 on local points, confidence, poses and world points.

use crate::common;

use common::*;

const TOL: f64 = 1e-4;

fn check(name: &str) {
    check_golden(&open_tiny(), name, TOL, Slots::Exact);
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

/// Without the point head the real graphs give the same poses, bit for bit: the camera head
/// reads only the decoder's camera tokens.
#[test]
fn poses_only_stream_gives_the_same_poses() {
    let model = open_tiny();
    let g = golden("scene7");
    let mut poses = Vec::new();
    for points in [true, false] {
        let stream = model.stream().expect("stream");
        let mut stream = if points { stream } else { stream.poses_only() };
        let mut results = Vec::new();
        for rgb in &g.inputs {
            let tensor = wint3r::preprocess::normalise(rgb.view());
            results.extend(stream.push(tensor.view(), ()).expect("push"));
        }
        results.extend(stream.finish().expect("finish"));
        assert_eq!(results.len(), g.meta.frames);
        poses.push(results.iter().map(|r| r.pose).collect::<Vec<_>>());
    }
    assert_eq!(poses[0], poses[1]);
}
