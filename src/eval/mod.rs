//! `wint3r eval`: a reconstruction directory scored against ground truth — camera trajectory
//! (ATE, RPE), depth (Abs Rel, Sq Rel, RMSE, δ), point cloud (accuracy, completeness) and the
//! same restricted to confident points. Reads; writes only the report.
//!
//! The pieces: [`gt`] reads ground truth, [`run_dir`] the run, [`associate`] matches frames,
//! [`trajectory`], [`depth`] and [`cloud`] hold the metrics, [`report`] the JSON and the table.

pub mod associate;
pub mod cloud;
pub mod depth;
pub mod gt;
pub mod out_paths;
pub mod plot;
pub mod ply;
pub mod report;
pub mod run_dir;
pub mod trajectory;

use std::path::PathBuf;

use nalgebra::{Matrix4, Vector3};
use ndarray::Array2;

use self::gt::{Depths, GroundTruth, Keys};
use self::ply::Cloud;
use self::report::{
    Association, CloudSection, ConfidenceSection, DepthSection, Frames, PerFrame, Report,
};
use self::run_dir::RunDir;
use crate::{Error, Result};

#[derive(Clone, Debug)]
pub struct EvalOptions {
    pub run: PathBuf,
    pub gt: PathBuf,
    /// Timestamp tolerance in seconds for TUM ground truth (`associate.py`'s default, 0.02).
    pub max_time_diff: f64,
    /// Timestamps of the run's frames (`timestamp [name]` lines); else cameras.json's, else the
    /// frame index (what trajectory.tum holds).
    pub frame_times: Option<PathBuf>,
    /// RPE over frame pairs this many frames apart.
    pub rpe_delta: usize,
    /// Ground-truth depth at or beyond this is left out of depth and cloud metrics.
    pub max_depth: Option<f64>,
    /// 16-bit PNG depth is divided by this to get metres (1000: ScanNet, 7-Scenes; TUM uses 5000).
    pub png_depth_scale: f64,
    /// Also score the pixels and points with confidence at least this.
    pub conf_threshold: Option<f32>,
    /// Score what matches instead of refusing an incomplete run, unmatched frames or missing
    /// depth; the report says `partial: true` and lists what was left out.
    pub allow_partial: bool,
    /// Each cloud is subsampled to at most this many points (every k-th) before the
    /// nearest-neighbour search.
    pub cloud_max_points: usize,
}

impl EvalOptions {
    pub fn new(run: PathBuf, gt: PathBuf) -> EvalOptions {
        EvalOptions {
            run,
            gt,
            max_time_diff: 0.02,
            frame_times: None,
            rpe_delta: 1,
            max_depth: None,
            png_depth_scale: 1000.0,
            conf_threshold: None,
            allow_partial: false,
            cloud_max_points: 200_000,
        }
    }
}

/// Under `--allow-partial`, records what is left out and marks the report partial; else refuses.
fn refuse_unless_partial(
    opts: &EvalOptions,
    notes: &mut Vec<String>,
    partial: &mut bool,
    what: String,
) -> Result<()> {
    if opts.allow_partial {
        notes.push(what);
        *partial = true;
        Ok(())
    } else {
        Err(Error::Invalid(format!(
            "{what} (--allow-partial scores what matches and says so)"
        )))
    }
}

