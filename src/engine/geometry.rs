//! Pose arithmetic, point-map transforms and focal estimation, matching upstream WinT3R.
//!
//! Quaternions are (x, y, z, w), scalar last, and not normalised: the model's raw output.
//! The f32 functions repeat the PyTorch reference's formulas operation by operation (Rust
//! never fuses or reorders float arithmetic), so that they round as the CPU reference does.
//! Where PyTorch sums through a matrix kernel (`einsum`), we add the terms left to right;
//! that kernel's order is not specified, so those results agree to rounding only.
//! The writers' clean unit rotations (f64, nalgebra) live in `writers::pose`.

use ndarray::{Array3, ArrayView2, ArrayView3, Axis, Zip};
use rayon::prelude::*;

use crate::engine::frame::Pose;
use crate::error::{Error, Result};

/// Rotation matrix of a quaternion, normalising through `2 / |q|²` (upstream `quat_to_mat`).
///
/// A zero quaternion has no rotation; its matrix is NaN, as upstream's.
pub fn quat_to_mat(q: [f32; 4]) -> [[f32; 3]; 3] {
    let [i, j, k, r] = q;
    // PyTorch's `(q * q).sum(-1)` over 4 contiguous values adds them left to right.
    let two_s = 2.0 / (((i * i + j * j) + k * k) + r * r);
    [
        [
            1.0 - two_s * (j * j + k * k),
            two_s * (i * j - k * r),
            two_s * (i * k + j * r),
        ],
        [
            two_s * (i * j + k * r),
            1.0 - two_s * (i * i + k * k),
            two_s * (j * k - i * r),
        ],
        [
            two_s * (i * k - j * r),
            two_s * (j * k + i * r),
            1.0 - two_s * (i * i + j * j),
        ],
    ]
}

/// Hamilton product `a ⊗ b` in (x, y, z, w) order (upstream `quaternion_multiply_xyzw`).
pub fn quat_mul(a: [f32; 4], b: [f32; 4]) -> [f32; 4] {
    let [x1, y1, z1, w1] = a;
    let [x2, y2, z2, w2] = b;
    let w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2;
    let x = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2;
    let y = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2;
    let z = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2;
    [x, y, z, w]
}

/// `m · v`, adding the three products left to right.
fn mat_vec(m: &[[f32; 3]; 3], v: [f32; 3]) -> [f32; 3] {
    m.map(|row| row[0] * v[0] + row[1] * v[1] + row[2] * v[2])
}

/// `pose` re-anchored to `reference` (upstream `compute_relative_poses`, reference = frame 0).
///
/// The inverse of the reference quaternion is its plain conjugate, not divided by `|q|²`,
/// so the relative quaternion carries a factor `|q_ref|²`: frame 0 relative to itself is
/// `t = 0, q = (0, 0, 0, |q0|²)`. Its rotation is still right, as every consumer normalises.
pub fn relative_to(reference: &Pose, pose: &Pose) -> Pose {
    let [x, y, z, w] = reference.q;
    let q_ref_inv = [-x, -y, -z, w];
    let q = quat_mul(q_ref_inv, pose.q);
    let delta = [
        pose.t[0] - reference.t[0],
        pose.t[1] - reference.t[1],
        pose.t[2] - reference.t[2],
    ];
    // quat_to_mat normalises, so this is R_ref^T (t - t_ref).
    let t = mat_vec(&quat_to_mat(q_ref_inv), delta);
    Pose { t, q }
}

/// World points `R(q) · p + t` of a camera-frame point map of shape (H, W, 3).
///
/// Each pixel is computed on its own, in one thread: the work is tiny next to the graphs,
/// and the result is the same bits however it is scheduled. Fails unless the last axis is 3.
pub fn transform_points(pose: &Pose, local: ArrayView3<f32>) -> Result<Array3<f32>> {
    let (h, w, c) = local.dim();
    if c != 3 {
        return Err(Error::Invalid(format!(
            "point map has shape ({h}, {w}, {c}); expected (H, W, 3)"
        )));
    }
    let r = quat_to_mat(pose.q);
    let t = pose.t;
    let apply = |p: [f32; 3]| {
        let rotated = mat_vec(&r, p);
        [0, 1, 2].map(|i| rotated[i] + t[i])
    };
    // Standard layout (what the point head gives): plain slices.
    if let Some(src) = local.to_slice() {
        let mut world = vec![0f32; src.len()];
        for (out, p) in world.chunks_exact_mut(3).zip(src.chunks_exact(3)) {
            out.copy_from_slice(&apply([p[0], p[1], p[2]]));
        }
        return Ok(Array3::from_shape_vec((h, w, 3), world).expect("h × w × 3 values"));
    }
    let mut world = Array3::<f32>::zeros((h, w, 3));
    Zip::from(world.lanes_mut(Axis(2)))
        .and(local.lanes(Axis(2)))
        .for_each(|mut out, p| {
            let q = apply([p[0], p[1], p[2]]);
            for i in 0..3 {
                out[i] = q[i];
            }
        });
    Ok(world)
}
/// Fewest usable pixels for a focal estimate; below this the fit means little.
pub const MIN_FOCAL_PIXELS: usize = 16;

