//! Point-cloud metrics: accuracy (prediction to ground truth), completeness (ground truth to
//! prediction), as nearest-neighbour distances (mean and median), and normal consistency where
//! both clouds have normals — the protocol of Spann3R / CUT3R on 7-Scenes and NRGBD.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use serde::Serialize;

use super::ply::Cloud;
use super::trajectory::median;
use crate::{Error, Result};

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CloudScores {
    pub accuracy_mean: f64,
    pub accuracy_median: f64,
    pub completeness_mean: f64,
    pub completeness_median: f64,
    /// (accuracy_mean + completeness_mean) / 2.
    pub chamfer: f64,
    /// Mean |n_pred · n_gt| over both directions' nearest pairs; None without normals on both.
    pub normal_consistency: Option<f64>,
    pub predicted_points: usize,
    pub gt_points: usize,
}

/// Every `k`-th point so that at most `max` remain (deterministic, keeps the spatial spread).
pub fn subsample(c: &Cloud, max: usize) -> Cloud {
    let n = c.points.len();
    if max == 0 || n <= max {
        return c.clone();
    }
    let step = n.div_ceil(max);
    let pick = |i: &usize| i.is_multiple_of(step);
    Cloud {
        points: (0..n).filter(pick).map(|i| c.points[i]).collect(),
        conf: c
            .conf
            .as_ref()
            .map(|v| (0..n).filter(pick).map(|i| v[i]).collect()),
        normals: c
            .normals
            .as_ref()
            .map(|v| (0..n).filter(pick).map(|i| v[i]).collect()),
    }
}

/// Nearest neighbour in `tree_pts` of every point of `queries`: (distance, index).
fn nearest(tree_pts: &[[f64; 3]], queries: &[[f64; 3]]) -> Result<Vec<(f64, usize)>> {
    let tree = ImmutableKdTree::<f64, 3>::new_from_slice(tree_pts)
        .map_err(|e| Error::Invalid(format!("k-d tree over {} points: {e:?}", tree_pts.len())))?;
    Ok(queries
        .par_iter()
        .map(|q| {
            let nn = tree
                .query(q)
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute();
            (nn.distance.sqrt(), nn.item as usize)
        })
        .collect())
}

pub fn score(pred: &Cloud, gt: &Cloud) -> Result<CloudScores> {
    if pred.points.is_empty() || gt.points.is_empty() {
        return Err(Error::Invalid(format!(
            "point cloud metrics need points on both sides: {} predicted, {} ground truth",
            pred.points.len(),
            gt.points.len()
        )));
    }
    let acc = nearest(&gt.points, &pred.points)?;
    let comp = nearest(&pred.points, &gt.points)?;
    let mean = |v: &[(f64, usize)]| v.iter().map(|d| d.0).sum::<f64>() / v.len() as f64;
    let med = |v: &[(f64, usize)]| median(v.iter().map(|d| d.0).collect());
    let normal_consistency = match (&pred.normals, &gt.normals) {
        (Some(np), Some(ng)) => {
            let dot = |a: [f64; 3], b: [f64; 3]| (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).abs();
            let a: f64 = acc
                .iter()
                .enumerate()
                .map(|(i, &(_, j))| dot(np[i], ng[j]))
                .sum::<f64>()
                / acc.len() as f64;
            let c: f64 = comp
                .iter()
                .enumerate()
                .map(|(i, &(_, j))| dot(ng[i], np[j]))
                .sum::<f64>()
                / comp.len() as f64;
            Some(0.5 * (a + c))
        }
        _ => None,
    };
    let (am, cm) = (mean(&acc), mean(&comp));
    Ok(CloudScores {
        accuracy_mean: am,
        accuracy_median: med(&acc),
        completeness_mean: cm,
        completeness_median: med(&comp),
        chamfer: 0.5 * (am + cm),
        normal_consistency,
        predicted_points: pred.points.len(),
        gt_points: gt.points.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(offset: f64) -> Cloud {
        let points = (0..100)
            .map(|i| [(i % 10) as f64 + offset, (i / 10) as f64, 0.0])
            .collect();
        Cloud {
            points,
            conf: None,
            normals: Some(vec![[0.0, 0.0, 1.0]; 100]),
        }
    }

    #[test]
    fn same_cloud_scores_zero_and_a_shift_scores_its_length() {
        let s = score(&grid(0.0), &grid(0.0)).unwrap();
        assert_eq!(
            (s.accuracy_mean, s.completeness_mean, s.normal_consistency),
            (0.0, 0.0, Some(1.0))
        );
        let s = score(&grid(0.25), &grid(0.0)).unwrap();
        assert!((s.accuracy_median - 0.25).abs() < 1e-12, "{s:?}");
        // The ground truth's column at x = 0 is 0.25 from its nearest prediction, like the others.
        assert!((s.completeness_mean - 0.25).abs() < 1e-12, "{s:?}");
    }

    #[test]
    fn subsample_keeps_at_most_max() {
        let c = grid(0.0);
        assert_eq!(subsample(&c, 30).points.len(), 25);
        assert_eq!(subsample(&c, 0).points.len(), 100);
        assert!(score(&Cloud::default(), &c).is_err());
    }
}
