//! Synthetic frames for the writer tests: a pinhole camera (focal 3 model pixels, principal
//! point at the image centre) looking at a tilted plane, moved along a known trajectory.

use nalgebra::{UnitQuaternion, Vector3};
use ndarray::{Array2, Array3};

use super::{CropGeometry, FrameContext};
use crate::{FrameResult, Pose, Slot};

pub(crate) const FOCAL: f64 = 3.0;

/// Camera-to-world pose of frame `i`: a turn of 0.1·i rad about y and a move along x. The
/// quaternion is scaled by 2 on purpose: the model's quaternions are not unit.
pub(crate) fn pose(i: usize) -> Pose {
    let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.1 * i as f64);
    let c = q.quaternion().coords * 2.0; // (x, y, z, w)
    Pose {
        t: [i as f32, 0.5 * i as f32, 0.0],
        q: [c.x as f32, c.y as f32, c.z as f32, c.w as f32],
    }
}

pub(crate) fn frame(i: usize, h: usize, w: usize) -> FrameResult {
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let local = Array3::from_shape_fn((h, w, 3), |(v, u, c)| {
        let z = 1.0 + 0.1 * (u + v) as f64 + i as f64;
        let p = [
            (u as f64 + 0.5 - cx) / FOCAL * z,
            (v as f64 + 0.5 - cy) / FOCAL * z,
            z,
        ];
        p[c] as f32
    });
    let p = pose(i);
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        f64::from(p.q[3]),
        f64::from(p.q[0]),
        f64::from(p.q[1]),
        f64::from(p.q[2]),
    ));
    let t = Vector3::from(p.t.map(f64::from));
    let mut world = Array3::zeros((h, w, 3));
    for v in 0..h {
        for u in 0..w {
            let x =
                Vector3::new(local[(v, u, 0)], local[(v, u, 1)], local[(v, u, 2)]).map(f64::from);
            let y = q * x + t;
            for c in 0..3 {
                world[(v, u, c)] = y[c] as f32;
            }
        }
    }
    FrameResult {
        index: i,
        points_local: local,
        conf: Array2::from_shape_fn((h, w), |(v, u)| 1.0 + (u + v * w) as f32),
        points_world: world,
        pose: p,
        point_slot: Slot {
            window: i / 2,
            position: i % 2,
        },
        pose_slot: Slot {
            window: i / 2 + 1,
            position: i % 2,
        },
        tag: (),
    }
}

/// The original image is twice the model size; no crop.
pub(crate) fn context(i: usize, h: usize, w: usize) -> FrameContext {
    let crop = CropGeometry {
        resized_w: w as u32,
        resized_h: h as u32,
        crop_x: 0,
        crop_y: 0,
        orig_w: 2 * w as u32,
        orig_h: 2 * h as u32,
    };
    let colors = Array3::from_shape_fn((h, w, 3), |(v, u, c)| {
        [(10 * v) as u8, (10 * u) as u8, i as u8][c]
    });
    let mut ctx = FrameContext::new(format!("img_{i:03}.jpg"), crop, colors);
    ctx.focal = Some(FOCAL);
    ctx
}
