//! The COLMAP model in `colmap/sparse/0/`: cameras, images and points3D, in COLMAP's binary
//! format (`.bin`, the default, as COLMAP's own mapper writes it) or its text format (`.txt`,
//! `--colmap-format text`); one encoding each ([`binary`], [`text`]), the model the same.
//!
//! One PINHOLE camera per image (CAMERA_ID = IMAGE_ID = frame index + 1), sized to the
//! original image. Poses are world-to-camera with the quaternion w first, as COLMAP stores
//! them. Every point's track lists each frame that observed it with its original-image pixel
//! (POINT2D_IDX into that image's POINTS2D, which points back with the POINT3D_ID): several
//! frames for a fused cloud ([`crate::fuse`]), its own frame alone for a per-frame one
//! (`--no-fuse`). So COLMAP can refine the model (bundle adjustment, point filtering) and 3DGS
//! trainers can filter by track. A point's ERROR is the mean reprojection error in pixels of
//! its observations through the written cameras: a model's point maps are not exactly
//! pinhole-consistent, and the mean over all observations (in run.json's `colmap`, and in
//! points3D.txt's header for the text model) says how far. An observation whose camera has
//! the point behind it cannot be projected and is left out of the track; a point left with
//! none keeps an empty track and ERROR -1, as COLMAP writes a point without one. Each
//! image's POINTS2D are gathered in one read of the cloud per batch of images (all at once
//! up to 8 M observations), so memory does not grow with the run; the points file is
//! written from another read at the same time. A read before both tallies the model where
//! its figures are needed first: in the text model's heads, and to batch the images of a
//! longer run.
//! The other format's three files, left by an earlier run in the same folder, are removed
//! when this run's first are written: COLMAP reads the binary ones first wherever both are.

mod binary;
mod text;

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use nalgebra::Vector3;

use super::intrinsics::{Intrinsics, model_intrinsics};
use super::ply::Vertex;
use super::points::{CloudHandoff, FinishedCloud, Observation};
use super::pose::Rigid;
use super::{FrameContext, RunSummary, SequenceInfo, Sink, check_frame};
use crate::fs::atomic;
use crate::{Error, FrameResult, Result};

/// Which of COLMAP's two model formats the sink writes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ColmapFormat {
    /// cameras.bin, images.bin, points3D.bin: COLMAP's default, written in about half the
    /// text's time, at 0.84× its size.
    #[default]
    Binary,
    /// cameras.txt, images.txt, points3D.txt: for reading by eye or by line.
    Text,
}

impl ColmapFormat {
    fn encoding(self) -> &'static dyn Encoding {
        match self {
            ColmapFormat::Binary => &binary::Binary,
            ColmapFormat::Text => &text::Text,
        }
    }

    fn other(self) -> ColmapFormat {
        match self {
            ColmapFormat::Binary => ColmapFormat::Text,
            ColmapFormat::Text => ColmapFormat::Binary,
        }
    }
}

/// The model's files, without their extension.
const FILES: [&str; 3] = ["cameras", "images", "points3D"];

/// A 2D point of an image: x, y in original-image pixels, and its POINT3D_ID.
type Point2d = (f32, f32, u64);

/// How one format lays out the model; the sink decides what goes in.
trait Encoding: Sync {
    fn extension(&self) -> &'static str;
    /// Whether the files' heads state the model's figures (observations, means), which then
    /// take a read of the cloud before the files are written.
    fn heads_state_figures(&self) -> bool;
    /// The whole cameras file: (CAMERA_ID, the image whose camera it is), by id.
    fn cameras(&self, w: &mut dyn Write, cameras: &[(usize, &ImageRecord)]) -> std::io::Result<()>;
    /// Before the images: how many, and their observations in all.
    fn images_head(
        &self,
        w: &mut dyn Write,
        images: usize,
        observations: u64,
    ) -> std::io::Result<()>;
    /// One image's record before its `points2d` 2D points.
    fn image_head(
        &self,
        w: &mut dyn Write,
        id: usize,
        im: &ImageRecord,
        points2d: usize,
    ) -> std::io::Result<()>;
    /// The `index`th 2D point of an image.
    fn point2d(&self, out: &mut Vec<u8>, index: usize, p: &Point2d);
    /// After an image's 2D points.
    fn image_tail(&self, w: &mut dyn Write) -> std::io::Result<()>;
    /// Before the points: how many, the mean track length and the mean reprojection error.
    fn points_head(
        &self,
        w: &mut dyn Write,
        count: u64,
        mean_track: f64,
        mean_error: f64,
    ) -> std::io::Result<()>;
    fn point(&self, out: &mut Vec<u8>, r: &PointRow);
}

