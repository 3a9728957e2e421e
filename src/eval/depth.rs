//! Depth metrics (Eigen et al. 2014, "Depth map prediction from a single image using a
//! multi-scale deep network"): Abs Rel, Sq Rel, RMSE, δ < 1.25ᵏ, after median scaling per frame
//! or once per sequence; and the pixel correspondence between model and ground-truth depth.

use ndarray::{Array2, ArrayView2};
use serde::Serialize;

use super::trajectory::median;
use crate::writers::CropGeometry;

/// Which pixels count: ground truth positive, finite and below `max_depth`; prediction positive
/// and finite; and, with `conf`, confidence at least `min_conf`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Mask {
    pub max_depth: Option<f64>,
    pub min_conf: Option<f32>,
}

/// The valid (prediction, ground truth) pairs of one frame, and how many pixels were dropped.
#[derive(Clone, Debug, Default)]
pub struct FramePairs {
    pub pred: Vec<f64>,
    pub gt: Vec<f64>,
    /// Pixels with usable ground truth (before the prediction and confidence tests).
    pub gt_valid: usize,
    /// Of those, the ones whose prediction is not positive and finite.
    pub pred_invalid: usize,
}

/// Ground truth sampled at the model's pixels: the model pixel centre (u + ½, v + ½) is mapped
/// through the crop geometry into the original image, and the ground-truth pixel that contains
/// it is taken (nearest neighbour: depth is not interpolated across edges). Model pixels in the
/// padding (outside the original image) get NaN.
pub fn sample_at_model_pixels(
    gt: ArrayView2<f32>,
    crop: &CropGeometry,
    h: usize,
    w: usize,
) -> Array2<f32> {
    let (gh, gw) = gt.dim();
    Array2::from_shape_fn((h, w), |(v, u)| {
        let (x, y) = crop.model_to_original(u as f64 + 0.5, v as f64 + 0.5);
        let (xi, yi) = (x.floor(), y.floor());
        if xi < 0.0 || yi < 0.0 || xi >= gw as f64 || yi >= gh as f64 {
            f32::NAN
        } else {
            gt[(yi as usize, xi as usize)]
        }
    })
}

