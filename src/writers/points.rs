//! The point-cloud sink: collects the kept world points of every frame, writes points.ply at
//! finish, and hands the finished cloud to the sinks made from it (COLMAP, GLB, web viewer,
//! preview, nerfstudio), which finish after it (see [`CloudHandoff`]).
//!
//! The points are, in this order: the pixels the filters kept (the frame's keep mask), fused
//! into multi-view tracks when fusion is on ([`crate::fuse`]: one point per track, with
//! every observation), then capped by `max_points`. So the filters decide which pixels take
//! part at all, and `--max-points` caps what the outputs hold, fused or not. Without fusion
//! each kept pixel is a point with one observation, as it comes.
//!
//! Without a cap, points are streamed to a file that already has the final PLY layout (a
//! header of fixed length, then 19-byte records), so memory stays flat and finishing only
//! rewrites the header and renames. Beside it goes a second body: each point's track (a u32
//! count, then per [`Observation`] its frame and pixel, 12 bytes), which COLMAP's tracks
//! need and the PLY does not hold. A crash leaves the previous points.ply alone and orphan
//! `.….tmp` files.
//!
//! With a cap (`max_points`), a uniform random sample without replacement of
//! `min(N, max_points)` of the N points is held in memory (reservoir sampling, Vitter's
//! Algorithm R, driven by SplitMix64 seeded with [`SUBSAMPLE_SEED`]) and written in arrival
//! order. The sample depends only on the sequence of points, so the same run gives the
//! same file.

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use tempfile::NamedTempFile;

use super::intrinsics::model_intrinsics;
use super::ply::{self, RECORD, RESERVED_HEADER, Vertex};
use super::pose::Rigid;
use super::{FrameContext, RunSummary, SequenceInfo, Sink, check_frame};
use crate::fs::atomic::AtomicFile;
use crate::fuse::{Camera, FuseFrame, FuseOptions, FuseStats, FusedPoint, Fuser};
use crate::{Error, FrameResult, Result};

/// Points per write of the tracks still open at finish.
const FINISH_PIECE: u64 = 1 << 16;

/// Seed of the subsampling generator.
pub const SUBSAMPLE_SEED: u64 = 0x5749_4E54_3352_5345; // "WINT3RSE"

/// Where a point was seen: its frame and its pixel centre in the original image's
/// continuous coordinates (the COLMAP convention, see [`super::CropGeometry`]).
pub(crate) use crate::fuse::Obs as Observation;

const OBS_RECORD: usize = 12;

/// A track as the observations body holds it: its length, then each observation.
fn encode_track(track: &[Observation], out: &mut Vec<u8>) {
    out.extend_from_slice(&(track.len() as u32).to_le_bytes());
    for o in track {
        out.extend_from_slice(&o.frame.to_le_bytes());
        out.extend_from_slice(&o.x.to_le_bytes());
        out.extend_from_slice(&o.y.to_le_bytes());
    }
}

fn decode_observation(b: &[u8; OBS_RECORD]) -> Observation {
    let w = |i: usize| [b[i], b[i + 1], b[i + 2], b[i + 3]];
    Observation {
        frame: u32::from_le_bytes(w(0)),
        x: f32::from_le_bytes(w(4)),
        y: f32::from_le_bytes(w(8)),
    }
}

/// At most how many points [`CloudExtent::sample`] holds.
pub(crate) const SAMPLE_POINTS: u64 = 100_000;

/// Where the finished cloud lies.
#[derive(Debug, Default)]
pub(crate) struct CloudExtent {
    /// Every point's box (min, max); None for an empty cloud.
    pub bounds: Option<([f32; 3], [f32; 3])>,
    /// Every k-th point in file order from the first, k = ⌈count / [`SAMPLE_POINTS`]⌉.
    pub sample: Vec<[f32; 3]>,
}

/// The finished cloud on disk: a body with the points.ply layout and the tracks.
/// Temp files are removed when the last holder drops it.
pub(crate) struct FinishedCloud {
    pub count: u64,
    /// The fusion's counts, when the cloud was fused.
    pub fused: Option<FuseStats>,
    /// Read once, when first asked for ([`FinishedCloud::extent`]).
    extent: Mutex<Option<Arc<CloudExtent>>>,
    body: PathBuf,
    obs: PathBuf,
    /// Some when the body is the committed points.ply.
    ply: Option<PathBuf>,
    _temps: Vec<NamedTempFile>,
}

