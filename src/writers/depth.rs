//! Per-frame maps at model resolution, written atomically as each frame arrives:
//! `depth/NNNNNN.npy` (float32 H×W, the local z of the point map), `conf/NNNNNN.npy`
//! (float32 H×W confidence) and `depth/NNNNNN.png`, a 16-bit grayscale preview of the depth.
//!
//! Preview mapping, per frame: a pixel is valid when its depth is finite and > 0. With
//! `d_min`, `d_max` the smallest and largest valid depths, a valid depth d becomes
//! `1 + round(65534 · (d − d_min) / (d_max − d_min))` (near = dark, far = bright; all 65535
//! when `d_min = d_max`) and an invalid pixel becomes 0. The range differs per frame, so the
//! PNG is for looking at; the .npy holds the values.
//!
//! The files are encoded and written on a thread of their own, so that the run goes on to the
//! next frames while they reach the disk (each file still atomic, each frame's after the
//! frame's before). The queue holds two frames: a slower disk holds the run back rather than
//! filling the memory. The first failure stops the writing and comes back, naming its file,
//! from the next frame or from finish.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use image::ImageEncoder;
use image::codecs::png::PngEncoder;
use ndarray::{Array2, Axis};

use super::{FrameContext, RunSummary, SequenceInfo, Sink, check_frame, frame_stem};
use crate::fs::atomic;
use crate::fs::npy;
use crate::{Error, FrameResult, Result};

/// Writes depth/ and conf/ files per frame.
pub struct DepthMaps {
    depth_dir: PathBuf,
    conf_dir: PathBuf,
    /// Started at the first frame; gone after finish.
    writer: Option<Writer>,
}

/// Frames queued for the writer thread beyond the one it is writing.
const QUEUE: usize = 2;

/// One frame's maps, for the writer thread.
struct Job {
    stem: String,
    depth: Array2<f32>,
    conf: Array2<f32>,
}

/// The writer thread and its queue.
struct Writer {
    jobs: Option<SyncSender<Job>>,
    thread: Option<JoinHandle<Result<()>>>,
}

impl Writer {
    fn start(depth_dir: PathBuf, conf_dir: PathBuf) -> Result<Writer> {
        let (jobs, queue) = sync_channel(QUEUE);
        let thread = std::thread::Builder::new()
            .name("depth-writer".into())
            .spawn(move || write_all(&depth_dir, &conf_dir, queue))
            .map_err(|e| Error::Invalid(format!("cannot start the depth/ writer: {e}")))?;
        Ok(Writer {
            jobs: Some(jobs),
            thread: Some(thread),
        })
    }

    /// Waits for every queued file; the first failure, if any.
    fn finish(&mut self) -> Result<()> {
        self.jobs = None;
        match self.thread.take().map(JoinHandle::join) {
            None | Some(Ok(Ok(()))) => Ok(()),
            Some(Ok(Err(e))) => Err(e),
            Some(Err(_)) => Err(Error::Invalid("the depth/ writer failed".into())),
        }
    }
}

impl Drop for Writer {
    /// A run that ends early still leaves every queued file whole, or none of it.
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

/// The writer thread: the queue's frames in order, until it closes or a write fails.
fn write_all(depth_dir: &Path, conf_dir: &Path, queue: Receiver<Job>) -> Result<()> {
    for job in queue {
        npy::write_f32(
            &depth_dir.join(format!("{}.npy", job.stem)),
            job.depth.view().into_dyn(),
        )?;
        npy::write_f32(
            &conf_dir.join(format!("{}.npy", job.stem)),
            job.conf.view().into_dyn(),
        )?;
        let png_path = depth_dir.join(format!("{}.png", job.stem));
        let png = encode_png16(&preview(&job.depth), &png_path)?;
        atomic::write_bytes(&png_path, &png)?;
    }
    Ok(())
}

impl DepthMaps {
    /// Both directories must exist.
    pub fn new(depth_dir: PathBuf, conf_dir: PathBuf) -> DepthMaps {
        DepthMaps {
            depth_dir,
            conf_dir,
            writer: None,
        }
    }
}

/// The local z of the point map: the depth map written.
pub(crate) fn depth_of<T>(f: &FrameResult<T>) -> Array2<f32> {
    f.points_local.index_axis(Axis(2), 2).to_owned()
}

/// The 16-bit preview values of a depth map (see the module docs).
pub(crate) fn preview(depth: &Array2<f32>) -> Array2<u16> {
    let valid = |d: f32| d.is_finite() && d > 0.0;
    let (lo, hi) = depth
        .iter()
        .copied()
        .filter(|&d| valid(d))
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), d| {
            (lo.min(d), hi.max(d))
        });
    let span = f64::from(hi) - f64::from(lo);
    depth.mapv(|d| {
        if !valid(d) {
            0
        } else if span > 0.0 {
            (1.0 + (65534.0 * (f64::from(d) - f64::from(lo)) / span).round()) as u16
        } else {
            u16::MAX
        }
    })
}

