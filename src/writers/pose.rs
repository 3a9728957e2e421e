//! Pose conversions the writers need: model pose → normalised camera-to-world rigid transform,
//! its inverse (world-to-camera, for COLMAP), and the matrix and quaternion forms.
//!
//! Kept private to the writers on purpose: the writers only need these few conversions and
//! should not break when the geometry module changes.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::{Error, Pose, Result};

/// A rigid transform `x ↦ R x + t` with its rotation as a unit quaternion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Rigid {
    pub q: UnitQuaternion<f64>,
    pub t: Vector3<f64>,
}

impl Rigid {
    /// The camera-to-world transform of a model pose (quaternion x, y, z, w, not normalised).
    /// `index` names the frame in the error for a zero or non-finite quaternion.
    pub fn from_pose(pose: &Pose, index: usize) -> Result<Rigid> {
        let [x, y, z, w] = pose.q.map(f64::from);
        let q = Quaternion::new(w, x, y, z);
        let norm = q.norm();
        let t = Vector3::from(pose.t.map(f64::from));
        if !norm.is_finite() || norm < 1e-12 || !t.iter().all(|v| v.is_finite()) {
            return Err(Error::Frame {
                index,
                reason: format!(
                    "pose is not a valid rigid transform: t = {:?}, q (xyzw) = {:?}",
                    pose.t, pose.q
                ),
            });
        }
        Ok(Rigid {
            q: UnitQuaternion::new_unchecked(q / norm),
            t,
        })
    }

    pub fn inverse(&self) -> Rigid {
        let qi = self.q.inverse();
        Rigid {
            q: qi,
            t: -(qi * self.t),
        }
    }

    pub fn rotation(&self) -> Matrix3<f64> {
        self.q.to_rotation_matrix().into_inner()
    }

    /// Row-major 4×4 homogeneous matrix.
    pub fn matrix_rows(&self) -> [[f64; 4]; 4] {
        let r = self.rotation();
        let mut m = [[0.0; 4]; 4];
        for (i, row) in m.iter_mut().take(3).enumerate() {
            *row = [r[(i, 0)], r[(i, 1)], r[(i, 2)], self.t[i]].map(no_negative_zero);
        }
        m[3] = [0.0, 0.0, 0.0, 1.0];
        m
    }

    /// Unit quaternion (x, y, z, w), sign chosen so that w ≥ 0 (q and −q are the same
    /// rotation; one fixed sign makes files diff cleanly).
    pub fn xyzw(&self) -> [f64; 4] {
        let q = self.q.quaternion();
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        [s * q.i, s * q.j, s * q.k, s * q.w].map(no_negative_zero)
    }

    /// Unit quaternion (w, x, y, z) with w ≥ 0, the COLMAP order.
    pub fn wxyz(&self) -> [f64; 4] {
        let [x, y, z, w] = self.xyzw();
        [w, x, y, z]
    }

    pub fn translation(&self) -> [f64; 3] {
        [self.t.x, self.t.y, self.t.z].map(no_negative_zero)
    }
}

/// −0.0 → 0.0, so that text files do not show "-0" for exact zeros of an inverse.
fn no_negative_zero(x: f64) -> f64 {
    x + 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalises_and_inverts() {
        // 90° about z, scaled by 2 (the model's quaternions are not unit).
        let h = std::f32::consts::FRAC_1_SQRT_2 * 2.0;
        let p = Pose {
            t: [1.0, 2.0, 3.0],
            q: [0.0, 0.0, h, h],
        };
        let c2w = Rigid::from_pose(&p, 0).unwrap();
        let [x, y, z, w] = c2w.xyzw();
        assert!(((x * x + y * y + z * z + w * w) - 1.0).abs() < 1e-12);
        let r = c2w.rotation();
        assert!((r * Vector3::x() - Vector3::y()).norm() < 1e-6);
        let w2c = c2w.inverse();
        let back = w2c.q * (c2w.q * Vector3::new(0.3, -0.2, 5.0) + c2w.t) + w2c.t;
        assert!((back - Vector3::new(0.3, -0.2, 5.0)).norm() < 1e-9);
        assert_eq!(c2w.matrix_rows()[3], [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(c2w.matrix_rows()[1][3], 2.0);
        let id = Rigid::from_pose(&Pose::IDENTITY, 0).unwrap().inverse();
        let text = format!("{:?} {:?}", id.wxyz(), id.translation());
        assert!(!text.contains('-'), "{text}");
    }

    #[test]
    fn sign_is_canonical() {
        let a = Rigid::from_pose(
            &Pose {
                t: [0.0; 3],
                q: [0.1, 0.2, 0.3, -0.9],
            },
            0,
        )
        .unwrap();
        let b = Rigid::from_pose(
            &Pose {
                t: [0.0; 3],
                q: [-0.1, -0.2, -0.3, 0.9],
            },
            0,
        )
        .unwrap();
        assert_eq!(a.xyzw(), b.xyzw());
        assert!(a.xyzw()[3] > 0.0);
    }

    #[test]
    fn rejects_degenerate_quaternions() {
        let zero = Pose {
            t: [0.0; 3],
            q: [0.0; 4],
        };
        assert!(matches!(
            Rigid::from_pose(&zero, 7),
            Err(Error::Frame { index: 7, .. })
        ));
        let nan = Pose {
            t: [f32::NAN, 0.0, 0.0],
            q: [0.0, 0.0, 0.0, 1.0],
        };
        assert!(Rigid::from_pose(&nan, 0).is_err());
    }
}
