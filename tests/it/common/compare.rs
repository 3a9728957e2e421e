//! How the integration tests compare floats: relative to the magnitude, and never fooled.
//!
//! Float results differ by a few ulp between CPU classes (AMX, AVX-512 and AVX2 kernels block
//! and fuse differently), so every tolerance is relative to the largest expected magnitude. A
//! NaN, an infinity or a length mismatch on either side fails the test outright: `f64::max`
//! drops NaN and `zip` stops at the shorter input, which would let a broken output pass.

/// (max |got − want|, that over max |want|). Panics, failing the test, on a length mismatch or
/// a non-finite value on either side, naming `what`.
pub fn rel_err<'a>(
    what: &str,
    got: impl IntoIterator<Item = &'a f32>,
    want: impl IntoIterator<Item = &'a f32>,
) -> (f64, f64) {
    let got: Vec<f64> = got.into_iter().map(|v| f64::from(*v)).collect();
    let want: Vec<f64> = want.into_iter().map(|v| f64::from(*v)).collect();
    assert_eq!(
        got.len(),
        want.len(),
        "{what}: {} values, expected {}",
        got.len(),
        want.len()
    );
    for (side, values) in [("result", &got), ("expected values", &want)] {
        let bad = values.iter().filter(|v| !v.is_finite()).count();
        assert!(bad == 0, "{what}: {bad} non-finite values in the {side}");
    }
    let (mut diff, mut scale) = (0f64, 0f64);
    for (g, w) in got.iter().zip(&want) {
        diff = diff.max((g - w).abs());
        scale = scale.max(w.abs());
    }
    (diff, diff / scale.max(1e-30))
}

/// Fails unless `got` equals `want` within `tol` relative to max |want| (see [`rel_err`]).
pub fn assert_rel_close<'a>(
    what: &str,
    got: impl IntoIterator<Item = &'a f32>,
    want: impl IntoIterator<Item = &'a f32>,
    tol: f64,
) {
    let (abs, rel) = rel_err(what, got, want);
    assert!(
        rel <= tol,
        "{what}: relative error {rel:.2e} (max abs {abs:.2e}) > {tol:.1e}"
    );
}
