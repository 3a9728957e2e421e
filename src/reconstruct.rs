//! One reconstruction run: images → preprocess → stream → filters → writers, with timings.
//!
//! This is what `wint3r reconstruct` does; it lives in the library so tests and other programs
//! can run it. It stops cleanly when `stop` is set (Ctrl-C) or at a frame that cannot be read
//! (`--on-bad-frame fail`): the frames pushed so far are flushed as the end of the sequence and
//! written, so the outputs are exactly those of a run on the frames before the stop.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ndarray::Array3;

use crate::filter::{FilterOptions, keep_mask};
use crate::model::{Model, ModelOptions};
use crate::preprocess::{self, CropGeometry};
use crate::runtime::SessionOptions;
use crate::writers::{
    self, FrameContext, OutputSelection, RunSummary, SequenceInfo, Sink, SkippedFrame, Writers,
};
use crate::{Error, FrameResult, Result, geometry, inputs};

/// What to do with a frame that cannot be read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BadFrame {
    /// Stop the run (the default: a silently shorter sequence changes every later pose).
    Fail,
    /// Leave it out, record it in `run.json`, go on.
    Skip,
}

#[derive(Clone, Debug)]
pub struct ReconstructOptions {
    pub input: PathBuf,
    pub models: PathBuf,
    pub out: PathBuf,
    pub model: ModelOptions,
    pub filter: FilterOptions,
    /// Take every `frame_stride`-th image.
    pub frame_stride: usize,
    pub max_frames: Option<usize>,
    pub outputs: OutputSelection,
    pub on_bad_frame: BadFrame,
    /// The long edge frames are resized to (upstream's 512 by default).
    pub size: preprocess::Size,
}

impl ReconstructOptions {
    pub fn new(
        input: impl Into<PathBuf>,
        models: impl Into<PathBuf>,
        out: impl Into<PathBuf>,
    ) -> Self {
        ReconstructOptions {
            input: input.into(),
            models: models.into(),
            out: out.into(),
            model: ModelOptions {
                session: SessionOptions::default(),
                ..Default::default()
            },
            filter: FilterOptions::default(),
            frame_stride: 1,
            max_frames: None,
            outputs: OutputSelection::defaults(),
            on_bad_frame: BadFrame::Fail,
            size: preprocess::Size::default(),
        }
    }
}

/// Progress callbacks (the CLI draws a bar on stderr).
pub trait Progress {
    fn start(&mut self, _total: usize) {}
    fn frame_done(&mut self, _done: usize, _total: usize, _elapsed: Duration) {}
    fn finish(&mut self) {}
    /// Something the user should know that does not stop the run (e.g. an input left out).
    fn warning(&mut self, _message: &str) {}
}

pub struct NoProgress;
impl Progress for NoProgress {}

/// What a run did.
#[derive(Clone, Debug)]
pub struct RunReport {
    pub frames_written: usize,
    pub windows: usize,
    pub skipped: Vec<SkippedFrame>,
    pub complete: bool,
    pub wall_seconds: f64,
    pub out: PathBuf,
}

struct Pushed {
    name: String,
    rgb: Array3<u8>,
    geometry: CropGeometry,
}

#[derive(Default)]
struct Clock {
    stages: BTreeMap<String, Duration>,
}

impl Clock {
    fn add(&mut self, stage: &str, d: Duration) {
        *self.stages.entry(stage.to_string()).or_default() += d;
    }
}

/// Reads one frame. A frame that cannot be read (missing, no permission) is bad input like one
/// that cannot be decoded (exit code 2, naming the file); anything but a regular file (a FIFO, a
/// device, a folder named in a list) is refused before it is opened, as reading it could block
/// forever.
fn load_frame(
    path: &Path,
    size: preprocess::Size,
    target: Option<(usize, usize)>,
) -> Result<preprocess::Preprocessed> {
    if let Ok(md) = std::fs::metadata(path)
        && !md.is_file()
    {
        return Err(Error::Image {
            path: path.into(),
            reason: "not a regular file".into(),
        });
    }
    preprocess::load(path, size, target).map_err(|e| match e {
        Error::Io { path, source } => Error::Image {
            path,
            reason: format!("cannot read the file: {source}"),
        },
        other => other,
    })
}

