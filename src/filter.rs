//! Which pixels of a frame go into the point cloud: upstream's depth and depth-edge filters,
//! and an optional confidence threshold.

use ndarray::{Array2, ArrayView2, ArrayView3};

/// Upstream `recon.py`: drop depth ≥ 500 and pixels on a depth edge (3×3 range / depth > 0.05).
#[derive(Clone, Copy, Debug)]
pub struct FilterOptions {
    pub max_depth: Option<f32>,
    pub edge_rtol: Option<f32>,
    pub min_conf: Option<f32>,
}

impl Default for FilterOptions {
    fn default() -> Self {
        FilterOptions {
            max_depth: Some(500.0),
            edge_rtol: Some(0.05),
            min_conf: None,
        }
    }
}

/// Edge mask of a depth map: (max − min over the 3×3 neighbourhood inside the image) / depth > rtol,
/// as upstream's `depth_edge` (max-pooling pads with −inf, so borders use the pixels present;
/// a NaN ratio counts as no edge).
pub fn depth_edge(depth: ArrayView2<f32>, rtol: f32) -> Array2<bool> {
    let (h, w) = depth.dim();
    Array2::from_shape_fn((h, w), |(y, x)| {
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for yy in y.saturating_sub(1)..(y + 2).min(h) {
            for xx in x.saturating_sub(1)..(x + 2).min(w) {
                let d = depth[[yy, xx]];
                lo = lo.min(d);
                hi = hi.max(d);
            }
        }
        let ratio = (hi - lo) / depth[[y, x]];
        !ratio.is_nan() && ratio > rtol
    })
}

/// Pixels to keep, from the camera-frame points (H, W, 3) and confidence (H, W).
pub fn keep_mask(
    points_local: ArrayView3<f32>,
    conf: ArrayView2<f32>,
    opts: &FilterOptions,
) -> Array2<bool> {
    let depth = points_local.index_axis(ndarray::Axis(2), 2);
    let mut keep = Array2::from_shape_fn(depth.dim(), |(y, x)| {
        let d = depth[[y, x]];
        let finite = points_local[[y, x, 0]].is_finite()
            && points_local[[y, x, 1]].is_finite()
            && d.is_finite();
        finite
            && opts.max_depth.is_none_or(|m| d < m)
            && opts.min_conf.is_none_or(|c| conf[[y, x]] >= c)
    });
    if let Some(rtol) = opts.edge_rtol {
        let edge = depth_edge(depth, rtol);
        keep.zip_mut_with(&edge, |k, e| *k &= !*e);
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array3, array};

    #[test]
    fn edges_around_a_step() {
        let d = array![[1.0f32, 1.0, 1.0, 2.0], [1.0, 1.0, 1.0, 2.0]];
        let e = depth_edge(d.view(), 0.05);
        assert_eq!(
            e,
            array![[false, false, true, true], [false, false, true, true]]
        );
    }

    #[test]
    fn depth_and_confidence_limits() {
        let mut p = Array3::<f32>::ones((2, 2, 3));
        p[[0, 0, 2]] = 600.0;
        p[[1, 1, 0]] = f32::NAN;
        let conf = array![[5.0f32, 5.0], [1.0, 5.0]];
        let opts = FilterOptions {
            edge_rtol: None,
            min_conf: Some(2.0),
            ..Default::default()
        };
        assert_eq!(
            keep_mask(p.view(), conf.view(), &opts),
            array![[false, true], [false, false]]
        );
    }
}