/// What run.json says of the COLMAP model.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub(crate) struct ColmapReport {
    pub points: u64,
    /// Observations over all tracks (those that project into their image).
    pub observations: u64,
    pub mean_track_length: f64,
    /// Mean over the observations, in pixels of the original images.
    pub mean_reprojection_error_px: f64,
    /// The fusion's counts; absent for a per-frame cloud (`--no-fuse`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fused: Option<FusedReport>,
}

/// Points before and after fusion.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub(crate) struct FusedReport {
    /// Kept pixels that went in.
    pub pixels: u64,
    /// Tracks that came out (before `--max-points`).
    pub points: u64,
    /// `track_lengths[n]`: tracks of n observations.
    pub track_lengths: Vec<u64>,
}

/// Where the COLMAP sink leaves its [`ColmapReport`] for run.json.
#[derive(Clone, Default)]
pub(crate) struct ColmapReportSlot(Arc<Mutex<Option<ColmapReport>>>);

impl ColmapReportSlot {
    pub fn get(&self) -> Option<ColmapReport> {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    fn set(&self, r: ColmapReport) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
    }
}

/// Writes the cameras and images (without 2D points) at each checkpoint, and the whole model
/// at finish from the finished point cloud.
pub struct Colmap {
    dir: PathBuf,
    format: ColmapFormat,
    /// By frame index; a frame delivered twice keeps its last version.
    images: BTreeMap<usize, ImageRecord>,
    handoff: CloudHandoff,
    report: ColmapReportSlot,
    /// The most 2D points one read of the cloud gathers ([`OBSERVATIONS_PER_PASS`]).
    per_pass: u64,
    /// Whether the other format's files, left by an earlier run, are gone.
    other_cleared: bool,
}

struct ImageRecord {
    name: String,
    w2c: Rigid,
    camera: Intrinsics,
}

impl ImageRecord {
    /// `p` in the camera's frame.
    fn to_camera(&self, p: [f32; 3]) -> Vector3<f64> {
        self.w2c.q * Vector3::from(p.map(f64::from)) + self.w2c.t
    }

    /// The pixel at which the camera sees `p`, if `p` is in front of it.
    fn project(&self, p: [f32; 3]) -> Option<(f64, f64)> {
        let x = self.to_camera(p);
        let k = &self.camera;
        in_front(&x).then(|| (k.fx * x.x / x.z + k.cx, k.fy * x.y / x.z + k.cy))
    }
}

/// Whether a camera-frame point can be projected: the one test of [`ImageRecord::project`].
fn in_front(x: &Vector3<f64>) -> bool {
    x.z > f64::EPSILON
}

/// The images by frame index, for the lookups of millions of observations.
struct ByFrame<'a>(Vec<Option<&'a ImageRecord>>);

impl<'a> ByFrame<'a> {
    fn new(images: &'a BTreeMap<usize, ImageRecord>) -> ByFrame<'a> {
        let len = images.keys().next_back().map_or(0, |&i| i + 1);
        let mut v = vec![None; len];
        for (&i, im) in images {
            v[i] = Some(im);
        }
        ByFrame(v)
    }

    fn image_of(&self, o: &Observation) -> Result<&'a ImageRecord> {
        self.0
            .get(o.frame as usize)
            .copied()
            .flatten()
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "COLMAP: a point comes from frame {}, which has no camera",
                    o.frame
                ))
            })
    }

    /// An observation's reprojection error, or None (the point is behind that camera).
    fn error_of(&self, v: &Vertex, o: &Observation) -> Result<Option<f64>> {
        Ok(self
            .image_of(o)?
            .project(v.xyz)
            .map(|(x, y)| (x - f64::from(o.x)).hypot(y - f64::from(o.y))))
    }

    fn frames(&self) -> usize {
        self.0.len()
    }
}

impl Colmap {
    /// `dir` is the model directory (`…/colmap/sparse/0`); it must exist. The points come
    /// from `handoff` at finish.
    pub(crate) fn new(dir: PathBuf, format: ColmapFormat, handoff: CloudHandoff) -> Colmap {
        Colmap {
            dir,
            format,
            images: BTreeMap::new(),
            handoff,
            report: ColmapReportSlot::default(),
            per_pass: OBSERVATIONS_PER_PASS,
            other_cleared: false,
        }
    }

    /// Where the model's figures appear once finished (for run.json).
    pub(crate) fn report(&self) -> ColmapReportSlot {
        self.report.clone()
    }

    /// One of [`FILES`] in this format: its name, and its path.
    fn name(&self, file: &str) -> String {
        format!("{file}.{}", self.format.encoding().extension())
    }

    fn path(&self, file: &str) -> PathBuf {
        self.dir.join(self.name(file))
    }

