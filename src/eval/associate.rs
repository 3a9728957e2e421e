//! Matching frames to ground-truth poses by timestamp, as TUM's `associate.py` does: every pair
//! closer than `max_diff` is a candidate, candidates are taken closest first, and each side's
//! entry is used at most once.

/// (estimate index, ground-truth index) pairs, in the estimate's order.
pub fn associate(est: &[f64], gt: &[f64], max_diff: f64) -> Vec<(usize, usize)> {
    let mut order: Vec<usize> = (0..gt.len()).collect();
    order.sort_by(|&a, &b| gt[a].total_cmp(&gt[b]));
    let sorted: Vec<f64> = order.iter().map(|&i| gt[i]).collect();
    let mut candidates = Vec::new();
    for (i, &t) in est.iter().enumerate() {
        let start = sorted.partition_point(|&g| g <= t - max_diff);
        for k in start..sorted.len() {
            let d = (sorted[k] - t).abs();
            if sorted[k] >= t + max_diff {
                break;
            }
            if d < max_diff {
                candidates.push((d, i, order[k]));
            }
        }
    }
    candidates.sort_by(|a, b| {
        a.0.total_cmp(&b.0)
            .then(est[a.1].total_cmp(&est[b.1]))
            .then(gt[a.2].total_cmp(&gt[b.2]))
    });
    let (mut est_used, mut gt_used) = (vec![false; est.len()], vec![false; gt.len()]);
    let mut out = Vec::new();
    for (_, i, j) in candidates {
        if !est_used[i] && !gt_used[j] {
            est_used[i] = true;
            gt_used[j] = true;
            out.push((i, j));
        }
    }
    out.sort();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_pairs_win_and_each_entry_is_used_once() {
        let est = [0.0, 1.0, 2.0, 5.0];
        let gt = [0.011, 0.995, 1.004, 2.03, 4.0];
        // 1.0 takes 1.004 (closer than 0.995); 2.0 is 0.03 from 2.03, over the tolerance; 5.0 has none.
        assert_eq!(associate(&est, &gt, 0.02), vec![(0, 0), (1, 2)]);
        assert_eq!(associate(&est, &gt, 0.05), vec![(0, 0), (1, 2), (2, 3)]);
        // Two frames competing for one pose: the closer one gets it.
        assert_eq!(associate(&[1.0, 1.01], &[1.008], 0.02), vec![(1, 0)]);
    }
}