/// The pairs of one frame; all maps must share one shape (checked by the caller).
pub fn pairs(
    pred: ArrayView2<f32>,
    gt: ArrayView2<f32>,
    conf: Option<ArrayView2<f32>>,
    mask: &Mask,
) -> FramePairs {
    let mut out = FramePairs::default();
    for ((idx, &p), &g) in pred.indexed_iter().zip(gt.iter()) {
        let g = f64::from(g);
        if !(g.is_finite() && g > 0.0 && mask.max_depth.is_none_or(|m| g < m)) {
            continue;
        }
        out.gt_valid += 1;
        let p = f64::from(p);
        if !(p.is_finite() && p > 0.0) {
            out.pred_invalid += 1;
            continue;
        }
        if let (Some(c), Some(t)) = (conf, mask.min_conf)
            && c[idx].partial_cmp(&t).is_none_or(|o| o.is_lt())
        {
            continue;
        }
        out.pred.push(p);
        out.gt.push(g);
    }
    out
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DepthMetrics {
    pub abs_rel: f64,
    pub sq_rel: f64,
    pub rmse: f64,
    pub delta_1_25: f64,
    pub delta_1_25_2: f64,
    pub delta_1_25_3: f64,
}

impl DepthMetrics {
    /// Over `pred · scale` against `gt`; None for no pixels.
    pub fn of(pred: &[f64], gt: &[f64], scale: f64) -> Option<DepthMetrics> {
        if pred.is_empty() || pred.len() != gt.len() {
            return None;
        }
        let n = pred.len() as f64;
        let (mut abs_rel, mut sq_rel, mut sq, mut d) = (0.0, 0.0, 0.0, [0usize; 3]);
        for (&p, &g) in pred.iter().zip(gt) {
            let p = p * scale;
            let e = p - g;
            abs_rel += e.abs() / g;
            sq_rel += e * e / g;
            sq += e * e;
            let ratio = (p / g).max(g / p);
            for (k, t) in [1.25f64, 1.25 * 1.25, 1.25 * 1.25 * 1.25]
                .iter()
                .enumerate()
            {
                d[k] += usize::from(ratio < *t);
            }
        }
        Some(DepthMetrics {
            abs_rel: abs_rel / n,
            sq_rel: sq_rel / n,
            rmse: (sq / n).sqrt(),
            delta_1_25: d[0] as f64 / n,
            delta_1_25_2: d[1] as f64 / n,
            delta_1_25_3: d[2] as f64 / n,
        })
    }

    fn mean(all: &[DepthMetrics]) -> DepthMetrics {
        let n = all.len() as f64;
        let m = |f: fn(&DepthMetrics) -> f64| all.iter().map(f).sum::<f64>() / n;
        DepthMetrics {
            abs_rel: m(|x| x.abs_rel),
            sq_rel: m(|x| x.sq_rel),
            rmse: m(|x| x.rmse),
            delta_1_25: m(|x| x.delta_1_25),
            delta_1_25_2: m(|x| x.delta_1_25_2),
            delta_1_25_3: m(|x| x.delta_1_25_3),
        }
    }
}

/// Both scalings of one set of frames.
#[derive(Clone, Debug, Serialize)]
pub struct DepthScores {
    /// Each frame scaled by median(gt) / median(pred) over its pixels, its metrics computed
    /// over its pixels, then averaged over frames (frames without pixels are left out).
    pub per_frame_median: Option<DepthMetrics>,
    /// One scale, median(gt) / median(pred) over every pixel of the sequence, and the metrics
    /// over all those pixels together.
    pub per_sequence_median: Option<DepthMetrics>,
    pub sequence_scale: Option<f64>,
    /// Frames that had at least one pixel.
    pub frames_scored: usize,
    pub pixels: usize,
    /// Pixels with usable ground truth, and the share of them that was scored.
    pub gt_valid_pixels: usize,
    pub share_scored: f64,
    /// Pixels with usable ground truth but a prediction that is not positive and finite
    /// (left out; counted here so that a broken map cannot look good silently).
    pub pred_invalid_pixels: usize,
    /// Abs Rel per frame after its own median scaling (None: no pixels).
    pub abs_rel_per_frame: Vec<Option<f64>>,
}

pub fn score(frames: &[FramePairs]) -> DepthScores {
    let mut per_frame = Vec::new();
    let mut abs_rel_per_frame = Vec::new();
    for f in frames {
        let m = DepthMetrics::of(&f.pred, &f.gt, median_ratio(&f.gt, &f.pred));
        abs_rel_per_frame.push(m.map(|m| m.abs_rel));
        per_frame.extend(m);
    }
    let all_pred: Vec<f64> = frames.iter().flat_map(|f| f.pred.iter().copied()).collect();
    let all_gt: Vec<f64> = frames.iter().flat_map(|f| f.gt.iter().copied()).collect();
    let seq_scale = median_ratio(&all_gt, &all_pred);
    let per_sequence = DepthMetrics::of(&all_pred, &all_gt, seq_scale);
    let gt_valid: usize = frames.iter().map(|f| f.gt_valid).sum();
    DepthScores {
        per_frame_median: (!per_frame.is_empty()).then(|| DepthMetrics::mean(&per_frame)),
        per_sequence_median: per_sequence,
        sequence_scale: per_sequence.map(|_| seq_scale),
        frames_scored: per_frame.len(),
        pixels: all_pred.len(),
        gt_valid_pixels: gt_valid,
        share_scored: if gt_valid == 0 {
            0.0
        } else {
            all_pred.len() as f64 / gt_valid as f64
        },
        pred_invalid_pixels: frames.iter().map(|f| f.pred_invalid).sum(),
        abs_rel_per_frame,
    }
}

fn median_ratio(gt: &[f64], pred: &[f64]) -> f64 {
    median(gt.to_vec()) / median(pred.to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn a_scaled_map_scores_zero_after_median_scaling() {
        let gt = Array2::from_shape_fn((5, 7), |(v, u)| 1.0 + 0.3 * v as f32 + 0.11 * u as f32);
        let pred = gt.mapv(|d| d * 2.0);
        let p = pairs(pred.view(), gt.view(), None, &Mask::default());
        let s = score(&[p.clone(), p]);
        for m in [s.per_frame_median.unwrap(), s.per_sequence_median.unwrap()] {
            assert!(m.abs_rel < 1e-15 && m.rmse < 1e-14, "{m:?}");
            assert_eq!(m.delta_1_25, 1.0);
        }
        assert!((s.sequence_scale.unwrap() - 0.5).abs() < 1e-15);
        assert_eq!(s.pixels, 70);
    }

    #[test]
    fn masks_drop_bad_pixels_and_count_them() {
        let gt = array![[1.0f32, 0.0, f32::NAN], [2.0, 9.0, 1.5]];
        let pred = array![[1.0f32, 1.0, 1.0], [-1.0, 1.0, f32::NAN]];
        let conf = array![[5.0f32, 5.0, 5.0], [5.0, 0.5, 5.0]];
        let mask = Mask {
            max_depth: Some(5.0),
            min_conf: Some(1.0),
        };
        let p = pairs(pred.view(), gt.view(), Some(conf.view()), &mask);
        // gt valid: 1.0, 2.0, 1.5 (9.0 is beyond max depth); preds at 2.0 and 1.5 are invalid.
        assert_eq!((p.gt_valid, p.pred_invalid, p.pred.len()), (3, 2, 1));
    }

    #[test]
    fn metrics_from_their_definitions() {
        // pred 2, gt 1: |e|/g = 1, e²/g = 1, e² = 1, ratio 2. pred 1, gt 1: zeros, ratio 1.
        let m = DepthMetrics::of(&[2.0, 1.0], &[1.0, 1.0], 1.0).unwrap();
        assert_eq!((m.abs_rel, m.sq_rel, m.rmse), (0.5, 0.5, 0.5f64.sqrt()));
        // Ratio 2 is above 1.25³ = 1.953; 1.9 is below it.
        let deltas = |m: DepthMetrics| (m.delta_1_25, m.delta_1_25_2, m.delta_1_25_3);
        assert_eq!(deltas(m), (0.5, 0.5, 0.5));
        let m = DepthMetrics::of(&[1.9], &[1.0], 1.0).unwrap();
        assert_eq!(deltas(m), (0.0, 0.0, 1.0));
        assert!(DepthMetrics::of(&[], &[], 1.0).is_none());
    }

    #[test]
    fn sampling_maps_model_pixels_into_the_original() {
        // 4×2 original, resized ×2 to 8×4, crop of 6×4 at x = 1.
        let gt = array![[1.0f32, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]];
        let crop = CropGeometry {
            resized_w: 8,
            resized_h: 4,
            crop_x: 1,
            crop_y: 0,
            orig_w: 4,
            orig_h: 2,
        };
        let s = sample_at_model_pixels(gt.view(), &crop, 4, 6);
        assert_eq!(s.row(0).to_vec(), vec![1.0, 2.0, 2.0, 3.0, 3.0, 4.0]);
        assert_eq!(s.row(3).to_vec(), vec![5.0, 6.0, 6.0, 7.0, 7.0, 8.0]);
        let padded = CropGeometry { crop_x: -1, ..crop };
        assert!(sample_at_model_pixels(gt.view(), &padded, 4, 6)[(0, 0)].is_nan());
    }
}
