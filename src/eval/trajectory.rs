//! Camera trajectory metrics: Umeyama alignment (Sim(3) or SE(3)), absolute trajectory error
//! and relative pose error, with the definitions `evo` uses (so that the numbers compare).

use nalgebra::{Matrix3, Matrix4, Vector3};
use serde::Serialize;

use crate::{Error, Result};

/// `x ↦ scale · rotation · x + translation`, the map from the estimate's world to the ground
/// truth's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    pub scale: f64,
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl Similarity {
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.scale * (self.rotation * p) + self.translation
    }

    /// A camera-to-world pose moved into the ground truth's world: rotation composed, position
    /// mapped (so that the scale applies to translations only, as `evo`'s `align` does).
    pub fn apply_pose(&self, c2w: &Matrix4<f64>) -> Matrix4<f64> {
        let mut out = Matrix4::identity();
        let r = self.rotation * c2w.fixed_view::<3, 3>(0, 0);
        out.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        let t = self.apply(&c2w.fixed_view::<3, 1>(0, 3).into_owned());
        out.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
        out
    }
}

/// Least-squares `dst ≈ s R src + t` (Umeyama 1991, "Least-squares estimation of
/// transformation parameters between two point patterns", eqs. 34–43); `with_scale: false`
/// fixes s = 1 (SE(3)). Needs three or more points that are not all at one place.
pub fn umeyama(src: &[Vector3<f64>], dst: &[Vector3<f64>], with_scale: bool) -> Result<Similarity> {
    if src.len() != dst.len() {
        return Err(Error::Invalid(format!(
            "alignment: {} estimated positions against {} ground-truth ones",
            src.len(),
            dst.len()
        )));
    }
    let n = src.len();
    if n < 3 {
        return Err(Error::Invalid(format!(
            "alignment needs at least 3 matched frames, found {n}"
        )));
    }
    let nf = n as f64;
    let mean_s = src.iter().sum::<Vector3<f64>>() / nf;
    let mean_d = dst.iter().sum::<Vector3<f64>>() / nf;
    let sigma_s = src.iter().map(|p| (p - mean_s).norm_squared()).sum::<f64>() / nf;
    let mut cov = Matrix3::zeros();
    for (s, d) in src.iter().zip(dst) {
        cov += (d - mean_d) * (s - mean_s).transpose();
    }
    cov /= nf;
    let svd = cov.svd(true, true);
    let (u, v_t) = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => (u, v_t),
        _ => return Err(Error::Invalid("alignment: SVD did not converge".into())),
    };
    let mut sign = Matrix3::identity();
    if u.determinant() * v_t.determinant() < 0.0 {
        sign[(2, 2)] = -1.0;
    }
    let rotation = u * sign * v_t;
    let scale = if with_scale {
        if sigma_s.is_nan() || sigma_s <= 0.0 || !sigma_s.is_finite() {
            return Err(Error::Invalid(
                "alignment: every estimated camera is at the same position, no scale to fit".into(),
            ));
        }
        (Matrix3::from_diagonal(&svd.singular_values) * sign).trace() / sigma_s
    } else {
        1.0
    };
    let translation = mean_d - scale * rotation * mean_s;
    let sim = Similarity {
        scale,
        rotation,
        translation,
    };
    if !(scale.is_finite()
        && rotation.iter().all(|x| x.is_finite())
        && translation.iter().all(|x| x.is_finite()))
    {
        return Err(Error::Invalid("alignment: the fit is not finite".into()));
    }
    Ok(sim)
}

/// Summary of a list of errors, as `evo` prints it (`std` is the population deviation).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Stats {
    pub rmse: f64,
    pub mean: f64,
    pub median: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    pub count: usize,
}

