//! The small value types that travel from the stream to the writers.

use ndarray::{Array2, Array3};

/// One output position of one window: frame `position` (0..window_size) of window `window`.
/// Upstream numbers slots globally as `window * window_size + position`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
pub struct Slot {
    pub window: usize,
    pub position: usize,
}

/// A camera-to-world pose: translation and quaternion (x, y, z, w), as the model gives it
/// (the quaternion is not normalised; its rotation is that of `q / |q|`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Pose {
    pub t: [f32; 3],
    pub q: [f32; 4],
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        t: [0.0; 3],
        q: [0.0, 0.0, 0.0, 1.0],
    };

    /// From the model's 7-vector `[tx, ty, tz, qx, qy, qz, qw]`.
    pub fn from_slice(v: &[f32]) -> Pose {
        Pose {
            t: [v[0], v[1], v[2]],
            q: [v[3], v[4], v[5], v[6]],
        }
    }
}

/// Everything final about one input frame.
#[derive(Clone, Debug)]
pub struct FrameResult {
    /// Position of the frame in the input sequence (0-based).
    pub index: usize,
    /// Camera-frame point map (H, W, 3) of the model's resolution.
    pub points_local: Array3<f32>,
    /// Confidence (H, W), ≥ 1.
    pub conf: Array2<f32>,
    /// World point map (H, W, 3): `pose` applied to `points_local`.
    pub points_world: Array3<f32>,
    /// Camera-to-world pose relative to frame 0 (raw quaternion, see [`Pose`]).
    pub pose: Pose,
    /// The slot whose point map was kept (largest confidence sum).
    pub point_slot: Slot,
    /// The slot that gave the pose (the newest one).
    pub pose_slot: Slot,
}
