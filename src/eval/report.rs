//! The evaluation report: `report.json` (schema `wint3r-eval`, version 1) and the human table
//! printed on stderr.

use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;

use super::cloud::CloudScores;
use super::depth::{DepthMetrics, DepthScores};
use super::trajectory::{Stats, TrajectoryScores};
use crate::fs::atomic;
use crate::{Error, Result};

#[derive(Debug, Serialize)]
pub struct Report {
    pub format: &'static str,
    pub version: u32,
    pub run: String,
    pub ground_truth: String,
    pub run_complete: bool,
    /// True when `--allow-partial` let something be left out; `notes` says what.
    pub partial: bool,
    pub frames: Frames,
    pub association: Association,
    pub trajectory: TrajectorySection,
    pub depth: Option<DepthSection>,
    pub point_cloud: Option<CloudSection>,
    pub confidence: Option<ConfidenceSection>,
    pub per_frame: Vec<PerFrame>,
    /// What was not scored, and why.
    pub notes: Vec<String>,
    /// Matched ground-truth positions, for plots.
    #[serde(skip)]
    pub gt_positions: Vec<[f64; 3]>,
}

#[derive(Debug, Serialize)]
pub struct Frames {
    pub run: usize,
    pub ground_truth: usize,
    pub matched: usize,
    /// Run frames without a ground-truth pose.
    pub unmatched: Vec<usize>,
}

#[derive(Debug, Serialize)]
pub struct Association {
    /// "index" or "timestamp".
    pub by: &'static str,
    pub max_time_diff: Option<f64>,
    /// Where the run's timestamps came from.
    pub estimate_times: Option<&'static str>,
}

#[derive(Debug, Serialize)]
pub struct TrajectorySection {
    pub sim3: TrajectoryScores,
    pub se3: TrajectoryScores,
}

#[derive(Debug, Serialize)]
pub struct DepthSection {
    pub max_depth: Option<f64>,
    pub resampling: &'static str,
    #[serde(flatten)]
    pub scores: DepthScores,
}

#[derive(Debug, Serialize)]
pub struct CloudSection {
    pub ground_truth: String,
    pub alignment: &'static str,
    pub max_points: usize,
    /// Where the normals of normal consistency come from.
    pub normals: String,
    #[serde(flatten)]
    pub scores: CloudScores,
}

#[derive(Debug, Serialize)]
pub struct ConfidenceSection {
    pub threshold: f32,
    pub depth: Option<DepthScores>,
    pub point_cloud: Option<CloudScores>,
    /// Share of points.ply's points with confidence at least the threshold.
    pub share_points_kept: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct PerFrame {
    pub index: usize,
    pub ate_sim3: f64,
    pub abs_rel_per_frame_median: Option<f64>,
}

impl Report {
    pub fn write_json(&self, path: &Path) -> Result<()> {
        let mut bytes = serde_json::to_vec_pretty(self)
            .map_err(|e| Error::io(path, std::io::Error::other(e.to_string())))?;
        bytes.push(b'\n');
        atomic::write_bytes(path, &bytes)
    }

    /// The table for people: one line per metric.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "run           {}", self.run);
        let _ = writeln!(s, "ground truth  {}", self.ground_truth);
        let _ = writeln!(
            s,
            "frames        {} matched of {} ({} ground-truth poses, by {}){}",
            self.frames.matched,
            self.frames.run,
            self.frames.ground_truth,
            self.association.by,
            if self.partial { "  PARTIAL" } else { "" }
        );
        let stats = |s: &mut String, name: &str, st: &Stats| {
            let _ = writeln!(
                s,
                "  {name:<22} rmse {:>10.6}  mean {:>10.6}  median {:>10.6}  max {:>10.6}",
                st.rmse, st.mean, st.median, st.max
            );
        };
        for t in [&self.trajectory.sim3, &self.trajectory.se3] {
            let _ = writeln!(
                s,
                "trajectory, {} alignment (scale {:.6}):",
                t.alignment, t.scale
            );
            stats(&mut s, "ATE", &t.ate);
            stats(
                &mut s,
                &format!("RPE trans (Δ={})", t.rpe_delta),
                &t.rpe_translation,
            );
            stats(
                &mut s,
                &format!("RPE rot deg (Δ={})", t.rpe_delta),
                &t.rpe_rotation_deg,
            );
        }
        let depth = |s: &mut String, name: &str, m: &Option<DepthMetrics>| match m {
            Some(m) => {
                let _ = writeln!(
                    s,
                    "  {name:<22} abs_rel {:.4}  sq_rel {:.4}  rmse {:.4}  δ<1.25 {:.4}  δ<1.25² {:.4}  δ<1.25³ {:.4}",
                    m.abs_rel, m.sq_rel, m.rmse, m.delta_1_25, m.delta_1_25_2, m.delta_1_25_3
                );
            }
            None => {
                let _ = writeln!(s, "  {name:<22} no valid pixels");
            }
        };
        let depth_block = |s: &mut String, title: &str, d: &DepthScores| {
            let _ = writeln!(
                s,
                "{title} ({} pixels of {} frames, {:.1}% of valid ground truth):",
                d.pixels,
                d.frames_scored,
                100.0 * d.share_scored
            );
            depth(s, "per-frame median", &d.per_frame_median);
            depth(s, "per-sequence median", &d.per_sequence_median);
        };
        if let Some(d) = &self.depth {
            depth_block(&mut s, "depth", &d.scores);
        }
        let cloud = |s: &mut String, title: &str, c: &CloudScores| {
            let _ = writeln!(
                s,
                "{title}: accuracy {:.6} (median {:.6})  completeness {:.6} (median {:.6})  chamfer {:.6}{}",
                c.accuracy_mean,
                c.accuracy_median,
                c.completeness_mean,
                c.completeness_median,
                c.chamfer,
                c.normal_consistency
                    .map(|n| format!("  normal consistency {n:.4}"))
                    .unwrap_or_default()
            );
        };
        if let Some(c) = &self.point_cloud {
            cloud(&mut s, "point cloud", &c.scores);
        }
        if let Some(c) = &self.confidence {
            let _ = writeln!(s, "confidence ≥ {}:", c.threshold);
            if let Some(d) = &c.depth {
                depth_block(&mut s, "  depth", d);
            }
            if let Some(p) = &c.point_cloud {
                cloud(
                    &mut s,
                    &format!(
                        "  point cloud ({:.1}% of points kept)",
                        100.0 * c.share_points_kept.unwrap_or(0.0)
                    ),
                    p,
                );
            }
        }
        for n in &self.notes {
            let _ = writeln!(s, "note: {n}");
        }
        s
    }
}
