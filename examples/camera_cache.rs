//! The camera head on a long stream, with a float32 and a float16 (`half-cache`) cache: time and
//! memory per window as the cache grows, and how far the float16 cache moves the poses.
//!
//! ```sh
//! cargo run --release --example camera_cache -- --models models/full \
//!     --half models/full-half-cache --windows 1500 --pools 4096,16384,32768 --json cc.json
//! ```
//!
//! Two parts, both on the real graphs of the two model directories (the same weights):
//! - **Stream**: `--windows` windows of the camera head alone, fed the same noise camera tokens
//!   (the head normalises its tokens first), each cache growing by its own outputs as in a
//!   stream. Prints the poses' deviation (half against float32: max and median relative, per
//!   window and overall) and each cache's size at the end.
//! - **Pools**: for each of `--pools`, both caches filled with the same noise to that many slots,
//!   then `--repeats` calls of each head, alternating, so a machine that gets busier does not
//!   favour one. Reports the median call time, the read rate of the cache (bytes of valid slots
//!   over the time above the first pool's call), and what the first call at that size adds to
//!   the peak memory (VmHWM reset before it): the session's arena growing by the call's working
//!   memory beyond the cache. An arena keeps what it grew to, so give the largest pool first
//!   for that figure, and take the read rates from an ascending run.
//!
//! Prints one JSON object (also to `--json PATH`).

use std::path::PathBuf;
use std::time::Instant;

use clap::Parser;
use ndarray::{Array2, Array4};
use serde_json::{Value, json};
use wint3r::engine::camera_cache::{CacheDtype, CameraCache};
use wint3r::engine::graphs::Graphs;
use wint3r::fs::atomic;
use wint3r::runtime::SessionOptions;
use wint3r::{Model, ModelOptions};

#[path = "common/memory.rs"]
mod memory;
#[path = "../tests/it/common/noise.rs"]
mod synthetic;
use memory::*;
use synthetic::noise;