impl FinishedCloud {
    /// The committed points.ply, if it was selected.
    pub fn ply_path(&self) -> Option<&Path> {
        self.ply.as_deref()
    }

    /// The observations of all tracks: the tracks' body holds a count for each point and 12
    /// bytes for each observation.
    pub fn observations(&self) -> Result<u64> {
        let len = std::fs::metadata(&self.obs)
            .map_err(|e| Error::io(&self.obs, e))?
            .len();
        Ok(len.saturating_sub(4 * self.count) / OBS_RECORD as u64)
    }

    /// Every point in file order, with its id (counted from 1) and its track, handed to `visit`
    /// one at a time (one read of both bodies). The track is a buffer reused from point to
    /// point: the COLMAP model reads millions of them, and an allocation each was a fifth of
    /// its time.
    pub fn for_each_point(
        &self,
        mut visit: impl FnMut(u64, &Vertex, &[Observation]) -> Result<()>,
    ) -> Result<()> {
        let mut body = open_at(&self.body, RESERVED_HEADER as u64)?;
        let mut obs = open_at(&self.obs, 0)?;
        let (mut raw, mut track) = (Vec::new(), Vec::new());
        for id in 1..=self.count {
            let mut v = [0u8; RECORD];
            body.read_exact(&mut v)
                .map_err(|e| Error::io(&self.body, e))?;
            let mut n = [0u8; 4];
            obs.read_exact(&mut n)
                .and_then(|()| {
                    raw.resize(u32::from_le_bytes(n) as usize * OBS_RECORD, 0);
                    obs.read_exact(&mut raw)
                })
                .map_err(|e| Error::io(&self.obs, e))?;
            track.clear();
            track.extend(
                raw.as_chunks::<OBS_RECORD>()
                    .0
                    .iter()
                    .map(decode_observation),
            );
            visit(id, &Vertex::decode(&v), &track)?;
        }
        Ok(())
    }

    /// Every point without its track (one read of the PLY body only).
    pub fn vertices(&self) -> Result<impl Iterator<Item = Result<Vertex>> + '_> {
        let mut body = open_at(&self.body, RESERVED_HEADER as u64)?;
        Ok((0..self.count).map(move |_| {
            let mut v = [0u8; RECORD];
            body.read_exact(&mut v)
                .map_err(|e| Error::io(&self.body, e))?;
            Ok(Vertex::decode(&v))
        }))
    }

    /// The box of every point and a strided sample of them, from one read of the PLY body
    /// shared by the sinks that frame the scene (scene.glb, preview.png, view.html), each of
    /// which read the whole cloud for it before. Those sinks finish at once: the first
    /// reads, and any other waits for it rather than read again.
    pub fn extent(&self) -> Result<Arc<CloudExtent>> {
        let mut held = self.extent.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(e) = held.as_ref() {
            return Ok(e.clone());
        }
        let stride = self.count.div_ceil(SAMPLE_POINTS).max(1);
        let mut e = CloudExtent::default();
        for (i, p) in self.vertices()?.enumerate() {
            let xyz = p?.xyz;
            let (lo, hi) = e.bounds.get_or_insert((xyz, xyz));
            for a in 0..3 {
                lo[a] = lo[a].min(xyz[a]);
                hi[a] = hi[a].max(xyz[a]);
            }
            if (i as u64).is_multiple_of(stride) {
                e.sample.push(xyz);
            }
        }
        Ok(held.insert(Arc::new(e)).clone())
    }
}

fn open_at(p: &Path, skip: u64) -> Result<BufReader<File>> {
    let mut f = File::open(p).map_err(|e| Error::io(p, e))?;
    f.seek(SeekFrom::Start(skip)).map_err(|e| Error::io(p, e))?;
    Ok(BufReader::with_capacity(1 << 20, f))
}

/// Passes the finished cloud from [`PointCloud`] to the sinks that finish after it.
#[derive(Clone, Default)]
pub(crate) struct CloudHandoff(Arc<Mutex<Option<Arc<FinishedCloud>>>>);

