//! The `wint3r` command line: `reconstruct` a sequence of images, `info` about a model directory.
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
use wint3r::filter::FilterOptions;
use wint3r::preprocess::Size;
use wint3r::reconstruct::{self, BadFrame, Progress, ReconstructOptions};
use wint3r::runtime::SessionOptions;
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
enum OnBadFrame {
    /// stop the run at the first unreadable frame (default: a silently shorter sequence changes every pose)
    Fail,
    /// leave the frame out, record it in run.json and go on
    Skip,
}

#[derive(Subcommand)]
enum Command {
    /// Reconstruct a sequence: a folder of images (natural order), a glob, or a text file of paths.
    Reconstruct {
        /// Folder, glob (e.g. 'frames/*.jpg') or a text file with one image path per line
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
        /// Take every N-th image of the input
        #[arg(long, default_value_t = 1)]
        stride: usize,
        /// Stop after this many images (after --stride)
        #[arg(long)]
        max_frames: Option<usize>,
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
                "a subcommand is required: `reconstruct` or `info` (see --help)",
            )
            .exit();
    };
    let result = match command {
        Command::Info { models, ort_lib } => info(models, ort_lib).map(|_| 0u8),
        Command::Reconstruct {
            input,
            models,
            out,
            threads,
            conf_threshold,
            no_edge_filter,
            max_depth,
            stride,
            max_frames,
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
            opts.frame_stride = stride;
            opts.max_frames = max_frames;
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
            reconstruct::run(&opts, &stop, &mut bar).map(|report| {
                println!(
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