#[derive(Parser)]
struct Args {
    /// The float32-cache model directory.
    #[arg(long)]
    models: PathBuf,
    /// The same model made with `half-cache`.
    #[arg(long)]
    half: PathBuf,
    /// Windows of the stream part (4 slots each); 0 skips it.
    #[arg(long, default_value_t = 500)]
    windows: usize,
    /// Print the stream's deviation every this many windows.
    #[arg(long, default_value_t = 100)]
    every: usize,
    /// Cache sizes (slots) of the pool part, comma-separated; empty skips it.
    #[arg(long, value_delimiter = ',', default_value = "8,4096,16384")]
    pools: Vec<usize>,
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    #[arg(long, default_value_t = 2)]
    threads: usize,
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Max and median of |a - b| / max|b| (b the float32 reference).
fn deviation(a: &[f32], b: &[f32]) -> (f64, f64) {
    let scale = b.iter().fold(0f64, |m, x| m.max(x.abs() as f64)).max(1e-30);
    let mut d: Vec<f64> = a
        .iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).abs() / scale)
        .collect();
    d.sort_by(f64::total_cmp);
    (
        d.last().copied().unwrap_or(0.0),
        d.get(d.len() / 2).copied().unwrap_or(0.0),
    )
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = Args::parse();
    let opts = ModelOptions {
        ort_lib: std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from),
        session: SessionOptions {
            intra_threads: a.threads,
            ..Default::default()
        },
        skip_hash_check: true,
    };
    let full = Model::open(&a.models, &opts)?;
    let half = Model::open(&a.half, &opts)?;
    let spec = full.spec();
    if half.spec().cache_dtype != CacheDtype::Float16 || spec.cache_dtype != CacheDtype::Float32 {
        return Err("--models must read a float32 cache and --half a float16 one".into());
    }
    let (l, h, hd) = (spec.cache_layers, spec.cache_heads, spec.cache_head_dim);
    let cam_dim = full.manifest().config.cam_dim;
    let mut out = json!({"models": a.models, "half": a.half, "threads": a.threads});

    if a.windows > 0 {
        let mut c32 = CameraCache::new(l, h, hd);
        let mut c16 = CameraCache::with_dtype(l, h, hd, CacheDtype::Float16);
        let (mut p32, mut p16) = (Vec::new(), Vec::new());
        let (mut t32, mut t16) = (0f64, 0f64);
        let mut marks = Vec::new();
        let start = Instant::now();
        for w in 0..a.windows {
            let camera = Array2::from_shape_vec((4, cam_dim), noise(4 * cam_dim, w as u64))?;
            let t = Instant::now();
            let r32 = full.graphs().camera_head(camera.view(), &c32)?;
            t32 += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let r16 = half.graphs().camera_head(camera.view(), &c16)?;
            t16 += t.elapsed().as_secs_f64();
            c32.append(r32.keys.view(), r32.values.view())?;
            c16.append(r16.keys.view(), r16.values.view())?;
            let (n32, n16) = (r32.poses.len(), r16.poses.len());
            p32.extend(r32.poses.iter().copied());
            p16.extend(r16.poses.iter().copied());
            let (max, med) = deviation(&p16[p16.len() - n16..], &p32[p32.len() - n32..]);
            if (w + 1) % a.every == 0 || w + 1 == a.windows {
                let mark = json!({
                    "window": w + 1, "slots": c32.len(), "max_rel": max, "median_rel": med,
                    "seconds_f32": t32, "seconds_f16": t16,
                    "elapsed": start.elapsed().as_secs_f64(),
                });
                eprintln!("{mark}");
                marks.push(mark);
            }
        }
        let (max, med) = deviation(&p16, &p32);
        out["stream"] = json!({
            "windows": a.windows, "slots": c32.len(),
            "poses_max_rel": max, "poses_median_rel": med,
            "bytes_f32": c32.bytes(), "bytes_f16": c16.bytes(),
            "seconds_f32": t32, "seconds_f16": t16, "marks": marks,
        });
    }

    let mut pools = Vec::new();
    for &pool in &a.pools {
        let kv = |seed| Array4::from_shape_vec((l, h, pool, hd), noise(l * h * pool * hd, seed));
        let (keys, values) = (kv(2)?, kv(3)?);
        let mut c32 = CameraCache::new(l, h, hd);
        c32.append(keys.view(), values.view())?;
        let mut c16 = CameraCache::with_dtype(l, h, hd, CacheDtype::Float16);
        c16.append(keys.view(), values.view())?;
        drop((keys, values));
        let camera = Array2::from_shape_vec((4, cam_dim), noise(4 * cam_dim, 1))?;
        let (mut s32, mut s16, mut m32, mut m16) = (vec![], vec![], vec![], vec![]);
        for r in 0..a.repeats + 1 {
            for (model, cache, secs, mem) in [
                (&full, &c32, &mut s32, &mut m32),
                (&half, &c16, &mut s16, &mut m16),
            ] {
                let reset = reset_peak();
                let (_, before) = memory_kib();
                let t = Instant::now();
                model.graphs().camera_head(camera.view(), cache)?;
                let dt = t.elapsed().as_secs_f64();
                let (peak, _) = memory_kib();
                if r == 0 {
                    // The first call grows the session's arena by what a call of this size
                    // needs beyond the cache (ONNX Runtime keeps it for the next calls).
                    if reset {
                        mem.push(peak.saturating_sub(before) as f64 / 1024.0);
                    }
                } else {
                    secs.push(dt);
                }
            }
        }
        let row = json!({
            "pool": pool,
            "cache_mib_f32": c32.bytes() as f64 / (1 << 20) as f64,
            "cache_mib_f16": c16.bytes() as f64 / (1 << 20) as f64,
            "valid_bytes_f32": 2 * l * h * pool * hd * 4,
            "median_s_f32": median(s32), "median_s_f16": median(s16),
            "first_call_peak_add_mib_f32": m32.first(),
            "first_call_peak_add_mib_f16": m16.first(),
        });
        eprintln!("{row}");
        pools.push(row);
    }
    // Read rates: the valid bytes over the time above the first pool's call.
    if let Some(base) = pools.first().cloned() {
        for p in pools.iter_mut().skip(1) {
            for (dt, bytes) in [("f32", 4.0), ("f16", 2.0)] {
                let extra = p[format!("median_s_{dt}")].as_f64().unwrap_or(0.0)
                    - base[format!("median_s_{dt}")].as_f64().unwrap_or(0.0);
                let slots = (p["pool"].as_f64().unwrap_or(0.0)
                    - base["pool"].as_f64().unwrap_or(0.0))
                    * (2 * l * h * hd) as f64;
                p[format!("read_gb_per_s_{dt}")] = json!(slots * bytes / extra.max(1e-9) / 1e9);
            }
            p["ratio_f16_over_f32"] = json!(
                p["median_s_f16"].as_f64().unwrap_or(0.0)
                    / p["median_s_f32"].as_f64().unwrap_or(1.0)
            );
        }
    }
    out["pools"] = Value::from(pools);
    let text = serde_json::to_string_pretty(&out)?;
    println!("{text}");
    if let Some(p) = &a.json {
        atomic::write_bytes(p, text.as_bytes())?;
    }
    Ok(())
}
