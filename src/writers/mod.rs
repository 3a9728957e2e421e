//! Output writers: the [`Sink`] trait, the per-frame context the writers need, and
//! [`Writers`], which builds the selected sinks for one output directory.
//!
//! Layout of an output directory (each output can be switched off in [`OutputSelection`]):
//!
//! ```text
//! points.ply                 the fused cloud: one point per multi-view track (binary PLY)
//! cameras.json               per-frame pose, intrinsics of the original image, slots
//! trajectory.tum             timestamp tx ty tz qx qy qz qw, camera-to-world
//! depth/NNNNNN.npy           float32 H×W local z, model resolution
//! depth/NNNNNN.png           16-bit preview of the same depth (mapping in `depth.rs`)
//! conf/NNNNNN.npy            float32 H×W confidence
//! colmap/sparse/0/*.bin       cameras, images, points3D: the same points, each with its track
//!                            (COLMAP's binary model; .txt with --colmap-format text)
//! scene.glb                  points, camera frustums and path (glTF 2.0 binary, y up)
//! view.html                  self-contained web viewer of the same (three.js embedded)
//! preview.png                a rendered oblique view of the points and the camera path
//! transforms.json            nerfstudio cameras (OpenGL axes), ply_file_path = points.ply
//! run.json                   timings, counts, contract summary, completeness
//! recording.rrd              a Rerun recording of the frames, cameras and points (feature `rerun`)
//! ```
//!
//! The point cloud is collected once ([`PointCloud`]); COLMAP, the GLB, the viewer, the
//! preview and nerfstudio are made from it at finish, after it, so their points agree.
//!
//! Every file is replaced atomically ([`crate::fs::atomic`]), so a crash mid-run leaves complete files
//! from the last write (per-frame maps, checkpoints) and no half-written ones.

mod cameras_json;
mod colmap;
mod depth;
pub mod filter;
mod glb;
pub(crate) mod html;
mod intrinsics;
mod jsonl;
mod nerfstudio;
mod number_text;
mod out_dir;
mod ply;
mod points;
mod pose;
mod preview;
#[cfg(feature = "rerun")]
pub mod rrd;
mod run_json;
mod scene;
mod tum;

use std::collections::BTreeMap;
use std::fs;
use std::ops::Range;
use std::path::{Path, PathBuf};

use ndarray::{Array2, Array3};

use crate::{Error, FrameResult, Result};

pub use crate::engine::frame::CropGeometry;
pub use cameras_json::CamerasJson;
pub(crate) use colmap::colmap_name;
pub use colmap::{Colmap, ColmapFormat};
pub use depth::DepthMaps;
pub use glb::SceneGlb;
pub use html::WebViewer;
pub use intrinsics::{FocalSource, Intrinsics};
pub use jsonl::{JsonLines, object as jsonl_object};
pub use nerfstudio::Transforms;
pub use out_dir::{check_folder, check_out_dir};
use points::CloudHandoff;
pub use points::{PointCloud, SUBSAMPLE_SEED};
pub use preview::Preview;
pub use run_json::RunJson;
pub use tum::Trajectory;

/// A frame's camera-to-world transform as cameras.json writes it: the row-major 4×4 matrix and
/// the unit quaternion (x, y, z, w) with w ≥ 0. `index` names the frame in the error for a pose
/// that is no rigid transform.
pub fn camera_to_world(pose: &crate::Pose, index: usize) -> Result<([[f64; 4]; 4], [f64; 4])> {
    let c2w = pose::Rigid::from_pose(pose, index)?;
    Ok((c2w.matrix_rows(), c2w.xyzw()))
}

/// A frame's depth map as depth/NNNNNN.npy holds it: the local z of its point map (H×W).
pub fn depth_map<T>(f: &FrameResult<T>) -> Array2<f32> {
    depth::depth_of(f)
}

/// A consumer of the frame stream. Calls come in the order `begin`, `frame`* (interleaved with
/// any number of `checkpoint`s), `finish`.
pub trait Sink {
    fn begin(&mut self, seq: &SequenceInfo) -> Result<()>;
    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()>;
    /// A progress checkpoint: sinks that are cheap to rewrite (small JSON and text files)
    /// rewrite their file so that a killed run still leaves something useful.
    fn checkpoint(&mut self, _summary: &RunSummary) -> Result<()> {
        Ok(())
    }
    fn finish(&mut self, summary: &RunSummary) -> Result<()>;
    /// What the sink has to tell the user since it was last asked, that did not stop it (a
    /// viewer that is not there): the run prints it as a warning.
    fn warnings(&mut self) -> Vec<String> {
        Vec::new()
    }
}

