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
//! `scripts/perf_report.py` reads the JSON.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use ndarray::Array3;
use wint3r::graphs::RunTimes;
use wint3r::runtime::SessionOptions;
use wint3r::synthetic::noise;
use wint3r::{Model, ModelOptions};

struct Args {
    models: PathBuf,
    frames: usize,
    height: usize,
    width: usize,
    at: usize,
    every: usize,
    block: usize,
    threads: usize,
}

fn parse() -> Result<Args, String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut a = Args {
        models: root.join("onnx/tiny"),
        frames: 2000,
        height: 64,
        width: 96,
        at: 100,
        every: 100,
        block: 1000,
        threads: 2,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        let num = |v: String| v.parse::<usize>().map_err(|e| format!("{flag} {v}: {e}"));
        match flag.as_str() {
            "--models" => a.models = PathBuf::from(value()?),
            "--frames" => a.frames = num(value()?)?,
            "--height" => a.height = num(value()?)?,
            "--width" => a.width = num(value()?)?,
            "--at" => a.at = num(value()?)?,
            "--every" => a.every = num(value()?)?.max(1),
            "--block" => a.block = num(value()?)?.max(1),
            "--threads" => a.threads = num(value()?)?,
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok(a)
}

/// VmRSS of this process in KiB.
fn vm_rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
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

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = parse()?;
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
    let rss_start = vm_rss_kib();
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
        emitted += stream.push(frame.view())?.len();
        block_wall += t.elapsed();
        let n = i + 1;
        if n % a.block == 0 || n == a.frames {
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
            rss_at = Some(vm_rss_kib());
        }
        if n % a.every == 0 || n == a.frames {
            samples.push(serde_json::json!({
                "frames": n,
                "rss_kib": vm_rss_kib(),
                "cache_slots": stream.cache_slots(),
                "cache_bytes": stream.cache_bytes(),
                "seconds": start.elapsed().as_secs_f64(),
            }));
        }
    }
    let rss_end = vm_rss_kib();
    let slots = stream.cache_slots();
    let cache_bytes = stream.cache_bytes();
    emitted += stream.finish()?.len();
    let out = serde_json::json!({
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
        "wall_seconds": start.elapsed().as_secs_f64(),
        "samples": samples,
        "block": a.block,
        "blocks": blocks,
    });
    println!("{out}");
    Ok(())
}
