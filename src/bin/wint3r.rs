//! The `wint3r` command line: `reconstruct` a sequence of images, `info` about a model directory,
//! `eval` a reconstruction against ground truth.
//!
//! Exit codes: 0 done, 1 the run failed (model, runtime, I/O), 2 bad arguments or inputs,
//! 130 stopped by SIGINT/SIGTERM (outputs valid for every finished frame, `run.json` incomplete).

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::{CommandFactory, Parser, Subcommand, ValueEnum};
use wint3r::eval::EvalOptions;
use wint3r::filter::FilterOptions;
use wint3r::preprocess::Size;
use wint3r::reconstruct::{self, BadFrame, Progress, ReconstructOptions};
use wint3r::runtime::SessionOptions;
use wint3r::sources::SourceOptions;
use wint3r::writers::OutputSelection;
use wint3r::{Error, Model, ModelOptions};

#[derive(Parser)]
#[command(
    name = "wint3r",
    about = "Streaming WinT3R 3D reconstruction on CPU ONNX Runtime",
    // Ours: it also loads the runtime, to say which one and from where.
    disable_version_flag = true
)]
struct Cli {
    /// Print the version, and the ONNX Runtime library this binary loads and where from
    #[arg(short = 'V', long)]
    version: bool,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Output {
    /// points.ply: filtered world points with colour and confidence
    Ply,
    /// cameras.json: per-frame pose, intrinsics, source slots
    Cameras,
    /// trajectory.tum: timestamp tx ty tz qx qy qz qw
    Tum,
    /// depth/ and conf/: float32 .npy maps and 16-bit PNG previews
    Depth,
    /// colmap/sparse/0/: cameras.txt, images.txt, points3D.txt
    Colmap,
    /// run.json: timings, counts, model contract
    Run,
    /// scene.glb: points, camera frustums and path (glTF 2.0, y up)
    Glb,
    /// view.html: self-contained web viewer, opens offline (not a default: ~27 bytes a point)
    Html,
    /// transforms.json: nerfstudio cameras, ply_file_path = points.ply (not a default)
    Nerfstudio,
    /// preview.png: a rendered view of the points and camera path
    Preview,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Emit {
    /// one JSON object per final frame and line
    Jsonl,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum OnBadFrame {
    /// stop the run at the first unreadable frame (default: a silently shorter sequence changes every pose)
    Fail,
    /// leave the frame out, record it in run.json and go on
    Skip,
}

#[derive(Subcommand)]
enum Command {
    /// Reconstruct a sequence: a folder of images (natural order), a glob, a text file of
    /// paths, a video file, or a live source (camera, stream URL, named pipe, `-` for stdin).
    Reconstruct {
        /// Folder, glob (e.g. 'frames/*.jpg'), text file with one image path per line, video
        /// file (.mp4 .mov .mkv .webm .avi …, any codec the installed ffmpeg decodes), or a live
        /// source: /dev/video0, rtsp://…, udp://…, a named pipe, or - (stdin). Video and live
        /// sources are decoded by the `ffmpeg` program
        input: PathBuf,
        /// Model directory (manifest.json and four graphs), e.g. onnx/tiny
        #[arg(long)]
        models: PathBuf,
        /// Output directory (created if needed)
        #[arg(long)]
        out: PathBuf,
        /// ONNX Runtime intra-op threads
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Keep only pixels with confidence at least this (upstream keeps all)
        #[arg(long, value_parser = non_negative)]
        conf_threshold: Option<f32>,
        /// Keep pixels on depth edges (upstream drops them: 3x3 depth range / depth > 0.05)
        #[arg(long)]
        no_edge_filter: bool,
        /// Drop points at depth >= this (upstream: 500); 0 disables the filter
        #[arg(long, default_value_t = 500.0, value_parser = non_negative)]
        max_depth: f32,
        /// Take every N-th frame: default 10 for video files (upstream's --interval), 1 for
        /// images and live sources (whose queue keeps the newest frame when the model is ready)
        #[arg(long, alias = "stride", value_name = "N")]
        every: Option<usize>,
        /// Video and live sources: keep this many frames per second of stream time, by the
        /// frames' timestamps (for variable-frame-rate phone videos); instead of --every
        #[arg(long, value_name = "F")]
        fps: Option<f64>,
        /// Stop after this many frames (after --every / --fps)
        #[arg(long)]
        max_frames: Option<usize>,
        /// Video and live sources: stop at the first frame this many seconds (stream time)
        /// after the first one
        #[arg(long, value_name = "SECONDS")]
        duration: Option<f64>,
        /// Video and live sources: give up when no frame arrives for this long (a stalled
        /// stream, an unreachable URL)
        #[arg(long, value_name = "SECONDS", default_value_t = 10.0)]
        read_timeout: f64,
        /// Also print each frame on stdout the moment it is final (one window after it
        /// arrived): `jsonl` is one JSON object per line with index, time, c2w, quaternion,
        /// focal, point count and window. The summary line then goes to stderr
        #[arg(long, value_enum)]
        emit: Option<Emit>,
        /// Outputs to write (comma-separated); default all but html and nerfstudio
        #[arg(long, value_delimiter = ',', value_enum)]
        outputs: Option<Vec<Output>>,
        /// Subsample the point cloud (PLY and COLMAP points) to at most this many points (seeded uniform random sample)
        #[arg(long)]
        max_points: Option<usize>,
        /// Long edge frames are resized to: a multiple of 16 from 64 to 512. 512 is upstream's
        /// and the checkpoint's training size; lower is faster, at an accuracy not measured here
        #[arg(long, default_value_t = Size::default(), value_parser = size_arg)]
        size: Size,
        /// What to do with an unreadable image in the middle of the sequence
        #[arg(long, value_enum, default_value_t = OnBadFrame::Fail)]
        on_bad_frame: OnBadFrame,
        /// Do not hash the graph files against manifest.json at load (faster for large models)
        #[arg(long)]
        skip_hash_check: bool,
        /// No progress bar on stderr
        #[arg(long, short)]
        quiet: bool,
        /// The ONNX Runtime library (else ORT_DYLIB_PATH, else next to this executable)
        #[arg(long)]
        ort_lib: Option<PathBuf>,
        /// Run an OpenVINO bf16 model directory on a CPU without bf16 instructions, which
        /// OpenVINO emulates (tens of times slower); refused without this flag
        #[arg(long)]
        allow_emulated_bf16: bool,
    },
    /// Score a reconstruction against ground truth: trajectory (ATE, RPE), depth, point cloud.
    Eval {
        /// Directory that `reconstruct` wrote
        #[arg(long)]
        run: PathBuf,
        /// Ground truth: a .npz (poses, intrinsics, depths) or a folder holding condition.npz;
        /// another run directory; a TUM trajectory file; or a folder with groundtruth.txt or
        /// poses/, depth/ and intrinsics.txt
        #[arg(long)]
        gt: PathBuf,
        /// Write the report as JSON here (atomically)
        #[arg(long)]
        out: Option<PathBuf>,
        /// Timestamp tolerance in seconds when matching frames to a TUM trajectory
        #[arg(long, default_value_t = 0.02)]
        max_time_diff: f64,
        /// The run's frame timestamps: lines `timestamp [image name]` (TUM rgb.txt); default the
        /// frame index, as in trajectory.tum
        #[arg(long)]
        frame_times: Option<PathBuf>,
        /// RPE over frame pairs this many frames apart
        #[arg(long, default_value_t = 1)]
        rpe_delta: usize,
        /// Leave out ground-truth depth at or beyond this many metres; 0: no cap
        #[arg(long, default_value_t = 0.0, value_parser = non_negative)]
        max_depth: f32,
        /// 16-bit depth PNG units per metre (1000: ScanNet, 7-Scenes; 5000: TUM)
        #[arg(long, default_value_t = 1000.0)]
        depth_scale: f64,
        /// Also score only the pixels and points with confidence at least this
        #[arg(long, value_parser = non_negative)]
        conf_threshold: Option<f32>,
        /// Score what matches when frames, depth maps or the run's end are missing, and say so
        #[arg(long)]
        allow_partial: bool,
        /// Subsample each point cloud to at most this many points for the metrics
        #[arg(long, default_value_t = 200_000)]
        cloud_max_points: usize,
        /// Write trajectory_top.png (ground truth against the aligned estimate, seen from above)
        /// and per_frame_error.png into this folder
        #[arg(long)]
        plot: Option<PathBuf>,
    },
    /// Print a model directory's contract and each graph's inputs, outputs and size.
    Info {
        #[arg(long)]
        models: PathBuf,
        #[arg(long)]
        ort_lib: Option<PathBuf>,
    },
}

struct Bar {
    enabled: bool,
}

impl Progress for Bar {
    fn frame_done(&mut self, done: usize, total: usize, elapsed: Duration) {
        if !self.enabled {
            return;
        }
        let fps = done as f64 / elapsed.as_secs_f64().max(1e-9);
        // A live source (or a video whose length is not stated) has no total.
        if total < done || total == 0 {
            eprint!("\r{done} frames  {fps:.2} fps ");
            let _ = std::io::stderr().flush();
            return;
        }
        let left = (total - done) as f64 / fps.max(1e-9);
        let width = 30;
        let filled = (done * width).checked_div(total).unwrap_or(width);
        eprint!(
            "\r[{}{}] {done}/{total} frames  {fps:.2} fps  {left:.0} s left ",
            "#".repeat(filled),
            "-".repeat(width - filled)
        );
        let _ = std::io::stderr().flush();
    }

    fn finish(&mut self) {
        if self.enabled {
            eprintln!();
        }
    }

    /// Shown with or without the bar (`--quiet` silences progress, not warnings).
    fn warning(&mut self, message: &str) {
        eprintln!("warning: {message}");
    }
}

/// A finite number >= 0: NaN would make every comparison of a filter false and keep or drop
/// everything without a word.
fn non_negative(s: &str) -> Result<f32, String> {
    let v: f32 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("{s} must be a finite number >= 0"))
    }
}

fn size_arg(s: &str) -> Result<Size, String> {
    let px = s
        .parse()
        .map_err(|_| format!("{s:?} is not a whole number of pixels"))?;
    Size::new(px).map_err(|e| e.to_string())
}

/// 2 for bad input or arguments; 1 for the rest: the model, the runtime, I/O, internal bugs.
fn exit_code(e: &Error) -> u8 {
    match e {
        Error::Invalid(_) | Error::Image { .. } => 2,
        _ => 1,
    }
}

fn selection(outputs: Option<Vec<Output>>, max_points: Option<usize>) -> OutputSelection {
    let mut s = match outputs {
        None => OutputSelection::defaults(),
        Some(list) => {
            let mut s = OutputSelection::none();
            for o in list {
                match o {
                    Output::Ply => s.points_ply = true,
                    Output::Cameras => s.cameras_json = true,
                    Output::Tum => s.trajectory_tum = true,
                    Output::Depth => s.depth = true,
                    Output::Colmap => s.colmap = true,
                    Output::Run => s.run_json = true,
                    Output::Glb => s.glb = true,
                    Output::Html => s.html = true,
                    Output::Nerfstudio => s.nerfstudio = true,
                    Output::Preview => s.preview = true,
                }
            }
            s
        }
    };
    s.max_points = max_points;
    s
}

fn info(models: PathBuf, ort_lib: Option<PathBuf>) -> Result<(), Error> {
    // `info` runs no graph, so an emulated bf16 costs it nothing.
    let opts = ModelOptions {
        ort_lib,
        session: SessionOptions {
            allow_emulated_bf16: true,
            ..SessionOptions::default()
        },
        ..Default::default()
    };
    let model = Model::open(&models, &opts)?;
    let m = model.manifest();
    let mut out = std::io::stdout().lock();
    let w =
        |out: &mut dyn Write, s: String| writeln!(out, "{s}").map_err(|e| Error::io("stdout", e));
    w(&mut out, format!("model directory  {}", models.display()))?;
    w(
        &mut out,
        format!("schema           {} v{}", m.schema, m.schema_version),
    )?;
    w(
        &mut out,
        format!(
            "config           {} (precision {})",
            m.config.name, m.precision
        ),
    )?;
    w(&mut out, format!("source           {}", m.source))?;
    w(
        &mut out,
        format!(
            "window           {} frames, stride {}",
            m.window.size, m.window.stride
        ),
    )?;
    w(
        &mut out,
        format!("onnx runtime     {}", wint3r::runtime::version()),
    )?;
    let spec = model.spec();
    w(
        &mut out,
        format!(
            "camera cache     {} bytes per slot, {} slots per frame ({:.1} KiB per frame), \
             allocated ahead by at most a quarter",
            spec.cache_bytes_per_slot(),
            spec.window / spec.stride.max(1),
            (spec.window / spec.stride.max(1) * spec.cache_bytes_per_slot()) as f64 / 1024.0
        ),
    )?;
    for (name, g) in &m.graphs {
        let size = std::fs::metadata(models.join(&g.file))
            .map(|md| md.len())
            .unwrap_or(0);
        w(
            &mut out,
            format!(
                "graph {name:<13} {} ({:.1} MB, opset {}, {} on {}, sha256 {})",
                g.file,
                size as f64 / 1e6,
                g.opset,
                g.precision,
                g.provider.as_deref().unwrap_or("cpu"),
                g.sha256.get(..12).unwrap_or(&g.sha256)
            ),
        )?;
        for t in &g.inputs {
            w(
                &mut out,
                format!(
                    "  in   {:<15} {} {}",
                    t.name,
                    t.dtype,
                    serde_json::to_string(&t.shape).unwrap_or_default()
                ),
            )?;
        }
        for t in &g.outputs {
            w(
                &mut out,
                format!(
                    "  out  {:<15} {} {}",
                    t.name,
                    t.dtype,
                    serde_json::to_string(&t.shape).unwrap_or_default()
                ),
            )?;
        }
    }
    Ok(())
}

/// Scores a run; the table goes to stderr, the JSON to `out`, the plots into `plot`, one
/// summary line to stdout.
fn eval(opts: &EvalOptions, out: Option<PathBuf>, plot: Option<PathBuf>) -> Result<u8, Error> {
    let report = wint3r::eval::evaluate(opts)?;
    eprint!("{}", report.table());
    if let Some(path) = &out {
        report.write_json(path)?;
    }
    if let Some(dir) = &plot {
        for p in wint3r::eval::plot::write(&report, dir)? {
            eprintln!("plot: {}", p.display());
        }
    }
    let t = &report.trajectory.sim3;
    println!(
        "ATE {:.6} (sim3, scale {:.6}), {} of {} frames{}",
        t.ate.rmse,
        t.scale,
        report.frames.matched,
        report.frames.run,
        out.map(|p| format!(" -> {}", p.display()))
            .unwrap_or_default()
    );
    Ok(0)
}

/// `wint3r --version`: the crate version, then the runtime that the default search (no
/// `--ort-lib`) finds, its version and what named it.
fn version() -> Result<(), Error> {
    println!("wint3r {}", env!("CARGO_PKG_VERSION"));
    wint3r::runtime::environment(None)?;
    let (path, origin) = wint3r::runtime::loaded_from()
        .ok_or_else(|| Error::Runtime("loaded, but its path was not recorded".into()))?;
    let path = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    println!(
        "onnx runtime {} from {} ({origin})",
        wint3r::runtime::version(),
        path.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if cli.version {
        return match version() {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(exit_code(&e))
            }
        };
    }
    let Some(command) = cli.command else {
        Cli::command()
            .error(
                clap::error::ErrorKind::MissingSubcommand,
                "a subcommand is required: `reconstruct`, `info` or `eval` (see --help)",
            )
            .exit();
    };
    let result = match command {
        Command::Info { models, ort_lib } => info(models, ort_lib).map(|_| 0u8),
        Command::Eval {
            run,
            gt,
            out,
            max_time_diff,
            frame_times,
            rpe_delta,
            max_depth,
            depth_scale,
            conf_threshold,
            allow_partial,
            cloud_max_points,
            plot,
        } => {
            let mut opts = EvalOptions::new(run, gt);
            opts.max_time_diff = max_time_diff;
            opts.frame_times = frame_times;
            opts.rpe_delta = rpe_delta;
            opts.max_depth = (max_depth > 0.0).then_some(f64::from(max_depth));
            opts.png_depth_scale = depth_scale;
            opts.conf_threshold = conf_threshold;
            opts.allow_partial = allow_partial;
            opts.cloud_max_points = cloud_max_points;
            eval(&opts, out, plot)
        }

        Command::Reconstruct {
            input,
            models,
            out,
            threads,
            conf_threshold,
            no_edge_filter,
            max_depth,
            every,
            fps,
            max_frames,
            duration,
            read_timeout,
            emit,
            outputs,
            max_points,
            on_bad_frame,
            size,
            skip_hash_check,
            quiet,
            ort_lib,
            allow_emulated_bf16,
        } => {
            let mut opts = ReconstructOptions::new(input, models, out);
            opts.model = ModelOptions {
                ort_lib,
                session: SessionOptions {
                    intra_threads: threads.max(1),
                    allow_emulated_bf16,
                    ..SessionOptions::default()
                },
                skip_hash_check,
            };
            opts.filter = FilterOptions {
                max_depth: (max_depth > 0.0).then_some(max_depth),
                edge_rtol: (!no_edge_filter).then_some(0.05),
                min_conf: conf_threshold,
            };
            opts.size = size;
            if !(read_timeout.is_finite() && read_timeout > 0.0) {
                eprintln!("error: --read-timeout {read_timeout}: must be above 0");
                return ExitCode::from(2);
            }
            opts.source = SourceOptions {
                every,
                fps,
                max_frames,
                duration,
                read_timeout: Duration::from_secs_f64(read_timeout),
            };
            opts.emit_jsonl = emit == Some(Emit::Jsonl);
            opts.outputs = selection(outputs, max_points);
            // transforms.json names the images inside an input folder.
            opts.outputs.images_dir = opts.input.is_dir().then(|| opts.input.clone());
            opts.on_bad_frame = if on_bad_frame == OnBadFrame::Skip {
                BadFrame::Skip
            } else {
                BadFrame::Fail
            };
            let stop = Arc::new(AtomicBool::new(false));
            let flag = stop.clone();
            // The first Ctrl-C finishes the frames pushed so far and writes them; a second one
            // exits at once (every file already written is complete: writes are atomic).
            if let Err(e) = ctrlc::set_handler(move || {
                if flag.swap(true, Ordering::SeqCst) {
                    eprintln!("\ninterrupted again: exiting without the last window");
                    std::process::exit(130);
                }
            }) {
                eprintln!("warning: cannot handle Ctrl-C: {e}");
            }
            let mut bar = Bar {
                enabled: !quiet && std::io::stderr().is_terminal(),
            };
            let jsonl = opts.emit_jsonl;
            reconstruct::run(&opts, &stop, &mut bar).map(|report| {
                let line = format!(
                    "{} frames, {} windows, {:.1} s ({:.2} frames/s) -> {}{}",
                    report.frames_written,
                    report.windows,
                    report.wall_seconds,
                    report.frames_written as f64 / report.wall_seconds.max(1e-9),
                    report.out.display(),
                    if report.skipped.is_empty() {
                        String::new()
                    } else {
                        format!(" ({} skipped)", report.skipped.len())
                    }
                );
                // stdout carries only the JSON lines when they are asked for.
                if jsonl {
                    eprintln!("{line}");
                } else {
                    println!("{line}");
                }
                if report.complete { 0 } else { 130 }
            })
        }
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("error: {}", e.chain());
            ExitCode::from(exit_code(&e))
        }
    }
}
