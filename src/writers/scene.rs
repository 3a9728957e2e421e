//! What the pictures of a run share (scene.glb, view.html, preview.png): the cameras collected
//! from the frames, the OpenCV → glTF axis change, the frustum size and the trajectory colours.
//!
//! glTF (and three.js) are y-up and cameras look down −z; the model's world is OpenCV's
//! (x right, y down, z forward, relative to frame 0). Turning it by 180° about x,
//! `F = diag(1, −1, −1)`, maps one onto the other: world points become `F p` and a
//! camera-to-world `M` becomes `F M F`, whose local axes are glTF's camera axes.

use std::collections::BTreeMap;

use nalgebra::{Matrix4, Vector3};

use super::intrinsics::{Intrinsics, model_intrinsics};
use super::points::FinishedCloud;
use super::pose::Rigid;
use super::{FrameContext, check_frame};
use crate::{FrameResult, Result};

/// One frame's camera, as the pictures show it.
#[derive(Clone, Debug)]
pub(crate) struct SceneCamera {
    pub index: usize,
    pub name: String,
    /// Camera-to-world, OpenCV axes.
    pub c2w: Rigid,
    /// Pinhole intrinsics of the original image.
    pub k: Intrinsics,
}

/// The cameras by frame index; a frame delivered twice keeps its last version.
#[derive(Default)]
pub(crate) struct SceneCameras(BTreeMap<usize, SceneCamera>);

impl SceneCameras {
    pub fn record(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        check_frame(f, ctx)?;
        let c2w = Rigid::from_pose(&f.pose, f.index)?;
        let (k, _) = model_intrinsics(f, ctx);
        let k = ctx.crop.intrinsics_to_original(&k);
        let name = ctx.image_name.clone();
        let cam = SceneCamera {
            index: f.index,
            name,
            c2w,
            k,
        };
        self.0.insert(f.index, cam);
        Ok(())
    }

    pub fn iter(&self) -> impl ExactSizeIterator<Item = &SceneCamera> {
        self.0.values()
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }
}

/// An OpenCV world point in glTF axes.
pub(crate) fn gl_point(p: [f32; 3]) -> [f32; 3] {
    [p[0], -p[1], -p[2]]
}

/// A camera-to-world in glTF axes (`F M F`): column-major, as glTF's node `matrix` wants.
pub(crate) fn gl_matrix(c2w: &Rigid) -> Matrix4<f64> {
    let f = Matrix4::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0));
    let mut m = c2w.q.to_homogeneous();
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&c2w.t);
    f * m * f
}

/// The camera centre in glTF axes.
pub(crate) fn gl_centre(c2w: &Rigid) -> [f32; 3] {
    gl_point([c2w.t.x as f32, c2w.t.y as f32, c2w.t.z as f32])
}

/// The frustum's apex and four image corners, in the camera's glTF axes (x right, y up,
/// looking down −z), corners in order top-left, top-right, bottom-right, bottom-left. Its
/// largest extent (depth or half-width or half-height) is `size`, so that a wide camera does
/// not draw across the scene.
pub(crate) fn frustum_corners(k: &Intrinsics, size: f64) -> [[f64; 3]; 5] {
    let (w, h) = (f64::from(k.width), f64::from(k.height));
    let spread = [1.0, 0.5 * w / k.fx, 0.5 * h / k.fy]
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(1.0, f64::max);
    let depth = size / spread;
    let at = |u: f64, v: f64| {
        [
            (u - k.cx) / k.fx * depth,
            -(v - k.cy) / k.fy * depth,
            -depth,
        ]
    };
    [[0.0; 3], at(0.0, 0.0), at(w, 0.0), at(w, h), at(0.0, h)]
}

/// The frustum's eight edges as vertex pairs of [`frustum_corners`].
pub(crate) const FRUSTUM_EDGES: [(usize, usize); 8] = [
    (0, 1),
    (0, 2),
    (0, 3),
    (0, 4),
    (1, 2),
    (2, 3),
    (3, 4),
    (4, 1),
];

/// Frustum size: 5% of the scene's extent, the diagonal of the central points' box
/// ([`central_box`]) and the camera centres together, so frustums are visible and do not hide
/// the points.
pub(crate) fn frustum_size(central: (Vector3<f64>, Vector3<f64>), cams: &SceneCameras) -> f64 {
    let (c, half) = central;
    let (mut lo, mut hi) = (c - half, c + half);
    for cam in cams.iter() {
        let p = Vector3::from(gl_centre(&cam.c2w).map(f64::from));
        lo = lo.inf(&p);
        hi = hi.sup(&p);
    }
    let diag = (hi - lo).norm();
    if diag.is_finite() && diag > 0.0 {
        0.05 * diag
    } else {
        0.1
    }
}