pub fn evaluate(opts: &EvalOptions) -> Result<Report> {
    if !(opts.max_time_diff > 0.0 && opts.png_depth_scale > 0.0) {
        return Err(Error::Invalid(
            "--max-time-diff and --depth-scale must be positive".into(),
        ));
    }
    let run = RunDir::open(&opts.run)?;
    let gt = GroundTruth::open(&opts.gt, opts.png_depth_scale)?;
    let mut notes = Vec::new();
    let mut partial = false;
    if !run.complete {
        refuse_unless_partial(
            opts,
            &mut notes,
            &mut partial,
            format!(
                "{}: run.json does not say `complete: true`: the run stopped early or is still going",
                opts.run.display()
            ),
        )?;
    }
    let n = run.frames.len();

    // Match the run's frames to ground-truth poses.
    let (pairs, association) = match gt.keys {
        Keys::Index => {
            let pairs: Vec<(usize, usize)> = (0..n.min(gt.poses.len())).map(|i| (i, i)).collect();
            (
                pairs,
                Association {
                    by: "index",
                    max_time_diff: None,
                    estimate_times: None,
                },
            )
        }
        Keys::Timestamp => {
            let images: Vec<String> = run.frames.iter().map(|f| f.image.clone()).collect();
            let (times, source) = match (
                &opts.frame_times,
                run.frames.iter().all(|f| f.timestamp.is_some()),
            ) {
                (Some(p), _) => (gt::read_frame_times(p, &images)?, "--frame-times"),
                (None, true) => (
                    run.frames
                        .iter()
                        .map(|f| f.timestamp.unwrap_or_default())
                        .collect(),
                    "cameras.json",
                ),
                (None, false) => ((0..n).map(|i| i as f64).collect(), "frame index"),
            };
            let gt_times: Vec<f64> = gt.poses.iter().map(|p| p.0).collect();
            let pairs = associate::associate(&times, &gt_times, opts.max_time_diff);
            (
                pairs,
                Association {
                    by: "timestamp",
                    max_time_diff: Some(opts.max_time_diff),
                    estimate_times: Some(source),
                },
            )
        }
    };
    let matched: Vec<bool> = {
        let mut m = vec![false; n];
        for &(i, _) in &pairs {
            m[i] = true;
        }
        m
    };
    let unmatched: Vec<usize> = (0..n).filter(|&i| !matched[i]).collect();
    if !unmatched.is_empty() {
        let first: Vec<String> = unmatched.iter().take(5).map(|i| i.to_string()).collect();
        let why = match gt.keys {
            Keys::Index => format!(
                "the ground truth has {} poses for the run's {n} frames",
                gt.poses.len()
            ),
            Keys::Timestamp => format!("no ground-truth timestamp within {} s", opts.max_time_diff),
        };
        refuse_unless_partial(
            opts,
            &mut notes,
            &mut partial,
            format!(
                "{} of {n} frames have no ground-truth pose ({why}); frames {}{}",
                unmatched.len(),
                first.join(", "),
                if unmatched.len() > 5 { ", …" } else { "" }
            ),
        )?;
    }

    // Trajectory.
    let est: Vec<Matrix4<f64>> = pairs.iter().map(|&(i, _)| run.c2w(i)).collect();
    let gt_poses: Vec<Matrix4<f64>> = pairs.iter().map(|&(_, j)| gt.poses[j].1).collect();
    let sim3 = trajectory::score(&est, &gt_poses, true, opts.rpe_delta)?;
    let se3 = trajectory::score(&est, &gt_poses, false, opts.rpe_delta)?;

    // Depth: the run's frame i against ground-truth depth i.
    let mask = depth::Mask {
        max_depth: opts.max_depth,
        min_conf: None,
    };
    let conf_mask = depth::Mask {
        min_conf: opts.conf_threshold,
        ..mask
    };
    let mut depth_all = Vec::new();
    let mut depth_conf = Vec::new();
    let mut depth_section = None;
    if gt.depths.is_some() && !run.has_depth() {
        notes.push(format!(
            "depth not scored: {} has no depth/ maps",
            opts.run.display()
        ));
    } else if gt.depths.is_some() {
        let scored: Vec<usize> = (0..n).filter(|&i| matched[i]).collect();
        let missing: Vec<usize> = scored
            .iter()
            .copied()
            .filter(|&i| i >= gt.depth_frames())
            .collect();
        if !missing.is_empty() {
            refuse_unless_partial(
                opts,
                &mut notes,
                &mut partial,
                format!(
                    "the ground truth has {} depth maps for the run's {n} frames",
                    gt.depth_frames()
                ),
            )?;
        }
        for &i in scored.iter().filter(|i| !missing.contains(i)) {
            let pred = run.depth(i)?;
            let (h, w) = pred.dim();
            let gt_map = gt.depth(i)?.expect("index checked against depth_frames");
            let gt_model = model_pixels(&run, &gt, i, gt_map, (h, w))?;
            let conf = if opts.conf_threshold.is_some() {
                Some(run.conf(i)?)
            } else {
                None
            };
            depth_all.push(depth::pairs(pred.view(), gt_model.view(), None, &mask));
            if let Some(c) = &conf {
                depth_conf.push(depth::pairs(
                    pred.view(),
                    gt_model.view(),
                    Some(c.view()),
                    &conf_mask,
                ));
            }
        }
        let resampling = match gt.depths {
            Some(Depths::Run) => "same pixels (both at model resolution)",
            _ => {
                "ground truth sampled at each model pixel centre through the run's resize and crop (nearest pixel)"
            }
        };
        depth_section = Some(DepthSection {
            max_depth: opts.max_depth,
            resampling,
            scores: depth::score(&depth_all),
        });
    }

    // Point cloud, after the trajectory's Sim(3).
    let mut cloud_section = None;
    let mut cloud_conf = None;
    let mut share_points = None;
    if !run.has_cloud() {
        notes.push(format!(
            "point cloud not scored: {} has no points.ply",
            opts.run.display()
        ));
    } else if let Some(gt_cloud) = gt_cloud(&gt, &run, &pairs, opts, &mut notes)? {
        let sim = sim3.similarity();
        let mut pred = run.cloud()?;
        for p in &mut pred.points {
            let q = sim.apply(&Vector3::from(*p));
            *p = [q.x, q.y, q.z];
        }
        if let Some(normals) = &mut pred.normals {
            for nrm in normals {
                let q = sim.rotation * Vector3::from(*nrm);
                *nrm = [q.x, q.y, q.z];
            }
        }
        let mut gt_sub = cloud::subsample(&gt_cloud.0, opts.cloud_max_points);
        let mut pred_sub = cloud::subsample(&pred, opts.cloud_max_points);
        let mut estimated = Vec::new();
        for (name, c) in [("predicted", &mut pred_sub), ("ground-truth", &mut gt_sub)] {
            if c.normals.is_none() && c.points.len() >= 3 {
                c.normals = Some(cloud::estimate_normals(
                    &c.points,
                    cloud::NORMAL_NEIGHBOURS,
                )?);
                estimated.push(name);
            }
        }
        let normals = if estimated.is_empty() {
            "from the files".to_string()
        } else {
            format!(
                "{} estimated by PCA over each point's {} nearest neighbours (after subsampling)",
                estimated.join(" and "),
                cloud::NORMAL_NEIGHBOURS
            )
        };
        let scores = cloud::score(&pred_sub, &gt_sub)?;
        if let Some(t) = opts.conf_threshold {
            match &pred.conf {
                None => notes
                    .push("confident point cloud not scored: points.ply has no confidence".into()),
                Some(c) => {
                    let keep: Vec<usize> = (0..pred.points.len()).filter(|&i| c[i] >= t).collect();
                    share_points = Some(keep.len() as f64 / pred.points.len().max(1) as f64);
                    let kept = Cloud {
                        points: keep.iter().map(|&i| pred.points[i]).collect(),
                        conf: None,
                        normals: pred
                            .normals
                            .as_ref()
                            .map(|v| keep.iter().map(|&i| v[i]).collect()),
                    };
                    if kept.points.is_empty() {
                        notes.push(format!(
                            "confident point cloud not scored: no point has confidence ≥ {t}"
                        ));
                    } else {
                        let mut kept = cloud::subsample(&kept, opts.cloud_max_points);
                        if kept.normals.is_none() && kept.points.len() >= 3 {
                            let n =
                                cloud::estimate_normals(&kept.points, cloud::NORMAL_NEIGHBOURS)?;
                            kept.normals = Some(n);
                        }
                        cloud_conf = Some(cloud::score(&kept, &gt_sub)?);
                    }
                }
            }
        }
        cloud_section = Some(CloudSection {
            ground_truth: gt_cloud.1,
            alignment: "sim3 of the trajectory",
            max_points: opts.cloud_max_points,
            normals,
            scores,
        });
    }

    let confidence = opts.conf_threshold.map(|t| ConfidenceSection {
        threshold: t,
        depth: depth_section.as_ref().map(|_| depth::score(&depth_conf)),
        point_cloud: cloud_conf,
        share_points_kept: share_points,
    });

    let abs_rel = depth_section
        .as_ref()
        .map(|d| d.scores.abs_rel_per_frame.clone());
    let mut per_frame = Vec::new();
    let depth_index: Vec<usize> = (0..n)
        .filter(|&i| matched[i] && i < gt.depth_frames())
        .collect();
    for (k, &(i, _)) in pairs.iter().enumerate() {
        let a = abs_rel.as_ref().and_then(|v| {
            depth_index
                .iter()
                .position(|&d| d == i)
                .and_then(|p| v.get(p).copied().flatten())
        });
        per_frame.push(PerFrame {
            index: i,
            ate_sim3: sim3.ate_per_frame[k],
            abs_rel_per_frame_median: a,
        });
    }
    Ok(Report {
        format: "wint3r-eval",
        version: 1,
        run: opts.run.display().to_string(),
        ground_truth: gt.describe.clone(),
        run_complete: run.complete,
        partial,
        frames: Frames {
            run: n,
            ground_truth: gt.poses.len(),
            matched: pairs.len(),
            unmatched,
        },
        association,
        trajectory: report::TrajectorySection { sim3, se3 },
        depth: depth_section,
        point_cloud: cloud_section,
        confidence,
        per_frame,
        notes,
        gt_positions: gt_poses
            .iter()
            .map(|m| [m[(0, 3)], m[(1, 3)], m[(2, 3)]])
            .collect(),
    })
}

