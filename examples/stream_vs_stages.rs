//! The stream's steady state against its graphs called alone, in one process and in the same
//! minutes: rounds of one window's two new frames pushed through a running stream, each followed
//! by the same calls made directly in the stream's order (the two frames' encoder batch, the
//! decoder step, the point head, the camera head), then by each call made twice in a row with
//! the second timed, as the bench times a stage. The bench measures the stages and the steady
//! state minutes apart; on a machine whose speed drifts, their difference is mostly that drift,
//! and alternating them here tells it from time the stream itself adds, and from what running
//! one graph again and again gains.
//!
//! ```sh
//! cargo run --release --example stream_vs_stages -- models/full-openvino 6
//! ```
//!
//! Prints, per round, the stream's wall and graph times and both kinds of direct calls' times
//! (ms), then the medians of the three and their ratios.

use std::path::PathBuf;
use std::time::Instant;

use ndarray::{Array3, Array4, Axis};
use wint3r::engine::GraphKind;
use wint3r::engine::camera_cache::CameraCache;
use wint3r::engine::graphs::Graphs;
use wint3r::eval::trajectory::median;
use wint3r::{Model, ModelOptions};

#[path = "../tests/it/common/noise.rs"]
mod synthetic;
use synthetic::noise;

const H: usize = 384;
const W: usize = 512;

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn main() -> wint3r::Result<()> {
    let mut args = std::env::args_os().skip(1);
    let dir =
        PathBuf::from(args.next().ok_or_else(|| {
            wint3r::Error::Invalid("usage: stream_vs_stages MODELS [ROUNDS]".into())
        })?);
    let rounds: usize = match args.next() {
        Some(r) => r
            .to_str()
            .and_then(|r| r.parse().ok())
            .filter(|&r| r > 0)
            .ok_or_else(|| wint3r::Error::Invalid("ROUNDS: a positive integer".into()))?,
        None => 6,
    };
    let opts = ModelOptions {
        ort_lib: std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from),
        skip_hash_check: true,
        ..Default::default()
    };
    let model = Model::open(&dir, &opts)?;
    let (m, spec, g) = (
        model.manifest().config.clone(),
        model.spec(),
        model.graphs(),
    );
    let (rows, cols) = (H / m.patch_size, W / m.patch_size);
    let frames: Vec<Array3<f32>> = (0..8)
        .map(|i| Array3::from_shape_vec((3, H, W), noise(3 * H * W, 10 + i)).expect("shape"))
        .collect();
    // The direct calls' inputs, built once: two frames, one window's tokens, the first state.
    let views: Vec<_> = frames[..2]
        .iter()
        .map(|f| f.view().insert_axis(Axis(0)))
        .collect();
    let pair = ndarray::concatenate(Axis(0), &views).expect("two frames");
    let tokens = Array4::from_shape_vec(
        (4, rows, cols, m.enc_dim),
        noise(4 * rows * cols * m.enc_dim, 2),
    )
    .expect("shape");
    let state = spec.initial_state.clone();
    let cache = CameraCache::new(spec.cache_layers, spec.cache_heads, spec.cache_head_dim);
    // A stream past its first window.
    let mut stream = model.stream()?;
    for f in &frames[..4] {
        stream.push(f.view(), ())?;
    }
    let (mut streamed, mut direct, mut repeated) = (Vec::new(), Vec::new(), Vec::new());
    let mut next = 4;
    for round in 1..=rounds {
        let before = model.run_times();
        let t = Instant::now();
        for _ in 0..2 {
            stream.push(frames[next % frames.len()].view(), ())?;
            next += 1;
        }
        let wall = ms(t);
        let after = model.run_times();
        let of = |k: GraphKind| (after.of(k) - before.of(k)).as_secs_f64() * 1e3;
        println!(
            "round {round} stream: wall {wall:.0} encoder {:.0} decoder_step {:.0} \
             point_head {:.0} camera_head {:.0}",
            of(GraphKind::Encoder),
            of(GraphKind::DecoderStep),
            of(GraphKind::PointHead),
            of(GraphKind::CameraHead)
        );
        // Each graph once in the stream's order, then each twice in a row with the second
        // call timed, as a bench repeats one graph.
        for (name, times, calls) in [("direct", &mut direct, 1), ("repeated", &mut repeated, 2)] {
            let mut t = [0.0; 4];
            for _ in 0..calls {
                let s = Instant::now();
                g.encode(pair.view())?;
                t[0] = ms(s);
            }
            let mut dec = None;
            for _ in 0..calls {
                let s = Instant::now();
                dec = Some(g.decode(tokens.view(), state.view())?);
                t[1] = ms(s);
            }
            let dec = dec.expect("one call at least");
            for _ in 0..calls {
                let s = Instant::now();
                g.point_head(dec.feat_global.view(), dec.feat_final.view())?;
                t[2] = ms(s);
            }
            for _ in 0..calls {
                let s = Instant::now();
                g.camera_head(dec.camera.view(), &cache)?;
                t[3] = ms(s);
            }
            let sum: f64 = t.iter().sum();
            println!(
                "round {round} {name}: sum {sum:.0} encoder {:.0} decoder_step {:.0} \
                 point_head {:.0} camera_head {:.0}",
                t[0], t[1], t[2], t[3]
            );
            times.push(sum);
        }
        streamed.push(wall);
    }
    let (s, d, r) = (median(streamed), median(direct), median(repeated));
    println!(
        "two frames, median of {rounds}: stream {s:.0} ms, direct calls {d:.0} ms, repeated \
         calls {r:.0} ms; stream / direct {:.3}, direct / repeated {:.3}",
        s / d,
        d / r
    );
    Ok(())
}
