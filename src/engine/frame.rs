//! The small value types that travel from preprocessing and the stream to the writers.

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

/// Everything final about one input frame, with the tag it was pushed with (see
/// [`crate::Stream::push`]: a name, pixels, a timestamp — whatever the caller needs back).
#[derive(Clone, Debug)]
pub struct FrameResult<T = ()> {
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
    /// What the caller pushed with this frame.
    pub tag: T,
}

impl<T> FrameResult<T> {
    /// The result without its tag (what the writers take), and the tag.
    pub fn split(self) -> (FrameResult, T) {
        let tag_less = FrameResult {
            index: self.index,
            points_local: self.points_local,
            conf: self.conf,
            points_world: self.points_world,
            pose: self.pose,
            point_slot: self.point_slot,
            pose_slot: self.pose_slot,
            tag: (),
        };
        (tag_less, self.tag)
    }
}

/// How a model-resolution image was cut from the original one.
///
/// The original image (`orig_w` × `orig_h`) was resized to `resized_w` × `resized_h`, then the
/// model image was taken with its top-left corner at (`crop_x`, `crop_y`) of the resized image.
/// A negative offset means the model image extends past the resized one (black padding).
///
/// With `s_x = resized_w / orig_w` and `s_y = resized_h / orig_h`, a model pixel coordinate
/// (u, v) is original coordinate `((u + crop_x) / s_x, (v + crop_y) / s_y)`. Coordinates are
/// continuous with the image spanning `[0, width] × [0, height]` (pixel centres at +0.5, the
/// COLMAP convention), which is what makes this mapping exact for a pure resize.
/// One type from preprocessing (which makes it) to the writers and `eval` (which map pixels
/// back through it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct CropGeometry {
    pub resized_w: u32,
    pub resized_h: u32,
    pub crop_x: i32,
    pub crop_y: i32,
    pub orig_w: u32,
    pub orig_h: u32,
}

impl CropGeometry {
    /// No resize, no crop: model image = original image.
    pub fn identity(width: u32, height: u32) -> CropGeometry {
        CropGeometry {
            resized_w: width,
            resized_h: height,
            crop_x: 0,
            crop_y: 0,
            orig_w: width,
            orig_h: height,
        }
    }

    pub fn original_size(&self) -> (u32, u32) {
        (self.orig_w, self.orig_h)
    }

    /// (s_x, s_y): resized pixels per original pixel.
    pub fn scale(&self) -> (f64, f64) {
        (
            f64::from(self.resized_w) / f64::from(self.orig_w),
            f64::from(self.resized_h) / f64::from(self.orig_h),
        )
    }

    /// Model coordinate → original coordinate.
    pub fn model_to_original(&self, u: f64, v: f64) -> (f64, f64) {
        let (sx, sy) = self.scale();
        (
            (u + f64::from(self.crop_x)) / sx,
            (v + f64::from(self.crop_y)) / sy,
        )
    }

    /// Original coordinate → model coordinate.
    pub fn original_to_model(&self, x: f64, y: f64) -> (f64, f64) {
        let (sx, sy) = self.scale();
        (
            x * sx - f64::from(self.crop_x),
            y * sy - f64::from(self.crop_y),
        )
    }

    pub(crate) fn validate(&self) -> std::result::Result<(), String> {
        if self.resized_w == 0 || self.resized_h == 0 || self.orig_w == 0 || self.orig_h == 0 {
            return Err(format!("crop geometry has a zero size: {self:?}"));
        }
        Ok(())
    }
}