    /// Removes the other format's files before this format's are first written.
    fn clear_other_format(&mut self) -> Result<()> {
        if self.other_cleared {
            return Ok(());
        }
        let ext = self.format.other().encoding().extension();
        for f in FILES {
            let path = self.dir.join(format!("{f}.{ext}"));
            match std::fs::remove_file(&path) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    return Err(Error::io(&path, e));
                }
                _ => {}
            }
        }
        self.other_cleared = true;
        Ok(())
    }

    fn write_cameras(&mut self) -> Result<()> {
        self.clear_other_format()?;
        let cameras: Vec<(usize, &ImageRecord)> =
            self.images.iter().map(|(&i, im)| (i + 1, im)).collect();
        let enc = self.format.encoding();
        atomic::write_with(&self.path("cameras"), |w| enc.cameras(w, &cameras))
    }

    /// The images; with `model`, each image's POINTS2D from the cloud, else none. Without a
    /// tally every image's points are gathered in one read ([`Colmap::tally_first`] says when
    /// they fit).
    fn write_images(&self, model: Option<(&FinishedCloud, Option<&Tally>)>) -> Result<()> {
        let enc = self.format.encoding();
        let by_frame = ByFrame::new(&self.images);
        let mut failure = None;
        let res = atomic::write_with(&self.path("images"), |w| {
            let tally = model.and_then(|(_, t)| t);
            let tracked = tally.map_or(0, |t| t.observations);
            enc.images_head(w, self.images.len(), tracked)?;
            // Images in batches whose 2D points fit `per_pass`, one read of the
            // cloud per batch (one in all for any but a very long run).
            let ids: Vec<usize> = self.images.keys().copied().collect();
            let mut first = 0;
            while first < ids.len() {
                let (mut last, mut held) = (first, 0u64);
                while last < ids.len() {
                    let n = tally.map_or(0, |t| t.per_image(ids[last]));
                    if last > first && held + n > self.per_pass {
                        break;
                    }
                    held += n;
                    last += 1;
                }
                let batch = &ids[first..last];
                // By frame index: Some for the batch's images.
                let mut points2d: Vec<Option<Vec<Point2d>>> = vec![None; by_frame.frames()];
                for &i in batch {
                    points2d[i] = Some(Vec::new());
                }
                if let Some((cloud, _)) = model {
                    let gather = cloud.for_each_point(|id, v, track| {
                        for o in track {
                            // Listed where its track keeps it: where it projects.
                            if let Some(Some(list)) = points2d.get_mut(o.frame as usize)
                                && in_front(&by_frame.image_of(o)?.to_camera(v.xyz))
                            {
                                list.push((o.x, o.y, id));
                            }
                        }
                        Ok(())
                    });
                    if let Err(e) = gather {
                        failure = Some(e);
                        return Err(std::io::Error::other("point cloud unreadable"));
                    }
                }
                for &index in batch {
                    let list = points2d[index].take().unwrap_or_default();
                    enc.image_head(w, index + 1, &self.images[&index], list.len())?;
                    for (b, block) in list.chunks(POINTS_PER_BLOCK).enumerate() {
                        let offset = b * POINTS_PER_BLOCK;
                        write_in_parallel(w, block, |out, k, p| enc.point2d(out, offset + k, p))?;
                    }
                    enc.image_tail(w)?;
                }
                first = last;
            }
            Ok(())
        });
        match failure {
            Some(e) => Err(e),
            None => res,
        }
    }

    /// The tally, read before the files where they need it: the text model's heads state its
    /// figures, and a cloud with more observations than one images pass holds batches its
    /// images by their counts. Otherwise the points file tallies the model as it is written.
    fn tally_first(&self, cloud: &FinishedCloud) -> Result<Option<Tally>> {
        let needed =
            self.format.encoding().heads_state_figures() || cloud.observations()? > self.per_pass;
        needed.then(|| self.tally(cloud)).transpose()
    }

    /// The figures of the model: observations that project (per image), their errors.
    fn tally(&self, cloud: &FinishedCloud) -> Result<Tally> {
        let by_frame = ByFrame::new(&self.images);
        let mut t = Tally {
            images: vec![0; by_frame.frames()],
            ..Tally::default()
        };
        cloud.for_each_point(|_, v, track| {
            for o in track {
                if let Some(e) = by_frame.error_of(v, o)? {
                    t.observations += 1;
                    t.error_sum += e;
                    t.images[o.frame as usize] += 1;
                }
            }
            Ok(())
        })?;
        Ok(t)
    }

    /// Every point with its track (each observation that projects); the model's figures, as
    /// [`Colmap::tally`] finds them but without the counts per image, come back. `first`: the
    /// tally read before, for the head.
    fn write_points3d(&self, cloud: &FinishedCloud, first: Option<&Tally>) -> Result<Tally> {
        let enc = self.format.encoding();
        let by_frame = ByFrame::new(&self.images);
        let path = self.path("points3D");
        // The figures alone: no pass is batched by this tally's counts per image.
        let mut found = Tally::default();
        let mut failure = None;
        let res = atomic::write_with(&path, |w| {
            let count = cloud.count;
            let (track, error) =
                first.map_or((0.0, 0.0), |t| (t.mean_track_length(count), t.mean_error()));
            enc.points_head(w, count, track, error)?;
            // POINT2D_IDX counts the observations of each image in point order, as the
            // images file lists them.
            let mut next_idx = vec![0u32; by_frame.frames()];
            let mut block = PointBlock::default();
            let mut write = |block: &mut PointBlock| {
                let rows = block.rows();
                let done = write_in_parallel(w, &rows, |out, _, r| enc.point(out, r));
                block.clear();
                done.map_err(|e| Error::io(&path, e))
            };
            // Blocks of points read in order, each then encoded in parallel.
            let read = cloud.for_each_point(|id, v, track| {
                let start = block.tracks.len();
                let (mut sum, mut seen) = (0.0, 0u64);
                for o in track {
                    if let Some(e) = by_frame.error_of(v, o)? {
                        let idx = &mut next_idx[o.frame as usize];
                        block.tracks.push((o.frame + 1, *idx));
                        *idx += 1;
                        sum += e;
                        seen += 1;
                        // In the tally's order, so its sum is the tally's to the bit.
                        found.observations += 1;
                        found.error_sum += e;
                    }
                }
                block.heads.push(PointHead {
                    id,
                    vertex: *v,
                    error: (seen > 0).then(|| sum / seen as f64),
                    track: start..block.tracks.len(),
                });
                if block.heads.len() == POINTS_PER_BLOCK {
                    write(&mut block)?;
                }
                Ok(())
            });
            match read.and_then(|()| write(&mut block)) {
                Ok(()) => Ok(()),
                Err(e) => {
                    failure = Some(e);
                    Err(std::io::Error::other("points3D not written"))
                }
            }
        });
        match failure {
            Some(e) => Err(e),
            None => res.map(|()| found),
        }
    }

    fn finish_model(&mut self) -> Result<()> {
        let points_file = format!("colmap/sparse/0/{}", self.name("points3D"));
        let cloud = self.handoff.get(&points_file)?;
        let first = self.tally_first(&cloud)?;
        // Two files from two reads of the cloud, at once: at the end of a run the graphs
        // leave both cores to the writers, and each file's reading is sequential.
        let (points, images) = rayon::join(
            || self.write_points3d(&cloud, first.as_ref()),
            || self.write_images(Some((&cloud, first.as_ref()))),
        );
        let tally = points?;
        self.report.set(ColmapReport {
            points: cloud.count,
            observations: tally.observations,
            mean_track_length: tally.mean_track_length(cloud.count),
            mean_reprojection_error_px: tally.mean_error(),
            fused: cloud.fused.as_ref().map(|f| FusedReport {
                pixels: f.observations,
                points: f.points,
                track_lengths: f.track_lengths.clone(),
            }),
        });
        images
    }
}

