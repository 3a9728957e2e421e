//! The tests' own helpers: the comparisons of the golden, parity and cache tests fail on what
//! would hide a broken output (a NaN or an infinity on either side, an array of the wrong
//! length), and the synthetic noise is deterministic.

use crate::common;

use std::panic::catch_unwind;

use common::noise::noise;
use common::{assert_rel_close, rel_err};

fn fails(f: impl FnOnce() + std::panic::UnwindSafe) -> String {
    let err = catch_unwind(f).expect_err("the comparison passed");
    err.downcast_ref::<String>().cloned().unwrap_or_default()
}

#[test]
fn close_values_pass_relative_to_the_magnitude() {
    let want = [6.7f32, -3.0, 0.5];
    let got = want.map(|v| v * (1.0 + 2.0 * f32::EPSILON));
    let (abs, rel) = rel_err("ulps", &got, &want);
    assert!(abs > 0.0 && rel <= 4.0 * f64::from(f32::EPSILON), "{rel}");
    assert_rel_close("ulps", &got, &want, 1e-6);
}

#[test]
fn a_non_finite_value_on_either_side_fails() {
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let want = [1f32, 2.0, 3.0];
        let got = [1f32, bad, 3.0];
        assert!(
            fails(move || {
                rel_err("x", &got, &want);
            })
            .contains("non-finite")
        );
        assert!(
            fails(move || {
                rel_err("x", &want, &got);
            })
            .contains("non-finite")
        );
        assert!(fails(move || assert_rel_close("x", &got, &got, 1.0)).contains("non-finite"));
    }
}

#[test]
fn a_short_array_fails() {
    let want = [1f32, 2.0, 3.0];
    let got = [1f32, 2.0];
    assert!(
        fails(move || {
            rel_err("x", &got, &want);
        })
        .contains("2 values, expected 3")
    );
    assert!(fails(move || assert_rel_close("x", &want, &got, 1.0)).contains("3 values"));
}

#[test]
fn an_error_above_the_tolerance_fails() {
    let msg = fails(|| assert_rel_close("x", &[7.001f32], &[7.0], 1e-6));
    assert!(msg.contains("relative error"), "{msg}");
}

#[test]
fn noise_is_deterministic_and_in_range() {
    let a = noise(1000, 7);
    assert_eq!(a, noise(1000, 7));
    assert_ne!(a, noise(1000, 8));
    assert!(a.iter().all(|v| (-1.0..1.0).contains(v)));
    let mean = a.iter().sum::<f32>() / a.len() as f32;
    assert!(mean.abs() < 0.1, "{mean}");
}