/// What is known about the sequence before the first frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SequenceInfo {
    /// Model resolution; every frame's maps must have this size. 0 means "not checked".
    pub model_width: usize,
    pub model_height: usize,
    /// How many frames the caller expects, if known (informational).
    pub expected_frames: Option<usize>,
}

/// Per-frame facts the writers need and the model does not know.
#[derive(Clone, Debug)]
pub struct FrameContext {
    /// Name written into cameras.json and COLMAP images.txt (usually the input file name).
    pub image_name: String,
    /// Maps model pixels back to the original image; also holds the original size.
    pub crop: CropGeometry,
    /// RGB colours at model resolution (H, W, 3).
    pub colors: Array3<u8>,
    /// Focal length in model pixels. When absent, it is estimated from the frame's local point
    /// map (see [`FocalSource`]).
    pub focal: Option<f64>,
    /// The camera the user gave (`--intrinsics`), in model pixels; when present it is every
    /// output's camera, before `focal`.
    pub intrinsics: Option<Intrinsics>,
    /// Pixels whose points go into the point cloud (H, W). Absent: all pixels with finite
    /// points. Also restricts the pixels used to estimate a missing focal length.
    pub keep: Option<Array2<bool>>,
    /// Seconds, for trajectory.tum and cameras.json. Absent: the frame index.
    pub timestamp: Option<f64>,
    /// The decoded frame at its original size, for an output that must reference an image
    /// file where the input has none (transforms.json for a video). Absent for image files.
    pub original: Option<image::RgbImage>,
    /// The frame's number in its video (decoding order), for cameras.json. Absent for images.
    pub frame_number: Option<u64>,
}

impl FrameContext {
    /// A context with no focal, mask or timestamp.
    pub fn new(
        image_name: impl Into<String>,
        crop: CropGeometry,
        colors: Array3<u8>,
    ) -> FrameContext {
        FrameContext {
            image_name: image_name.into(),
            crop,
            colors,
            focal: None,
            intrinsics: None,
            keep: None,
            timestamp: None,
            original: None,
            frame_number: None,
        }
    }

    pub fn original_size(&self) -> (u32, u32) {
        self.crop.original_size()
    }
}

/// A frame that was not reconstructed, and why.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SkippedFrame {
    pub index: usize,
    pub name: String,
    pub reason: String,
}

/// Whole-run facts for run.json, supplied by the caller.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunSummary {
    pub frames: usize,
    pub windows: usize,
    /// Stage name → seconds spent in it.
    pub stage_seconds: BTreeMap<String, f64>,
    /// Wall-clock seconds of the run so far; frames per second is `frames / wall_seconds`.
    pub wall_seconds: f64,
    pub threads: usize,
    /// The long edge frames were resized to (`--size`; upstream 512).
    pub long_edge: usize,
    pub ort_version: String,
    /// Summary of the model contract (graph names, shapes, hashes), as the caller builds it.
    pub contract: serde_json::Value,
    /// False for progress checkpoints and for runs that stopped early.
    pub complete: bool,
    pub skipped: Vec<SkippedFrame>,
    /// What the frames came from (kind, file, codec, size, frames decoded, kept, dropped), as
    /// the source describes itself. Absent: not recorded.
    pub source: Option<serde_json::Value>,
    /// What each point filter removed, over all frames (absent without point maps).
    pub filtered: Option<crate::writers::filter::FilterCounts>,
    /// Where the time to open the model went, as the caller records it. Absent: not recorded.
    pub open: Option<serde_json::Value>,
    /// Seconds from the run's start (the model's open included) to the first frame written.
    pub first_frame_seconds: Option<f64>,
    /// What the user brought besides the frames (`intrinsics`, `scale`, `masks`), by run.json
    /// key; each is written only where given.
    pub inputs: BTreeMap<String, serde_json::Value>,
}