/// Most Weiszfeld steps after the closed-form start. The fit goes on until the focal settles:
/// DUSt3R stops after 10, which is plenty when outliers stay near the image's field of view,
/// but wild ones (rays far outside it) drag the L2 start so low that ten leave the estimate a
/// few percent short.
const WEISZFELD_MAX_ITERATIONS: usize = 100;
/// Relative change of the focal below which it has settled.
const WEISZFELD_TOLERANCE: f64 = 1e-9;
/// Most ratio of two successive Weiszfeld changes that [`settle`] extrapolates from: the
/// extrapolation moves at most `r / (1 − r)` (99) times the last change.
const AITKEN_MAX_RATIO: f64 = 0.99;

/// The fixed point of a Weiszfeld map `step` from `start`, and the steps taken: Weiszfeld's
/// iteration (Steffensen's variant), where each pair of steps that shrinks linearly is
/// extrapolated to its limit by Aitken's Δ² and the iteration goes on from there. Weiszfeld
/// converges linearly (27 steps to settle on the tiny model's maps), and every step is a pass
/// over all pixels; the extrapolation leaves the same fixed point, so the focal is the same
/// up to the tolerance, in about a quarter of the steps (5 to 7 there). Stops at the first
/// step that moves the focal by at most [`WEISZFELD_TOLERANCE`] of itself (returning that
/// step's focal), at a value that is not finite, or after [`WEISZFELD_MAX_ITERATIONS`] steps.
fn settle(start: f64, mut step: impl FnMut(f64) -> f64) -> (f64, usize) {
    let settled = |next: f64, f: f64| (next - f).abs() <= WEISZFELD_TOLERANCE * f.abs();
    let (mut f, mut steps) = (start, 0);
    while steps < WEISZFELD_MAX_ITERATIONS && f.is_finite() {
        let f1 = step(f);
        steps += 1;
        if settled(f1, f) || steps == WEISZFELD_MAX_ITERATIONS || !f1.is_finite() {
            return (f1, steps);
        }
        let f2 = step(f1);
        steps += 1;
        if settled(f2, f1) || !f2.is_finite() {
            return (f2, steps);
        }
        // Two changes in one direction, the second smaller: a linear approach to the limit
        // f2 + (f2 − f1) r / (1 − r). Otherwise (a turn, or no shrinking) plain Weiszfeld.
        let r = (f2 - f1) / (f1 - f);
        f = if r > 0.0 && r <= AITKEN_MAX_RATIO {
            let limit = f2 + (f2 - f1) * r / (1.0 - r);
            if limit.is_finite() && limit > 0.0 {
                limit
            } else {
                f2
            }
        } else {
            f2
        };
    }
    (f, steps)
}

/// Focal length in pixels of a camera-frame point map (H, W, 3) at its own resolution.
///
/// DUSt3R's `estimate_focal_knowing_depth(focal_mode="weiszfeld")`: pixel `(u, v)` is at
/// integer coordinates `u = 0..W`, `v = 0..H`, the principal point is `(W/2, H/2)`, and `f`
/// minimises `Σ |(u − cx, v − cy) − f · (x/z, y/z)|` by iteratively reweighted least squares,
/// from the L2 solution, weights `1 / max(residual, 1e-8)`, until the focal settles (DUSt3R
/// stops after 10 steps), the iteration accelerated by extrapolation to the same fixed point.
/// Unlike DUSt3R, only pixels with finite coordinates and `z > 0` take part (DUSt3R also fits
/// points behind the camera).
///
/// `conf`, when given, must be (H, W); it multiplies each pixel's weight, and pixels whose
/// confidence is not finite and positive are left out. Computed in f64; the sums add the
/// pixels' terms one after the other in row-major order, so the result does not depend on how
/// the terms themselves are computed (vectorised, in parallel blocks).
///
/// None when the shapes do not fit, fewer than [`MIN_FOCAL_PIXELS`] pixels are usable, or the
/// fit is degenerate (all points on the optical axis, or a focal that is not positive).
pub fn estimate_focal(points: ArrayView3<f32>, conf: Option<ArrayView2<f32>>) -> Option<f64> {
    let (h, w, c) = points.dim();
    if c != 3 || conf.is_some_and(|conf| conf.dim() != (h, w)) {
        return None;
    }
    let samples = Samples::collect(points, conf);
    if samples.len() < MIN_FOCAL_PIXELS {
        return None;
    }
    let mut terms = [Vec::new(), Vec::new()];
    let start = samples.solve(None, &mut terms);
    let (focal, _) = settle(start, |f| samples.solve(Some(f), &mut terms));
    (focal.is_finite() && focal > 0.0).then_some(focal)
}