impl CloudHandoff {
    fn set(&self, cloud: FinishedCloud) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = Some(Arc::new(cloud));
    }

    /// Drops the finished cloud, removing its temp files once no sink holds it.
    pub fn release(&self) {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).take();
    }

    /// The finished cloud; an error naming `what` if the point cloud did not finish (its own
    /// error is reported by the point-cloud sink).
    pub fn get(&self, what: &str) -> Result<Arc<FinishedCloud>> {
        self.0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "{what} not written: the point cloud it is made from did not finish"
                ))
            })
    }
}

/// Writes points.ply (when selected) and hands the cloud on; see the module docs.
pub struct PointCloud {
    ply: Option<PathBuf>,
    dir: PathBuf,
    handoff: CloudHandoff,
    /// None once finished.
    store: Option<Store>,
    /// Some when the points are fused.
    fuser: Option<Fuser>,
    scratch: Vec<u8>,
    obs_scratch: Vec<u8>,
}

/// The streamed PLY-layout body: points.ply-to-be, or a temp file when points.ply is off.
enum Body {
    Ply(AtomicFile),
    Temp(NamedTempFile),
}

impl Body {
    fn file(&mut self) -> &mut File {
        match self {
            Body::Ply(f) => f.file(),
            Body::Temp(f) => f.as_file_mut(),
        }
    }

    fn path(&self) -> &Path {
        match self {
            Body::Ply(f) => f.target(),
            Body::Temp(f) => f.path(),
        }
    }
}

enum Store {
    /// Every point, in a file laid out as the final points.ply, and its track; `obs_len` is
    /// the observations body's length in bytes.
    All {
        body: Body,
        obs: NamedTempFile,
        count: u64,
        obs_len: u64,
    },
    /// A reservoir of at most `cap` points, each with its arrival number.
    Sample {
        cap: usize,
        seen: u64,
        rng: SplitMix64,
        kept: Vec<(u64, Vertex, Vec<Observation>)>,
    },
}

/// Points of one frame call, encoded, before they go to the bodies in one write each.
struct Batch<'a> {
    body: &'a mut Vec<u8>,
    obs: &'a mut Vec<u8>,
    count: u64,
}

impl Store {
    /// Adds a point: encoded into `batch` (all points), or offered to the reservoir.
    fn add(&mut self, batch: &mut Batch, v: Vertex, track: &[Observation]) {
        match self {
            Store::All { .. } => {
                v.encode(batch.body);
                encode_track(track, batch.obs);
                batch.count += 1;
            }
            Store::Sample {
                cap,
                seen,
                rng,
                kept,
            } => {
                if kept.len() < *cap {
                    kept.push((*seen, v, track.to_vec()));
                } else {
                    let j = rng.below(*seen + 1);
                    if let Some(slot) = kept.get_mut(j as usize) {
                        *slot = (*seen, v, track.to_vec());
                    }
                }
                *seen += 1;
            }
        }
    }

    /// Writes a batch to the bodies and empties it; on failure cuts both back to the points
    /// before it, so that the run may carry on without them.
    fn write(&mut self, batch: &mut Batch) -> Result<()> {
        let Store::All {
            body,
            obs,
            count,
            obs_len,
        } = self
        else {
            return Ok(());
        };
        let written = body.file().write_all(batch.body).map_err(|e| (e, true));
        let written = written.and_then(|()| {
            obs.as_file_mut()
                .write_all(batch.obs)
                .map_err(|e| (e, false))
        });
        if let Err((e, in_body)) = written {
            let good = RESERVED_HEADER as u64 + *count * RECORD as u64;
            let b = body.file();
            let _ = b.set_len(good).and_then(|()| b.seek(SeekFrom::Start(good)));
            let o = obs.as_file_mut();
            let _ = o
                .set_len(*obs_len)
                .and_then(|()| o.seek(SeekFrom::Start(*obs_len)));
            let path = if in_body { body.path() } else { obs.path() };
            return Err(Error::io(path, e));
        }
        *count += batch.count;
        *obs_len += batch.obs.len() as u64;
        batch.body.clear();
        batch.obs.clear();
        batch.count = 0;
        Ok(())
    }
}

