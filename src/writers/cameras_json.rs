//! cameras.json: per frame the image name, camera-to-world pose (4×4, translation, unit
//! quaternion xyzw), intrinsics of the original and of the model image, and the slots that
//! gave the pose and the point map. Rewritten atomically at each checkpoint and at finish.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;

use serde::Serialize;

use super::intrinsics::{FocalSource, Intrinsics, model_intrinsics};
use super::pose::Rigid;
use super::{FrameContext, RunSummary, SequenceInfo, Sink, check_frame};
use crate::fs::atomic;
use crate::{FrameResult, Result, Slot};

/// Writes cameras.json.
pub struct CamerasJson {
    path: PathBuf,
    /// By frame index; a frame delivered twice keeps its last version.
    frames: BTreeMap<usize, CameraRecord>,
}

#[derive(Serialize)]
struct File<'a> {
    format: &'static str,
    version: u32,
    /// Camera axes of every pose and intrinsics below.
    axes: &'static str,
    pose: &'static str,
    /// Of translations and of nothing else: "metres" once a scale put them there.
    units: &'static str,
    quaternion_order: &'static str,
    pixel_convention: &'static str,
    frames: Vec<&'a CameraRecord>,
}

#[derive(Serialize)]
struct CameraRecord {
    index: usize,
    image: String,
    /// Seconds when the caller supplied a timestamp, else absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    timestamp: Option<f64>,
    /// The frame's number in its video (decoding order), else absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    frame_number: Option<u64>,
    /// Row-major camera-to-world.
    c2w: [[f64; 4]; 4],
    translation: [f64; 3],
    /// Unit quaternion x, y, z, w with w ≥ 0.
    quaternion: [f64; 4],
    /// Pinhole intrinsics of the original image.
    intrinsics: Intrinsics,
    /// The same camera at model resolution (the size of the depth and confidence maps).
    model_intrinsics: Intrinsics,
    focal_source: FocalSource,
    pose_slot: Slot,
    point_slot: Slot,
}

impl CamerasJson {
    pub fn new(path: PathBuf) -> CamerasJson {
        CamerasJson {
            path,
            frames: BTreeMap::new(),
        }
    }

    fn write(&self, summary: &RunSummary) -> Result<()> {
        // run.json's `scale` (reconstruct --scale-distance / --scale-to) says what the world is.
        let scale = summary.inputs.get("scale");
        let metric = scale.is_some_and(|s| s["scale"].is_number());
        let moved = metric && scale.is_some_and(|s| s["moved_world"] == true);
        let file = File {
            format: "wint3r-cameras",
            version: 1,
            axes: "OpenCV: x right, y down, z forward",
            pose: if moved {
                "camera-to-world; world = the reference trajectory's (run.json: scale)"
            } else {
                "camera-to-world; world = camera of the first frame"
            },
            units: if metric {
                "metres (run.json: scale)"
            } else {
                "the model's own, of arbitrary scale"
            },
            quaternion_order: "xyzw",
            pixel_convention: "continuous pixel coordinates, image spans [0, width] x [0, height]",
            frames: self.frames.values().collect(),
        };
        // Streamed into the file: a long run's checkpoints never hold the whole text in memory.
        atomic::write_with(&self.path, |w| {
            serde_json::to_writer_pretty(&mut *w, &file).map_err(std::io::Error::other)?;
            w.write_all(b"\n")
        })
    }
}

impl Sink for CamerasJson {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        check_frame(f, ctx)?;
        let c2w = Rigid::from_pose(&f.pose, f.index)?;
        let (model, focal_source) = model_intrinsics(f, ctx);
        let record = CameraRecord {
            index: f.index,
            image: ctx.image_name.clone(),
            timestamp: ctx.timestamp,
            frame_number: ctx.frame_number,
            c2w: c2w.matrix_rows(),
            translation: c2w.translation(),
            quaternion: c2w.xyzw(),
            intrinsics: ctx.crop.intrinsics_to_original(&model),
            model_intrinsics: model,
            focal_source,
            pose_slot: f.pose_slot,
            point_slot: f.point_slot,
        };
        self.frames.insert(f.index, record);
        Ok(())
    }

    fn checkpoint(&mut self, summary: &RunSummary) -> Result<()> {
        self.write(summary)
    }

    fn finish(&mut self, summary: &RunSummary) -> Result<()> {
        self.write(summary)
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{context, frame};
    use super::*;
    use serde_json::Value;

    #[test]
    fn parses_with_unit_quaternions_and_consistent_matrices() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cameras.json");
        let mut s = CamerasJson::new(path.clone());
        s.begin(&SequenceInfo::default()).unwrap();
        for i in [1, 0, 2] {
            let mut ctx = context(i, 6, 8);
            if i == 2 {
                ctx.focal = None;
                ctx.timestamp = Some(12.5);
                ctx.frame_number = Some(250);
            }
            s.frame(&frame(i, 6, 8), &ctx).unwrap();
        }
        s.finish(&RunSummary::default()).unwrap();

        let v: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(v["quaternion_order"], "xyzw");
        let frames = v["frames"].as_array().unwrap();
        assert_eq!(frames.len(), 3);
        for (i, fr) in frames.iter().enumerate() {
            assert_eq!(fr["index"], i);
            assert_eq!(fr["image"], format!("img_{i:03}.jpg"));
            let q: Vec<f64> = fr["quaternion"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            assert!(
                (q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-12,
                "{q:?}"
            );
            let m: Vec<Vec<f64>> = fr["c2w"]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| {
                    r.as_array()
                        .unwrap()
                        .iter()
                        .map(|x| x.as_f64().unwrap())
                        .collect()
                })
                .collect();
            assert_eq!(m[3], vec![0.0, 0.0, 0.0, 1.0]);
            let t: Vec<f64> = fr["translation"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            assert_eq!(t, vec![m[0][3], m[1][3], m[2][3]]);
            assert_eq!(t[0], i as f64);
            // Rotation about y by 0.1·i: R[0][2] = sin, R[0][0] = cos.
            assert!((m[0][0] - (0.1 * i as f64).cos()).abs() < 1e-6);
            assert!((m[0][2] - (0.1 * i as f64).sin()).abs() < 1e-6);
            assert_eq!(fr["intrinsics"]["width"], 16);
            assert_eq!(fr["model_intrinsics"]["width"], 8);
            assert!((fr["intrinsics"]["fx"].as_f64().unwrap() - 6.0).abs() < 1e-5);
            assert_eq!(fr["pose_slot"]["window"], i / 2 + 1);
            assert_eq!(fr["point_slot"]["position"], i % 2);
        }
        assert_eq!(frames[0]["focal_source"], "supplied");
        assert_eq!(frames[2]["focal_source"], "estimated_from_points");
        assert_eq!(frames[2]["timestamp"], 12.5);
        assert_eq!(frames[2]["frame_number"], 250);
        assert!(frames[0].get("timestamp").is_none());
        assert!(frames[0].get("frame_number").is_none());
    }
}