/// What the points file says of a point.
struct PointRow<'a> {
    id: u64,
    vertex: Vertex,
    /// The mean reprojection error over the track; None without a track.
    error: Option<f64>,
    /// (IMAGE_ID, POINT2D_IDX) of each observation that projects.
    track: &'a [(u32, u32)],
}

/// A [`PointRow`] whose track is a range of its block's tracks.
struct PointHead {
    id: u64,
    vertex: Vertex,
    error: Option<f64>,
    track: std::ops::Range<usize>,
}

/// Points read in order, waiting to be encoded: their tracks in one buffer, so that a
/// point costs no allocation.
#[derive(Default)]
struct PointBlock {
    heads: Vec<PointHead>,
    tracks: Vec<(u32, u32)>,
}

impl PointBlock {
    fn rows(&self) -> Vec<PointRow<'_>> {
        self.heads
            .iter()
            .map(|h| PointRow {
                id: h.id,
                vertex: h.vertex,
                error: h.error,
                track: &self.tracks[h.track.clone()],
            })
            .collect()
    }

    fn clear(&mut self) {
        self.heads.clear();
        self.tracks.clear();
    }
}

/// How many points (or an image's 2D points) are held encoded at once, read in order and
/// encoded in parallel (about 100 and 25 bytes each as text).
const POINTS_PER_BLOCK: usize = 1 << 16;

/// How many items one task encodes.
const ITEMS_PER_TASK: usize = 4096;

/// Writes the bytes of `items`, in order, each made by `encode(out, index, item)` on rayon's
/// threads: at the end of a run the graphs leave every core to the writers, and turning
/// millions of numbers into text is most of the text model's time.
fn write_in_parallel<T: Sync>(
    w: &mut dyn Write,
    items: &[T],
    encode: impl Fn(&mut Vec<u8>, usize, &T) + Sync,
) -> std::io::Result<()> {
    use rayon::prelude::*;
    let parts: Vec<Vec<u8>> = items
        .par_chunks(ITEMS_PER_TASK)
        .enumerate()
        .map(|(c, chunk)| {
            let mut out = Vec::with_capacity(chunk.len() * 32);
            for (k, item) in chunk.iter().enumerate() {
                encode(&mut out, c * ITEMS_PER_TASK + k, item);
            }
            out
        })
        .collect();
    parts.iter().try_for_each(|p| w.write_all(p))
}