/// Which outputs to write.
#[derive(Clone, Debug, PartialEq)]
pub struct OutputSelection {
    pub points_ply: bool,
    pub cameras_json: bool,
    pub trajectory_tum: bool,
    /// depth/NNNNNN.{npy,png} and conf/NNNNNN.npy.
    pub depth: bool,
    pub colmap: bool,
    /// The COLMAP model's format: binary (COLMAP's default) or text.
    pub colmap_format: ColmapFormat,
    /// scene.glb: points, camera frustums and path.
    pub glb: bool,
    /// view.html: the self-contained web viewer.
    pub html: bool,
    /// transforms.json for nerfstudio / 3DGS trainers.
    pub nerfstudio: bool,
    /// preview.png: a rendered picture of the result.
    pub preview: bool,
    pub run_json: bool,
    /// recording.rrd: a Rerun recording (cargo feature `rerun`).
    pub rrd: bool,
    /// Stream the same to the Rerun viewer at this address (`--rerun-connect`, feature
    /// `rerun`).
    pub rerun_connect: Option<String>,
    /// The folder of the input images, for transforms.json's `file_path`s (None: bare names).
    pub images_dir: Option<PathBuf>,
    /// Cap on the points of every output made from the cloud (a seeded uniform random
    /// subsample, see [`PointCloud`]). None: all kept points.
    pub max_points: Option<usize>,
    /// Fuse the frames' points into multi-view tracks ([`crate::fuse`]); None: one point per
    /// kept pixel of every frame, as it comes (`--no-fuse`).
    pub fuse: Option<crate::fuse::FuseOptions>,
}

impl OutputSelection {
    /// Whether any selected output is made from the point maps (all but the trajectory and
    /// run.json: cameras.json's intrinsics are estimated from them). Without one, a run skips
    /// the point head.
    pub fn needs_point_maps(&self) -> bool {
        let OutputSelection {
            points_ply,
            cameras_json,
            trajectory_tum: _,
            depth,
            colmap,
            colmap_format: _,
            glb,
            html,
            nerfstudio,
            preview,
            run_json: _,
            rrd,
            ref rerun_connect,
            images_dir: _,
            max_points: _,
            fuse: _,
        } = *self;
        points_ply
            || cameras_json
            || depth
            || colmap
            || glb
            || html
            || nerfstudio
            || preview
            || rrd
            || rerun_connect.is_some()
    }

    /// Every output this build always has: recording.rrd, of an optional feature, is not.
    pub fn all() -> OutputSelection {
        OutputSelection {
            points_ply: true,
            cameras_json: true,
            trajectory_tum: true,
            depth: true,
            colmap: true,
            colmap_format: ColmapFormat::Binary,
            glb: true,
            html: true,
            nerfstudio: true,
            preview: true,
            run_json: true,
            rrd: false,
            rerun_connect: None,
            images_dir: None,
            max_points: None,
            fuse: Some(crate::fuse::FuseOptions::default()),
        }
    }

    /// What a run writes unless told otherwise: everything but view.html (it embeds the whole
    /// cloud again, about 20 bytes a point, plus 0.7 MB of three.js) and transforms.json
    /// (only for those who train a radiance field or splats on the result).
    pub fn defaults() -> OutputSelection {
        OutputSelection {
            html: false,
            nerfstudio: false,
            ..OutputSelection::all()
        }
    }

    /// Whether any output is made from the point cloud.
    fn needs_cloud(&self) -> bool {
        self.points_ply || self.colmap || self.glb || self.html || self.nerfstudio || self.preview
    }

    pub fn none() -> OutputSelection {
        OutputSelection {
            points_ply: false,
            cameras_json: false,
            trajectory_tum: false,
            depth: false,
            colmap: false,
            colmap_format: ColmapFormat::Binary,
            glb: false,
            html: false,
            nerfstudio: false,
            preview: false,
            run_json: false,
            rrd: false,
            rerun_connect: None,
            images_dir: None,
            max_points: None,
            fuse: Some(crate::fuse::FuseOptions::default()),
        }
    }
}

impl Default for OutputSelection {
    fn default() -> Self {
        OutputSelection::defaults()
    }
}

