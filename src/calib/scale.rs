//! Metric scale (`reconstruct --scale-distance`, `--scale-to`): a similarity that puts the
//! run's world in metres, found from two cameras a known distance apart or by Umeyama's Sim(3)
//! against a reference trajectory (the same association and fit as `wint3r eval`), and applied
//! to every frame before any output sees it.
//!
//! The similarity is known only once the frames that define it are final, so the frames before
//! that wait (`Rescaler`): their maps in an unnamed temporary file in the output folder (it
//! vanishes with the process), the rest in memory. With `--scale-distance I,J` the frames up to
//! the later of I and J wait, the ones after pass straight through; with `--scale-to` every
//! frame waits for the end of the sequence.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix4, Quaternion, UnitQuaternion, Vector3};
use ndarray::{Array2, Array3};

use crate::engine::geometry::transform_points;
use crate::eval::associate::associate;
use crate::eval::gt::read_tum;
use crate::eval::trajectory::{Similarity, umeyama};
use crate::writers::FrameContext;
use crate::{Error, FrameResult, Pose, Result};

/// How the scale is found.
#[derive(Clone, Debug, PartialEq)]
pub enum ScaleSpec {
    /// Frames `i` and `j` (indices as cameras.json numbers them) have their camera centres
    /// `metres` apart.
    Distance { i: usize, j: usize, metres: f64 },
    /// A TUM trajectory in metres, matched to the frames by timestamp (the frame's time, else
    /// its index: trajectory.tum's first column) within `max_time_diff` seconds.
    Reference {
        path: PathBuf,
        poses: Vec<(f64, Matrix4<f64>)>,
        /// Also move the world onto the reference's (rotation and translation of the fit),
        /// else only scale it (frame 0 stays at the origin).
        align: bool,
        max_time_diff: f64,
    },
}

impl ScaleSpec {
    /// `--scale-distance I,J,METRES`.
    pub fn distance(value: &str) -> Result<ScaleSpec> {
        let bad = |why: String| Error::Invalid(format!("--scale-distance {value}: {why}"));
        let parts: Vec<&str> = value.split(',').map(str::trim).collect();
        if parts.len() != 3 {
            return Err(bad(format!(
                "{} values, expected I,J,METRES (two frame indices and their cameras' distance)",
                parts.len()
            )));
        }
        let index = |s: &str| {
            s.parse::<usize>()
                .map_err(|_| bad(format!("{s:?} is not a frame index (0, 1, 2, …)")))
        };
        let (i, j) = (index(parts[0])?, index(parts[1])?);
        let metres: f64 = parts[2]
            .parse()
            .map_err(|_| bad(format!("{:?} is not a distance", parts[2])))?;
        if !(metres.is_finite() && metres > 0.0) {
            return Err(bad(format!("distance {metres} must be finite and above 0")));
        }
        if i == j {
            return Err(bad(format!(
                "I and J are both frame {i}: two frames are needed"
            )));
        }
        Ok(ScaleSpec::Distance { i, j, metres })
    }

    /// `--scale-to REF.tum`: reads the reference now, so that a bad file stops the run before
    /// the model is opened.
    pub fn reference(path: &Path, align: bool, max_time_diff: f64) -> Result<ScaleSpec> {
        if !(max_time_diff.is_finite() && max_time_diff > 0.0) {
            return Err(Error::Invalid(format!(
                "--scale-max-time-diff {max_time_diff}: must be above 0"
            )));
        }
        let poses = read_tum(path).map_err(|e| match e {
            Error::Invalid(m) => Error::Invalid(format!("--scale-to: {m}")),
            e => e,
        })?;
        Ok(ScaleSpec::Reference {
            path: path.to_path_buf(),
            poses,
            align,
            max_time_diff,
        })
    }

    /// Refuses frame indices beyond a sequence of `frames` frames, when that is known before.
    pub fn check_frames(&self, frames: usize) -> Result<()> {
        if let ScaleSpec::Distance { i, j, metres } = *self
            && i.max(j) >= frames
        {
            return Err(Error::Invalid(format!(
                "--scale-distance {i},{j},{metres}: frame {} is out of range: the input has \
                 {frames} frames (0 to {})",
                i.max(j),
                frames.saturating_sub(1)
            )));
        }
        Ok(())
    }
}

