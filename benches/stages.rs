//! Per-stage latency on CPU ONNX Runtime (2 intra-op threads unless WINT3R_BENCH_THREADS).
//!
//! Always the committed tiny graphs; also a full-size model directory when WINT3R_BENCH_MODELS
//! names one (e.g. `models/full` exported with random weights, see README). Inputs are built
//! outside the timed loops. Resolution 512x384 (the most common bucket). WINT3R_BENCH_SECS sets
//! criterion's measurement time for the non-tiny models (default 30 s); WINT3R_BENCH_SPIN=1 lets
//! idle ONNX Runtime threads spin before they sleep (off by default, as in the runtime);
//! WINT3R_BENCH_TINY=0 leaves out the tiny graphs (for a run under the OpenVINO library,
//! `ORT_DYLIB_PATH`, with an `--openvino` export).
//!
//! Groups: `<model>/encoder_frame`, `decoder_window`, `point_head_window`, `finite_check_window`,
//! `camera_head_pool/{8,512,4096}`, `steady_state_2_frames` (one window's two new frames in a running stream),
//! plus `orchestration_share` printed once per model (wall time outside `Session::run`).
//!
//! Group `host/*` (module `host_work`): the CLI's own per-frame work outside the graphs
//! (preprocessing, filters, focal estimation, writers) on real tiny-model maps; run it alone
//! with `cargo bench --bench stages -- host/`.
//!
//! WINT3R_BENCH_JSON=PATH also writes the run's results document (schema `wint3r.bench`, defined
//! in `scripts/perf_report/schema.py`): per model its directory, the criterion ids of its benches
//! (their estimates are in `target/criterion/<id>/new/estimates.json`) and the orchestration
//! share. `scripts/perf_report` reads it.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use ndarray::{Array3, Array4};
use wint3r::engine::GraphKind;
use wint3r::engine::camera_cache::CameraCache;
use wint3r::engine::finite::Site;
use wint3r::engine::graphs::Graphs;
use wint3r::fs::atomic;
use wint3r::runtime::SessionOptions;
use wint3r::{Model, ModelOptions};

#[path = "../tests/it/common/noise.rs"]
mod synthetic;
use synthetic::noise;

const H: usize = 384;
const W: usize = 512;
/// The results document's name and layout version (scripts/perf_report/schema.py).
const SCHEMA: &str = "wint3r.bench";
const VERSION: u32 = 1;
/// The benches of every model group, as criterion names them below `<model>/`.
const BENCHES: [&str; 8] = [
    "encoder_frame",
    "decoder_window",
    "point_head_window",
    "finite_check_window",
    "camera_head_pool/8",
    "camera_head_pool/512",
    "camera_head_pool/4096",
    "steady_state_2_frames",
];

fn models() -> Vec<(String, PathBuf)> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut out = Vec::new();
    // WINT3R_BENCH_TINY=0: only the named models (e.g. under another ONNX Runtime library).
    if std::env::var("WINT3R_BENCH_TINY").map_or(true, |v| v != "0") {
        out.push(("tiny".to_string(), root.join("onnx/tiny")));
    }
    if let Some(dir) = std::env::var_os("WINT3R_BENCH_MODELS") {
        for d in std::env::split_paths(&dir) {
            let name = d
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            out.push((name, d));
        }
    }
    out
}

fn open(dir: &std::path::Path) -> Model {
    let lib = std::env::var_os("ORT_DYLIB_PATH")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join(".cache/onnxruntime/libonnxruntime.so.1.31.1")
        });
    let opts = ModelOptions {
        ort_lib: Some(lib),
        session: SessionOptions {
            intra_threads: threads(),
            // WINT3R_BENCH_SPIN=1: idle threads spin before they sleep (ONNX Runtime's own
            // default), for comparison with the runtime's default (off).
            spinning: std::env::var("WINT3R_BENCH_SPIN").is_ok_and(|v| v == "1"),
            ..Default::default()
        },
        skip_hash_check: true,
    };
    Model::open(dir, &opts).unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
}