/// The selected sinks for one output directory; itself a [`Sink`] that forwards every call.
pub struct Writers {
    dir: PathBuf,
    sinks: Vec<Box<dyn Sink + Send>>,
    /// Model resolution from `begin`, checked against every frame.
    model_size: (usize, usize),
    /// Released after the last sink's finish, so the cloud's temp files go with the run.
    cloud: CloudHandoff,
    /// At finish, `sinks[..start]` (the cloud) finish first, `sinks[start..end]` at once
    /// (each on its own files, reading the finished cloud), and the rest in order after them:
    /// run.json, which records the others, and the sinks a caller pushed.
    at_once: Range<usize>,
}

impl Writers {
    /// Creates `dir` and the subdirectories the selection needs, then the sinks.
    pub fn new(dir: &Path, selection: &OutputSelection) -> Result<Writers> {
        if selection.nerfstudio && !selection.points_ply {
            return Err(Error::Invalid(
                "outputs: nerfstudio needs ply too (transforms.json's ply_file_path names \
                 points.ply, the splats' initialisation)"
                    .into(),
            ));
        }
        #[cfg(not(feature = "rerun"))]
        if selection.rrd || selection.rerun_connect.is_some() {
            return Err(Error::Invalid(RERUN_UNAVAILABLE.into()));
        }
        create_dir(dir)?;
        let colmap_dir = dir.join("colmap").join("sparse").join("0");
        let mut sinks: Vec<Box<dyn Sink + Send>> = Vec::new();
        // First: the sinks made from the cloud finish after it.
        let cloud = CloudHandoff::default();
        let mut at_once = 0..0;
        if selection.needs_cloud() {
            let ply = selection.points_ply.then(|| dir.join("points.ply"));
            sinks.push(Box::new(PointCloud::new(
                dir,
                ply,
                selection.max_points,
                selection.fuse,
                cloud.clone(),
            )?));
        }
        at_once.start = sinks.len();
        if selection.cameras_json {
            sinks.push(Box::new(CamerasJson::new(dir.join("cameras.json"))));
        }
        if selection.trajectory_tum {
            sinks.push(Box::new(Trajectory::new(dir.join("trajectory.tum"))));
        }
        if selection.depth {
            let (depth_dir, conf_dir) = (dir.join("depth"), dir.join("conf"));
            create_dir(&depth_dir)?;
            create_dir(&conf_dir)?;
            sinks.push(Box::new(DepthMaps::new(depth_dir, conf_dir)));
        }
        let mut colmap_report = None;
        if selection.colmap {
            create_dir(&colmap_dir)?;
            let colmap = Colmap::new(colmap_dir, selection.colmap_format, cloud.clone());
            colmap_report = Some(colmap.report());
            sinks.push(Box::new(colmap));
        }
        if selection.glb {
            sinks.push(Box::new(SceneGlb::new(
                dir.join("scene.glb"),
                cloud.clone(),
            )));
        }
        if selection.html {
            sinks.push(Box::new(WebViewer::new(
                dir.join("view.html"),
                cloud.clone(),
            )));
        }
        if selection.preview {
            sinks.push(Box::new(Preview::new(
                dir.join("preview.png"),
                cloud.clone(),
            )));
        }
        if selection.nerfstudio {
            sinks.push(Box::new(Transforms::new(
                dir.join("transforms.json"),
                cloud.clone(),
                selection.images_dir.as_deref(),
            )));
        }
        #[cfg(feature = "rerun")]
        if selection.rrd {
            sinks.push(Box::new(rrd::RerunRecording::file(
                &dir.join("recording.rrd"),
            )?));
        }
        #[cfg(feature = "rerun")]
        if let Some(addr) = &selection.rerun_connect {
            sinks.push(Box::new(rrd::RerunRecording::connect(addr)?));
        }
        at_once.end = sinks.len();
        if selection.run_json {
            // After the COLMAP sink, so that its figures are in at finish.
            let mut run = RunJson::new(dir.join("run.json"));
            if let Some(slot) = colmap_report {
                run = run.with_colmap(slot);
            }
            sinks.push(Box::new(run));
        }
        Ok(Writers {
            dir: dir.to_path_buf(),
            sinks,
            model_size: (0, 0),
            cloud,
            at_once,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Adds a caller-made sink; it receives the same calls as the built-in ones.
    pub fn push(&mut self, sink: Box<dyn Sink + Send>) {
        self.sinks.push(sink);
    }

    /// Calls `op` on every sink even when one fails (so that, say, a full disk for the point
    /// cloud still lets run.json record the run), and returns the first error.
    fn each(&mut self, mut op: impl FnMut(&mut dyn Sink) -> Result<()>) -> Result<()> {
        let mut first = None;
        for sink in &mut self.sinks {
            if let Err(e) = op(sink.as_mut()) {
                first.get_or_insert(e);
            }
        }
        first.map_or(Ok(()), Err)
    }
}

impl Sink for Writers {
    fn begin(&mut self, seq: &SequenceInfo) -> Result<()> {
        self.model_size = (seq.model_height, seq.model_width);
        self.each(|s| s.begin(seq))
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        // Checked once here so that no sink writes anything for a malformed frame.
        let (h, w) = check_frame(f, ctx)?;
        let (mh, mw) = self.model_size;
        if (mh != 0 && mh != h) || (mw != 0 && mw != w) {
            let reason =
                format!("maps are {h}×{w} (H×W), the sequence's model resolution is {mh}×{mw}");
            return Err(Error::Frame {
                index: f.index,
                reason,
            });
        }
        self.each(|s| s.frame(f, ctx))
    }

    fn checkpoint(&mut self, summary: &RunSummary) -> Result<()> {
        self.each(|s| s.checkpoint(summary))
    }

    /// Every sink finishes even when one fails, and the first error in the sinks' order is
    /// returned, as `each` does for the other calls. The sinks between the cloud and run.json
    /// finish at once on rayon's threads: the graphs are done by then, and a sink's serial
    /// parts (the GLB, the preview, a file reaching the disk) leave a core idle beside the
    /// others.
    fn finish(&mut self, summary: &RunSummary) -> Result<()> {
        use rayon::prelude::*;
        let Range { start, end } = self.at_once.clone();
        let (cloud, rest) = self.sinks.split_at_mut(start);
        let (middle, after) = rest.split_at_mut(end - start);
        let mut results: Vec<Result<()>> = cloud.iter_mut().map(|s| s.finish(summary)).collect();
        results.extend(
            middle
                .par_iter_mut()
                .map(|s| s.finish(summary))
                .collect::<Vec<_>>(),
        );
        results.extend(after.iter_mut().map(|s| s.finish(summary)));
        self.cloud.release();
        results.into_iter().collect()
    }

    fn warnings(&mut self) -> Vec<String> {
        self.sinks.iter_mut().flat_map(|s| s.warnings()).collect()
    }
}

/// Why `--outputs rrd` and `--rerun-connect` are refused by a build without them.
pub const RERUN_UNAVAILABLE: &str = "--outputs rrd and --rerun-connect need a wint3r built with \
     the cargo feature `rerun` (cargo build --release --features rerun)";

fn create_dir(dir: &Path) -> Result<()> {
    fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))
}

/// Checks that all maps of a frame agree in size, so the writers can zip them without panics.
/// Returns (H, W).
pub(crate) fn check_frame(f: &FrameResult, ctx: &FrameContext) -> Result<(usize, usize)> {
    let bad = |reason: String| Error::Frame {
        index: f.index,
        reason,
    };
    let (h, w, c) = f.points_world.dim();
    if c != 3 {
        return Err(bad(format!(
            "points_world has shape {:?}, expected (H, W, 3)",
            f.points_world.shape()
        )));
    }
    let expect = |name: &str, shape: &[usize], want: &[usize]| {
        if shape == want {
            Ok(())
        } else {
            Err(bad(format!(
                "{name} has shape {shape:?}, expected {want:?}"
            )))
        }
    };
    expect("points_local", f.points_local.shape(), &[h, w, 3])?;
    expect("conf", f.conf.shape(), &[h, w])?;
    expect("colors", ctx.colors.shape(), &[h, w, 3])?;
    if let Some(keep) = &ctx.keep {
        expect("keep mask", keep.shape(), &[h, w])?;
    }
    ctx.crop.validate().map_err(bad)?;
    Ok((h, w))
}

/// The file-name stem of per-frame files: the frame index, zero-padded to six digits.
pub(crate) fn frame_stem(index: usize) -> String {
    format!("{index:06}")
}

#[cfg(test)]
pub(crate) mod test_util;

#[cfg(test)]
mod tests {
    use super::test_util::{context, frame};
    use super::*;

