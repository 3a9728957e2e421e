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
    let depth = depth.as_standard_layout();
    let d = depth.as_slice().expect("standard layout");
    let mut edge = vec![false; h * w];
    let ranges = RowRanges::new(d, w);
    for (y, out) in edge.chunks_exact_mut(w.max(1)).enumerate().take(h) {
        ranges.edges_of_row(d, y, rtol, |x, e| out[x] = e);
    }
    Array2::from_shape_vec((h, w), edge).expect("h × w values")
}

/// The 3×3 ranges of a depth map (row-major, `w` wide), computed separably: per row the
/// minimum and maximum of each pixel and its left and right neighbours, then per pixel those of
/// the rows above, at and below. Min and max are exact, so this is the direct 3×3 loop's result
/// (`f32::min` / `max` skip NaN whatever the order; a ±0 they may pick differently changes no
/// difference `hi − lo` but the sign of a zero, which no ratio test sees).
struct RowRanges {
    w: usize,
    lo: Vec<f32>,
    hi: Vec<f32>,
}

impl RowRanges {
    fn new(d: &[f32], w: usize) -> RowRanges {
        let mut lo = vec![f32::INFINITY; d.len()];
        let mut hi = vec![f32::NEG_INFINITY; d.len()];
        if w > 0 {
            for ((row, lo), hi) in d
                .chunks_exact(w)
                .zip(lo.chunks_exact_mut(w))
                .zip(hi.chunks_exact_mut(w))
            {
                Self::row(row, lo, hi);
            }
        }
        RowRanges { w, lo, hi }
    }

    /// Minimum and maximum of each pixel of a row and its neighbours inside the row, each
    /// from ±∞ as the direct loop (so a run of NaN gives ±∞, not NaN).
    fn row(row: &[f32], lo: &mut [f32], hi: &mut [f32]) {
        let w = row.len();
        let ends = [0, w - 1];
        for x in ends.into_iter().take(if w > 1 { 2 } else { 1 }) {
            for &v in &row[x.saturating_sub(1)..(x + 2).min(w)] {
                lo[x] = lo[x].min(v);
                hi[x] = hi[x].max(v);
            }
        }
        if w > 2 {
            let inner = row.windows(3).zip(&mut lo[1..w - 1]).zip(&mut hi[1..w - 1]);
            for ((v, lo), hi) in inner {
                *lo = f32::INFINITY.min(v[0]).min(v[1]).min(v[2]);
                *hi = f32::NEG_INFINITY.max(v[0]).max(v[1]).max(v[2]);
            }
        }
    }

    /// Calls `out(x, edge)` for every pixel of row `y` of `d`.
    #[inline]
    fn edges_of_row(&self, d: &[f32], y: usize, rtol: f32, mut out: impl FnMut(usize, bool)) {
        let w = self.w;
        let h = d.len() / w;
        let row = |r: usize| r * w..(r + 1) * w;
        // A missing row above or below is the centre row again: a minimum or maximum taken
        // twice is the same value.
        let (up, down) = (y.saturating_sub(1), (y + 1).min(h - 1));
        let (lo_up, lo_mid, lo_down) = (&self.lo[row(up)], &self.lo[row(y)], &self.lo[row(down)]);
        let (hi_up, hi_mid, hi_down) = (&self.hi[row(up)], &self.hi[row(y)], &self.hi[row(down)]);
        let centre = &d[row(y)];
        for x in 0..w {
            let lo = lo_up[x].min(lo_mid[x]).min(lo_down[x]);
            let hi = hi_up[x].max(hi_mid[x]).max(hi_down[x]);
            let ratio = (hi - lo) / centre[x];
            out(x, !ratio.is_nan() && ratio > rtol);
        }
    }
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
    let (h, w, c) = points_local.dim();
    assert_eq!(c, 3, "points_local is (H, W, 3)");
    assert_eq!(conf.dim(), (h, w), "conf is (H, W)");
    let points = points_local.as_standard_layout();
    let p = points.as_slice().expect("standard layout");
    let conf = conf.as_standard_layout();
    let conf = conf.as_slice().expect("standard layout");
    let mut counts = FilterCounts {
        pixels: h * w,
        ..FilterCounts::default()
    };
    // The per-pixel filters, in the order that names the one that removed a pixel.
    let mut keep: Vec<bool> = p
        .chunks_exact(3)
        .zip(conf)
        .map(|(q, &cf)| {
            let d = q[2];
            let finite = q[0].is_finite() && q[1].is_finite() && d.is_finite();
            let counter = if !finite {
                &mut counts.non_finite
            } else if !opts.max_depth.is_none_or(|m| d < m) {
                &mut counts.max_depth
            } else if !opts.min_conf.is_none_or(|c| cf >= c) {
                &mut counts.conf_threshold
            } else {
                return true;
            };
            *counter += 1;
            false
        })
        .collect();
    if let Some(rtol) = opts.edge_rtol
        && w > 0
    {
        let depth: Vec<f32> = p.chunks_exact(3).map(|q| q[2]).collect();
        let ranges = RowRanges::new(&depth, w);
        for (y, keep) in keep.chunks_exact_mut(w).enumerate() {
            ranges.edges_of_row(&depth, y, rtol, |x, e| {
                if keep[x] && e {
                    keep[x] = false;
                    counts.depth_edge += 1;
                }
            });
        }
    }
    counts.kept = keep.iter().filter(|k| **k).count();
    let keep = Array2::from_shape_vec((h, w), keep).expect("h × w values");
    (keep, counts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array3, array};

