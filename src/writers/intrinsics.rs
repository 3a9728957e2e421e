//! Pinhole intrinsics per frame: in model pixels (the user's camera, a supplied focal, or
//! estimated from the local point map) and rescaled to the original image through the crop geometry.

use super::{CropGeometry, FrameContext};
use crate::FrameResult;

/// A pinhole camera: focal lengths and principal point in pixels of a `width` × `height`
/// image, in the continuous convention where the image spans `[0, width] × [0, height]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// Where a frame's focal length came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FocalSource {
    /// `FrameContext::intrinsics`: the camera the user gave (`--intrinsics`).
    Given,
    /// `FrameContext::focal`.
    Supplied,
    /// Least squares over the frame's local points, principal point at the image centre:
    /// `f = Σ (p − c)·(x/z, y/z) / Σ |(x/z, y/z)|²` over pixel centres p with z > 0 (restricted
    /// to the keep mask when there is one).
    EstimatedFromPoints,
    /// No focal supplied and no usable point: `max(W, H)` model pixels (about 53° across the
    /// long side), so that COLMAP still gets a camera.
    Fallback,
}

/// The frame's intrinsics at model resolution, principal point at the model image centre.
pub(crate) fn model_intrinsics(f: &FrameResult, ctx: &FrameContext) -> (Intrinsics, FocalSource) {
    if let Some(k) = ctx.intrinsics {
        return (k, FocalSource::Given);
    }
    let (h, w, _) = f.points_local.dim();
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let (focal, source) = match ctx.focal.filter(|v| v.is_finite() && *v > 0.0) {
        Some(v) => (v, FocalSource::Supplied),
        None => match estimate_focal(f, ctx, cx, cy) {
            Some(v) => (v, FocalSource::EstimatedFromPoints),
            None => (w.max(h).max(1) as f64, FocalSource::Fallback),
        },
    };
    let k = Intrinsics {
        width: w as u32,
        height: h as u32,
        fx: focal,
        fy: focal,
        cx,
        cy,
    };
    (k, source)
}

fn estimate_focal(f: &FrameResult, ctx: &FrameContext, cx: f64, cy: f64) -> Option<f64> {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    let pts = f.points_local.view();
    for ((v, u), _) in f.conf.indexed_iter() {
        if ctx.keep.as_ref().is_some_and(|k| !k[(v, u)]) {
            continue;
        }
        let (x, y, z) = (
            f64::from(pts[(v, u, 0)]),
            f64::from(pts[(v, u, 1)]),
            f64::from(pts[(v, u, 2)]),
        );
        if !(z > 1e-9 && x.is_finite() && y.is_finite() && z.is_finite()) {
            continue;
        }
        let (bx, by) = (x / z, y / z);
        let (ax, ay) = (u as f64 + 0.5 - cx, v as f64 + 0.5 - cy);
        num += ax * bx + ay * by;
        den += bx * bx + by * by;
    }
    let focal = num / den;
    (den > 0.0 && focal.is_finite() && focal > 0.0).then_some(focal)
}

impl CropGeometry {
    /// Model-resolution intrinsics → intrinsics of the original image: focal lengths divide
    /// by the resize scale, the principal point moves by the crop offset and then scales.
    pub fn intrinsics_to_original(&self, k: &Intrinsics) -> Intrinsics {
        let (sx, sy) = self.scale();
        let (cx, cy) = self.model_to_original(k.cx, k.cy);
        Intrinsics {
            width: self.orig_w,
            height: self.orig_h,
            fx: k.fx / sx,
            fy: k.fy / sy,
            cx,
            cy,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{context, frame};
    use super::*;

    #[test]
    fn estimates_the_focal_of_a_synthetic_pinhole() {
        // test_util builds points by back-projecting with focal 3.0 around the image centre.
        let f = frame(0, 6, 8);
        let mut ctx = context(0, 6, 8);
        ctx.focal = None;
        let (k, src) = model_intrinsics(&f, &ctx);
        assert_eq!(src, FocalSource::EstimatedFromPoints);
        assert!((k.fx - 3.0).abs() < 1e-5, "{k:?}");
        assert_eq!((k.cx, k.cy, k.width, k.height), (4.0, 3.0, 8, 6));
        ctx.focal = Some(5.0);
        assert_eq!(model_intrinsics(&f, &ctx).1, FocalSource::Supplied);
        ctx.focal = None;
        ctx.keep = Some(ndarray::Array2::from_elem((6, 8), false));
        assert_eq!(model_intrinsics(&f, &ctx).1, FocalSource::Fallback);
    }

    #[test]
    fn rescales_to_the_original_image() {
        // 1000×750 → 512×384 (s = 0.512), then a 512×336 crop starting 24 rows down.
        let g = CropGeometry {
            resized_w: 512,
            resized_h: 384,
            crop_x: 0,
            crop_y: 24,
            orig_w: 1000,
            orig_h: 750,
        };
        let k = Intrinsics {
            width: 512,
            height: 336,
            fx: 400.0,
            fy: 400.0,
            cx: 256.0,
            cy: 168.0,
        };
        let o = g.intrinsics_to_original(&k);
        assert_eq!((o.width, o.height), (1000, 750));
        assert!((o.fx - 781.25).abs() < 1e-9 && (o.fy - 781.25).abs() < 1e-9);
        assert!(
            (o.cx - 500.0).abs() < 1e-9 && (o.cy - 375.0).abs() < 1e-9,
            "{o:?}"
        );
    }
}