fn fused_vertex(p: &FusedPoint) -> Vertex {
    Vertex {
        xyz: p.xyz,
        rgb: p.rgb,
        conf: p.conf,
    }
}

/// The frame as the fusion takes it: its camera is the one every output writes (the pose's
/// inverse, the frame's pinhole at model resolution).
fn fuse_frame<'a>(f: &'a FrameResult, ctx: &'a FrameContext) -> Result<FuseFrame<'a>> {
    let w2c = Rigid::from_pose(&f.pose, f.index)?.inverse();
    let (k, _) = model_intrinsics(f, ctx);
    let r = w2c.rotation();
    let index = u32::try_from(f.index).map_err(|_| Error::Frame {
        index: f.index,
        reason: "frame index does not fit the point observations' 32 bits".into(),
    })?;
    Ok(FuseFrame {
        index,
        points_world: f.points_world.view(),
        conf: f.conf.view(),
        colors: ctx.colors.view(),
        keep: ctx.keep.as_ref().map(|k| k.view()),
        camera: Camera {
            r: [0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]),
            t: w2c.translation(),
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        },
        crop: ctx.crop,
    })
}

impl PointCloud {
    /// `ply` is the output path of points.ply (None: not written, the body lives in a temp
    /// file in `dir` until every sink has finished); `handoff` receives the finished cloud.
    /// With `fuse`, the points are fused into tracks (see the module docs).
    pub(crate) fn new(
        dir: &Path,
        ply: Option<PathBuf>,
        max_points: Option<usize>,
        fuse: Option<FuseOptions>,
        handoff: CloudHandoff,
    ) -> Result<PointCloud> {
        let store = match max_points {
            Some(cap) => Store::Sample {
                cap,
                seen: 0,
                rng: SplitMix64(SUBSAMPLE_SEED),
                kept: Vec::new(),
            },
            None => {
                let mut body = Self::body(dir, ply.as_deref())?;
                // A valid empty PLY as placeholder; the real count goes in at finish.
                let path = body.path().to_path_buf();
                body.file()
                    .write_all(&ply::header(0, Some(RESERVED_HEADER)))
                    .map_err(|e| Error::io(&path, e))?;
                let obs = temp_in(dir, "observations")?;
                Store::All {
                    body,
                    obs,
                    count: 0,
                    obs_len: 0,
                }
            }
        };
        Ok(PointCloud {
            ply,
            dir: dir.to_path_buf(),
            handoff,
            store: Some(store),
            fuser: fuse.map(Fuser::new),
            scratch: Vec::new(),
            obs_scratch: Vec::new(),
        })
    }

    fn body(dir: &Path, ply: Option<&Path>) -> Result<Body> {
        Ok(match ply {
            Some(p) => Body::Ply(AtomicFile::create(p)?),
            None => Body::Temp(temp_in(dir, "points.ply")?),
        })
    }

    /// Writes the final header, commits points.ply if selected, and hands the cloud on.
    fn seal(&mut self, mut body: Body, obs: NamedTempFile, count: u64) -> Result<()> {
        let path = body.path().to_path_buf();
        let f = body.file();
        f.seek(SeekFrom::Start(0))
            .and_then(|_| f.write_all(&ply::header(count, Some(RESERVED_HEADER))))
            .map_err(|e| Error::io(&path, e))?;
        let obs_path = obs.path().to_path_buf();
        let fused = self.fuser.as_ref().map(|f| f.stats().clone());
        let cloud = match body {
            Body::Ply(file) => {
                file.commit()?;
                FinishedCloud {
                    count,
                    fused,
                    extent: Mutex::default(),
                    body: path.clone(),
                    obs: obs_path,
                    ply: Some(path),
                    _temps: vec![obs],
                }
            }
            Body::Temp(temp) => FinishedCloud {
                count,
                fused,
                extent: Mutex::default(),
                body: path,
                obs: obs_path,
                ply: None,
                _temps: vec![temp, obs],
            },
        };
        self.handoff.set(cloud);
        Ok(())
    }