    /// The filters as first written, pixel by pixel: what the separable passes must reproduce.
    mod direct {
        use super::super::FilterOptions;
        use ndarray::{Array2, ArrayView2, ArrayView3};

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

        /// Keep mask and (non-finite, max depth, confidence, edge) counts.
        pub fn keep(
            p: ArrayView3<f32>,
            conf: ArrayView2<f32>,
            opts: &FilterOptions,
        ) -> (Array2<bool>, [usize; 4]) {
            let depth = p.index_axis(ndarray::Axis(2), 2);
            let mut n = [0usize; 4];
            let mut keep = Array2::from_shape_fn(depth.dim(), |(y, x)| {
                let d = depth[[y, x]];
                let finite = p[[y, x, 0]].is_finite() && p[[y, x, 1]].is_finite() && d.is_finite();
                let i = if !finite {
                    0
                } else if !opts.max_depth.is_none_or(|m| d < m) {
                    1
                } else if !opts.min_conf.is_none_or(|c| conf[[y, x]] >= c) {
                    2
                } else {
                    return true;
                };
                n[i] += 1;
                false
            });
            if let Some(rtol) = opts.edge_rtol {
                let edge = depth_edge(depth, rtol);
                keep.zip_mut_with(&edge, |k, e| {
                    if *k && *e {
                        *k = false;
                        n[3] += 1;
                    }
                });
            }
            (keep, n)
        }
    }

    /// A depth-like map with steps, NaN, ±∞, ±0 and negative values sprinkled in.
    fn awkward_points(h: usize, w: usize, seed: u64) -> Array3<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        Array3::from_shape_fn((h, w, 3), |(y, x, _)| {
            let r = next();
            match r % 40 {
                0 => f32::NAN,
                1 => f32::INFINITY,
                2 => f32::NEG_INFINITY,
                3 => 0.0,
                4 => -0.0,
                5 => -1.0,
                6 => 600.0,
                _ => {
                    let base = if (x / 5 + y / 7) % 2 == 0 { 1.0 } else { 1.04 };
                    base + (r >> 40) as f32 / (1u64 << 24) as f32 * 0.02
                }
            }
        })
    }

    #[test]
    fn separable_edges_and_counts_match_the_direct_loops() {
        let sizes = [(1, 1), (1, 7), (7, 1), (2, 2), (3, 5), (17, 23), (48, 64)];
        for (i, &(h, w)) in sizes.iter().enumerate() {
            let p = awkward_points(h, w, i as u64 + 1);
            let conf = awkward_points(h, w, i as u64 + 100)
                .index_axis(ndarray::Axis(2), 0)
                .to_owned();
            let depth = p.index_axis(ndarray::Axis(2), 2);
            for rtol in [0.0, 0.01, 0.05, 1.0] {
                assert_eq!(
                    depth_edge(depth, rtol),
                    direct::depth_edge(depth, rtol),
                    "{h}x{w} {rtol}"
                );
            }
            // Transposed storage: the same maps through the layout-independent path.
            let t = depth.t().to_owned();
            assert_eq!(depth_edge(t.t(), 0.05), direct::depth_edge(depth, 0.05));
            for opts in [
                FilterOptions::default(),
                FilterOptions {
                    min_conf: Some(1.0),
                    ..Default::default()
                },
                FilterOptions {
                    max_depth: None,
                    edge_rtol: Some(0.01),
                    min_conf: Some(1.01),
                },
                FilterOptions {
                    max_depth: None,
                    edge_rtol: None,
                    min_conf: None,
                },
            ] {
                let (keep, c) = keep_mask_counted(p.view(), conf.view(), &opts);
                let (want, n) = direct::keep(p.view(), conf.view(), &opts);
                assert_eq!(keep, want, "{h}x{w} {opts:?}");
                assert_eq!(
                    [c.non_finite, c.max_depth, c.conf_threshold, c.depth_edge],
                    n,
                    "{h}x{w} {opts:?}"
                );
                assert_eq!(c.kept, want.iter().filter(|k| **k).count());
                assert_eq!(c.pixels, h * w);
            }
        }
    }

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
