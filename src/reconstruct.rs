//! One reconstruction run: source → preprocess → stream → filters → writers, with timings.
//!
//! This is what `wint3r reconstruct` does; it lives in the library so tests and other programs
//! can run it ([`run`] on an input path, [`run_source`] on any [`Source`]). It stops cleanly when
//! `stop` is set (Ctrl-C), at the end of a live stream or `--duration`, or at a frame that cannot
//! be read (`--on-bad-frame fail`; a damaged video always): the frames pushed so far are flushed
//! as the end of the sequence and written, so the outputs are exactly those of a run on the
//! frames before the stop.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ndarray::Array3;

use crate::filter::{FilterOptions, keep_mask};
use crate::jsonl::JsonLines;
use crate::model::{Model, ModelOptions};
use crate::preprocess::{self, CropGeometry};
use crate::runtime::SessionOptions;
use crate::sources::{self, Source, SourceOptions};
use crate::writers::{
    self, FrameContext, OutputSelection, RunSummary, SequenceInfo, Sink, SkippedFrame, Writers,
};
use crate::{Error, FrameResult, Result, geometry};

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
    /// Which frames of the input are read (`--every`, `--fps`, `--max-frames`, `--duration`).
    pub source: SourceOptions,
    pub outputs: OutputSelection,
    pub on_bad_frame: BadFrame,
    /// The long edge frames are resized to (upstream's 512 by default).
    pub size: preprocess::Size,
    /// `--emit jsonl`: a JSON line per final frame on stdout ([`JsonLines`]).
    pub emit_jsonl: bool,
    /// Least time between two rewrites of the checkpointed files (trajectory, cameras,
    /// run.json), so that a long run does not spend its time rewriting them. The first
    /// finished window always checkpoints.
    pub checkpoint_interval: Duration,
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
            source: SourceOptions::default(),
            outputs: OutputSelection::defaults(),
            on_bad_frame: BadFrame::Fail,
            size: preprocess::Size::default(),
            emit_jsonl: false,
            checkpoint_interval: Duration::from_secs(1),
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
    frame_number: Option<u64>,
    timestamp: Option<f64>,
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

/// Steps 2–5 of preprocessing on a decoded frame (see [`preprocess`]); an image too
/// elongated to resize is bad input naming it.
fn preprocess_frame(
    frame: &sources::Frame,
    size: preprocess::Size,
    target: Option<(usize, usize)>,
) -> Result<preprocess::Preprocessed> {
    let (rgb, geometry) =
        preprocess::resize_crop(&frame.image, size, target).map_err(|reason| Error::Image {
            path: frame.label.clone().into(),
            reason,
        })?;
    Ok(preprocess::Preprocessed {
        tensor: preprocess::normalise(rgb.view()),
        rgb,
        geometry,
    })
}

/// Reconstructs `opts.input`: a folder, glob or list of images, a video file, or a live source
/// (see [`sources::open`]).
pub fn run(
    opts: &ReconstructOptions,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
) -> Result<RunReport> {
    let mut source = sources::open(&opts.input, &opts.source)?;
    for w in source.warnings() {
        progress.warning(&w);
    }
    run_source(source.as_mut(), opts, stop, progress)
}

/// Reconstructs the frames of `source` (`opts.input` only names it in messages).
pub fn run_source(
    source: &mut dyn Source,
    opts: &ReconstructOptions,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
) -> Result<RunReport> {
    let start = Instant::now();
    let total = source.expected_frames();
    let mut jsonl = opts
        .emit_jsonl
        .then(|| JsonLines::new(Box::new(std::io::stdout())));
    let model = Model::open(&opts.models, &opts.model)?;
    let mut sinks = Writers::new(&opts.out, &opts.outputs)?;
    let mut stream = model.stream()?;
    let mut clock = Clock::default();
    let mut pending: VecDeque<Pushed> = VecDeque::new();
    let mut skipped = Vec::new();
    let (mut written, mut target, mut began) = (0usize, None, false);
    progress.start(total.unwrap_or(0));

    let summary = |written: usize,
                   windows: usize,
                   clock: &Clock,
                   skipped: &[SkippedFrame],
                   complete: bool,
                   model: &Model,
                   source: &dyn Source| {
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
            source: Some(source.record()),
        }
    };

    let emit = |results: Vec<FrameResult>,
                pending: &mut VecDeque<Pushed>,
                sinks: &mut Writers,
                clock: &mut Clock,
                written: &mut usize,
                jsonl: &mut Option<JsonLines>|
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
            ctx.timestamp = meta.timestamp;
            ctx.frame_number = meta.frame_number;
            sinks.frame(&r, &ctx)?;
            if let Some(j) = jsonl.as_mut() {
                j.frame(&r, &ctx)?;
            }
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
    let mut last_checkpoint: Option<Instant> = None;
    let mut i = 0usize;
    loop {
        if stop.load(Ordering::SeqCst) {
            complete = false;
            break;
        }
        let t = Instant::now();
        let Some(item) = source.next_frame(stop) else {
            break;
        };
        let frame = item.and_then(|f| {
            let p = preprocess_frame(&f, opts.size, target)?;
            Ok((f, p))
        });
        i += 1;
        let (decoded, frame) = match frame {
            Ok(f) => f,
            // Only a single unreadable image can be left out; a failed video ends the input.
            Err(e @ Error::Image { .. }) if opts.on_bad_frame == BadFrame::Skip => {
                let name = match &e {
                    Error::Image { path, .. } => path.display().to_string(),
                    _ => String::new(),
                };
                skipped.push(SkippedFrame {
                    index: i - 1,
                    name,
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
                expected_frames: total,
            })?;
            target = Some((w, h));
            began = true;
        }
        pending.push_back(Pushed {
            name: decoded.name,
            rgb: frame.rgb,
            geometry: frame.geometry,
            frame_number: decoded.frame_number,
            timestamp: decoded.timestamp,
        });
        let results = match stream.push(frame.tensor.view()) {
            Ok(r) => r,
            Err(e) => {
                (failure, sound) = (Some(e), false);
                break;
            }
        };
        let got = !results.is_empty();
        if let Err(e) = emit(
            results,
            &mut pending,
            &mut sinks,
            &mut clock,
            &mut written,
            &mut jsonl,
        ) {
            (failure, sound) = (Some(e), false);
            break;
        }
        if got && last_checkpoint.is_none_or(|c| c.elapsed() >= opts.checkpoint_interval) {
            sinks.checkpoint(&summary(
                written,
                stream.stats().windows,
                &clock,
                &skipped,
                false,
                &model,
                &*source,
            ))?;
            last_checkpoint = Some(Instant::now());
        }
        progress.frame_done(i, total.unwrap_or(0), start.elapsed());
    }
    // A live source also ends when asked to stop.
    if stop.load(Ordering::SeqCst) {
        complete = false;
    }
    if sound && began {
        let flushed = stream.finish().and_then(|results| {
            emit(
                results,
                &mut pending,
                &mut sinks,
                &mut clock,
                &mut written,
                &mut jsonl,
            )
        });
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
        &*source,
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