/// The usable pixels of a focal fit, one array per quantity (so that the per-pixel terms of
/// an iteration vectorise): centred pixel coordinates `px`, the ray `(x/z, y/z)`, the weight,
/// and the two dot products every iteration needs, `ray·px` and `ray·ray`.
struct Samples {
    px: [Vec<f64>; 2],
    ray: [Vec<f64>; 2],
    weight: Vec<f64>,
    ray_px: Vec<f64>,
    ray_ray: Vec<f64>,
}

/// Pixels per parallel task of [`Samples::solve`].
const BLOCK: usize = 4096;

impl Samples {
    fn collect(points: ArrayView3<f32>, conf: Option<ArrayView2<f32>>) -> Samples {
        let (h, w, _) = points.dim();
        let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
        let n = h * w;
        // Sized for every pixel and cut to the usable ones after: each pixel's values are
        // written at the next free index, which moves on only for a usable pixel (no branch
        // for the pixels, no capacity checks).
        let mut s = Samples {
            px: [vec![0.0; n], vec![0.0; n]],
            ray: [vec![0.0; n], vec![0.0; n]],
            weight: vec![0.0; n],
            ray_px: vec![0.0; n],
            ray_ray: vec![0.0; n],
        };
        let mut k = 0;
        let mut put = |(v, u): (usize, usize), p: [f32; 3], weight: f64| {
            let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            let usable = x.is_finite() && y.is_finite() && z.is_finite() && z > 0.0;
            let px = [u as f64 - cx, v as f64 - cy];
            let ray = [x / z, y / z];
            s.px[0][k] = px[0];
            s.px[1][k] = px[1];
            s.ray[0][k] = ray[0];
            s.ray[1][k] = ray[1];
            s.weight[k] = weight;
            s.ray_px[k] = ray[0] * px[0] + ray[1] * px[1];
            s.ray_ray[k] = ray[0] * ray[0] + ray[1] * ray[1];
            k += usize::from(usable & weight.is_finite() & (weight > 0.0));
        };
        match (points.to_slice(), conf.map(|c| c.to_slice())) {
            // The common case, standard layout: plain slices, row-major as the other path.
            (Some(p), None | Some(Some(_))) if w > 0 => {
                let c = conf.and_then(|c| c.to_slice());
                for (v, row) in p.chunks_exact(3 * w).enumerate() {
                    for (u, p) in row.chunks_exact(3).enumerate() {
                        let weight = c.map_or(1.0, |c| f64::from(c[v * w + u]));
                        put((v, u), [p[0], p[1], p[2]], weight);
                    }
                }
            }
            _ => Zip::indexed(points.lanes(Axis(2))).for_each(|(v, u), p| {
                let weight = conf.map_or(1.0, |c| f64::from(c[[v, u]]));
                put((v, u), [p[0], p[1], p[2]], weight);
            }),
        }
        for a in [&mut s.px, &mut s.ray].into_iter().flatten() {
            a.truncate(k);
        }
        for a in [&mut s.weight, &mut s.ray_px, &mut s.ray_ray] {
            a.truncate(k);
        }
        s
    }

    fn len(&self) -> usize {
        self.weight.len()
    }

    /// The weighted L2 solution of `min Σ w |px − f ray|²`: `f = Σ w ray·px / Σ w ray·ray`,
    /// with each pixel's weight times `1 / max(|px − f₀ ray|, 1e-8)` given the previous focal
    /// `f₀` (a Weiszfeld step), or times 1 without one. The pixels' terms are computed in
    /// parallel blocks into `terms`; both sums then add them one after the other in pixel
    /// order, so the result is the same bits however the blocks were scheduled.
    fn solve(&self, previous: Option<f64>, terms: &mut [Vec<f64>; 2]) -> f64 {
        let [tn, td] = terms;
        tn.resize(self.len(), 0.0);
        td.resize(self.len(), 0.0);
        tn.par_chunks_mut(BLOCK)
            .zip(td.par_chunks_mut(BLOCK))
            .enumerate()
            .for_each(|(b, (tn, td))| {
                let range = b * BLOCK..b * BLOCK + tn.len();
                match previous {
                    None => {
                        for (i, (tn, td)) in range.zip(tn.iter_mut().zip(td.iter_mut())) {
                            // `weight · 1`, as the reweighted step with unit residual weights.
                            let k = self.weight[i] * 1.0;
                            *tn = k * self.ray_px[i];
                            *td = k * self.ray_ray[i];
                        }
                    }
                    Some(f) => self.weiszfeld_terms(f, range, tn, td),
                }
            });
        let (mut num, mut den) = (0.0, 0.0);
        for (&n, &d) in tn.iter().zip(td.iter()) {
            num += n;
            den += d;
        }
        num / den
    }