/// The box of the central 98% of the points along each axis, in glTF axes, from a strided
/// sample of at most 100,000 ([`FinishedCloud::extent`]; the camera centres when there are no
/// points): (centre, half extent). Framing it keeps a few far outliers from shrinking the
/// scene to a dot.
pub(crate) fn central_box(
    cloud: &FinishedCloud,
    cams: &SceneCameras,
) -> Result<(Vector3<f64>, Vector3<f64>)> {
    let mut sample: Vec<Vector3<f64>> = cloud
        .extent()?
        .sample
        .iter()
        .map(|&p| Vector3::from(gl_point(p).map(f64::from)))
        .collect();
    if sample.is_empty() {
        sample = cams
            .iter()
            .map(|c| Vector3::from(gl_centre(&c.c2w).map(f64::from)))
            .collect();
    }
    let (mut centre, mut half) = (Vector3::zeros(), Vector3::zeros());
    if !sample.is_empty() {
        for axis in 0..3 {
            let mut v: Vec<f64> = sample.iter().map(|p| p[axis]).collect();
            v.sort_unstable_by(f64::total_cmp);
            let q = |f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
            let (lo, hi) = (q(0.01), q(0.99));
            centre[axis] = 0.5 * (lo + hi);
            half[axis] = 0.5 * (hi - lo);
        }
    }
    Ok((centre, half))
}

/// Colour of camera `i` of `n` along the trajectory: blue at the start through green to red.
pub(crate) fn path_colour(i: usize, n: usize) -> [u8; 3] {
    let t = if n > 1 {
        i as f64 / (n - 1) as f64
    } else {
        0.0
    };
    let ramp = |x: f64| (255.0 * x.clamp(0.0, 1.0)).round() as u8;
    [
        ramp(2.0 * t - 1.0),
        ramp(1.0 - (2.0 * t - 1.0).abs()),
        ramp(1.0 - 2.0 * t),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector4};

    #[test]
    fn gl_matrix_maps_camera_axes_to_gltf() {
        let c2w = Rigid {
            q: UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.3),
            t: Vector3::new(1.0, 2.0, 3.0),
        };
        let m = gl_matrix(&c2w);
        // The camera's glTF forward (−z) is its OpenCV forward (+z), in glTF world axes.
        let fwd_cv = c2w.q * Vector3::z();
        let fwd = m * Vector4::new(0.0, 0.0, -1.0, 0.0);
        let want = gl_point(fwd_cv.map(|v| v as f32).into());
        for i in 0..3 {
            // `want` went through f32.
            let tol = 1e-6 * (1.0 + fwd[i].abs());
            assert!(
                (fwd[i] - f64::from(want[i])).abs() < tol,
                "{fwd:?} {want:?}"
            );
        }
        let c = m * Vector4::new(0.0, 0.0, 0.0, 1.0);
        assert_eq!([c.x, c.y, c.z], [1.0, -2.0, -3.0]);
    }

    #[test]
    fn frustum_corners_reproject_to_the_image_corners() {
        let k = Intrinsics {
            width: 640,
            height: 480,
            fx: 500.0,
            fy: 400.0,
            cx: 300.0,
            cy: 250.0,
        };
        // Narrower than 90° both ways: the depth is the size.
        let c = frustum_corners(&k, 2.0);
        // Back to OpenCV camera axes (y, z negated) and projected.
        let px = |p: [f64; 3]| (k.fx * p[0] / -p[2] + k.cx, k.fy * -p[1] / -p[2] + k.cy);
        assert_eq!(px(c[1]), (0.0, 0.0));
        assert_eq!(px(c[3]), (640.0, 480.0));
        assert_eq!(c[2][2], -2.0);
        // A wide camera (half-width 2× the depth) keeps its largest extent at the size.
        let wide = Intrinsics { fx: 160.0, ..k };
        let c = frustum_corners(&wide, 2.0);
        assert_eq!(c[1][0], -300.0 / 160.0);
        assert_eq!(c[1][2], -1.0);
    }

    #[test]
    fn path_colours_run_blue_to_red() {
        assert_eq!(path_colour(0, 5), [0, 0, 255]);
        assert_eq!(path_colour(2, 5), [0, 255, 0]);
        assert_eq!(path_colour(4, 5), [255, 0, 0]);
        assert_eq!(path_colour(0, 1), [0, 0, 255]);
    }
}