fn encode_png16(values: &Array2<u16>, path: &std::path::Path) -> Result<Vec<u8>> {
    let (h, w) = values.dim();
    let bad = |reason: String| Error::Image {
        path: path.to_path_buf(),
        reason,
    };
    let (w32, h32) = (u32::try_from(w), u32::try_from(h));
    let (Ok(w32), Ok(h32)) = (w32, h32) else {
        return Err(bad(format!("{w}×{h} is too large for PNG")));
    };
    // PngEncoder takes 16-bit samples in native byte order and swaps them itself.
    let mut raw = Vec::with_capacity(2 * values.len());
    for v in values {
        raw.extend_from_slice(&v.to_ne_bytes());
    }
    let mut out = Vec::new();
    PngEncoder::new(&mut out)
        .write_image(&raw, w32, h32, image::ExtendedColorType::L16)
        .map_err(|e| bad(e.to_string()))?;
    Ok(out)
}

impl Sink for DepthMaps {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        check_frame(f, ctx)?;
        let writer = match &mut self.writer {
            Some(w) => w,
            None => self.writer.insert(Writer::start(
                self.depth_dir.clone(),
                self.conf_dir.clone(),
            )?),
        };
        let job = Job {
            stem: frame_stem(f.index),
            depth: depth_of(f),
            conf: f.conf.to_owned(),
        };
        if writer
            .jobs
            .as_ref()
            .is_some_and(|jobs| jobs.send(job).is_ok())
        {
            return Ok(());
        }
        // The thread has stopped: its failure.
        writer
            .finish()
            .and(Err(Error::Invalid("the depth/ writer stopped".into())))
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        self.writer.take().map_or(Ok(()), |mut w| w.finish())
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{context, frame};
    use super::*;
    use ndarray::arr2;

    #[test]
    fn preview_mapping() {
        let d = arr2(&[[1.0, 2.0, 3.0], [f32::NAN, 0.0, -1.0]]);
        assert_eq!(preview(&d), arr2(&[[1, 32768, 65535], [0, 0, 0]]));
        assert_eq!(preview(&arr2(&[[2.0f32, 2.0]])), arr2(&[[65535, 65535]]));
        assert_eq!(preview(&arr2(&[[f32::INFINITY]])), arr2(&[[0]]));
    }

    #[test]
    fn writes_npy_and_png_per_frame() {
        let dir = tempfile::tempdir().unwrap();
        let (dd, cd) = (dir.path().join("depth"), dir.path().join("conf"));
        std::fs::create_dir_all(&dd).unwrap();
        std::fs::create_dir_all(&cd).unwrap();
        let mut s = DepthMaps::new(dd.clone(), cd.clone());
        let f = frame(7, 3, 4);
        s.frame(&f, &context(7, 3, 4)).unwrap();
        s.finish(&RunSummary::default()).unwrap();
        let depth = npy::read_f32(&dd.join("000007.npy")).unwrap();
        assert_eq!(depth.shape(), &[3, 4]);
        assert_eq!(depth[[2, 1]], f.points_local[(2, 1, 2)]);
        let conf = npy::read_f32(&cd.join("000007.npy")).unwrap();
        assert_eq!(conf, f.conf.clone().into_dyn());
        let img = image::open(dd.join("000007.png")).unwrap().into_luma16();
        assert_eq!(img.dimensions(), (4, 3));
        let want = preview(&f.points_local.index_axis(Axis(2), 2).to_owned());
        assert_eq!(img.get_pixel(1, 2).0[0], want[(2, 1)]);
        assert_eq!(img.get_pixel(0, 0).0[0], 1);
        assert_eq!(img.get_pixel(3, 2).0[0], 65535);
    }

    #[test]
    fn a_failed_write_comes_back_naming_its_file_and_leaves_no_partial_file() {
        let dir = tempfile::tempdir().unwrap();
        let dd = dir.path().join("depth");
        std::fs::create_dir_all(&dd).unwrap();
        let missing = dir.path().join("no-conf");
        let mut s = DepthMaps::new(dd.clone(), missing);
        let (f, ctx) = (frame(3, 3, 4), context(3, 3, 4));
        // From a later frame once the writer has stopped, else from finish.
        let mut err = None;
        for _ in 0..4 * QUEUE {
            if let Err(e) = s.frame(&f, &ctx) {
                err = Some(e);
                break;
            }
        }
        let err = err
            .or_else(|| s.finish(&RunSummary::default()).err())
            .expect("the confidence map cannot be written");
        let msg = err.to_string();
        assert!(
            msg.contains("no-conf") && msg.contains("000003.npy"),
            "{msg}"
        );
        // The depth map before it is whole; nothing after it and no temp file was written.
        assert_eq!(
            npy::read_f32(&dd.join("000003.npy")).unwrap().shape(),
            &[3, 4]
        );
        let names: Vec<_> = std::fs::read_dir(&dd)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["000003.npy"]);
        assert!(s.finish(&RunSummary::default()).is_ok());
    }
}