/// What run.json records of the scale.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ScaleRecord {
    /// "distance" or "reference_sim3".
    pub method: &'static str,
    /// Metres per unit of the model's world.
    pub scale: f64,
    /// Metres: for a distance, |distance of I and J after scaling − METRES| (rounding only);
    /// for a reference, the RMS position error of the matched frames under the fitted Sim(3).
    pub residual_m: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<[usize; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub metres: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference: Option<String>,
    /// Frames matched to a reference timestamp.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub matched: Option<usize>,
    /// Whether the world was also moved onto the reference's (`--align-to-reference`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub moved_world: Option<bool>,
    /// The fit's rotation (row-major) and translation, reference world from the model's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rotation: Option<[[f64; 3]; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub translation: Option<[f64; 3]>,
}

/// A frame moved by `sim`: local points scaled, pose rotated and its centre mapped, world
/// points made again from the two (so that they agree exactly, as the stream's do).
pub fn apply(sim: &Similarity, mut f: FrameResult, rotate: bool) -> Result<FrameResult> {
    let s = sim.scale as f32;
    f.points_local.mapv_inplace(|x| x * s);
    let t = sim.apply(&Vector3::from(f.pose.t.map(f64::from)));
    let q = if rotate {
        let [x, y, z, w] = f.pose.q.map(f64::from);
        let r = UnitQuaternion::from_matrix(&sim.rotation)
            * UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        [r.i as f32, r.j as f32, r.k as f32, r.w as f32]
    } else {
        f.pose.q
    };
    f.pose = Pose {
        t: [t.x as f32, t.y as f32, t.z as f32],
        q,
    };
    f.points_world = transform_points(&f.pose, f.points_local.view())?;
    Ok(f)
}

/// Holds the frames until the similarity is known, then hands them on moved by it.
pub(crate) struct Rescaler {
    spec: ScaleSpec,
    dir: PathBuf,
    spill: Option<File>,
    held: Vec<Held>,
    /// Camera centre and time of every frame seen, by index.
    seen: BTreeMap<usize, (Vector3<f64>, f64)>,
    sim: Option<Similarity>,
    record: Option<ScaleRecord>,
}

/// A waiting frame: its small parts here, its maps in the spill file.
struct Held {
    frame: FrameResult,
    ctx: FrameContext,
    offset: u64,
    keep: bool,
    original: Option<(u32, u32)>,
}

impl Rescaler {
    /// `dir`: where the waiting frames' maps go (the output folder).
    pub fn new(spec: ScaleSpec, dir: &Path) -> Rescaler {
        Rescaler {
            spec,
            dir: dir.to_path_buf(),
            spill: None,
            held: Vec::new(),
            seen: BTreeMap::new(),
            sim: None,
            record: None,
        }
    }

    pub fn record(&self) -> Option<&ScaleRecord> {
        self.record.as_ref()
    }

    fn rotate(&self) -> bool {
        matches!(self.spec, ScaleSpec::Reference { align: true, .. })
    }

    /// Takes a final frame; returns the frames ready to write (moved), in order, read back
    /// one at a time as the caller takes them.
    pub fn push(&mut self, f: FrameResult, ctx: FrameContext) -> Result<Release> {
        if let Some(sim) = self.sim {
            let ready = (apply(&sim, f, self.rotate())?, ctx);
            return Ok(Release {
                ready: Some(ready),
                ..Release::empty(&self.dir)
            });
        }
        let centre = Vector3::from(f.pose.t.map(f64::from));
        let time = ctx.timestamp.unwrap_or(f.index as f64);
        self.seen.insert(f.index, (centre, time));
        self.hold(f, ctx)?;
        if let ScaleSpec::Distance { i, j, metres } = self.spec
            && let (Some(a), Some(b)) = (self.seen.get(&i), self.seen.get(&j))
        {
            let d = (a.0 - b.0).norm();
            if !(d.is_finite() && d > 1e-12) {
                return Err(Error::Invalid(format!(
                    "--scale-distance {i},{j},{metres}: the cameras of frames {i} and {j} are at \
                     the same place in the reconstruction (distance {d}): no scale to find; \
                     choose two frames the camera moved between"
                )));
            }
            let scale = metres / d;
            let sim = Similarity {
                scale,
                rotation: Matrix3::identity(),
                translation: Vector3::zeros(),
            };
            self.sim = Some(sim);
            // The centres as the outputs hold them (f32).
            let pos = |c: &Vector3<f64>| (scale * c).map(|x| f64::from(x as f32));
            let (a, b) = (pos(&a.0), pos(&b.0));
            self.record = Some(ScaleRecord {
                method: "distance",
                scale,
                residual_m: ((a - b).norm() - metres).abs(),
                frames: Some([i, j]),
                metres: Some(metres),
                reference: None,
                matched: None,
                moved_world: None,
                rotation: None,
                translation: None,
            });
            return Ok(self.release());
        }
        Ok(Release::empty(&self.dir))
    }

