//! The Rust stream over the real tiny graphs against the PyTorch reference's golden outputs.
//!
//! For every golden sequence: the same chosen slots, and max relative difference
//! (max |Δ| / max |reference|) ≤ 1e-4 on local points, confidence, poses and world points.

mod common;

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
