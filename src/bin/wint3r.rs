//! The `wint3r` command line: `reconstruct` a sequence of images, `info` about a model directory,
//! `eval` a reconstruction against ground truth, `batch` many sequences, `serve` the model.
//!
//! Exit codes: 0 done, 1 the run failed (model, runtime, I/O), 2 bad arguments or inputs,
//! 130 stopped by SIGINT/SIGTERM (outputs valid for every finished frame, `run.json` incomplete).

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::{CommandFactory, Parser};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use wint3r::cli::{BatchArgs, Cli, Command, ReconstructArgs, ServeArgs};
use wint3r::eval::EvalOptions;
use wint3r::model::info::ModelInfo;
use wint3r::reconstruct::{self, Progress};
use wint3r::runtime::SessionOptions;
use wint3r::{Error, Model, ModelOptions};

/// The progress line, drawn by indicatif only where stderr is a terminal and `--quiet` is not
/// given: from the first frame on, frames done of the total with the rate, the time taken and
/// the time left, or a count where there is no total (a live source, or a video whose length is
/// not stated).
struct Bar {
    enabled: bool,
    /// The line, and whether it counts frames rather than fills a bar.
    shown: Option<(ProgressBar, bool)>,
}

fn bar_style(count: bool) -> ProgressStyle {
    let template = if count {
        "{spinner} {pos} frames  {msg}  {elapsed}"
    } else {
        "[{bar:30}] {pos}/{len} frames  {msg}  {elapsed}, {eta} left"
    };
    ProgressStyle::with_template(template)
        .expect("a valid template")
        .progress_chars("#>-")
}

impl Progress for Bar {
    fn frame_done(&mut self, done: usize, total: usize, elapsed: Duration) {
        if !self.enabled {
            return;
        }
        // A live source (or a video whose length is not stated) has no total.
        let count = total < done || total == 0;
        let (bar, counting) = self.shown.get_or_insert_with(|| {
            let length = (!count).then_some(total as u64);
            let bar = ProgressBar::with_draw_target(length, ProgressDrawTarget::stderr());
            (bar.with_style(bar_style(count)), count)
        });
        if *counting != count {
            bar.set_style(bar_style(count));
            *counting = count;
        }
        if !count && bar.length() != Some(total as u64) {
            bar.set_length(total as u64);
        }
        let fps = done as f64 / elapsed.as_secs_f64().max(1e-9);
        bar.set_message(format!("{fps:.2} fps"));
        bar.set_position(done as u64);
    }

    fn finish(&mut self) {
        if let Some((bar, _)) = &self.shown {
            bar.finish();
        }
    }

    /// Shown with or without the bar (`--quiet` silences progress, not warnings), above it.
    fn warning(&mut self, message: &str) {
        let print = || eprintln!("warning: {message}");
        match &self.shown {
            Some((bar, _)) => bar.suspend(print),
            None => print(),
        }
    }
}

/// 2 for bad input or arguments; 1 for the rest: the model, the runtime, I/O, internal bugs.
fn exit_code(e: &Error) -> u8 {
    e.exit_code()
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
    for note in &model.open_report().notes {
        eprintln!("warning: {note}");
    }
    let mut out = std::io::stdout().lock();
    for line in ModelInfo::of(&model).lines() {
        writeln!(out, "{line}").map_err(|e| Error::io("stdout", e))?;
    }
    Ok(())
}

/// Scores a run; the table goes to stderr, the JSON to `out`, the plots into `plot`, one
/// summary line to stdout.
fn eval(opts: &EvalOptions, out: Option<PathBuf>, plot: Option<PathBuf>) -> Result<u8, Error> {
    let (run, gt, times) = (&opts.run, &opts.gt, opts.frame_times.as_deref());
    wint3r::eval::out_paths::check(out.as_deref(), plot.as_deref(), run, gt, times)?;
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
/// `--ort-lib`) finds, its version and what named it, and the CPU's class and kernels.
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
    println!("cpu {}", wint3r::runtime::cpu::describe());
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
                "a subcommand is required: `reconstruct`, `batch`, `serve`, `info` or `eval` (see --help)",
            )
            .exit();
    };
    let result = match command {
        Command::Info(a) => info(a.models, a.ort_lib).map(|_| 0u8),
        Command::Eval(a) => eval(&EvalOptions::from(&a), a.out, a.plot),
        Command::Reconstruct(a) => run_reconstruct(&a),
        Command::Batch(a) => run_batch(&a),
        Command::Serve(a) => run_serve(&a),
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("error: {}", e.chain());
            ExitCode::from(exit_code(&e))
        }
    }
}

/// The stop flag that SIGINT/SIGTERM set: the first finishes the frames pushed so far and writes
/// them; a second one exits at once (every file already written is complete: writes are atomic).
fn stop_on_signal() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            eprintln!("\ninterrupted again: exiting without the last window");
            std::process::exit(130);
        }
    }) {
        eprintln!("warning: cannot handle Ctrl-C: {e}");
    }
    stop
}

fn run_reconstruct(args: &ReconstructArgs) -> Result<u8, Error> {
    let opts = args.options()?;
    let stop = stop_on_signal();
    let mut bar = Bar {
        enabled: !args.quiet && std::io::stderr().is_terminal(),
        shown: None,
    };
    let report = reconstruct::run_then_exit(&opts, &stop, &mut bar)?;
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
    if opts.emit_jsonl {
        eprintln!("{line}");
    } else {
        println!("{line}");
    }
    Ok(if report.complete { 0 } else { 130 })
}

/// `wint3r batch`: one line per sequence on stderr, the summary on stdout; the exit code says
/// whether every sequence succeeded (see `BatchRecord::exit_code`).
fn run_batch(args: &BatchArgs) -> Result<u8, Error> {
    let shard = match &args.shard {
        None => wint3r::batch::Shard::ALL,
        Some(s) => wint3r::batch::Shard::parse(s, &|k| std::env::var(k).ok())?,
    };
    let opts = wint3r::batch::BatchOptions {
        manifest: args.manifest.clone(),
        out_root: args.out_root.clone(),
        models: args.models.clone(),
        shard,
        resume: args.resume,
        common: args.options.clone(),
    };
    let stop = stop_on_signal();
    let mut bar = Bar {
        enabled: false,
        shown: None,
    };
    let record = wint3r::batch::run(&opts, &stop, &mut bar, &mut |line| eprintln!("{line}"))?;
    println!(
        "{} -> {}",
        record.summary(),
        wint3r::batch::record_path(&opts.out_root, shard).display()
    );
    Ok(record.exit_code())
}

/// `wint3r serve`: the listening address on stdout once bound (port 0 picks one), warnings on
/// stderr; SIGTERM or Ctrl-C drains and exits 0.
fn run_serve(args: &ServeArgs) -> Result<u8, Error> {
    let opts = args.options()?;
    wint3r::serve::run(opts, |addr| {
        println!("listening on http://{addr}");
        let _ = std::io::stdout().flush();
    })?;
    Ok(0)
}