    /// The Weiszfeld step's terms `k · ray·px` and `k · ray·ray` of the pixels `range`, where
    /// `k = weight / max(|px − f ray|, 1e-8)` and `|·|` is libm's `hypot` (see [`hypot`]).
    fn weiszfeld_terms(
        &self,
        f: f64,
        range: std::ops::Range<usize>,
        tn: &mut [f64],
        td: &mut [f64],
    ) {
        let lanes = Lanes {
            px: [&self.px[0][range.clone()], &self.px[1][range.clone()]],
            ray: [&self.ray[0][range.clone()], &self.ray[1][range.clone()]],
            weight: &self.weight[range.clone()],
            ray_px: &self.ray_px[range.clone()],
            ray_ray: &self.ray_ray[range],
        };
        if !hypot::port_matches_libm() {
            return lanes.terms_libm(f, tn, td);
        }
        // Lanes the port does not cover (see `hypot::common`) are redone with libm's hypot.
        if !lanes.terms_dispatch(f, tn, td) {
            lanes.terms_libm_uncommon(f, tn, td);
        }
    }
}

/// One block of [`Samples`].
struct Lanes<'a> {
    px: [&'a [f64]; 2],
    ray: [&'a [f64]; 2],
    weight: &'a [f64],
    ray_px: &'a [f64],
    ray_ray: &'a [f64],
}

impl Lanes<'_> {
    /// The residual components `px − f ray` of lane `i`.
    #[inline(always)]
    fn residual(&self, f: f64, i: usize) -> (f64, f64) {
        (
            self.px[0][i] - f * self.ray[0][i],
            self.px[1][i] - f * self.ray[1][i],
        )
    }

    #[inline(always)]
    fn store(&self, i: usize, residual: f64, tn: &mut [f64], td: &mut [f64]) {
        let k = self.weight[i] * (1.0 / residual.max(1e-8));
        tn[i] = k * self.ray_px[i];
        td[i] = k * self.ray_ray[i];
    }

    /// Every lane through libm's hypot.
    fn terms_libm(&self, f: f64, tn: &mut [f64], td: &mut [f64]) {
        for i in 0..tn.len() {
            let (a, b) = self.residual(f, i);
            self.store(i, a.hypot(b), tn, td);
        }
    }

    /// The lanes outside the port's range through libm's hypot.
    fn terms_libm_uncommon(&self, f: f64, tn: &mut [f64], td: &mut [f64]) {
        for i in 0..tn.len() {
            let (a, b) = self.residual(f, i);
            if !hypot::common(a, b) {
                self.store(i, a.hypot(b), tn, td);
            }
        }
    }

    /// Every lane through the port, written so that it vectorises; true when all lanes were in
    /// its range.
    #[inline(always)]
    fn terms_port(&self, f: f64, tn: &mut [f64], td: &mut [f64]) -> bool {
        let mut all_common = true;
        for i in 0..tn.len() {
            let (a, b) = self.residual(f, i);
            all_common &= hypot::common(a, b);
            self.store(i, hypot::kernel(a, b), tn, td);
        }
        all_common
    }

    /// [`Lanes::terms_port`] compiled for the widest vectors this CPU has (same bits on every
    /// path: Rust neither fuses nor reorders float operations, whatever the target features).
    fn terms_dispatch(&self, f: f64, tn: &mut [f64], td: &mut [f64]) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx512f")]
            fn avx512(l: &Lanes, f: f64, tn: &mut [f64], td: &mut [f64]) -> bool {
                l.terms_port(f, tn, td)
            }
            #[target_feature(enable = "avx2")]
            fn avx2(l: &Lanes, f: f64, tn: &mut [f64], td: &mut [f64]) -> bool {
                l.terms_port(f, tn, td)
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F, checked on the line above.
                return unsafe { avx512(self, f, tn, td) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2, checked on the line above.
                return unsafe { avx2(self, f, tn, td) };
            }
        }
        self.terms_port(f, tn, td)
    }
}

/// `hypot` by C. F. Borges' corrected algorithm ("An Improved Algorithm for hypot(a, b)", 2019:
/// `h = sqrt(ax² + ay²)`, then one correction step), in the operation order glibc (2.35 and
/// later, its build without FMA, which x86-64 uses) evaluates it, for the arguments where glibc
/// takes neither its scaling nor its non-finite branches; written without branches so that it
/// vectorises. Its results are libm's only where libm is that code: the first use compares the
/// two on fixed arguments (`port_matches_libm`), and where they differ libm's hypot is used
/// for all.
mod hypot {
    use std::sync::OnceLock;

    /// Bounds of the port's range, well inside glibc's unscaled one (`2^-511 ≤ ay`,
    /// `ax ≤ 2^511`), so that no intermediate underflows or overflows.
    const LOW: f64 = f64::from_bits((1023 - 400) << 52);
    const HIGH: f64 = f64::from_bits((1023 + 400) << 52);
    /// glibc's `EPS`, 2^-54: below `ax · EPS` the smaller argument does not change the sum.
    const EPS: f64 = f64::from_bits((1023 - 54) << 52);

    /// Whether `(a, b)` is in the port's range: both finite, the larger at most 2^400, the
    /// smaller at least 2^-400 in magnitude.
    #[inline(always)]
    pub(super) fn common(a: f64, b: f64) -> bool {
        let (x, y) = (a.abs(), b.abs());
        let (ax, ay) = if x < y { (y, x) } else { (x, y) };
        // Also false for NaN.
        ax <= HIGH && ay >= LOW
    }