/// Criterion's measurement time per bench: 3 s for tiny; for the other models 30 s unless
/// WINT3R_BENCH_SECS says otherwise (a full-size stage takes seconds per iteration, so criterion
/// runs its minimum of 10 samples anyway and a shorter target only trims the faster stages).
fn measurement_secs(name: &str) -> u64 {
    if name == "tiny" {
        return 3;
    }
    std::env::var("WINT3R_BENCH_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30)
}

/// Wall time outside `Session::run` over one fresh stream of a model.
struct Orchestration {
    share: f64,
    frames: usize,
    wall: Duration,
}

fn threads() -> usize {
    std::env::var("WINT3R_BENCH_THREADS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(2)
}

fn bench_model(c: &mut Criterion, name: &str, model: &Model) -> Orchestration {
    let m = model.manifest().config.clone();
    let g = model.graphs();
    let spec = model.spec();
    let (rows, cols) = (H / m.patch_size, W / m.patch_size);
    let frame = Array4::from_shape_vec((1, 3, H, W), noise(3 * H * W, 1)).unwrap();
    let tokens = Array4::from_shape_vec(
        (4, rows, cols, m.enc_dim),
        noise(4 * rows * cols * m.enc_dim, 2),
    )
    .unwrap();
    let state = spec.initial_state.clone();
    let dec = g.decode(tokens.view(), state.view()).expect("decoder");
    let mut group = c.benchmark_group(name);
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(measurement_secs(name)));
    group.bench_function("encoder_frame", |b| {
        b.iter(|| g.encode(frame.view()).unwrap())
    });
    group.bench_function("decoder_window", |b| {
        b.iter(|| g.decode(tokens.view(), state.view()).unwrap())
    });
    group.bench_function("point_head_window", |b| {
        b.iter(|| {
            g.point_head(dec.feat_global.view(), dec.feat_final.view())
                .unwrap()
        })
    });
    // The finite check of one window's decoder and point-head outputs (the stream runs it on
    // every graph output), to set against the graphs' own time.
    let pts = g
        .point_head(dec.feat_global.view(), dec.feat_final.view())
        .expect("point head");
    group.bench_function("finite_check_window", |b| {
        let site = Site {
            graph: GraphKind::DecoderStep,
            window: 0,
            frames: &[0, 1, 2, 3],
        };
        b.iter(|| {
            site.check("state_out", dec.state.view().into_dyn(), false)
                .and_then(|_| site.check("feat_final", dec.feat_final.view().into_dyn(), true))
                .and_then(|_| site.check("feat_global", dec.feat_global.view().into_dyn(), true))
                .and_then(|_| site.check("camera", dec.camera.view().into_dyn(), true))
                .and_then(|_| site.check("points", pts.points.view().into_dyn(), true))
                .and_then(|_| site.check("conf", pts.conf.view().into_dyn(), true))
                .unwrap()
        })
    });
    // A cache with exactly `pool` valid slots (one append; capacity = pool rounded up to 64),
    // built outside the timed loop: only the camera head call is timed.
    let (layers, heads, hd) = (spec.cache_layers, spec.cache_heads, spec.cache_head_dim);
    for pool in [8usize, 512, 4096] {
        let mut cache = CameraCache::new(layers, heads, hd);
        let kv = |seed| {
            Array4::from_shape_vec(
                (layers, heads, pool, hd),
                noise(layers * heads * pool * hd, seed),
            )
            .unwrap()
        };
        cache.append(kv(3).view(), kv(4).view()).unwrap();
        assert_eq!(cache.len(), pool);
        group.bench_with_input(BenchmarkId::new("camera_head_pool", pool), &pool, |b, _| {
            b.iter(|| g.camera_head(dec.camera.view(), &cache).unwrap())
        });
    }
    // Steady state: a stream already past its first window; each iteration pushes the two new
    // frames of one window (throughput is reported per frame).
    let frames: Vec<Array3<f32>> = (0..8)
        .map(|i| Array3::from_shape_vec((3, H, W), noise(3 * H * W, 10 + i)).unwrap())
        .collect();
    let mut stream = model.stream().unwrap();
    for f in &frames[..4] {
        stream.push(f.view(), ()).unwrap();
    }
    let mut i = 0usize;
    group.throughput(Throughput::Elements(2));
    group.bench_function("steady_state_2_frames", |b| {
        b.iter(|| {
            for _ in 0..2 {
                stream.push(frames[i % frames.len()].view(), ()).unwrap();
                i += 1;
            }
        })
    });
    group.finish();
    let before = model.run_times().total();
    let t = Instant::now();
    let mut s = model.stream().unwrap();
    for f in &frames {
        s.push(f.view(), ()).unwrap();
    }
    s.finish().unwrap();
    let wall = t.elapsed();
    let inside = model.run_times().total() - before;
    let share = 1.0 - inside.as_secs_f64() / wall.as_secs_f64();
    println!(
        "{name}/orchestration_share: {:.3}% of wall time outside Session::run ({} frames, {:.3} s)",
        100.0 * share,
        frames.len(),
        wall.as_secs_f64()
    );
    Orchestration {
        share,
        frames: frames.len(),
        wall,
    }
}

fn benches(c: &mut Criterion) {
    let mut results = Vec::new();
    for (name, dir) in models() {
        let model = open(&dir);
        let o = bench_model(c, &name, &model);
        results.push(serde_json::json!({
            "group": name,
            "dir": dir.display().to_string(),
            "benches": BENCHES.map(|b| format!("{name}/{b}")),
            "orchestration": {
                "percent": 100.0 * o.share,
                "frames": o.frames,
                "seconds": o.wall.as_secs_f64(),
            },
        }));
    }
    if let Some(path) = std::env::var_os("WINT3R_BENCH_JSON") {
        let doc = serde_json::json!({
            "schema": SCHEMA,
            "version": VERSION,
            "threads": threads(),
            "height": H,
            "width": W,
            "models": results,
        });
        let path = PathBuf::from(path);
        atomic::write_bytes(&path, format!("{doc:#}\n").as_bytes())
            .unwrap_or_else(|e| panic!("WINT3R_BENCH_JSON: {e}"));
    }
}

mod host_work;

criterion_group!(stages, benches);
criterion_main!(stages, host_work::host);