    #[test]
    fn crop_geometry_maps_both_ways() {
        // 1024×768 resized to 512×384, then a 512×336 centre crop (24 px off the top).
        let g = CropGeometry {
            resized_w: 512,
            resized_h: 384,
            crop_x: 0,
            crop_y: 24,
            orig_w: 1024,
            orig_h: 768,
        };
        assert_eq!(g.model_to_original(0.0, 0.0), (0.0, 48.0));
        assert_eq!(g.model_to_original(256.0, 168.0), (512.0, 384.0));
        let (u, v) = g.original_to_model(100.0, 300.0);
        assert_eq!(g.model_to_original(u, v), (100.0, 300.0));
        // Padding: negative offsets put model pixel 0 outside the original image.
        let p = CropGeometry { crop_x: -16, ..g };
        assert_eq!(p.model_to_original(16.0, 0.0).0, 0.0);
    }

    #[test]
    fn writers_build_the_selected_layout() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out");
        let mut w = Writers::new(&out, &OutputSelection::all()).unwrap();
        w.begin(&SequenceInfo {
            model_width: 4,
            model_height: 3,
            expected_frames: Some(2),
        })
        .unwrap();
        for i in 0..2 {
            w.frame(&frame(i, 3, 4), &context(i, 3, 4)).unwrap();
        }
        let summary = RunSummary {
            frames: 2,
            complete: true,
            ..RunSummary::default()
        };
        w.checkpoint(&RunSummary {
            complete: false,
            ..summary.clone()
        })
        .unwrap();
        w.finish(&summary).unwrap();
        let mut found = Vec::new();
        collect(&out, &out, &mut found);
        found.sort();
        let expected = [
            "cameras.json",
            "colmap/sparse/0/cameras.bin",
            "colmap/sparse/0/images.bin",
            "colmap/sparse/0/points3D.bin",
            "conf/000000.npy",
            "conf/000001.npy",
            "depth/000000.npy",
            "depth/000000.png",
            "depth/000001.npy",
            "depth/000001.png",
            "points.ply",
            "preview.png",
            "run.json",
            "scene.glb",
            "trajectory.tum",
            "transforms.json",
            "view.html",
        ];
        assert_eq!(found, expected);
    }