    /// At the end of the sequence: the waiting frames, moved where the similarity can be
    /// found, else as they are with the reason it cannot (the run then fails, its frames
    /// written in the model's units).
    pub fn finish(&mut self) -> (Release, Option<Error>) {
        let mut failed = None;
        if self.sim.is_none() && !self.held.is_empty() {
            match self.fit() {
                Ok((sim, record)) => {
                    self.sim = Some(sim);
                    self.record = Some(record);
                }
                Err(e) => failed = Some(e),
            }
        }
        (self.release(), failed)
    }

    fn fit(&self) -> Result<(Similarity, ScaleRecord)> {
        match &self.spec {
            ScaleSpec::Distance { i, j, metres } => {
                let n = self.seen.len();
                let missing = if self.seen.contains_key(i) { j } else { i };
                Err(Error::Invalid(format!(
                    "--scale-distance {i},{j},{metres}: frame {missing} is out of range: the run \
                     has {n} frames (0 to {}); its outputs are in the model's units",
                    n.saturating_sub(1)
                )))
            }
            ScaleSpec::Reference {
                path,
                poses,
                align,
                max_time_diff,
            } => {
                let frames: Vec<(&usize, &(Vector3<f64>, f64))> = self.seen.iter().collect();
                let times: Vec<f64> = frames.iter().map(|(_, (_, t))| *t).collect();
                let ref_times: Vec<f64> = poses.iter().map(|p| p.0).collect();
                let pairs = associate(&times, &ref_times, *max_time_diff);
                let what = format!("--scale-to {}", path.display());
                if pairs.len() < 3 {
                    return Err(Error::Invalid(format!(
                        "{what}: {} of the run's {} frames matched a reference timestamp within \
                         {max_time_diff} s, at least 3 are needed (a frame's timestamp is its \
                         time, else its index, as in trajectory.tum; --scale-max-time-diff \
                         widens the match); its outputs are in the model's units",
                        pairs.len(),
                        frames.len()
                    )));
                }
                let src: Vec<Vector3<f64>> = pairs.iter().map(|&(a, _)| frames[a].1.0).collect();
                let dst: Vec<Vector3<f64>> = pairs
                    .iter()
                    .map(|&(_, b)| poses[b].1.fixed_view::<3, 1>(0, 3).into_owned())
                    .collect();
                let sim = umeyama(&src, &dst, true).map_err(|e| {
                    Error::Invalid(format!("{what}: {e}; its outputs are in the model's units"))
                })?;
                let residual = (src
                    .iter()
                    .zip(&dst)
                    .map(|(s, d)| (sim.apply(s) - d).norm_squared())
                    .sum::<f64>()
                    / src.len() as f64)
                    .sqrt();
                let r = sim.rotation;
                let record = ScaleRecord {
                    method: "reference_sim3",
                    scale: sim.scale,
                    residual_m: residual,
                    frames: None,
                    metres: None,
                    reference: Some(path.display().to_string()),
                    matched: Some(pairs.len()),
                    moved_world: Some(*align),
                    rotation: Some([
                        [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                        [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                        [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
                    ]),
                    translation: Some([sim.translation.x, sim.translation.y, sim.translation.z]),
                };
                let applied = if *align {
                    sim
                } else {
                    Similarity {
                        scale: sim.scale,
                        rotation: Matrix3::identity(),
                        translation: Vector3::zeros(),
                    }
                };
                Ok((applied, record))
            }
        }
    }

    fn spill_error(&self, e: std::io::Error) -> Error {
        Error::io(&self.dir, e)
    }

    fn hold(&mut self, mut frame: FrameResult, mut ctx: FrameContext) -> Result<()> {
        if self.spill.is_none() {
            let file = tempfile::tempfile_in(&self.dir).map_err(|e| self.spill_error(e))?;
            self.spill = Some(file);
        }
        let mut bytes = Vec::new();
        bytes.extend(frame.points_local.iter().flat_map(|x| x.to_le_bytes()));
        bytes.extend(frame.conf.iter().flat_map(|x| x.to_le_bytes()));
        bytes.extend(ctx.colors.iter());
        let keep = ctx.keep.take();
        if let Some(k) = &keep {
            bytes.extend(k.iter().map(|&b| u8::from(b)));
        }
        let original = ctx.original.take();
        if let Some(img) = &original {
            bytes.extend_from_slice(img.as_raw());
        }
        let file = self.spill.as_mut().expect("made above");
        let offset = file
            .seek(SeekFrom::End(0))
            .and_then(|at| file.write_all(&bytes).map(|()| at));
        let offset = offset.map_err(|e| self.spill_error(e))?;
        // The shapes stay; the memory goes.
        let (h, w, _) = frame.points_local.dim();
        frame.points_local = Array3::zeros((h, w, 0));
        frame.points_world = Array3::zeros((0, 0, 0));
        frame.conf = Array2::zeros((h, 0));
        let (ch, cw, _) = ctx.colors.dim();
        ctx.colors = Array3::zeros((ch, cw, 0));
        self.held.push(Held {
            frame,
            ctx,
            offset,
            keep: keep.is_some(),
            original: original.map(|i| i.dimensions()),
        });
        Ok(())
    }

    /// The waiting frames, to be read back one at a time, moved by the similarity if it is
    /// known.
    fn release(&mut self) -> Release {
        Release {
            held: std::mem::take(&mut self.held).into_iter(),
            spill: self.spill.take(),
            dir: self.dir.clone(),
            sim: self.sim,
            rotate: self.rotate(),
            ready: None,
        }
    }
}

/// Frames on their way to the writers: read back from the spill file one at a time, so that
/// a sequence's worth of frames is never in memory at once.
pub(crate) struct Release {
    held: std::vec::IntoIter<Held>,
    spill: Option<File>,
    dir: PathBuf,
    sim: Option<Similarity>,
    rotate: bool,
    /// A frame that never waited.
    ready: Option<(FrameResult, FrameContext)>,
}

impl Release {
    fn empty(dir: &Path) -> Release {
        Release {
            held: Vec::new().into_iter(),
            spill: None,
            dir: dir.to_path_buf(),
            sim: None,
            rotate: false,
            ready: None,
        }
    }

    fn restore(&mut self, h: Held) -> Result<(FrameResult, FrameContext)> {
        let Held {
            mut frame,
            mut ctx,
            offset,
            keep,
            original,
        } = h;
        let (ph, pw, _) = frame.points_local.dim();
        let (ch, cw, _) = ctx.colors.dim();
        let n = ph * pw;
        let len = n * 16 + ch * cw * 3 + if keep { n } else { 0 };
        let len = len + original.map_or(0, |(w, h)| w as usize * h as usize * 3);
        let mut bytes = vec![0u8; len];
        let file = self.spill.as_mut().expect("a held frame has a spill file");
        let read = file
            .seek(SeekFrom::Start(offset))
            .and_then(|_| file.read_exact(&mut bytes));
        read.map_err(|e| Error::io(&self.dir, e))?;
        let floats = |b: &[u8]| -> Vec<f32> {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        let (local, rest) = bytes.split_at(n * 12);
        let (conf, rest) = rest.split_at(n * 4);
        let (colors, rest) = rest.split_at(ch * cw * 3);
        let shape = |e| Error::Invalid(format!("scale: held frame {}: {e}", frame.index));
        frame.points_local = Array3::from_shape_vec((ph, pw, 3), floats(local)).map_err(shape)?;
        frame.conf = Array2::from_shape_vec((ph, pw), floats(conf)).map_err(shape)?;
        frame.points_world = transform_points(&frame.pose, frame.points_local.view())?;
        ctx.colors = Array3::from_shape_vec((ch, cw, 3), colors.to_vec()).map_err(shape)?;
        let rest = if keep {
            let (k, rest) = rest.split_at(n);
            let k = k.iter().map(|&b| b != 0).collect();
            ctx.keep = Some(Array2::from_shape_vec((ph, pw), k).map_err(shape)?);
            rest
        } else {
            rest
        };
        if let Some((w, h)) = original {
            ctx.original = image::RgbImage::from_raw(w, h, rest.to_vec());
        }
        Ok((frame, ctx))
    }
}

impl Iterator for Release {
    type Item = Result<(FrameResult, FrameContext)>;

    fn next(&mut self) -> Option<Self::Item> {
        if let Some(r) = self.ready.take() {
            return Some(Ok(r));
        }
        let h = self.held.next()?;
        let frame = self.restore(h).and_then(|(f, ctx)| match &self.sim {
            Some(sim) => Ok((apply(sim, f, self.rotate)?, ctx)),
            None => Ok((f, ctx)),
        });
        Some(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::writers::CropGeometry;

    fn frame(index: usize, t: [f32; 3]) -> (FrameResult, FrameContext) {
        let local = Array3::from_shape_fn((3, 4, 3), |(v, u, c)| (v * 10 + u + c) as f32 * 0.1);
        let pose = Pose {
            t,
            q: [0.1, -0.2, 0.05, 0.97],
        };
        let f = FrameResult {
            index,
            points_world: transform_points(&pose, local.view()).unwrap(),
            conf: Array2::from_elem((3, 4), 1.5 + index as f32),
            points_local: local,
            pose,
            point_slot: crate::Slot {
                window: 0,
                position: index,
            },
            pose_slot: crate::Slot {
                window: 0,
                position: index,
            },
            tag: (),
        };
        let mut ctx = FrameContext::new(
            format!("{index}.png"),
            CropGeometry::identity(4, 3),
            Array3::from_elem((3, 4, 3), index as u8),
        );
        ctx.keep = Some(Array2::from_shape_fn((3, 4), |(v, u)| {
            (u + v + index).is_multiple_of(2)
        }));
        (f, ctx)
    }

    fn all(r: Release) -> Vec<(FrameResult, FrameContext)> {
        r.collect::<Result<Vec<_>>>().unwrap()
    }

    #[test]
    fn distance_values_are_refused_by_name() {
        for (v, needle) in [
            ("1,2", "2 values, expected I,J,METRES"),
            ("1,x,3", "\"x\" is not a frame index"),
            ("-1,2,3", "\"-1\" is not a frame index"),
            ("1,2,0", "distance 0 must be finite and above 0"),
            ("1,2,-3", "distance -3 must be"),
            ("1,2,inf", "distance inf must be"),
            ("1,2,m", "\"m\" is not a distance"),
            ("4,4,1", "I and J are both frame 4"),
        ] {
            let e = ScaleSpec::distance(v).unwrap_err().to_string();
            assert!(e.contains(&format!("--scale-distance {v}: ")), "{e}");
            assert!(e.contains(needle), "{v}: {e}");
        }
        let s = ScaleSpec::distance("0,7,2.5").unwrap();
        s.check_frames(8).unwrap();
        let e = s.check_frames(5).unwrap_err().to_string();
        assert!(
            e.contains("frame 7 is out of range: the input has 5 frames (0 to 4)"),
            "{e}"
        );
    }

    #[test]
    fn held_frames_come_back_whole_and_scaled() {
        let dir = tempfile::tempdir().unwrap();
        let spec = ScaleSpec::distance("2,0,3").unwrap();
        let mut r = Rescaler::new(spec, dir.path());
        let frames: Vec<_> = (0..4)
            .map(|i| frame(i, [i as f32 * 0.5, 0.0, 0.0]))
            .collect();
        for f in &frames[..2] {
            assert!(all(r.push(f.0.clone(), f.1.clone()).unwrap()).is_empty());
        }
        // Frames 0 and 2 are 1.0 apart: scale 3, and the first three come out together.
        let out = all(r.push(frames[2].0.clone(), frames[2].1.clone()).unwrap());
        assert_eq!(out.len(), 3);
        let rec = r.record().unwrap();
        assert_eq!((rec.method, rec.scale), ("distance", 3.0));
        assert!(rec.residual_m < 1e-6, "{rec:?}");
        let later = all(r.push(frames[3].0.clone(), frames[3].1.clone()).unwrap());
        assert_eq!(later.len(), 1);
        for ((f, ctx), (f0, ctx0)) in out.iter().chain(&later).zip(&frames) {
            assert_eq!(f.index, f0.index);
            assert_eq!(ctx.colors, ctx0.colors);
            assert_eq!(ctx.keep, ctx0.keep);
            assert_eq!(f.conf, f0.conf);
            assert_eq!(f.points_local, f0.points_local.mapv(|x| x * 3.0));
            assert_eq!(f.pose.q, f0.pose.q);
            for (a, b) in f.points_world.iter().zip(f0.points_world.iter()) {
                assert!((a - 3.0 * b).abs() < 1e-5, "{a} {b}");
            }
        }
        let (rest, err) = r.finish();
        assert!(all(rest).is_empty() && err.is_none());
    }

    #[test]
    fn a_missing_or_coincident_frame_is_named_and_the_frames_kept() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = Rescaler::new(ScaleSpec::distance("0,5,1").unwrap(), dir.path());
        for i in 0..3 {
            let (f, c) = frame(i, [i as f32, 0.0, 0.0]);
            assert!(all(r.push(f, c).unwrap()).is_empty());
        }
        let (rest, err) = r.finish();
        assert_eq!(all(rest).len(), 3);
        let e = err.unwrap().to_string();
        assert!(
            e.contains("frame 5 is out of range: the run has 3 frames (0 to 2)"),
            "{e}"
        );

        let mut r = Rescaler::new(ScaleSpec::distance("0,1,1").unwrap(), dir.path());
        let (f, c) = frame(0, [1.0, 2.0, 3.0]);
        assert!(all(r.push(f, c).unwrap()).is_empty());
        let (f, c) = frame(1, [1.0, 2.0, 3.0]);
        let e = r.push(f, c).err().unwrap().to_string();
        assert!(e.contains("frames 0 and 1 are at the same place"), "{e}");
        assert_eq!(all(r.finish().0).len(), 2);
    }

    #[test]
    fn a_reference_that_is_a_similarity_of_the_run_is_recovered() {
        let dir = tempfile::tempdir().unwrap();
        let centres: Vec<[f32; 3]> = (0..6)
            .map(|i| {
                let a = i as f32 * 0.7;
                [a.cos(), 0.3 * a, a.sin()]
            })
            .collect();
        let rot = nalgebra::Rotation3::from_euler_angles(0.3, -0.5, 1.1);
        let (s, t) = (2.5, Vector3::new(1.0, -2.0, 0.5));
        let poses: Vec<(f64, Matrix4<f64>)> = centres
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let c = Vector3::from(c.map(f64::from));
                let mut m = Matrix4::identity();
                m.fixed_view_mut::<3, 1>(0, 3)
                    .copy_from(&(s * (rot * c) + t));
                (i as f64 + 0.005, m)
            })
            .collect();
        for align in [false, true] {
            let spec = ScaleSpec::Reference {
                path: "ref.tum".into(),
                poses: poses.clone(),
                align,
                max_time_diff: 0.02,
            };
            let mut r = Rescaler::new(spec, dir.path());
            for (i, c) in centres.iter().enumerate() {
                let (f, ctx) = frame(i, *c);
                assert!(all(r.push(f, ctx).unwrap()).is_empty());
            }
            let (out, err) = r.finish();
            let out = all(out);
            assert!(err.is_none(), "{err:?}");
            let rec = r.record().unwrap();
            assert!((rec.scale - s).abs() < 1e-5, "{rec:?}");
            assert!(rec.residual_m < 1e-5, "{rec:?}");
            assert_eq!(rec.matched, Some(6));
            for ((f, _), (_, m)) in out.iter().zip(&poses) {
                let c = Vector3::from(f.pose.t.map(f64::from));
                if align {
                    assert!((c - m.fixed_view::<3, 1>(0, 3)).norm() < 1e-4, "{c}");
                } else {
                    let want = s * Vector3::from(centres[f.index].map(f64::from));
                    assert!((c - want).norm() < 1e-5, "{c}");
                }
            }
        }
        // Too few matches are named.
        let spec = ScaleSpec::Reference {
            path: "ref.tum".into(),
            poses: poses[..2].to_vec(),
            align: false,
            max_time_diff: 0.02,
        };
        let mut r = Rescaler::new(spec, dir.path());
        for (i, c) in centres.iter().enumerate() {
            let (f, ctx) = frame(i, *c);
            assert!(all(r.push(f, ctx).unwrap()).is_empty());
        }
        let (out, err) = r.finish();
        assert_eq!(all(out).len(), 6);
        let e = err.unwrap().to_string();
        assert!(e.contains("2 of the run's 6 frames matched"), "{e}");
        assert!(e.contains("at least 3 are needed"), "{e}");
    }
}