    fn finish_sample(&mut self, mut kept: Vec<(u64, Vertex, Vec<Observation>)>) -> Result<()> {
        kept.sort_unstable_by_key(|&(n, ..)| n);
        let count = kept.len() as u64;
        let mut body = Self::body(&self.dir, self.ply.as_deref())?;
        let mut obs = temp_in(&self.dir, "observations")?;
        // Streamed through buffers: the sample is not copied.
        let path = body.path().to_path_buf();
        let opath = obs.path().to_path_buf();
        {
            let mut bw = BufWriter::new(body.file());
            let mut ow = BufWriter::new(obs.as_file_mut());
            bw.write_all(&ply::header(count, Some(RESERVED_HEADER)))
                .map_err(|e| Error::io(&path, e))?;
            let mut rec = Vec::with_capacity(RECORD + OBS_RECORD);
            for (_, v, o) in &kept {
                rec.clear();
                v.encode(&mut rec);
                bw.write_all(&rec).map_err(|e| Error::io(&path, e))?;
                rec.clear();
                encode_track(o, &mut rec);
                ow.write_all(&rec).map_err(|e| Error::io(&opath, e))?;
            }
            bw.flush().map_err(|e| Error::io(&path, e))?;
            ow.flush().map_err(|e| Error::io(&opath, e))?;
        }
        self.seal(body, obs, count)
    }
}

/// `.<stem>.<random>.tmp` in `dir` (the leading dot keeps it out of casual listings), removed
/// when dropped.
fn temp_in(dir: &Path, stem: &str) -> Result<NamedTempFile> {
    tempfile::Builder::new()
        .prefix(&format!(".{stem}."))
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(|e| Error::io(dir, e))
}

/// The frame's kept points in row-major pixel order: inside the keep mask (if any) and with
/// finite coordinates, each with the original-image pixel centre it was seen at.
fn kept_vertices<'a>(
    f: &'a FrameResult,
    ctx: &'a FrameContext,
) -> impl Iterator<Item = (Vertex, Observation)> + 'a {
    let (h, w, _) = f.points_world.dim();
    (0..h)
        .flat_map(move |v| (0..w).map(move |u| (v, u)))
        .filter_map(move |(v, u)| {
            if ctx.keep.as_ref().is_some_and(|k| !k[(v, u)]) {
                return None;
            }
            let p = &f.points_world;
            let xyz = [p[(v, u, 0)], p[(v, u, 1)], p[(v, u, 2)]];
            if !xyz.iter().all(|c| c.is_finite()) {
                return None;
            }
            let c = &ctx.colors;
            let (x, y) = ctx.crop.model_to_original(u as f64 + 0.5, v as f64 + 0.5);
            let vertex = Vertex {
                xyz,
                rgb: [c[(v, u, 0)], c[(v, u, 1)], c[(v, u, 2)]],
                conf: f.conf[(v, u)],
            };
            let obs = Observation {
                frame: f.index as u32,
                x: x as f32,
                y: y as f32,
            };
            Some((vertex, obs))
        })
}

impl Sink for PointCloud {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        check_frame(f, ctx)?;
        if u32::try_from(f.index).is_err() {
            return Err(Error::Frame {
                index: f.index,
                reason: "frame index does not fit the point observations' 32 bits".into(),
            });
        }
        let Some(store) = self.store.as_mut() else {
            return Err(Error::Invalid(format!(
                "point cloud: frame {} arrived after finish",
                f.index
            )));
        };
        self.scratch.clear();
        self.obs_scratch.clear();
        let mut batch = Batch {
            body: &mut self.scratch,
            obs: &mut self.obs_scratch,
            count: 0,
        };
        match self.fuser.as_mut() {
            Some(fuser) => fuser.push(&fuse_frame(f, ctx)?, &mut |p| {
                store.add(&mut batch, fused_vertex(p), &p.track);
                Ok(())
            })?,
            None => {
                for (v, o) in kept_vertices(f, ctx) {
                    store.add(&mut batch, v, &[o]);
                }
            }
        }
        store.write(&mut batch)
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        // The tracks still open come out first.
        if let (Some(fuser), Some(store)) = (self.fuser.as_mut(), self.store.as_mut()) {
            self.scratch.clear();
            self.obs_scratch.clear();
            let mut batch = Batch {
                body: &mut self.scratch,
                obs: &mut self.obs_scratch,
                count: 0,
            };
            // Written in pieces: the frames still held come out at once, several frames'
            // points, and a buffer grown for all of them cost its pages' faults.
            fuser.finish(&mut |p| {
                store.add(&mut batch, fused_vertex(p), &p.track);
                if batch.count == FINISH_PIECE {
                    store.write(&mut batch)?;
                }
                Ok(())
            })?;
            store.write(&mut batch)?;
        }
        match self.store.take() {
            None => Ok(()),
            Some(Store::All {
                body, obs, count, ..
            }) => self.seal(body, obs, count),
            Some(Store::Sample { kept, .. }) => self.finish_sample(kept),
        }
    }
}