/// Ground-truth depth of frame i at the run's model pixels.
fn model_pixels(
    run: &RunDir,
    gt: &GroundTruth,
    i: usize,
    gt_map: Array2<f32>,
    (h, w): (usize, usize),
) -> Result<Array2<f32>> {
    // Bad input (exit code 2), named by frame.
    let bad = |want: (usize, usize), what: &str| {
        Error::Invalid(format!(
            "frame {i}: ground-truth depth is {:?} (H, W), {what} is {want:?} (H, W)",
            gt_map.dim()
        ))
    };
    if let Some(Depths::Run) = gt.depths {
        if gt_map.dim() != (h, w) {
            return Err(bad((h, w), "the run's depth map"));
        }
        return Ok(gt_map);
    }
    let crop = run.crop(i)?;
    let want = (crop.orig_h as usize, crop.orig_w as usize);
    if gt_map.dim() != want {
        return Err(bad(want, "the frame's image (per cameras.json)"));
    }
    Ok(depth::sample_at_model_pixels(gt_map.view(), &crop, h, w))
}

/// The ground-truth cloud and what it is: another run's points.ply, or the ground-truth depth
/// of the matched frames back-projected with its intrinsics and poses. None (with a note) when
/// the ground truth has neither.
fn gt_cloud(
    gt: &GroundTruth,
    run: &RunDir,
    pairs: &[(usize, usize)],
    opts: &EvalOptions,
    notes: &mut Vec<String>,
) -> Result<Option<(Cloud, String)>> {
    if let Some(r) = &gt.run {
        if r.has_cloud() {
            return Ok(Some((
                r.cloud()?,
                "the ground-truth run's points.ply".into(),
            )));
        }
        notes.push("point cloud not scored: the ground-truth run has no points.ply".into());
        return Ok(None);
    }
    if gt.depths.is_none() || gt.intrinsics.is_none() {
        notes.push("point cloud not scored: the ground truth has no depth with intrinsics".into());
        return Ok(None);
    }
    let frames: Vec<&(usize, usize)> = pairs
        .iter()
        .filter(|(i, _)| *i < gt.depth_frames())
        .collect();
    // 0: no subsampling.
    let budget = match opts.cloud_max_points {
        0 => usize::MAX,
        max => max.div_ceil(frames.len().max(1)),
    };
    let mut points = Vec::new();
    let masks = run.masks.as_deref().map(crate::masks::MaskDir::at);
    let (mut masked, mut unmasked) = (0u64, Vec::new());
    for &&(i, j) in &frames {
        let Some(k) = gt.intrinsics(i) else { continue };
        let d = gt.depth(i)?.expect("index below depth_frames");
        let c2w = gt.poses[j].1;
        // The run's mask of this frame, where it has one of the depth's size.
        let mask = masks.as_ref().and_then(|m| {
            let got = crate::masks::read_original(&m.path_for(&run.frames[i].image))
                .ok()
                .filter(|a| a.dim() == d.dim());
            if got.is_none() {
                unmasked.push(i);
            }
            got
        });
        let mut frame = Vec::new();
        for ((v, u), &z) in d.indexed_iter() {
            let z = f64::from(z);
            if !(z.is_finite() && z > 0.0 && opts.max_depth.is_none_or(|m| z < m)) {
                continue;
            }
            if mask.as_ref().is_some_and(|m| m[(v, u)]) {
                masked += 1;
                continue;
            }
            // OpenCV intrinsics: pixel (u, v) has its centre at integer coordinates.
            let x = (u as f64 - k[(0, 2)]) / k[(0, 0)] * z;
            let y = (v as f64 - k[(1, 2)]) / k[(1, 1)] * z;
            let p = c2w * nalgebra::Vector4::new(x, y, z, 1.0);
            frame.push([p.x, p.y, p.z]);
        }
        let sub = cloud::subsample(
            &Cloud {
                points: frame,
                conf: None,
                normals: None,
            },
            budget,
        );
        points.extend(sub.points);
    }
    if let Some(m) = &masks {
        notes.push(format!(
            "point cloud: {masked} ground-truth pixels under the run's masks ({}) left out",
            m.dir().display()
        ));
        if !unmasked.is_empty() {
            notes.push(format!(
                "point cloud: frames {unmasked:?} have no readable mask of their ground-truth \
                 depth's size: their ground truth is scored whole"
            ));
        }
    }
    Ok(Some((
        Cloud {
            points,
            conf: None,
            normals: None,
        },
        "ground-truth depth back-projected with its intrinsics and poses".into(),
    )))
}