    #[test]
    fn none_selected_writes_nothing_but_the_dir() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = Writers::new(dir.path(), &OutputSelection::none()).unwrap();
        w.begin(&SequenceInfo::default()).unwrap();
        w.frame(&frame(0, 2, 2), &context(0, 2, 2)).unwrap();
        w.finish(&RunSummary::default()).unwrap();
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn mismatched_maps_are_rejected_before_writing() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = Writers::new(dir.path(), &OutputSelection::all()).unwrap();
        let mut ctx = context(0, 3, 4);
        ctx.colors = Array3::zeros((3, 5, 3));
        let err = w.frame(&frame(0, 3, 4), &ctx).unwrap_err();
        assert!(err.to_string().contains("colors"), "{err}");
        assert!(
            fs::read_dir(dir.path().join("depth"))
                .unwrap()
                .next()
                .is_none()
        );
    }

    #[test]
    fn nerfstudio_without_ply_is_refused_before_anything_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out");
        let mut sel = OutputSelection::none();
        sel.nerfstudio = true;
        let err = Writers::new(&out, &sel).err().unwrap();
        assert!(matches!(err, Error::Invalid(_)), "{err}");
        assert!(err.to_string().contains("ply"), "{err}");
        assert!(!out.exists());
    }

    #[test]
    fn unwritable_directory_names_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("plain-file");
        fs::write(&file, b"x").unwrap();
        let err = Writers::new(&file.join("out"), &OutputSelection::all())
            .err()
            .unwrap();
        assert!(
            matches!(&err, Error::Io { path, .. } if path.starts_with(&file)),
            "{err}"
        );
    }

    fn collect(root: &Path, dir: &Path, out: &mut Vec<String>) {
        for e in fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                collect(root, &p, out);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_string_lossy().into_owned());
            }
        }
    }
}