    /// glibc's `__hypot` for arguments in the port's range (anything for others).
    #[inline(always)]
    pub(super) fn kernel(a: f64, b: f64) -> f64 {
        let (x, y) = (a.abs(), b.abs());
        let (ax, ay) = if x < y { (y, x) } else { (x, y) };
        let h = (ax * ax + ay * ay).sqrt();
        // The two branches of glibc's kernel, both computed, one chosen.
        let near = h <= 2.0 * ay;
        let delta = if near { h - ay } else { h - ax };
        let t1_near = ax * (2.0 * delta - ax);
        let t2_near = (delta - 2.0 * (ax - ay)) * delta;
        let t1_far = 2.0 * delta * (ax - 2.0 * ay);
        let t2_far = (4.0 * delta - ay) * ay + delta * delta;
        let (t1, t2) = if near {
            (t1_near, t2_near)
        } else {
            (t1_far, t2_far)
        };
        let corrected = h - (t1 + t2) / (2.0 * h);
        if ay <= ax * EPS { ax + ay } else { corrected }
    }

    /// Whether the port gives libm's bits on a fixed set of arguments in its range: both
    /// kernel branches, the `EPS` cut, magnitudes from 2^-400 to 2^400 (decided once).
    pub(super) fn port_matches_libm() -> bool {
        static MATCHES: OnceLock<bool> = OnceLock::new();
        *MATCHES.get_or_init(|| {
            let mut state = 0x9E37_79B9_7F4A_7C15u64;
            let mut next = move || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                state
            };
            (0..4096).all(|i| {
                let unit = |r: u64| (r >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
                let scale = |e: i32| 2f64.powi(e);
                let e = (next() % 60) as i32 - 30;
                let e = if i % 8 == 0 { e * 12 } else { e };
                let de = if i % 4 == 0 {
                    (next() % 64) as i32
                } else {
                    (next() % 8) as i32
                };
                let (a, b) = (unit(next()) * scale(e), unit(next()) * scale(e - de));
                !common(a, b) || kernel(a, b).to_bits() == a.hypot(b).to_bits()
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    /// Small deterministic generator (xorshift64*), so the tests need no extra crate.
    struct Rng(u64);

    impl Rng {
        fn next_f32(&mut self) -> f32 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let bits = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40;
            bits as f32 / (1u64 << 24) as f32
        }

        fn range(&mut self, lo: f32, hi: f32) -> f32 {
            lo + (hi - lo) * self.next_f32()
        }

        fn quat(&mut self) -> [f32; 4] {
            [0; 4].map(|_| self.range(-1.5, 1.5))
        }

        fn vec3(&mut self) -> [f32; 3] {
            [0; 3].map(|_| self.range(-3.0, 3.0))
        }
    }

    fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
        [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
    }

    fn to_f64(m: [[f32; 3]; 3]) -> [[f64; 3]; 3] {
        m.map(|row| row.map(f64::from))
    }

    fn assert_close(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3], tol: f64) {
        for i in 0..3 {
            for j in 0..3 {
                assert!((a[i][j] - b[i][j]).abs() <= tol, "{a:?} vs {b:?}");
            }
        }
    }

    #[test]
    fn quat_to_mat_is_a_rotation_whatever_the_norm() {
        let mut rng = Rng(7);
        for _ in 0..200 {
            let q = rng.quat();
            let r = to_f64(quat_to_mat(q));
            let rt = [0, 1, 2].map(|i| [r[0][i], r[1][i], r[2][i]]);
            let identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
            assert_close(&mat_mul(&r, &rt), &identity, 1e-5);
            // Scaling the quaternion leaves the rotation unchanged.
            let scaled = quat_to_mat(q.map(|v| 3.0 * v));
            assert_close(&to_f64(scaled), &r, 1e-5);
        }
    }

    #[test]
    fn quat_to_mat_matches_known_rotations() {
        // 90° about z, unnormalised (norm 2): x → y.
        let h = std::f32::consts::FRAC_1_SQRT_2 * 2.0;
        let r = quat_to_mat([0.0, 0.0, h, h]);
        assert_close(
            &to_f64(r),
            &[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
            1e-6,
        );
        assert_eq!(
            quat_to_mat([0.0, 0.0, 0.0, 5.0]),
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        );
    }

    #[test]
    fn quat_to_mat_repeats_the_reference_arithmetic() {
        // Bit-for-bit the float32 formula of upstream's quat_to_mat, spelled out.
        let q = [0.1f32, -0.7, 0.3, 1.9];
        let [i, j, k, r] = q;
        let n = i * i + j * j;
        let n = n + k * k;
        let n = n + r * r;
        let two_s = 2.0f32 / n;
        let m = quat_to_mat(q);
        assert_eq!(
            m[0][0].to_bits(),
            (1.0f32 - two_s * (j * j + k * k)).to_bits()
        );
        assert_eq!(m[1][2].to_bits(), (two_s * (j * k - i * r)).to_bits());
        assert_eq!(m[2][0].to_bits(), (two_s * (i * k - j * r)).to_bits());
    }

    #[test]
    fn quat_mul_composes_rotations() {
        let mut rng = Rng(11);
        for _ in 0..200 {
            let (a, b) = (rng.quat(), rng.quat());
            let composed = to_f64(quat_to_mat(quat_mul(a, b)));
            let product = mat_mul(&to_f64(quat_to_mat(a)), &to_f64(quat_to_mat(b)));
            assert_close(&composed, &product, 1e-5);
        }
        // i ⊗ j = k in xyzw order.
        assert_eq!(
            quat_mul([1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]),
            [0.0, 0.0, 1.0, 0.0]
        );
    }

    #[test]
    fn frame_zero_relative_to_itself() {
        let q0 = [0.3f32, -0.2, 0.5, 0.9];
        let p0 = Pose {
            t: [1.0, -2.0, 0.5],
            q: q0,
        };
        let rel = relative_to(&p0, &p0);
        assert_eq!(rel.t, [0.0; 3]);
        let [x, y, z, w] = q0;
        // Same order as quat_mul's w: w·w − (−x)·x − (−y)·y − (−z)·z.
        let norm2 = w * w - (-x) * x - (-y) * y - (-z) * z;
        assert_eq!(rel.q, [0.0, 0.0, 0.0, norm2]);
        assert!((norm2 - (x * x + y * y + z * z + w * w)).abs() < 1e-6);
    }

    #[test]
    fn relative_pose_is_reference_inverse_times_pose() {
        let mut rng = Rng(3);
        for _ in 0..100 {
            let a = Pose {
                t: rng.vec3(),
                q: rng.quat(),
            };
            let b = Pose {
                t: rng.vec3(),
                q: rng.quat(),
            };
            let rel = relative_to(&a, &b);
            let ra = to_f64(quat_to_mat(a.q));
            let rat = [0, 1, 2].map(|i| [ra[0][i], ra[1][i], ra[2][i]]);
            assert_close(
                &to_f64(quat_to_mat(rel.q)),
                &mat_mul(&rat, &to_f64(quat_to_mat(b.q))),
                1e-5,
            );
            for (row, got) in rat.iter().zip(rel.t) {
                let expected: f64 = (0..3).map(|k| row[k] * f64::from(b.t[k] - a.t[k])).sum();
                assert!((f64::from(got) - expected).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn transform_points_applies_rotation_then_translation() {
        let pose = Pose {
            t: [1.0, 2.0, 3.0],
            q: [0.0, 0.0, 2.0, 2.0],
        }; // 90° about z
        let mut local = Array3::<f32>::zeros((2, 3, 3));
        local[[1, 2, 0]] = 1.0;
        local[[0, 1, 1]] = 1.0;
        let world = transform_points(&pose, local.view()).expect("valid shape");
        assert_eq!(world.dim(), (2, 3, 3));
        let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
        // x → y, y → −x, then + t.
        assert!(close(world[[1, 2, 0]], 1.0) && close(world[[1, 2, 1]], 3.0));
        assert!(close(world[[0, 1, 0]], 0.0) && close(world[[0, 1, 1]], 2.0));
        assert!(close(world[[0, 0, 2]], 3.0));
    }

    #[test]
    fn transform_points_ignores_memory_layout() {
        let mut rng = Rng(5);
        let pose = Pose {
            t: rng.vec3(),
            q: rng.quat(),
        };
        let local = Array3::from_shape_fn((4, 5, 3), |_| rng.range(-2.0, 2.0));
        let direct = transform_points(&pose, local.view()).expect("valid shape");
        // The same map stored (W, H, 3) and viewed transposed.
        let stored = local.view().permuted_axes([1, 0, 2]).to_owned();
        let permuted = stored.view().permuted_axes([1, 0, 2]);
        let strided = transform_points(&pose, permuted).expect("valid shape");
        assert_eq!(direct, strided);
        // And with the identity pose nothing moves.
        let same = transform_points(&Pose::IDENTITY, local.view()).expect("valid shape");
        assert_eq!(same, local);
    }

    #[test]
    fn transform_points_refuses_wrong_shape() {
        let bad = Array3::<f32>::zeros((2, 2, 4));
        assert!(transform_points(&Pose::IDENTITY, bad.view()).is_err());
    }

    /// A camera-frame point map of a pinhole camera with focal `f` and principal point
    /// (W/2, H/2), at random depths; a fraction `outliers` of the pixels get random points
    /// instead: rays within 1.5 times the field of view, or anywhere in front (`wild`).
    fn pinhole_map(
        h: usize,
        w: usize,
        f: f32,
        outliers: f32,
        wild: bool,
        seed: u64,
    ) -> Array3<f32> {
        let mut rng = Rng(seed);
        let mut map = Array3::<f32>::zeros((h, w, 3));
        let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
        for v in 0..h {
            for u in 0..w {
                let z = rng.range(0.5, 10.0);
                let mut p = [(u as f32 - cx) * z / f, (v as f32 - cy) * z / f, z];
                if rng.next_f32() < outliers {
                    p = if wild {
                        [
                            rng.range(-5.0, 5.0),
                            rng.range(-5.0, 5.0),
                            rng.range(0.1, 10.0),
                        ]
                    } else {
                        let (x, y) = (rng.range(-1.5, 1.5) * cx, rng.range(-1.5, 1.5) * cy);
                        [x * z / f, y * z / f, z]
                    };
                }
                for c in 0..3 {
                    map[[v, u, c]] = p[c];
                }
            }
        }
        map
    }

    /// The focal fit as first written (one struct per pixel, libm's hypot), through the same
    /// [`settle`]: the bits the blocked, vectorised version must give.
    fn estimate_focal_direct(
        points: ArrayView3<f32>,
        conf: Option<ArrayView2<f32>>,
    ) -> Option<f64> {
        let (h, w, _) = points.dim();
        let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
        struct Sample {
            px: [f64; 2],
            ray: [f64; 2],
            weight: f64,
        }
        let mut samples = Vec::new();
        Zip::indexed(points.lanes(Axis(2))).for_each(|(v, u), p| {
            let weight = conf.map_or(1.0, |c| f64::from(c[[v, u]]));
            let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            let usable = x.is_finite() && y.is_finite() && z.is_finite() && z > 0.0;
            if usable && weight.is_finite() && weight > 0.0 {
                samples.push(Sample {
                    px: [u as f64 - cx, v as f64 - cy],
                    ray: [x / z, y / z],
                    weight,
                });
            }
        });
        if samples.len() < MIN_FOCAL_PIXELS {
            return None;
        }
        let dot = |a: [f64; 2], b: [f64; 2]| a[0] * b[0] + a[1] * b[1];
        let solve = |residual_weight: &dyn Fn(&Sample) -> f64| {
            let (mut num, mut den) = (0.0, 0.0);
            for s in &samples {
                let k = s.weight * residual_weight(s);
                num += k * dot(s.ray, s.px);
                den += k * dot(s.ray, s.ray);
            }
            num / den
        };
        let start = solve(&|_| 1.0);
        let (focal, _) = settle(start, |f| {
            solve(&|s| {
                let residual = (s.px[0] - f * s.ray[0]).hypot(s.px[1] - f * s.ray[1]);
                1.0 / residual.max(1e-8)
            })
        });
        (focal.is_finite() && focal > 0.0).then_some(focal)
    }

    #[test]
    fn focal_gives_the_direct_fits_bits() {
        let bits = |f: Option<f64>| f.map(f64::to_bits);
        for (i, (h, w)) in [(384, 512), (48, 64), (7, 5)].into_iter().enumerate() {
            for (outliers, wild) in [(0.0, false), (0.05, false), (0.2, true)] {
                let mut map = pinhole_map(h, w, 300.0, outliers, wild, 41 + i as u64);
                // A point on the optical axis at the centre pixel: a residual of exactly 0 in
                // both components (outside the vectorised range, through libm).
                map[[h / 2, w / 2, 0]] = 0.0;
                map[[h / 2, w / 2, 1]] = 0.0;
                map[[0, 0, 2]] = f32::NAN;
                let mut rng = Rng(5 + i as u64);
                let conf = Array2::from_shape_fn((h, w), |(v, u)| match (v * w + u) % 11 {
                    0 => 0.0,
                    1 => f32::NAN,
                    _ => rng.range(1.0, 5.0),
                });
                for c in [None, Some(conf.view())] {
                    let got = estimate_focal(map.view(), c);
                    assert_eq!(bits(got), bits(estimate_focal_direct(map.view(), c)));
                    assert!(got.is_some() || h * w < 64, "{h}x{w}");
                }
                // Stored transposed: the generic path, same visiting order, same bits.
                let stored = map.view().permuted_axes([1, 0, 2]).to_owned();
                let strided = stored.view().permuted_axes([1, 0, 2]);
                assert_eq!(
                    bits(estimate_focal(strided, Some(conf.view()))),
                    bits(estimate_focal_direct(map.view(), Some(conf.view())))
                );
            }
        }
    }

    #[test]
    fn hypot_port_gives_libms_bits_where_it_is_used() {
        // Where the first-use comparison found libm to be another algorithm, the port is not
        // used and there is nothing to compare.
        if !hypot::port_matches_libm() {
            return;
        }
        let mut rng = Rng(99);
        let mut compared = 0;
        for i in 0..1_000_000 {
            let e = (rng.next_f32() * 80.0) as i32 - 40;
            let de = if i % 3 == 0 {
                (rng.next_f32() * 70.0) as i32
            } else {
                (rng.next_f32() * 6.0) as i32
            };
            let a =
                f64::from(rng.range(-1.0, 1.0)) * 2f64.powi(e) + f64::from(rng.next_f32()) * 1e-9;
            let b = f64::from(rng.range(-1.0, 1.0)) * 2f64.powi(e - de);
            if hypot::common(a, b) {
                compared += 1;
                assert_eq!(
                    hypot::kernel(a, b).to_bits(),
                    a.hypot(b).to_bits(),
                    "hypot({a:e}, {b:e})"
                );
            }
        }
        assert!(compared > 900_000, "{compared}");
        assert!(!hypot::common(0.0, 1.0) && !hypot::common(f64::NAN, 1.0));
        assert!(!hypot::common(f64::INFINITY, 1.0) && hypot::common(-3.0, 4.0));
    }

    #[test]
    fn focal_of_a_clean_pinhole_map() {
        for (h, w) in [(384, 512), (512, 384)] {
            for f in [300.0f32, 500.0, 1000.0] {
                let map = pinhole_map(h, w, f, 0.0, false, 17);
                let got = estimate_focal(map.view(), None).expect("enough pixels");
                let err = (got - f64::from(f)).abs() / f64::from(f);
                assert!(err < 1e-3, "{h}x{w} f = {f}: got {got}");
            }
        }
    }

    /// Extrapolating changes the path, not the fixed point: on maps with and without outliers
    /// the accelerated fit lands on plain Weiszfeld's focal iterated to 1e-13, and takes no
    /// more steps than plain Weiszfeld needs to settle at the same tolerance.
    #[test]
    fn settle_reaches_plain_weiszfelds_fixed_point_in_fewer_steps() {
        let mut fewer = 0;
        for (outliers, wild, seed) in [(0.0, false, 3), (0.05, false, 5), (0.2, true, 7)] {
            let map = pinhole_map(96, 128, 300.0, outliers, wild, seed);
            let samples = Samples::collect(map.view(), None);
            let mut terms = [Vec::new(), Vec::new()];
            let start = samples.solve(None, &mut terms);
            let (mut f, mut steps, mut settled_after) = (start, 0, None);
            while steps < 2000 {
                let next = samples.solve(Some(f), &mut terms);
                steps += 1;
                let change = (next - f).abs() / f.abs();
                if change <= WEISZFELD_TOLERANCE {
                    settled_after.get_or_insert(steps);
                }
                f = next;
                if change <= 1e-13 {
                    break;
                }
            }
            let (got, taken) = settle(start, |f| samples.solve(Some(f), &mut terms));
            let plain = settled_after.expect("plain Weiszfeld settles");
            eprintln!(
                "outliers {outliers} wild {wild}: {taken} steps against {plain}, {got} vs {f}"
            );
            assert!((got - f).abs() <= 1e-8 * f, "{got} vs {f}");
            assert!(taken <= plain, "{taken} steps against plain {plain}");
            fewer += usize::from(taken < plain);
        }
        assert!(fewer >= 2, "the extrapolation saved steps on {fewer} maps");
    }

    #[test]
    fn focal_with_outliers() {
        for (h, w) in [(384, 512), (512, 384)] {
            for f in [300.0f32, 500.0, 1000.0] {
                for wild in [false, true] {
                    let map = pinhole_map(h, w, f, 0.05, wild, 23);
                    let got = estimate_focal(map.view(), None).expect("enough pixels");
                    let err = (got - f64::from(f)).abs() / f64::from(f);
                    assert!(err < 1e-2, "{h}x{w} f = {f} wild {wild}: got {got}");
                }
            }
        }
    }

    #[test]
    fn focal_confidence_weights_and_masks() {
        let (h, w, f) = (48, 64, 200.0f32);
        let mut map = pinhole_map(h, w, f, 0.0, false, 29);
        let mut conf = Array2::<f32>::ones((h, w));
        // Corrupt a third of the map, but give it no confidence: it must not count.
        for v in 0..h / 3 {
            for u in 0..w {
                map[[v, u, 0]] *= 3.0;
                conf[[v, u]] = 0.0;
            }
        }
        let got = estimate_focal(map.view(), Some(conf.view())).expect("enough pixels");
        assert!(
            (got - f64::from(f)).abs() / f64::from(f) < 1e-3,
            "got {got}"
        );
        // A confidence map of the wrong shape is refused.
        let wrong = Array2::<f32>::ones((w, h));
        assert_eq!(estimate_focal(map.view(), Some(wrong.view())), None);
    }

    #[test]
    fn focal_needs_usable_pixels() {
        let (h, w) = (8, 8);
        let mut map = pinhole_map(h, w, 100.0, 0.0, false, 31);
        // Behind the camera, or not finite: none of these take part.
        for v in 0..h {
            for u in 0..w {
                let keep = v == 0 && u < MIN_FOCAL_PIXELS - 1;
                if !keep {
                    map[[v, u, 2]] = if (u + v) % 2 == 0 { -1.0 } else { f32::NAN };
                }
            }
        }
        assert_eq!(estimate_focal(map.view(), None), None);
        assert_eq!(
            estimate_focal(Array3::<f32>::zeros((4, 4, 2)).view(), None),
            None
        );
        // All points on the optical axis: no focal can be told.
        let mut axis = Array3::<f32>::zeros((8, 8, 3));
        axis.index_axis_mut(Axis(2), 2).fill(1.0);
        assert_eq!(estimate_focal(axis.view(), None), None);
    }
}
