//! run.json: what the run did and how long it took, rewritten atomically at every checkpoint
//! (with `complete: false`) and at finish.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use super::colmap::{ColmapReport, ColmapReportSlot};
use super::{FrameContext, RunSummary, SequenceInfo, Sink, SkippedFrame};
use crate::fs::atomic;
use crate::{Error, FrameResult, Result};

/// Writes run.json.
pub struct RunJson {
    path: PathBuf,
    /// Filled by the COLMAP sink when it finishes (before this one).
    colmap: Option<ColmapReportSlot>,
}

#[derive(Serialize)]
struct File<'a> {
    format: &'static str,
    version: u32,
    complete: bool,
    frames: usize,
    windows: usize,
    wall_seconds: f64,
    /// `frames / wall_seconds`; null before any time has passed.
    frames_per_second: Option<f64>,
    stage_seconds: &'a BTreeMap<String, f64>,
    /// From the run's start (the model's open included) to the first frame written; null
    /// before it.
    first_frame_seconds: Option<f64>,
    /// Where the time to open the model went (`Model::open_report`).
    #[serde(skip_serializing_if = "Option::is_none")]
    open: Option<&'a serde_json::Value>,
    threads: usize,
    long_edge: usize,
    ort_version: &'a str,
    /// The CPU's class, name and kernel flags: the timings above are this CPU's.
    cpu: crate::runtime::cpu::CpuInfo,
    contract: &'a serde_json::Value,
    skipped_frames: &'a [SkippedFrame],
    #[serde(skip_serializing_if = "Option::is_none")]
    source: Option<&'a serde_json::Value>,
    /// Pixels of all frames, those kept for the point cloud, and those each filter removed.
    #[serde(skip_serializing_if = "Option::is_none")]
    filtered: Option<crate::writers::filter::FilterCounts>,
    /// The COLMAP model's observations and mean reprojection error, once written.
    #[serde(skip_serializing_if = "Option::is_none")]
    colmap: Option<ColmapReport>,
    /// The user's intrinsics, scale and masks, each under its own key.
    #[serde(flatten)]
    inputs: &'a BTreeMap<String, serde_json::Value>,
}

impl RunJson {
    pub fn new(path: PathBuf) -> RunJson {
        RunJson { path, colmap: None }
    }

    /// Also reports what the COLMAP sink fills into `slot`.
    pub(crate) fn with_colmap(mut self, slot: ColmapReportSlot) -> RunJson {
        self.colmap = Some(slot);
        self
    }

    /// Writes `summary` now; also what [`Sink::checkpoint`] and [`Sink::finish`] do.
    pub fn write(&self, s: &RunSummary) -> Result<()> {
        let fps = (s.wall_seconds > 0.0 && s.wall_seconds.is_finite())
            .then(|| s.frames as f64 / s.wall_seconds);
        let file = File {
            format: "wint3r-run",
            version: 1,
            complete: s.complete,
            frames: s.frames,
            windows: s.windows,
            wall_seconds: s.wall_seconds,
            frames_per_second: fps,
            stage_seconds: &s.stage_seconds,
            first_frame_seconds: s.first_frame_seconds,
            open: s.open.as_ref(),
            threads: s.threads,
            long_edge: s.long_edge,
            ort_version: &s.ort_version,
            cpu: crate::runtime::cpu::info(),
            contract: &s.contract,
            skipped_frames: &s.skipped,
            source: s.source.as_ref(),
            filtered: s.filtered,
            colmap: self.colmap.as_ref().and_then(ColmapReportSlot::get),
            inputs: &s.inputs,
        };
        let mut bytes = serde_json::to_vec_pretty(&file)
            .map_err(|e| Error::io(&self.path, std::io::Error::other(e.to_string())))?;
        bytes.push(b'\n');
        atomic::write_bytes(&self.path, &bytes)
    }
}

impl Sink for RunJson {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, _f: &FrameResult, _ctx: &FrameContext) -> Result<()> {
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
    use super::*;
    use serde_json::{Value, json};

    #[test]
    fn checkpoint_then_final() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.json");
        let mut r = RunJson::new(path.clone());
        let mut s = RunSummary {
            frames: 10,
            windows: 3,
            stage_seconds: [("encoder".to_string(), 1.5), ("decoder".to_string(), 2.0)].into(),
            wall_seconds: 0.0,
            threads: 2,
            long_edge: 384,
            ort_version: "1.22.0".into(),
            contract: json!({"graphs": ["encoder", "decoder_step"]}),
            complete: false,
            skipped: vec![SkippedFrame {
                index: 4,
                name: "x.jpg".into(),
                reason: "unreadable".into(),
            }],
            source: None,
            filtered: Some(crate::writers::filter::FilterCounts {
                pixels: 12,
                kept: 5,
                non_finite: 1,
                max_depth: 2,
                conf_threshold: 0,
                depth_edge: 4,
            }),
            open: None,
            first_frame_seconds: None,
            inputs: BTreeMap::new(),
        };
        r.checkpoint(&s).unwrap();
        let v: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(v["complete"], false);
        assert_eq!(v["frames_per_second"], Value::Null);
        assert_eq!(v["first_frame_seconds"], Value::Null);
        assert!(v.get("open").is_none());
        assert_eq!(v["filtered"]["kept"], 5);
        assert_eq!(v["filtered"]["depth_edge"], 4);
        s.complete = true;
        s.wall_seconds = 4.0;
        s.first_frame_seconds = Some(1.25);
        s.open = Some(json!({"seconds": 0.5, "graphs": {"encoder": {"cache": "hit"}}}));
        r.finish(&s).unwrap();
        let v: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(v["complete"], true);
        assert_eq!(v["frames_per_second"], 2.5);
        assert_eq!(v["stage_seconds"]["decoder"], 2.0);
        assert_eq!(v["first_frame_seconds"], 1.25);
        assert_eq!(v["open"]["graphs"]["encoder"]["cache"], "hit");
        assert_eq!(v["threads"], 2);
        assert_eq!(v["long_edge"], 384);
        assert_eq!(v["ort_version"], "1.22.0");
        assert_eq!(v["cpu"]["class"], crate::runtime::cpu::class().key());
        assert!(v["cpu"]["flags"].is_array());
        assert_eq!(v["contract"]["graphs"][1], "decoder_step");
        assert_eq!(v["skipped_frames"][0]["index"], 4);
        assert_eq!(v["windows"], 3);
        assert!(v.get("source").is_none());
        s.source = Some(json!({"kind": "video", "frames_dropped": 7}));
        r.finish(&s).unwrap();
        let v: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(v["source"]["kind"], "video");
        assert_eq!(v["source"]["frames_dropped"], 7);
        assert!(v.get("scale").is_none());
        s.inputs.insert("scale".into(), json!({"scale": 2.0}));
        r.finish(&s).unwrap();
        let v: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(v["scale"]["scale"], 2.0);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
