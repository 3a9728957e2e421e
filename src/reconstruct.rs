//! One reconstruction run: source → preprocess → stream → filters → writers, with timings.
//!
//! This is what `wint3r reconstruct` does; it lives in the library so tests and other programs
//! can run it ([`run`] on an input path, [`run_source`] on any [`Source`]). It stops cleanly when
//! `stop` is set (Ctrl-C), at the end of a live stream or `--duration`, or at a frame that cannot
//! be read (`--on-bad-frame fail`; a damaged video always): the frames pushed so far are flushed
//! as the end of the sequence and written, so the outputs are exactly those of a run on the
//! frames before the stop.
//!
//! With `state_every` a run saves its state every few windows, and a killed one goes on from
//! there with `resume` (`resume`).

mod resume;

pub use resume::{FORMAT_VERSION as STATE_FORMAT_VERSION, STATE_DIR};

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ndarray::Array3;

use crate::calib;
use crate::engine::geometry;
use crate::engine::{GraphKind, Provisional};
use crate::model::{Model, ModelOptions};
use crate::preprocess::{self, CropGeometry};
use crate::runtime::SessionOptions;
use crate::sources::{self, Source, SourceOptions};
use crate::writers::filter::{FilterCounts, FilterOptions, keep_mask_counted};
use crate::writers::{
    FrameContext, JsonLines, OutputSelection, RunSummary, SequenceInfo, Sink, SkippedFrame, Writers,
};
use crate::{Error, FrameResult, Result};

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
    /// `--state-every K`: save the run's state into `out/.resume/` every K windows.
    pub state_every: Option<usize>,
    /// `--resume`: go on from the state saved in `out` (same input, model and options).
    pub resume: bool,
    /// Known intrinsics, a metric scale, masks ([`crate::calib`]).
    pub user: calib::UserInputs,
    /// `--live-view ADDR`: serve the live page for this run there ([`crate::serve::LiveView`]),
    /// until the run ends. Only [`run`] and [`run_source`] take it, which open the model for
    /// one run.
    pub live_view: Option<std::net::SocketAddr>,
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
            state_every: None,
            resume: false,
            user: calib::UserInputs::default(),
            live_view: None,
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
    /// A frame's provisional pose, as soon as its first window ran, a window before it is
    /// final ([`crate::Stream::provisional`]); the tag is the frame's name. Not called in a run
    /// with a metric scale, whose final poses are moved by a scale not known then.
    fn provisional(&mut self, _frame: &Provisional<'_, String>) {}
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

/// What a run needs back with each frame's result: the stream's tag.
struct Pushed {
    name: String,
    rgb: Array3<u8>,
    geometry: CropGeometry,
    frame_number: Option<u64>,
    timestamp: Option<f64>,
    /// The decoded frame, kept only where an output writes it (see FrameContext::original).
    original: Option<image::RgbImage>,
    /// Its camera and mask from the user, at model resolution.
    user: calib::FrameInputs,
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

/// Reconstructs `opts.input`: a folder, glob or list of images, a video file, or a live source
/// (see [`sources::open`]).
pub fn run(
    opts: &ReconstructOptions,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
) -> Result<RunReport> {
    let mut source = open_source(opts, progress)?;
    run_source(source.as_mut(), opts, stop, progress)
}

/// [`run`] for a process that exits when it returns (`wint3r reconstruct`): the model is left
/// open, its memory going back with the process, since nothing after the run needs it and
/// closing the sessions costs more than the exit saves (the full model's OpenVINO graphs on
/// a Zen 5: 1.2–1.7 s to close them, then an exit of 0.03 s, against an exit of 0.7 s with
/// them open).
pub fn run_then_exit(
    opts: &ReconstructOptions,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
) -> Result<RunReport> {
    let mut source = open_source(opts, progress)?;
    let (report, model) = run_source_keeping_model(source.as_mut(), opts, stop, progress)?;
    std::mem::forget(model);
    report
}

/// The source of `opts.input`, its warnings told; before it, a bad --out is a bad argument,
/// not a failed run.
fn open_source(opts: &ReconstructOptions, progress: &mut dyn Progress) -> Result<Box<dyn Source>> {
    crate::writers::check_out_dir(&opts.input, &opts.out)?;
    let source = sources::open(&opts.input, &opts.source)?;
    for w in source.warnings() {
        progress.warning(&w);
    }
    Ok(source)
}

/// [`run`] on a model the caller opened (and may reuse for further sequences: `wint3r batch`);
/// `opts.models` and `opts.model` are not read, only recorded.
pub fn run_with(
    model: &Model,
    opts: &ReconstructOptions,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
) -> Result<RunReport> {
    let mut source = open_source(opts, progress)?;
    run_source_with(model, source.as_mut(), opts, stop, progress)
}

/// Reconstructs the frames of `source` (`opts.input` only names it in messages), opening the
/// model of `opts.models`; the open counts in the run's wall time.
pub fn run_source(
    source: &mut dyn Source,
    opts: &ReconstructOptions,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
) -> Result<RunReport> {
    run_source_keeping_model(source, opts, stop, progress)?.0
}

/// [`run_source`] that hands back the model it opened, with the run's outcome.
fn run_source_keeping_model(
    source: &mut dyn Source,
    opts: &ReconstructOptions,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
) -> Result<(Result<RunReport>, Model)> {
    let start = Instant::now();
    // Before the model opens, so that a viewer can connect while it does; it stops when the
    // run returns.
    let view = opts
        .live_view
        .map(crate::serve::LiveView::start)
        .transpose()?;
    if let Some(v) = &view {
        eprintln!("live view on http://{}", v.addr());
    }
    let model = Model::open(&opts.models, &opts.model)?;
    for note in &model.open_report().notes {
        progress.warning(note);
    }
    let sink = view.as_ref().map(crate::serve::LiveView::sink);
    let report = run_frames(&model, source, opts, stop, progress, start, sink);
    Ok((report, model))
}

/// `--live-view` serves one run of the command line; a run on a model the caller opened (a
/// batch's sequence, a server's job or session, Python's `Model.reconstruct`) refuses it.
fn one_run_only(opts: &ReconstructOptions) -> Result<()> {
    match opts.live_view {
        Some(addr) => Err(Error::Invalid(format!(
            "--live-view {addr}: only `wint3r reconstruct` serves a live view; here the model \
             serves other runs too (`wint3r serve` has the live page at `/`)"
        ))),
        None => Ok(()),
    }
}

/// [`run_source`] on a model the caller opened. Its graph times in `run.json` are this run's
/// alone, however many runs the model served before.
pub fn run_source_with(
    model: &Model,
    source: &mut dyn Source,
    opts: &ReconstructOptions,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
) -> Result<RunReport> {
    one_run_only(opts)?;
    run_frames(model, source, opts, stop, progress, Instant::now(), None)
}

/// [`run_source_with`] that also hands every final frame to `sink`, after the selected
/// outputs, and runs the point head whatever the selection (a service's live session, whose
/// frames go to a client).
pub fn run_source_into(
    model: &Model,
    source: &mut dyn Source,
    opts: &ReconstructOptions,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
    sink: Box<dyn Sink + Send>,
) -> Result<RunReport> {
    one_run_only(opts)?;
    run_frames(
        model,
        source,
        opts,
        stop,
        progress,
        Instant::now(),
        Some(sink),
    )
}

fn run_frames(
    model: &Model,
    source: &mut dyn Source,
    opts: &ReconstructOptions,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
    start: Instant,
    extra: Option<Box<dyn Sink + Send>>,
) -> Result<RunReport> {
    let total = source.expected_frames();
    let times_before = model.run_times();
    let points = opts.outputs.needs_point_maps() || extra.is_some();
    opts.user.check(total)?;
    let stream = model.stream()?;
    // Outputs that need no point map (a trajectory) skip the point head.
    let mut stream = if points { stream } else { stream.poses_only() };
    // Before the writers exist: a resumed run clears what the killed one left half-written.
    let start_from = resume::start(opts, model)?;
    let mut sinks = Writers::new(&opts.out, &opts.outputs)?;
    if let Some(sink) = extra {
        sinks.push(sink);
    }
    let mut run = Run {
        opts,
        model,
        times_before,
        sinks,
        jsonl: opts
            .emit_jsonl
            .then(|| JsonLines::new(Box::new(std::io::stdout()))),
        points,
        clock: Clock::default(),
        skipped: Vec::new(),
        written: 0,
        filtered: FilterCounts::default(),
        start,
        first_frame: None,
        first_written: None,
        last_checkpoint: None,
        saver: None,
        stage: calib::Stage::new(&opts.user, &opts.out),
    };
    progress.start(total.unwrap_or(0));
    let (mut target, mut began) = (None, false);
    let mut i = 0usize;
    match start_from {
        resume::Start::Fresh(saver) => run.saver = saver.map(|s| *s),
        resume::Start::Resumed(r) => {
            // The stream, the writers and the source as the saved run left them: the frames
            // final then go through the writers again, as they did then.
            for w in &r.warnings {
                progress.warning(w);
            }
            stream = crate::Stream::restore(model.graphs(), model.spec(), r.saved)?;
            let (w, h) = r.model_size;
            (target, began) = (Some((w, h)), true);
            run.begin(w, h, total)?;
            run.skipped = r.skipped;
            let jsonl = run.jsonl.take();
            let mut replay = r.replay;
            while let Some(f) = replay.next_frame()? {
                run.emit(vec![f])?;
            }
            run.jsonl = jsonl;
            source.skip(r.source_items, run.skipped.len(), stop)?;
            i = r.source_items;
            run.saver = Some(r.saver);
        }
    }

    let mut complete = true;
    let mut failure = None;
    // False once the stream or the writers failed: then nothing more is run through them.
    // A frame that cannot be read, or a stop request, leaves both sound, and the frames already
    // pushed are flushed as the end of the sequence (what a run on just those frames gives).
    let mut sound = true;
    loop {
        if stop.load(Ordering::SeqCst) {
            complete = false;
            break;
        }
        let t = Instant::now();
        let Some(item) = source.next_frame(stop) else {
            break;
        };
        run.first_frame.get_or_insert(t);
        let frame = item.and_then(|f| {
            let p = preprocess::from_rgb(&f.image, f.label.as_ref(), opts.size, target)?;
            let (h, w, _) = p.rgb.dim();
            let user = run.stage.frame(i, &f.name, &p.geometry, (w, h))?;
            Ok((f, p, user))
        });
        i += 1;
        let (decoded, frame, user) = match frame {
            Ok(f) => f,
            // Only a single unreadable image can be left out; a failed video ends the input.
            Err(e @ Error::Image { .. }) if opts.on_bad_frame == BadFrame::Skip => {
                let name = match &e {
                    Error::Image { path, .. } => path.display().to_string(),
                    _ => String::new(),
                };
                run.skipped.push(SkippedFrame {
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
        run.clock.add("preprocess", t.elapsed());
        if !began {
            let (h, w, _) = frame.rgb.dim();
            target = Some((w, h));
            began = true;
            if let Err(e) = run.begin(w, h, total) {
                (failure, sound) = (Some(e), false);
                break;
            }
        }
        // A video frame has no file for transforms.json to name: it is written beside it.
        let keep_original = opts.outputs.nerfstudio && decoded.frame_number.is_some();
        let tag = Pushed {
            name: decoded.name,
            rgb: frame.rgb,
            geometry: frame.geometry,
            frame_number: decoded.frame_number,
            timestamp: decoded.timestamp,
            original: keep_original.then_some(decoded.image),
            user,
        };
        let windows = stream.stats().windows;
        let written = stream
            .push(frame.tensor.view(), tag)
            .and_then(|results| run.emit(results));
        let ran = stream.stats().windows > windows;
        if ran && written.is_ok() && opts.user.scale.is_none() {
            for p in stream.provisional() {
                progress.provisional(&Provisional {
                    index: p.index,
                    pose: p.pose,
                    slot: p.slot,
                    tag: &p.tag.name,
                });
            }
        }
        let checkpointed =
            written.and_then(|got| run.checkpoint(got, stream.stats().windows, &*source));
        let t = Instant::now();
        let saved = checkpointed.and_then(|()| match run.saver.as_mut() {
            Some(s) if s.due(stream.stats().windows, ran) => s.save(
                &stream.snapshot()?,
                i,
                &run.skipped,
                target.unwrap_or_default(),
            ),
            _ => Ok(()),
        });
        if run.saver.is_some() {
            run.clock.add("save_state", t.elapsed());
        }
        if let Err(e) = saved {
            (failure, sound) = (Some(e), false);
            break;
        }
        // Frames per second from the first frame on: the model load is not frame time.
        let since = run.first_frame.map_or(Duration::ZERO, |f| f.elapsed());
        progress.frame_done(i, total.unwrap_or(0), since);
        // A viewer that is not there (--rerun-connect) is told, not fatal.
        for w in run.sinks.warnings() {
            progress.warning(&w);
        }
    }
    // A live source also ends when asked to stop.
    if stop.load(Ordering::SeqCst) {
        complete = false;
    }
    // The flush below ends the sequence here, which a resumed run must not see: a stopped run
    // saves where it stopped, and nothing after.
    let mut saver = run.saver.take();
    if let Some(s) = saver.as_mut()
        && !complete
        && sound
        && began
        && failure.is_none()
        && s.moved(stream.stats().frames_pushed)
    {
        let saved = stream
            .snapshot()
            .and_then(|snap| s.save(&snap, i, &run.skipped, target.unwrap_or_default()));
        if let Err(e) = saved {
            failure = Some(e);
        }
    }
    if sound && began {
        let flushed = stream.finish().and_then(|results| run.emit(results));
        if let Err(e) = flushed {
            // The original failure, if any, is what the user must see first.
            failure = failure.or(Some(e));
        }
    }
    progress.finish();
    if !began {
        return Err(failure.unwrap_or_else(|| {
            let why = run.skipped.first().map_or(String::new(), |s| {
                format!(" ({} skipped, the first: {})", run.skipped.len(), s.reason)
            });
            Error::Invalid(format!(
                "{}: no frame could be read{why}",
                opts.input.display()
            ))
        }));
    }
    if let Some(w) = run.filter_warning() {
        progress.warning(&w);
    }
    // Frames that waited for a scale: moved by it, or as they are with why not.
    let t = Instant::now();
    let (held, unscaled) = run.stage.finish();
    let delivered = held
        .into_iter()
        .try_for_each(|frame| frame.and_then(|(r, ctx)| run.write(&r, &ctx)));
    run.clock.add("write", t.elapsed());
    failure = failure.or(unscaled).or(delivered.err());
    let complete = complete && failure.is_none();
    // Whatever happened, the frames already finished get valid, complete files.
    let windows = stream.stats().windows;
    let finished = run.sinks.finish(&run.summary(windows, complete, &*source));
    for w in run.sinks.warnings() {
        progress.warning(&w);
    }
    if let Some(e) = failure.or(finished.err()) {
        return Err(e);
    }
    match saver {
        // Complete: the outputs are whole, and the state would only describe them again.
        Some(s) if complete => s.remove()?,
        Some(_) => progress.warning(&format!(
            "the run can go on from where it stopped: the same command with --resume {} \
             in place of --out",
            opts.out.display()
        )),
        None => {}
    }
    Ok(RunReport {
        frames_written: run.written,
        windows,
        skipped: run.skipped,
        complete,
        wall_seconds: start.elapsed().as_secs_f64(),
        out: opts.out.clone(),
    })
}

/// The writing half of a run: everything between the stream's finished frames and the files.
struct Run<'a> {
    opts: &'a ReconstructOptions,
    model: &'a Model,
    /// The model's graph times when this run began (a reused model has served others).
    times_before: crate::engine::RunTimes,
    sinks: Writers,
    jsonl: Option<JsonLines>,
    /// Whether the stream runs the point head (else frames come with empty maps).
    points: bool,
    clock: Clock,
    skipped: Vec<SkippedFrame>,
    written: usize,
    filtered: FilterCounts,
    start: Instant,
    first_frame: Option<Instant>,
    /// From the run's start (the model's open included) to the first frame written.
    first_written: Option<Duration>,
    last_checkpoint: Option<Instant>,
    /// Saves the run's state (`state_every`), and each frame as it becomes final.
    saver: Option<resume::Saver>,
    stage: calib::Stage,
}

impl Run<'_> {
    /// Starts the sinks on the sequence's model resolution (0: maps not checked, when the
    /// stream makes none).
    fn begin(&mut self, width: usize, height: usize, total: Option<usize>) -> Result<()> {
        let (w, h) = if self.points { (width, height) } else { (0, 0) };
        self.sinks.begin(&SequenceInfo {
            model_width: w,
            model_height: h,
            expected_frames: total,
        })
    }

    /// Filters and writes the frames the stream finished; returns whether there were any.
    fn emit(&mut self, results: Vec<FrameResult<Pushed>>) -> Result<bool> {
        let got = !results.is_empty();
        for r in results {
            if let Some(s) = self.saver.as_mut() {
                s.frame(&r)?;
            }
            let (mut r, meta) = r.split();
            let t = Instant::now();
            self.stage.points(&mut r, &meta.user)?;
            let (mut keep, counts) =
                keep_mask_counted(r.points_local.view(), r.conf.view(), &self.opts.filter);
            self.filtered += counts;
            self.stage.keep(&mut keep, &meta.user);
            // A given camera replaces the estimate (Stage::context): no fit to throw away.
            let focal = match meta.user.intrinsics {
                Some(_) => None,
                None => geometry::estimate_focal(r.points_local.view(), Some(r.conf.view())),
            };
            self.clock.add("filter", t.elapsed());
            let t = Instant::now();
            // Without point maps the colours have nothing to colour.
            let colors = if self.points {
                meta.rgb
            } else {
                Array3::zeros((0, 0, 3))
            };
            let mut ctx = FrameContext::new(meta.name, meta.geometry, colors);
            ctx.focal = focal;
            ctx.keep = Some(keep);
            ctx.timestamp = meta.timestamp;
            ctx.frame_number = meta.frame_number;
            ctx.original = meta.original;
            self.stage.context(&mut ctx, &meta.user);
            for frame in self.stage.deliver(r, ctx)? {
                let (r, ctx) = frame?;
                self.write(&r, &ctx)?;
            }
            self.clock.add("write", t.elapsed());
        }
        Ok(got)
    }

    /// Hands one final frame to the writers.
    fn write(&mut self, r: &FrameResult, ctx: &FrameContext) -> Result<()> {
        self.sinks.frame(r, ctx)?;
        if let Some(j) = self.jsonl.as_mut() {
            j.frame(r, ctx)?;
        }
        self.written += 1;
        self.first_written
            .get_or_insert_with(|| self.start.elapsed());
        Ok(())
    }

    /// Rewrites the checkpointed files after frames were written, at most once per
    /// `checkpoint_interval` (the first time always).
    fn checkpoint(&mut self, got: bool, windows: usize, source: &dyn Source) -> Result<()> {
        let due = self
            .last_checkpoint
            .is_none_or(|c| c.elapsed() >= self.opts.checkpoint_interval);
        if got && due {
            self.sinks
                .checkpoint(&self.summary(windows, false, source))?;
            self.last_checkpoint = Some(Instant::now());
        }
        Ok(())
    }

    fn summary(&self, windows: usize, complete: bool, source: &dyn Source) -> RunSummary {
        let times = self.model.run_times();
        let mut stages: BTreeMap<String, f64> = self
            .clock
            .stages
            .iter()
            .map(|(k, v)| (k.clone(), v.as_secs_f64()))
            .collect();
        for kind in GraphKind::ALL {
            let own = times.of(kind).saturating_sub(self.times_before.of(kind));
            stages.insert(kind.name().into(), own.as_secs_f64());
        }
        RunSummary {
            frames: self.written,
            windows,
            stage_seconds: stages,
            wall_seconds: self.start.elapsed().as_secs_f64(),
            threads: self.opts.model.session.intra_threads,
            long_edge: self.opts.size.long_edge(),
            ort_version: crate::runtime::version(),
            contract: self.model.manifest().summary(),
            complete,
            skipped: self.skipped.clone(),
            source: Some(source.record()),
            filtered: self.points.then_some(self.filtered),
            open: serde_json::to_value(self.model.open_report()).ok(),
            first_frame_seconds: self.first_written.map(|d| d.as_secs_f64()),
            inputs: self.stage.record(),
        }
    }

    /// What to tell a user whose filters kept no point of any frame.
    fn filter_warning(&self) -> Option<String> {
        let f = &self.filtered;
        if !self.points || f.pixels == 0 || f.kept > 0 {
            return None;
        }
        let mut why = Vec::new();
        for (n, what) in [
            (f.non_finite, "were not finite"),
            (f.max_depth, "were at or beyond --max-depth (0 disables it)"),
            (f.conf_threshold, "were below --conf-threshold"),
            (
                f.depth_edge,
                "were on depth edges (--no-edge-filter keeps them)",
            ),
        ] {
            if n > 0 {
                why.push(format!("{n} {what}"));
            }
        }
        Some(format!(
            "the filters kept no point of the {} pixels: {}",
            f.pixels,
            why.join(", ")
        ))
    }
}