impl Stats {
    pub fn of(errors: &[f64]) -> Stats {
        let n = errors.len() as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let rmse = (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
        let std = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
        Stats {
            rmse,
            mean,
            median: median(errors.to_vec()),
            std,
            min: errors.iter().copied().fold(f64::INFINITY, f64::min),
            max: errors.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            count: errors.len(),
        }
    }
}

/// NumPy's median: the middle value, or the mean of the two middle ones. NaN for no values.
pub fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// Trajectory scores under one alignment.
#[derive(Clone, Debug, Serialize)]
pub struct TrajectoryScores {
    /// "sim3" or "se3".
    pub alignment: &'static str,
    pub scale: f64,
    /// Row-major 3×3.
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
    /// Position error per matched frame after alignment (`evo_ape`, translation part).
    pub ate: Stats,
    /// Translation part of the relative pose error over frame pairs `delta` apart.
    pub rpe_translation: Stats,
    /// Rotation angle of the relative pose error, degrees.
    pub rpe_rotation_deg: Stats,
    pub rpe_delta: usize,
    /// ATE per matched frame, in match order.
    #[serde(skip)]
    pub ate_per_frame: Vec<f64>,
    /// The estimate's positions after alignment (for plots).
    #[serde(skip)]
    pub aligned_positions: Vec<Vector3<f64>>,
}

/// Aligns `est` to `gt` (camera-to-world poses of matched frames, in the same order) and scores
/// it. `delta` is the RPE's frame step.
pub fn score(
    est: &[Matrix4<f64>],
    gt: &[Matrix4<f64>],
    with_scale: bool,
    delta: usize,
) -> Result<TrajectoryScores> {
    let pos = |m: &Matrix4<f64>| m.fixed_view::<3, 1>(0, 3).into_owned();
    let src: Vec<Vector3<f64>> = est.iter().map(pos).collect();
    let dst: Vec<Vector3<f64>> = gt.iter().map(pos).collect();
    let sim = umeyama(&src, &dst, with_scale)?;
    let aligned: Vec<Matrix4<f64>> = est.iter().map(|p| sim.apply_pose(p)).collect();
    let aligned_positions: Vec<Vector3<f64>> = aligned.iter().map(pos).collect();
    let ate_per_frame: Vec<f64> = aligned_positions
        .iter()
        .zip(&dst)
        .map(|(a, g)| (a - g).norm())
        .collect();
    if delta == 0 || delta >= est.len() {
        return Err(Error::Invalid(format!(
            "RPE delta {delta} needs more than {delta} matched frames and at least 1, found {}",
            est.len()
        )));
    }
    let (mut rpe_t, mut rpe_r) = (Vec::new(), Vec::new());
    for i in 0..est.len() - delta {
        let e = relative_error(&gt[i], &gt[i + delta], &aligned[i], &aligned[i + delta]);
        rpe_t.push(e.fixed_view::<3, 1>(0, 3).norm());
        rpe_r.push(rotation_angle(&e.fixed_view::<3, 3>(0, 0).into_owned()).to_degrees());
    }
    let r = sim.rotation;
    Ok(TrajectoryScores {
        alignment: if with_scale { "sim3" } else { "se3" },
        scale: sim.scale,
        rotation: [
            [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
            [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
            [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
        ],
        translation: [sim.translation.x, sim.translation.y, sim.translation.z],
        ate: Stats::of(&ate_per_frame),
        rpe_translation: Stats::of(&rpe_t),
        rpe_rotation_deg: Stats::of(&rpe_r),
        rpe_delta: delta,
        ate_per_frame,
        aligned_positions,
    })
}

impl TrajectoryScores {
    pub fn similarity(&self) -> Similarity {
        let r = &self.rotation;
        Similarity {
            scale: self.scale,
            rotation: Matrix3::new(
                r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
            ),
            translation: Vector3::from(self.translation),
        }
    }
}

/// `(Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)`: the error of the estimated motion from i to j against the
/// true one (Sturm et al. 2012, "A benchmark for the evaluation of RGB-D SLAM systems", eq. 2).
fn relative_error(
    q_i: &Matrix4<f64>,
    q_j: &Matrix4<f64>,
    p_i: &Matrix4<f64>,
    p_j: &Matrix4<f64>,
) -> Matrix4<f64> {
    let rel_q = rigid_inverse(q_i) * q_j;
    let rel_p = rigid_inverse(p_i) * p_j;
    rigid_inverse(&rel_q) * rel_p
}

fn rigid_inverse(m: &Matrix4<f64>) -> Matrix4<f64> {
    let r_t = m.fixed_view::<3, 3>(0, 0).transpose();
    let t = -(r_t * m.fixed_view::<3, 1>(0, 3));
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&r_t);
    out.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
    out
}

/// The angle of a rotation matrix, accurate for small and large angles alike:
/// `atan2(|axis|, (trace − 1) / 2)` with the axis from the skew part.
pub fn rotation_angle(r: &Matrix3<f64>) -> f64 {
    let s = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    )
    .norm()
        * 0.5;
    let c = (r.trace() - 1.0) * 0.5;
    s.atan2(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit};

    fn pose(axis: [f64; 3], angle: f64, t: [f64; 3]) -> Matrix4<f64> {
        let r = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), angle);
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::from(t));
        m
    }

    fn wiggly(n: usize) -> Vec<Matrix4<f64>> {
        (0..n)
            .map(|i| {
                let f = i as f64;
                pose(
                    [0.3, 1.0, 0.1 * f],
                    0.2 * f,
                    [f.sin() * 2.0, 0.3 * f, (0.7 * f).cos()],
                )
            })
            .collect()
    }

    #[test]
    fn a_known_similarity_scores_zero_and_is_recovered() {
        let gt = wiggly(9);
        let truth = Similarity {
            scale: 0.37,
            rotation: *Rotation3::from_axis_angle(
                &Unit::new_normalize(Vector3::new(1.0, -2.0, 0.5)),
                1.1,
            )
            .matrix(),
            translation: Vector3::new(4.0, -1.0, 2.5),
        };
        // The estimate lives in a world that `truth` maps onto the ground truth's.
        let inv = Similarity {
            scale: 1.0 / truth.scale,
            rotation: truth.rotation.transpose(),
            translation: -(truth.rotation.transpose() * truth.translation) / truth.scale,
        };
        let est: Vec<_> = gt.iter().map(|p| inv.apply_pose(p)).collect();
        let s = score(&est, &gt, true, 1).unwrap();
        assert!(
            (s.scale - truth.scale).abs() <= 1e-12 * truth.scale,
            "{}",
            s.scale
        );
        assert!(s.ate.rmse <= 1e-12 * 4.0, "{:?}", s.ate);
        assert!(s.rpe_translation.max <= 1e-12 * 4.0);
        assert!(s.rpe_rotation_deg.max <= 1e-9);
        // SE(3) cannot undo the scale: its error is not zero.
        let rigid = score(&est, &gt, false, 1).unwrap();
        assert_eq!(rigid.scale, 1.0);
        assert!(rigid.ate.rmse > 0.1, "{:?}", rigid.ate);
    }

    #[test]
    fn a_reflection_is_not_a_rotation() {
        let src: Vec<Vector3<f64>> = (0..6)
            .map(|i| Vector3::new(i as f64, (i * i) as f64 * 0.3, (i as f64).sin()))
            .collect();
        let dst: Vec<Vector3<f64>> = src.iter().map(|p| Vector3::new(p.x, p.y, -p.z)).collect();
        let sim = umeyama(&src, &dst, true).unwrap();
        assert!((sim.rotation.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn degenerate_input_is_an_error() {
        let p = vec![Vector3::new(1.0, 2.0, 3.0); 4];
        assert!(
            umeyama(&p, &p, true)
                .unwrap_err()
                .to_string()
                .contains("same position")
        );
        assert!(
            umeyama(&p[..2], &p[..2], false)
                .unwrap_err()
                .to_string()
                .contains("at least 3")
        );
        let gt = wiggly(4);
        assert!(
            score(&gt, &gt, true, 4)
                .unwrap_err()
                .to_string()
                .contains("delta")
        );
    }

    #[test]
    fn rotation_angle_is_exact_at_small_and_large_angles() {
        for angle in [1e-9, 1e-4, 0.5, 3.0, std::f64::consts::PI - 1e-7] {
            let r = Rotation3::from_axis_angle(
                &Unit::new_normalize(Vector3::new(0.2, 1.0, -0.4)),
                angle,
            );
            let got = rotation_angle(r.matrix());
            assert!(
                (got - angle).abs() <= 1e-12 * angle.max(1e-3),
                "{angle}: {got}"
            );
        }
    }

    #[test]
    fn median_follows_numpy() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(vec![]).is_nan());
    }
}