/// SplitMix64 (Steele, Lea & Flood 2014): tiny, fast, and fully determined by its seed.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (multiply-shift; the bias is below 2^-64·n, irrelevant here).
    fn below(&mut self, n: u64) -> u64 {
        ((u128::from(self.next()) * u128::from(n)) >> 64) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::super::ply::tests::parse;
    use super::super::test_util::{context, frame};
    use super::*;
    use std::fs;

    /// Runs `frames` synthetic 3×4 frames through a point cloud; the handoff holds the result.
    fn run(dir: &Path, ply: bool, cap: Option<usize>, frames: usize) -> CloudHandoff {
        let ply = ply.then(|| dir.join("points.ply"));
        let handoff = CloudHandoff::default();
        let mut pc = PointCloud::new(dir, ply, cap, None, handoff.clone()).unwrap();
        pc.begin(&SequenceInfo::default()).unwrap();
        for i in 0..frames {
            pc.frame(&frame(i, 3, 4), &context(i, 3, 4)).unwrap();
        }
        pc.finish(&RunSummary::default()).unwrap();
        handoff
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    fn handed(h: &CloudHandoff) -> Vec<(Vertex, Observation)> {
        let cloud = h.get("test").unwrap();
        let mut got = Vec::new();
        cloud
            .for_each_point(|id, v, track| {
                assert_eq!(id, got.len() as u64 + 1, "ids count from 1");
                assert_eq!(track.len(), 1, "unfused: one observation a point");
                got.push((*v, track[0]));
                Ok(())
            })
            .unwrap();
        assert_eq!(got.len() as u64, cloud.count);
        assert!(cloud.fused.is_none());
        got
    }

    /// Each observation names the frame and original-image pixel centre its point came from
    /// (test_util's original image is twice the model's size).
    fn assert_observed_where_seen(points: &[(Vertex, Observation)]) {
        for (v, o) in points {
            let (u, r) = ((o.x / 2.0 - 0.5) as usize, (o.y / 2.0 - 0.5) as usize);
            assert_eq!((o.x, o.y), (2.0 * u as f32 + 1.0, 2.0 * r as f32 + 1.0));
            let f = frame(o.frame as usize, 3, 4);
            let want = [0, 1, 2].map(|c| f.points_world[(r, u, c)]);
            assert_eq!(v.xyz, want, "{o:?}");
        }
    }

    #[test]
    fn all_points_in_order_with_colours_confidence_and_observations() {
        let dir = tempfile::tempdir().unwrap();
        let h = run(dir.path(), true, None, 2);
        let got = parse(&fs::read(dir.path().join("points.ply")).unwrap());
        assert_eq!(got.len(), 24);
        let (f1, c1) = (frame(1, 3, 4), context(1, 3, 4));
        let v = got[12 + 4 + 2]; // frame 1, row 1, column 2
        assert_eq!(v.xyz, [0, 1, 2].map(|c| f1.points_world[(1, 2, c)]));
        assert_eq!(v.rgb, [0, 1, 2].map(|c| c1.colors[(1, 2, c)]));
        assert_eq!(v.conf, f1.conf[(1, 2)]);
        let cloud = handed(&h);
        assert_eq!(cloud.iter().map(|p| p.0).collect::<Vec<_>>(), got);
        let o = cloud[12 + 4 + 2].1;
        assert_eq!((o.frame, o.x, o.y), (1, 5.0, 3.0));
        assert_observed_where_seen(&cloud);
        assert_eq!(
            h.get("test").unwrap().ply_path(),
            Some(dir.path().join("points.ply").as_path())
        );
        // Only the observations' temp file besides points.ply, and none once released.
        assert_eq!(names(dir.path()).len(), 2);
        drop(h);
        assert_eq!(names(dir.path()), ["points.ply"]);
    }

    #[test]
    fn keep_mask_and_non_finite_points_are_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let ply = Some(dir.path().join("points.ply"));
        let mut pc = PointCloud::new(dir.path(), ply, None, None, CloudHandoff::default()).unwrap();
        let mut f = frame(0, 3, 4);
        f.points_world[(0, 0, 1)] = f32::NAN;
        let mut ctx = context(0, 3, 4);
        let mut keep = ndarray::Array2::from_elem((3, 4), true);
        keep[(2, 3)] = false;
        ctx.keep = Some(keep);
        pc.frame(&f, &ctx).unwrap();
        pc.finish(&RunSummary::default()).unwrap();
        let got = parse(&fs::read(dir.path().join("points.ply")).unwrap());
        assert_eq!(got.len(), 10);
        assert_eq!(got[0].xyz[0], f.points_world[(0, 1, 0)]);
    }

    #[test]
    fn capped_sample_is_exact_deterministic_and_shared() {
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let ha = run(a.path(), true, Some(10), 3);
        run(b.path(), true, Some(10), 3);
        let pa = fs::read(a.path().join("points.ply")).unwrap();
        assert_eq!(pa, fs::read(b.path().join("points.ply")).unwrap());
        let sample = parse(&pa);
        assert_eq!(sample.len(), 10);
        // A subset of all points, in arrival order.
        let full = tempfile::tempdir().unwrap();
        run(full.path(), true, None, 3);
        let all = parse(&fs::read(full.path().join("points.ply")).unwrap());
        let mut pos = sample
            .iter()
            .map(|s| all.iter().position(|x| x == s).unwrap())
            .collect::<Vec<_>>();
        assert!(pos.windows(2).all(|w| w[0] < w[1]), "{pos:?}");
        pos.dedup();
        assert_eq!(pos.len(), 10);
        let handed_sample = handed(&ha);
        assert_eq!(
            handed_sample.iter().map(|p| p.0).collect::<Vec<_>>(),
            sample
        );
        assert_observed_where_seen(&handed_sample);
        // A cap above the count keeps everything.
        let big = tempfile::tempdir().unwrap();
        run(big.path(), true, Some(1000), 3);
        assert_eq!(
            parse(&fs::read(big.path().join("points.ply")).unwrap()),
            all
        );
    }

    #[test]
    fn without_ply_the_cloud_lives_in_temp_files_until_released() {
        for cap in [None, Some(5)] {
            let dir = tempfile::tempdir().unwrap();
            let h = run(dir.path(), false, cap, 2);
            assert_eq!(h.get("test").unwrap().ply_path(), None);
            let points = handed(&h);
            assert_eq!(points.len(), cap.unwrap_or(24));
            assert_observed_where_seen(&points);
            assert!(names(dir.path()).iter().all(|n| n.ends_with(".tmp")));
            drop(h);
            assert!(names(dir.path()).is_empty(), "{cap:?}");
        }
    }

    #[test]
    fn unfinished_cloud_is_an_error_naming_the_output_and_leaves_no_files() {
        let other = tempfile::tempdir().unwrap();
        let h = CloudHandoff::default();
        {
            let ply = Some(other.path().join("points.ply"));
            let mut pc = PointCloud::new(other.path(), ply, None, None, h.clone()).unwrap();
            pc.frame(&frame(0, 3, 4), &context(0, 3, 4)).unwrap();
        }
        assert!(names(other.path()).is_empty());
        let err = h.get("scene.glb").err().unwrap().to_string();
        assert!(err.contains("scene.glb"), "{err}");
    }

    #[test]
    fn splitmix_is_stable() {
        // Reference values of SplitMix64 from seed 0 (as in Vigna's splitmix64.c).
        let mut r = SplitMix64(0);
        assert_eq!(r.next(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next(), 0x6E78_9E6A_A1B9_65F4);
    }
}