fn name_of(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

pub fn run(
    opts: &ReconstructOptions,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
) -> Result<RunReport> {
    let start = Instant::now();
    let listing = inputs::list(&opts.input)?;
    for w in &listing.warnings {
        progress.warning(w);
    }
    let mut paths = listing.files;
    if opts.frame_stride == 0 {
        return Err(Error::Invalid("--stride must be at least 1".into()));
    }
    if opts.max_frames == Some(0) {
        return Err(Error::Invalid("--max-frames must be at least 1".into()));
    }
    paths = paths.into_iter().step_by(opts.frame_stride).collect();
    if let Some(m) = opts.max_frames {
        paths.truncate(m);
    }
    let model = Model::open(&opts.models, &opts.model)?;
    let mut sinks = Writers::new(&opts.out, &opts.outputs)?;
    let mut stream = model.stream()?;
    let mut clock = Clock::default();
    let mut pending: VecDeque<Pushed> = VecDeque::new();
    let mut skipped = Vec::new();
    let (mut written, mut target, mut began) = (0usize, None, false);
    progress.start(paths.len());

    let summary = |written: usize,
                   windows: usize,
                   clock: &Clock,
                   skipped: &[SkippedFrame],
                   complete: bool,
                   model: &Model| {
        let times = model.run_times();
        let mut stages: BTreeMap<String, f64> = clock
            .stages
            .iter()
            .map(|(k, v)| (k.clone(), v.as_secs_f64()))
            .collect();
        stages.insert("encoder".into(), times.encoder.as_secs_f64());
        stages.insert("decoder_step".into(), times.decoder_step.as_secs_f64());
        stages.insert("point_head".into(), times.point_head.as_secs_f64());
        stages.insert("camera_head".into(), times.camera_head.as_secs_f64());
        RunSummary {
            frames: written,
            windows,
            stage_seconds: stages,
            wall_seconds: start.elapsed().as_secs_f64(),
            threads: opts.model.session.intra_threads,
            long_edge: opts.size.long_edge(),
            ort_version: crate::runtime::version(),
            contract: model.manifest().summary(),
            complete,
            skipped: skipped.to_vec(),
        }
    };

    let emit = |results: Vec<FrameResult>,
                pending: &mut VecDeque<Pushed>,
                sinks: &mut Writers,
                clock: &mut Clock,
                written: &mut usize|
     -> Result<()> {
        for r in results {
            let meta = pending
                .pop_front()
                .ok_or_else(|| Error::Invalid("internal: result without frame".into()))?;
            let t = Instant::now();
            let keep = keep_mask(r.points_local.view(), r.conf.view(), &opts.filter);
            let focal = geometry::estimate_focal(r.points_local.view(), Some(r.conf.view()));
            clock.add("filter", t.elapsed());
            let t = Instant::now();
            let g = meta.geometry;
            let crop = writers::CropGeometry {
                resized_w: g.resized_w as u32,
                resized_h: g.resized_h as u32,
                crop_x: g.crop_x as i32,
                crop_y: g.crop_y as i32,
                orig_w: g.orig_w as u32,
                orig_h: g.orig_h as u32,
            };
            let mut ctx = FrameContext::new(meta.name, crop, meta.rgb);
            ctx.focal = focal;
            ctx.keep = Some(keep);
            sinks.frame(&r, &ctx)?;
            clock.add("write", t.elapsed());
            *written += 1;
        }
        Ok(())
    };

    let mut complete = true;
    let mut failure = None;
    // False once the stream or the writers failed: then nothing more is run through them.
    // A frame that cannot be read, or a stop request, leaves both sound, and the frames already
    // pushed are flushed as the end of the sequence (what a run on just those frames gives).
    let mut sound = true;
    for (i, path) in paths.iter().enumerate() {
        if stop.load(Ordering::SeqCst) {
            complete = false;
            break;
        }
        let t = Instant::now();
        let frame = match load_frame(path, opts.size, target) {
            Ok(f) => f,
            Err(e) if opts.on_bad_frame == BadFrame::Skip => {
                skipped.push(SkippedFrame {
                    index: i,
                    name: path.display().to_string(),
                    reason: e.to_string(),
                });
                continue;
            }
            Err(e) => {
                failure = Some(e);
                break;
            }
        };
        clock.add("preprocess", t.elapsed());
        if !began {
            let (w, h) = (frame.geometry.target_w, frame.geometry.target_h);
            sinks.begin(&SequenceInfo {
                model_width: w,
                model_height: h,
                expected_frames: Some(paths.len()),
            })?;
            target = Some((w, h));
            began = true;
        }
        pending.push_back(Pushed {
            name: name_of(path),
            rgb: frame.rgb,
            geometry: frame.geometry,
        });
        let results = match stream.push(frame.tensor.view()) {
            Ok(r) => r,
            Err(e) => {
                (failure, sound) = (Some(e), false);
                break;
            }
        };
        let got = !results.is_empty();
        if let Err(e) = emit(results, &mut pending, &mut sinks, &mut clock, &mut written) {
            (failure, sound) = (Some(e), false);
            break;
        }
        if got {
            sinks.checkpoint(&summary(
                written,
                stream.stats().windows,
                &clock,
                &skipped,
                false,
                &model,
            ))?;
        }
        progress.frame_done(i + 1, paths.len(), start.elapsed());
    }
    if sound && began {
        let flushed = stream
            .finish()
            .and_then(|results| emit(results, &mut pending, &mut sinks, &mut clock, &mut written));
        if let Err(e) = flushed {
            // The original failure, if any, is what the user must see first.
            failure = failure.or(Some(e));
        }
    }
    progress.finish();
    if !began {
        return Err(failure.unwrap_or_else(|| {
            let why = skipped.first().map_or(String::new(), |s| {
                format!(" ({} skipped, the first: {})", skipped.len(), s.reason)
            });
            Error::Invalid(format!(
                "{}: no frame could be read{why}",
                opts.input.display()
            ))
        }));
    }
    let complete = complete && failure.is_none();
    // Whatever happened, the frames already finished get valid, complete files.
    let s = summary(
        written,
        stream.stats().windows,
        &clock,
        &skipped,
        complete,
        &model,
    );
    sinks.finish(&s)?;
    if let Some(e) = failure {
        return Err(e);
    }
    Ok(RunReport {
        frames_written: written,
        windows: stream.stats().windows,
        skipped,
        complete,
        wall_seconds: start.elapsed().as_secs_f64(),
        out: opts.out.clone(),
    })
}