/// The most 2D points the images file gathers in memory per read of the cloud (16 bytes
/// each).
const OBSERVATIONS_PER_PASS: u64 = 8 << 20;

/// What the first read of the cloud finds.
#[derive(Default)]
struct Tally {
    /// Observations that project into their image.
    observations: u64,
    error_sum: f64,
    /// By frame index: its observations that project.
    images: Vec<u64>,
}

impl Tally {
    fn per_image(&self, index: usize) -> u64 {
        self.images.get(index).copied().unwrap_or(0)
    }

    /// Observations per point of a cloud of `points`.
    fn mean_track_length(&self, points: u64) -> f64 {
        if points == 0 {
            0.0
        } else {
            self.observations as f64 / points as f64
        }
    }

    fn mean_error(&self) -> f64 {
        if self.observations == 0 {
            0.0
        } else {
            self.error_sum / self.observations as f64
        }
    }
}

/// COLMAP splits an images.txt line at spaces, so whitespace inside a name would corrupt
/// the line; it becomes '_' (said on stderr before the run: [`crate::sources::names`]), in
/// both formats, so that a model names its images the same whichever is written.
pub(crate) fn colmap_name(name: &str) -> String {
    name.chars()
        .map(|c| if c.is_whitespace() { '_' } else { c })
        .collect()
}

