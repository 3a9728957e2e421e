//! Soak: streams generated frames through a model and samples the process's resident memory.
//!
//! ```sh
//! cargo run --release --example soak -- --models onnx/tiny --frames 2000 --height 64 --width 96
//! ```
//!
//! Frames are deterministic noise (no image decoding), results are dropped as they come out, so
//! what grows is the stream itself (the camera cache: two slots per frame) plus whatever the
//! runtime and the allocator keep. Prints one JSON object on stdout: VmRSS (from
//! /proc/self/status) every `--every` frames and at `--at`, the camera cache's bytes and slots,
//! the wall time, and per block of `--block` frames (default 1000) the mean time per frame split
//! into the camera head graph, the other three graphs and the rest (orchestration); the same
//! blocks go to stderr as one line each, so a long run shows whether everything but the camera
//! head (which attends over a cache growing with the sequence) stays flat.
//! `--json PATH` also writes that object to a file; `scripts/perf_report` reads it there. Its
//! `schema` and `version` name the layout, defined in `scripts/perf_report/schema.py`: bump the
//! version there and here together.

use std::num::NonZeroUsize;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Parser;
use ndarray::Array3;
use wint3r::engine::graphs::RunTimes;
use wint3r::fs::atomic;
use wint3r::runtime::SessionOptions;
use wint3r::{Model, ModelOptions};

#[path = "common/memory.rs"]
mod memory;
#[path = "../tests/it/common/noise.rs"]
mod synthetic;
use synthetic::noise;

/// Streams generated frames through a model and samples the resident memory.
#[derive(Parser)]
struct Args {
    /// Model directory.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/onnx/tiny"))]
    models: PathBuf,
    /// Frames to stream.
    #[arg(long, default_value_t = 2000)]
    frames: usize,
    /// Frame height in pixels (a multiple of the model's patch size).
    #[arg(long, default_value_t = 64)]
    height: usize,
    /// Frame width in pixels (a multiple of the model's patch size).
    #[arg(long, default_value_t = 96)]
    width: usize,
    /// Frame count at which VmRSS is taken as the baseline of the growth.
    #[arg(long, default_value_t = 100)]
    at: usize,
    /// VmRSS sample every N frames.
    #[arg(long, default_value = "100")]
    every: NonZeroUsize,
    /// Frames per timing block.
    #[arg(long, default_value = "1000")]
    block: NonZeroUsize,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Also write the results document (schema `wint3r.soak`) to this file, atomically.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Timing of one block of frames: `push` wall time and the graph times inside it.
struct Block {
    first: usize,
    frames: usize,
    wall: Duration,
    graphs: RunTimes,
}

impl Block {
    fn report(&self, cache_slots: usize) -> serde_json::Value {
        let ms = |d: Duration| 1e3 * d.as_secs_f64() / self.frames as f64;
        let camera = self.graphs.camera_head;
        let other = self.graphs.total().saturating_sub(camera);
        let rest = self.wall.saturating_sub(self.graphs.total());
        let share = camera.as_secs_f64() / self.wall.as_secs_f64().max(f64::MIN_POSITIVE);
        eprintln!(
            "frames {:>6}..{:<6} {:8.3} ms/frame: camera head {:7.3} ({:5.1}%), other graphs {:7.3}, \
             outside graphs {:6.3}; cache {} slots",
            self.first,
            self.first + self.frames,
            ms(self.wall),
            ms(camera),
            100.0 * share,
            ms(other),
            ms(rest),
            cache_slots
        );
        serde_json::json!({
            "first_frame": self.first,
            "frames": self.frames,
            "ms_per_frame": ms(self.wall),
            "camera_head_ms_per_frame": ms(camera),
            "other_graphs_ms_per_frame": ms(other),
            "encoder_ms_per_frame": ms(self.graphs.encoder),
            "decoder_step_ms_per_frame": ms(self.graphs.decoder_step),
            "point_head_ms_per_frame": ms(self.graphs.point_head),
            "outside_graphs_ms_per_frame": ms(rest),
            "camera_head_share": share,
            "cache_slots": cache_slots,
        })
    }
}

/// The results document's name and layout version (scripts/perf_report/schema.py).
const SCHEMA: &str = "wint3r.soak";
const VERSION: u32 = 1;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = Args::parse();
    let (every, block) = (a.every.get(), a.block.get());
    let opts = ModelOptions {
        ort_lib: std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from),
        session: SessionOptions {
            intra_threads: a.threads,
            ..Default::default()
        },
        skip_hash_check: true,
    };
    let model = Model::open(&a.models, &opts)?;
    let mut stream = model.stream()?;
    let (h, w) = (a.height, a.width);
    let rss_start = memory::memory_kib().1;
    let mut samples = Vec::new();
    let mut rss_at = None;
    let mut emitted = 0usize;
    let mut blocks = Vec::new();
    let (mut block_start, mut block_wall, mut block_times) =
        (0usize, Duration::ZERO, model.run_times());
    let start = Instant::now();
    for i in 0..a.frames {
        let frame = Array3::from_shape_vec((3, h, w), noise(3 * h * w, i as u64))?;
        let t = Instant::now();
        emitted += stream.push(frame.view(), ())?.len();
        block_wall += t.elapsed();
        let n = i + 1;
        if n % block == 0 || n == a.frames {
            let now = model.run_times();
            let block = Block {
                first: block_start,
                frames: n - block_start,
                wall: block_wall,
                graphs: now.since(&block_times),
            };
            blocks.push(block.report(stream.cache_slots()));
            (block_start, block_wall, block_times) = (n, Duration::ZERO, now);
        }
        if n == a.at {
            rss_at = Some(memory::memory_kib().1);
        }
        if n % every == 0 || n == a.frames {
            samples.push(serde_json::json!({
                "frames": n,
                "rss_kib": memory::memory_kib().1,
                "cache_slots": stream.cache_slots(),
                "cache_bytes": stream.cache_bytes(),
                "seconds": start.elapsed().as_secs_f64(),
            }));
        }
    }
    let rss_end = memory::memory_kib().1;
    let slots = stream.cache_slots();
    let cache_bytes = stream.cache_bytes();
    emitted += stream.finish()?.len();
    let out = serde_json::json!({
        "schema": SCHEMA,
        "version": VERSION,
        "models": a.models.display().to_string(),
        "frames": a.frames,
        "height": h,
        "width": w,
        "threads": a.threads,
        "emitted": emitted,
        "at": a.at,
        "rss_start_kib": rss_start,
        "rss_at_kib": rss_at,
        "rss_end_kib": rss_end,
        "cache_slots": slots,
        "cache_bytes": cache_bytes,
        "cache_bytes_per_slot": model.spec().cache_bytes_per_slot(),
        "cache_layers": model.spec().cache_layers,
        "cache_heads": model.spec().cache_heads,
        "cache_head_dim": model.spec().cache_head_dim,
        "wall_seconds": start.elapsed().as_secs_f64(),
        "samples": samples,
        "block": block,
        "blocks": blocks,
    });
    println!("{out}");
    if let Some(path) = &a.json {
        atomic::write_bytes(path, format!("{out:#}\n").as_bytes())?;
    }
    Ok(())
}
