//! Point-cloud metrics: accuracy (prediction to ground truth), completeness (ground truth to
//! prediction), as nearest-neighbour distances (mean and median), and normal consistency (from
//! the files' normals, else estimated by PCA) — the protocol of Spann3R / CUT3R on 7-Scenes and
//! NRGBD.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Vector3};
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
    /// Mean |n_pred · n_gt| over the nearest pairs of both directions, averaged.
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

/// Neighbours per point for [`estimate_normals`] (what Open3D's KNN search is usually given).
pub const NORMAL_NEIGHBOURS: usize = 10;

/// Unoriented unit normals by PCA: the eigenvector of the smallest eigenvalue of the covariance
/// of each point's `k` nearest neighbours (itself included). Needs at least 3 points.
pub fn estimate_normals(points: &[[f64; 3]], k: usize) -> Result<Vec<[f64; 3]>> {
    let k = k.min(points.len());
    if k < 3 {
        return Err(Error::Invalid(format!(
            "normals need at least 3 points, found {}",
            points.len()
        )));
    }
    let tree = ImmutableKdTree::<f64, 3>::new_from_slice(points)
        .map_err(|e| Error::Invalid(format!("k-d tree over {} points: {e:?}", points.len())))?;
    let k = std::num::NonZero::new(k).expect("k >= 3");
    Ok(points
        .par_iter()
        .map(|q| {
            let nn = tree
                .query(q)
                .nearest_n::<SquaredEuclidean<f64>>(k)
                .execute();
            let ps: Vec<Vector3<f64>> = nn
                .iter()
                .map(|n| Vector3::from(points[n.item as usize]))
                .collect();
            let mean = ps.iter().sum::<Vector3<f64>>() / ps.len() as f64;
            let cov = ps.iter().fold(Matrix3::zeros(), |c, p| {
                c + (p - mean) * (p - mean).transpose()
            });
            let eig = cov.symmetric_eigen();
            let (i, _) =
                eig.eigenvalues
                    .iter()
                    .enumerate()
                    .fold(
                        (0, f64::INFINITY),
                        |best, (i, &v)| if v < best.1 { (i, v) } else { best },
                    );
            let n = eig.eigenvectors.column(i).normalize();
            [n.x, n.y, n.z]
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
    fn estimated_normals_give_the_angle_between_planes() {
        let plane = |tilt: f64| {
            let points: Vec<[f64; 3]> = (0..400)
                .map(|i| {
                    let (x, y) = ((i % 20) as f64 * 0.1, (i / 20) as f64 * 0.1);
                    [x, y, x * tilt.tan()]
                })
                .collect();
            Cloud {
                points,
                conf: None,
                normals: None,
            }
        };
        let n = estimate_normals(&plane(0.0).points, NORMAL_NEIGHBOURS).unwrap();
        assert!(
            n.iter().all(|n| (n[2].abs() - 1.0).abs() < 1e-9),
            "{:?}",
            n[0]
        );
        let mut a = plane(0.3);
        let mut b = plane(0.0);
        a.normals = Some(estimate_normals(&a.points, NORMAL_NEIGHBOURS).unwrap());
        b.normals = Some(n);
        let s = score(&a, &b).unwrap();
        assert!(
            (s.normal_consistency.unwrap() - 0.3f64.cos()).abs() < 1e-9,
            "{s:?}"
        );
        assert!(estimate_normals(&a.points[..2], 10).is_err());
    }

    #[test]
    fn subsample_keeps_at_most_max() {
        let c = grid(0.0);
        assert_eq!(subsample(&c, 30).points.len(), 25);
        assert_eq!(subsample(&c, 0).points.len(), 100);
        assert!(score(&Cloud::default(), &c).is_err());
    }
}
