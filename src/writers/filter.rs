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

/// How many pixels each filter removed, each pixel counted once, by the first filter that
/// removes it in this order: non-finite point, `max_depth`, `min_conf`, depth edge.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct FilterCounts {
    pub pixels: usize,
    pub kept: usize,
    pub non_finite: usize,
    pub max_depth: usize,
    pub conf_threshold: usize,
    pub depth_edge: usize,
}

impl std::ops::AddAssign for FilterCounts {
    fn add_assign(&mut self, o: FilterCounts) {
        self.pixels += o.pixels;
        self.kept += o.kept;
        self.non_finite += o.non_finite;
        self.max_depth += o.max_depth;
        self.conf_threshold += o.conf_threshold;
        self.depth_edge += o.depth_edge;
    }
}

/// Pixels to keep, from the camera-frame points (H, W, 3) and confidence (H, W).
pub fn keep_mask(
    points_local: ArrayView3<f32>,
    conf: ArrayView2<f32>,
    opts: &FilterOptions,
) -> Array2<bool> {
    keep_mask_counted(points_local, conf, opts).0
}

/// [`keep_mask`] and what each filter removed.
pub fn keep_mask_counted(
    points_local: ArrayView3<f32>,
    conf: ArrayView2<f32>,
    opts: &FilterOptions,
) -> (Array2<bool>, FilterCounts) {
    let depth = points_local.index_axis(ndarray::Axis(2), 2);
    let mut counts = FilterCounts {
        pixels: depth.len(),
        ..FilterCounts::default()
    };
    let mut keep = Array2::from_shape_fn(depth.dim(), |(y, x)| {
        let d = depth[[y, x]];
        let finite = points_local[[y, x, 0]].is_finite()
            && points_local[[y, x, 1]].is_finite()
            && d.is_finite();
        let counter = if !finite {
            &mut counts.non_finite
        } else if !opts.max_depth.is_none_or(|m| d < m) {
            &mut counts.max_depth
        } else if !opts.min_conf.is_none_or(|c| conf[[y, x]] >= c) {
            &mut counts.conf_threshold
        } else {
            return true;
        };
        *counter += 1;
        false
    });
    if let Some(rtol) = opts.edge_rtol {
        let edge = depth_edge(depth, rtol);
        keep.zip_mut_with(&edge, |k, e| {
            if *k && *e {
                *k = false;
                counts.depth_edge += 1;
            }
        });
    }
    counts.kept = keep.iter().filter(|k| **k).count();
    (keep, counts)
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

    #[test]
    fn counts_name_the_first_filter_that_removes_each_pixel() {
        // Row 0: a far point, a low-confidence far point (counted once, as depth), a kept one;
        // row 1: NaN, low confidence, and a step in depth that makes an edge of its neighbours.
        let mut p = Array3::<f32>::ones((3, 3, 3));
        p[[0, 0, 2]] = 600.0;
        p[[0, 1, 2]] = 700.0;
        p[[1, 0, 0]] = f32::NAN;
        p[[2, 2, 2]] = 1.5;
        let conf = array![[5.0f32, 1.0, 5.0], [5.0, 1.0, 5.0], [5.0, 5.0, 5.0]];
        let opts = FilterOptions {
            min_conf: Some(2.0),
            ..Default::default()
        };
        let (keep, counts) = keep_mask_counted(p.view(), conf.view(), &opts);
        assert_eq!(keep, keep_mask(p.view(), conf.view(), &opts));
        let removed =
            counts.non_finite + counts.max_depth + counts.conf_threshold + counts.depth_edge;
        assert_eq!(counts.pixels, 9);
        assert_eq!(counts.kept + removed, 9);
        assert_eq!(counts.kept, keep.iter().filter(|k| **k).count());
        assert_eq!(
            (counts.non_finite, counts.max_depth, counts.conf_threshold),
            (1, 2, 1)
        );
        // Of the five left, the 700 makes edges of (0, 2) and (1, 2), the 1.5 of (2, 1) and
        // itself; (2, 0) sees only depth 1.
        assert_eq!((counts.depth_edge, counts.kept), (4, 1));
        assert!(keep[[2, 0]]);
    }
}