impl Sink for Colmap {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        check_frame(f, ctx)?;
        let w2c = Rigid::from_pose(&f.pose, f.index)?.inverse();
        let (k, _) = model_intrinsics(f, ctx);
        let camera = ctx.crop.intrinsics_to_original(&k);
        self.images.insert(
            f.index,
            ImageRecord {
                name: colmap_name(&ctx.image_name),
                w2c,
                camera,
            },
        );
        Ok(())
    }

    fn checkpoint(&mut self, _summary: &RunSummary) -> Result<()> {
        self.write_cameras()?;
        self.write_images(None)
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        self.write_cameras()?;
        let model = self.finish_model();
        if model.is_err() {
            // Still leave the cameras and poses usable without the points.
            let _ = self.write_images(None);
        }
        model
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::super::points::PointCloud;
    use super::super::test_util::{FOCAL, context, frame, pose};
    use super::*;
    use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3};

    /// Data lines of a COLMAP text file after checking its exact comment header.
    fn data_lines<'a>(text: &'a str, header: &[&str]) -> Vec<&'a str> {
        let lines: Vec<&str> = text.split('\n').collect();
        assert_eq!(&lines[..header.len()], header);
        assert_eq!(lines.last(), Some(&""), "file ends with a newline");
        lines[header.len()..lines.len() - 1].to_vec()
    }

    /// A points3D.txt line: id, xyz, rgb, error, track of (image id, point2D index).
    #[derive(Debug)]
    pub(crate) struct Point3d {
        pub xyz: [f32; 3],
        pub error: f64,
        pub track: Vec<(usize, usize)>,
    }

    pub(crate) fn parse_points3d(text: &str) -> Vec<Point3d> {
        let lines: Vec<&str> = text.split('\n').collect();
        assert_eq!(
            lines[..2],
            [
                "# 3D point list with one line of data per point:",
                "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
            ]
        );
        let body: Vec<&str> = lines
            .iter()
            .copied()
            .filter(|l| !l.starts_with('#'))
            .collect();
        assert_eq!(body.last(), Some(&""), "file ends with a newline");
        body[..body.len() - 1]
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let t: Vec<&str> = l.split(' ').collect();
                assert!(t.len() >= 8 && t.len().is_multiple_of(2), "{l}");
                assert_eq!(t[0].parse::<usize>().unwrap(), i + 1);
                let f = |j: usize| t[j].parse::<f32>().unwrap();
                let n = |j: usize| t[j].parse::<usize>().unwrap();
                assert!(t[4..7].iter().all(|c| c.parse::<u8>().is_ok()), "{l}");
                Point3d {
                    xyz: [f(1), f(2), f(3)],
                    error: t[7].parse().unwrap(),
                    track: (8..t.len()).step_by(2).map(|j| (n(j), n(j + 1))).collect(),
                }
            })
            .collect()
    }

    fn c2w_matrix(i: usize) -> Matrix4<f64> {
        let p = pose(i);
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            f64::from(p.q[3]),
            f64::from(p.q[0]),
            f64::from(p.q[1]),
            f64::from(p.q[2]),
        ));
        let mut m = q.to_homogeneous();
        m.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&Vector3::from(p.t.map(f64::from)));
        m
    }

    #[test]
    fn cameras_and_images_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let handoff = CloudHandoff::default();
        let mut c = Colmap::new(
            dir.path().to_path_buf(),
            ColmapFormat::Text,
            handoff.clone(),
        );
        c.begin(&SequenceInfo::default()).unwrap();
        // Out of order on purpose: files list images by id.
        for i in [2, 0, 1] {
            let mut ctx = context(i, 6, 8);
            if i == 1 {
                ctx.image_name = "has space.jpg".into();
            }
            c.frame(&frame(i, 6, 8), &ctx).unwrap();
        }
        // The model needs the finished cloud.
        assert!(c.finish(&RunSummary::default()).is_err());
        empty_cloud(dir.path(), &handoff);
        c.finish(&RunSummary::default()).unwrap();

        let cams = std::fs::read_to_string(dir.path().join("cameras.txt")).unwrap();
        let header = [
            "# Camera list with one line of data per camera:",
            "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
            "# Number of cameras: 3",
        ];
        let cams = data_lines(&cams, &header);
        assert_eq!(cams.len(), 3);
        for (i, l) in cams.iter().enumerate() {
            let t: Vec<&str> = l.split(' ').collect();
            assert_eq!(
                &t[..4],
                &[(i + 1).to_string().as_str(), "PINHOLE", "16", "12"]
            );
            let p: Vec<f64> = t[4..].iter().map(|s| s.parse().unwrap()).collect();
            // Original is twice the model size: focal and principal point double.
            assert_eq!(p, vec![2.0 * FOCAL, 2.0 * FOCAL, 8.0, 6.0]);
        }

        let imgs = std::fs::read_to_string(dir.path().join("images.txt")).unwrap();
        let header = [
            "# Image list with two lines of data per image:",
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
            "#   POINTS2D[] as (X, Y, POINT3D_ID)",
            "# Number of images: 3, mean observations per image: 0",
        ];
        let lines = data_lines(&imgs, &header);
        assert_eq!(lines.len(), 6);
        for (i, pair) in lines.chunks(2).enumerate() {
            assert_eq!(pair[1], "", "empty POINTS2D line");
            let t: Vec<&str> = pair[0].split(' ').collect();
            assert_eq!(t.len(), 10);
            assert_eq!(t[0], (i + 1).to_string());
            assert_eq!(t[8], t[0]);
            let name = if i == 1 {
                "has_space.jpg".to_string()
            } else {
                format!("img_{i:03}.jpg")
            };
            assert_eq!(t[9], name);
            let v: Vec<f64> = t[1..8].iter().map(|s| s.parse().unwrap()).collect();
            assert!(((v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + v[3] * v[3]) - 1.0).abs() < 1e-12);
            assert!(v[0] >= 0.0);
            let q = UnitQuaternion::from_quaternion(Quaternion::new(v[0], v[1], v[2], v[3]));
            let mut w2c = q.to_homogeneous();
            w2c.fixed_view_mut::<3, 1>(0, 3)
                .copy_from(&Vector3::new(v[4], v[5], v[6]));
            // w2c · c2w = I: the written pose is the inverse of the model's camera-to-world.
            let err = (w2c * c2w_matrix(i) - Matrix4::identity()).abs().max();
            assert!(err < 1e-6, "frame {i}: {err}");
        }
    }

    /// A finished cloud with no points.
    fn empty_cloud(dir: &std::path::Path, handoff: &CloudHandoff) {
        let mut pc = PointCloud::new(dir, None, None, None, handoff.clone()).unwrap();
        pc.finish(&RunSummary::default()).unwrap();
    }

    /// The model of `frames` synthetic 6×8 frames; frame 1's camera gets `focal_1` (model
    /// pixels) instead of the points' own focal.
    fn model(dir: &std::path::Path, frames: usize, focal_1: f64) -> (String, String, String) {
        model_in(dir, frames, focal_1, ColmapFormat::Text);
        let read = |n: &str| std::fs::read_to_string(dir.join(n)).unwrap();
        (
            read("cameras.txt"),
            read("images.txt"),
            read("points3D.txt"),
        )
    }

    /// [`model`] in `format`.
    fn model_in(dir: &std::path::Path, frames: usize, focal_1: f64, format: ColmapFormat) {
        model_passes(dir, frames, focal_1, format, None);
    }

    /// [`model_in`], gathering at most `per_pass` 2D points per read of the cloud (with one
    /// of frame 1's points behind its camera); what run.json would say of it comes back.
    fn model_passes(
        dir: &std::path::Path,
        frames: usize,
        focal_1: f64,
        format: ColmapFormat,
        per_pass: Option<u64>,
    ) -> ColmapReport {
        let handoff = CloudHandoff::default();
        let mut pc = PointCloud::new(dir, None, None, None, handoff.clone()).unwrap();
        let mut c = Colmap::new(dir.to_path_buf(), format, handoff);
        for i in 0..frames {
            let (mut f, mut ctx) = (frame(i, 6, 8), context(i, 6, 8));
            if i == 1 {
                ctx.focal = Some(focal_1);
            }
            if let (1, Some(n)) = (i, per_pass) {
                c.per_pass = n;
                // Behind frame 1's camera: a point without a track.
                f.points_world[(2, 3, 2)] = -1.0;
            }
            pc.frame(&f, &ctx).unwrap();
            c.frame(&f, &ctx).unwrap();
        }
        pc.finish(&RunSummary::default()).unwrap();
        c.finish(&RunSummary::default()).unwrap();
        c.report().get().unwrap()
    }

    /// Both formats write the same bytes and figures whether the images' 2D points come from
    /// one read of the cloud (the binary model then tallies while writing its points) or
    /// from one read per image after a tally (a run with more than `per_pass` of them).
    #[test]
    fn the_model_is_the_same_in_one_pass_or_in_batches() {
        for format in [ColmapFormat::Binary, ColmapFormat::Text] {
            let dirs = [(); 2].map(|()| tempfile::tempdir().unwrap());
            let one = model_passes(dirs[0].path(), 3, 2.0 * FOCAL, format, Some(1 << 20));
            let batched = model_passes(dirs[1].path(), 3, 2.0 * FOCAL, format, Some(50));
            assert_eq!(one, batched, "{format:?}");
            assert_eq!(one.observations, 3 * 48 - 1, "{format:?}");
            assert!(one.mean_reprojection_error_px > 0.0);
            for f in FILES {
                let name = format!("{f}.{}", format.encoding().extension());
                let read = |d: &tempfile::TempDir| std::fs::read(d.path().join(&name)).unwrap();
                assert_eq!(read(&dirs[0]), read(&dirs[1]), "{name}");
            }
        }
    }

    /// Every point's track leads to a POINTS2D entry that points back at it, and its ERROR is
    /// the distance between that entry and the point projected through the written camera and
    /// pose (recomputed here from the text files alone).
    fn check_tracks(cams: &str, imgs: &str, p3d: &str) -> (usize, f64) {
        let mut k = BTreeMap::new();
        for l in cams.lines().filter(|l| !l.starts_with('#')) {
            let t: Vec<f64> = l.split(' ').filter_map(|s| s.parse().ok()).collect();
            k.insert(t[0] as usize, [t[3], t[4], t[5], t[6]]);
        }
        let body: Vec<&str> = imgs.lines().filter(|l| !l.starts_with('#')).collect();
        let mut images = BTreeMap::new();
        for pair in body.chunks(2) {
            let t: Vec<f64> = pair[0]
                .split(' ')
                .take(9)
                .map(|s| s.parse().unwrap())
                .collect();
            let q = UnitQuaternion::from_quaternion(Quaternion::new(t[1], t[2], t[3], t[4]));
            let pts: Vec<f64> = pair
                .get(1)
                .unwrap_or(&"")
                .split(' ')
                .filter(|s| !s.is_empty())
                .map(|s| s.parse().unwrap())
                .collect();
            let pts: Vec<[f64; 3]> = pts.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
            images.insert(t[0] as usize, (q, Vector3::new(t[5], t[6], t[7]), pts));
        }
        let points = parse_points3d(p3d);
        let (mut tracked, mut sum) = (0, 0.0);
        for (i, p) in points.iter().enumerate() {
            let Some(&(image, idx)) = p.track.first() else {
                assert_eq!(p.error, -1.0);
                continue;
            };
            assert_eq!(p.track.len(), 1);
            let (q, t, pts) = &images[&image];
            let [x, y, id] = pts[idx];
            assert_eq!(
                id as usize,
                i + 1,
                "POINTS2D entry points back at the point"
            );
            let c = q * Vector3::from(p.xyz.map(f64::from)) + t;
            let [fx, fy, cx, cy] = k[&image];
            let err = (fx * c.x / c.z + cx - x).hypot(fy * c.y / c.z + cy - y);
            assert!(
                (p.error - err).abs() <= 1e-6 * (1.0 + err),
                "point {}: {} vs {err}",
                i + 1,
                p.error
            );
            tracked += 1;
            sum += err;
        }
        let mean = sum / tracked as f64;
        let stated = format!("# Mean reprojection error: {mean} px");
        let line = p3d.lines().nth(3).unwrap();
        let got: f64 = line
            .strip_prefix("# Mean reprojection error: ")
            .and_then(|l| l.strip_suffix(" px"))
            .unwrap()
            .parse()
            .unwrap();
        assert!(
            (got - mean).abs() <= 1e-9 * (1.0 + mean),
            "{line} vs {stated}"
        );
        (tracked, mean)
    }

    #[test]
    fn every_point_has_a_track_and_its_reprojection_error() {
        let dir = tempfile::tempdir().unwrap();
        // A pinhole-consistent scene (the points' own focal): errors vanish.
        let (cams, imgs, p3d) = model(dir.path(), 3, FOCAL);
        let (tracked, mean) = check_tracks(&cams, &imgs, &p3d);
        assert_eq!(tracked, 3 * 48);
        assert!(mean < 1e-4, "{mean}");
        assert!(imgs.contains("mean observations per image: 48\n"), "{imgs}");
        assert!(p3d.contains("mean track length: 1\n"));
        // Frame 1 with a wrong focal: its points are off by a known amount.
        let (cams, imgs, p3d) = model(dir.path(), 3, 2.0 * FOCAL);
        let (tracked, mean) = check_tracks(&cams, &imgs, &p3d);
        assert_eq!(tracked, 3 * 48);
        // A doubled focal moves a pixel twice as far from the centre: the error is the
        // original-image distance of each pixel centre from the principal point, averaged.
        let mut want = 0.0;
        for v in 0..6 {
            for u in 0..8 {
                want += (2.0 * (u as f64 + 0.5) - 8.0).hypot(2.0 * (v as f64 + 0.5) - 6.0);
            }
        }
        want /= 3.0 * 48.0;
        assert!((mean - want).abs() <= 1e-5 * want, "{mean} vs {want}");
    }

    /// A point from a frame the sink never saw is an error naming that frame, in both
    /// formats (the binary model finds it while writing its points, the text one in its
    /// tally), and the cameras and images are still written.
    #[test]
    fn a_point_from_a_frame_without_a_camera_is_an_error() {
        for format in [ColmapFormat::Binary, ColmapFormat::Text] {
            let dir = tempfile::tempdir().unwrap();
            let handoff = CloudHandoff::default();
            let mut pc = PointCloud::new(dir.path(), None, None, None, handoff.clone()).unwrap();
            let mut c = Colmap::new(dir.path().to_path_buf(), format, handoff);
            for i in 0..2 {
                let (f, ctx) = (frame(i, 2, 2), context(i, 2, 2));
                pc.frame(&f, &ctx).unwrap();
                if i == 0 {
                    c.frame(&f, &ctx).unwrap();
                }
            }
            pc.finish(&RunSummary::default()).unwrap();
            let e = c.finish(&RunSummary::default()).unwrap_err().to_string();
            assert!(
                e.contains("frame 1, which has no camera"),
                "{format:?}: {e}"
            );
            let ext = format.encoding().extension();
            for f in ["cameras", "images"] {
                assert!(dir.path().join(format!("{f}.{ext}")).is_file(), "{f}.{ext}");
            }
        }
    }

    #[test]
    fn a_point_behind_its_camera_keeps_no_track() {
        let dir = tempfile::tempdir().unwrap();
        let handoff = CloudHandoff::default();
        let mut pc = PointCloud::new(dir.path(), None, None, None, handoff.clone()).unwrap();
        let mut c = Colmap::new(dir.path().to_path_buf(), ColmapFormat::Text, handoff);
        let mut f = frame(0, 2, 2);
        // Behind frame 0's camera (identity pose): negative z.
        f.points_world[(0, 0, 2)] = -1.0;
        let ctx = context(0, 2, 2);
        pc.frame(&f, &ctx).unwrap();
        c.frame(&f, &ctx).unwrap();
        pc.finish(&RunSummary::default()).unwrap();
        c.finish(&RunSummary::default()).unwrap();
        let read = |n: &str| std::fs::read_to_string(dir.path().join(n)).unwrap();
        let (tracked, _) = check_tracks(
            &read("cameras.txt"),
            &read("images.txt"),
            &read("points3D.txt"),
        );
        assert_eq!(tracked, 3);
        assert!(parse_points3d(&read("points3D.txt"))[0].track.is_empty());
    }

    #[test]
    fn a_model_in_one_format_removes_the_others_files() {
        let dir = tempfile::tempdir().unwrap();
        let names = |ext: &str| FILES.map(|f| dir.path().join(format!("{f}.{ext}")));
        model_in(dir.path(), 2, FOCAL, ColmapFormat::Text);
        assert!(names("txt").iter().all(|p| p.is_file()));
        model_in(dir.path(), 2, FOCAL, ColmapFormat::Binary);
        assert!(names("bin").iter().all(|p| p.is_file()));
        assert!(
            names("txt").iter().all(|p| !p.exists()),
            "stale text model left"
        );
        model_in(dir.path(), 2, FOCAL, ColmapFormat::Text);
        assert!(
            names("bin").iter().all(|p| !p.exists()),
            "stale binary model left"
        );
    }
}
