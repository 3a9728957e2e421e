//! Load on `wint3r serve`: concurrent live sessions on loopback, each streaming the same
//! frames; every session's poses must equal those of one session alone, and the latency of each
//! frame, sent → its provisional pose and sent → its final message, is reported as p50/p90/p99;
//! so is how far each provisional pose is from the final one of the same frame (in the session
//! alone).
//!
//! ```sh
//! cargo run --release --example serve_load -- --models onnx/tiny --frames-dir ../shared/data/room/rgb \
//!     --sessions 8 --frames 50 --workers 1 --threads 2 [--fps 0.5]
//! ```
//!
//! The server runs in this process on 127.0.0.1 with a port the OS picks; frames are the
//! folder's PNG/JPEG files in name order, repeated to `--frames`. `--sessions 0` runs the
//! session alone only. Prints one JSON object.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Parser;
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use wint3r::serve::{Limits, ServeOptions};

#[derive(Parser)]
struct Args {
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/onnx/tiny"))]
    models: PathBuf,
    #[arg(long)]
    frames_dir: PathBuf,
    #[arg(long, default_value_t = 8)]
    sessions: usize,
    #[arg(long, default_value_t = 50)]
    frames: usize,
    #[arg(long, default_value_t = 1)]
    workers: usize,
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Frames per second each session sends; 0: as fast as the server takes them (a
    /// recording, paced by backpressure: the latency then includes the queue)
    #[arg(long, default_value_t = 0.0)]
    fps: f64,
    /// `--size` of the sessions' frames
    #[arg(long, default_value_t = 512)]
    size: usize,
    #[arg(long)]
    ort_lib: Option<PathBuf>,
    /// Frames of a first session, as fast as taken and not measured, so that the measured ones
    /// find the model warm (a large model's first window is slow)
    #[arg(long, default_value_t = 0)]
    warmup: usize,
}

/// What one session got.
#[derive(Default)]
struct Got {
    /// The final poses, without the session's own fields.
    poses: Vec<Value>,
    /// Seconds from each frame's send to its final message.
    latency: Vec<f64>,
    /// The provisional messages as they came, and the seconds from send to each.
    provisional: Vec<Value>,
    provisional_latency: Vec<f64>,
}

/// One session at `fps` (0: as fast as taken).
async fn session(url: String, frames: Vec<Vec<u8>>, fps: f64) -> Got {
    let (ws, _) = tokio_tungstenite::connect_async(url)
        .await
        .expect("connect");
    let (mut tx, mut rx) = ws.split();
    let sent: std::sync::Arc<std::sync::Mutex<Vec<Instant>>> = Default::default();
    let log = sent.clone();
    let sender = tokio::spawn(async move {
        let start = tokio::time::Instant::now();
        for (i, f) in frames.into_iter().enumerate() {
            if fps > 0.0 {
                tokio::time::sleep_until(start + Duration::from_secs_f64(i as f64 / fps)).await;
            }
            log.lock().unwrap().push(Instant::now());
            tx.send(Message::Binary(f.into())).await.expect("send");
        }
        tx.send(Message::Text(r#"{"type":"end"}"#.into()))
            .await
            .expect("end");
        tx
    });
    let mut got = Got::default();
    while let Some(Ok(msg)) = rx.next().await {
        match msg {
            Message::Text(t) => {
                let mut v: Value = serde_json::from_str(&t).unwrap();
                match v["type"].as_str() {
                    Some("frame") => {
                        let i = v["index"].as_u64().unwrap() as usize;
                        let s = sent.lock().unwrap()[i].elapsed().as_secs_f64();
                        if v["final"] == false {
                            got.provisional_latency.push(s);
                            got.provisional.push(v);
                            continue;
                        }
                        got.latency.push(s);
                        let m = v.as_object_mut().unwrap();
                        for k in ["type", "final", "dropped", "latency_seconds"] {
                            m.remove(k);
                        }
                        got.poses.push(v);
                    }
                    Some("error") => panic!("{v}"),
                    _ => {}
                }
            }
            Message::Close(_) => break,
            _ => {}
        }
    }
    drop(sender.await);
    got
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// p50/p90/p99 (null for no samples).
fn quantiles(samples: impl IntoIterator<Item = f64>) -> Value {
    let mut v: Vec<f64> = samples.into_iter().collect();
    if v.is_empty() {
        return Value::Null;
    }
    v.sort_by(f64::total_cmp);
    json!({"n": v.len(), "p50_s": quantile(&v, 0.5), "p90_s": quantile(&v, 0.9), "p99_s": quantile(&v, 0.99)})
}

/// A message's camera centre and unit quaternion (x, y, z, w).
fn centre_and_rotation(v: &Value) -> ([f64; 3], [f64; 4]) {
    let m: [[f64; 4]; 4] = serde_json::from_value(v["c2w"].clone()).unwrap();
    let q: [f64; 4] = serde_json::from_value(v["quaternion"].clone()).unwrap();
    ([m[0][3], m[1][3], m[2][3]], q)
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

/// How far each provisional pose is from the final pose of the same frame: the translation,
/// alone and against the trajectory's extent (the largest distance between two final camera
/// centres), and the rotation angle.
fn provisional_to_final(got: &Got) -> Value {
    let finals: Vec<([f64; 3], [f64; 4])> = got.poses.iter().map(centre_and_rotation).collect();
    let extent = finals
        .iter()
        .flat_map(|a| finals.iter().map(move |b| distance(a.0, b.0)))
        .fold(0.0, f64::max);
    let frames: Vec<Value> = got
        .provisional
        .iter()
        .map(|p| {
            let i = p["index"].as_u64().unwrap() as usize;
            let ((tp, qp), (tf, qf)) = (centre_and_rotation(p), finals[i]);
            let d = distance(tp, tf);
            // The rotation angle, 4 atan2(|p − q|, |p + q|) with q's sign taken to p's side:
            // exact 0 for equal rotations, where the arccosine of a dot product rounded just
            // below 1 is not.
            let s = (0..4).map(|k| qp[k] * qf[k]).sum::<f64>().signum();
            let norm = |sign: f64| {
                (0..4)
                    .map(|k| (qp[k] + sign * s * qf[k]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            };
            let angle = 2.0 * 2.0 * norm(-1.0).atan2(norm(1.0));
            json!({
                "index": i, "windows": [p["window"].clone(), got.poses[i]["window"].clone()],
                "translation": d, "translation_of_extent": d / extent,
                "rotation_deg": angle.to_degrees(),
            })
        })
        .collect();
    json!({"extent": extent, "frames": frames})
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

fn main() {
    let a = Args::parse();
    let mut files: Vec<PathBuf> = std::fs::read_dir(&a.frames_dir)
        .expect("--frames-dir")
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.extension()
                .is_some_and(|e| e == "png" || e == "jpg" || e == "jpeg")
        })
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no frames in {}", a.frames_dir.display());
    let frames: Vec<Vec<u8>> = (0..a.frames)
        .map(|i| std::fs::read(&files[i % files.len()]).unwrap())
        .collect();
    let jobs = tempfile::tempdir().unwrap();
    let opts = ServeOptions {
        models: a.models.clone(),
        addr: "127.0.0.1:0".parse().unwrap(),
        token: None,
        workers: a.workers,
        model: wint3r::ModelOptions {
            ort_lib: a.ort_lib.clone(),
            session: wint3r::runtime::SessionOptions {
                intra_threads: a.threads,
                ..Default::default()
            },
            ..Default::default()
        },
        jobs_dir: jobs.path().to_path_buf(),
        limits: Limits {
            // One more for the probe that waits for the models, which may not have closed yet.
            max_sessions: a.sessions.max(1) + 1,
            idle_timeout: Duration::from_secs(600),
            ..Limits::default()
        },
        reconstruct_args: vec!["--size".into(), a.size.to_string().into()],
        shutdown_grace: Duration::from_secs(60),
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let (addr_tx, addr_rx) = std::sync::mpsc::channel();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = rt.spawn(wint3r::serve::serve(
        opts,
        async {
            let _ = stop_rx.await;
        },
        move |addr| addr_tx.send(addr).unwrap(),
    ));
    let addr = addr_rx.recv().unwrap();
    let url = format!("ws://{addr}/v1/stream?points=0");
    let report = rt.block_on(async {
        // Ready once one session alone ran: its poses are the reference.
        let start = Instant::now();
        let load_before = load_average();
        let alone = loop {
            match tokio_tungstenite::connect_async(url.clone()).await {
                Ok((ws, _)) => {
                    drop(ws);
                    if a.warmup > 0 {
                        let first = frames.iter().cycle().take(a.warmup).cloned().collect();
                        session(url.clone(), first, 0.0).await;
                    }
                    break session(url.clone(), frames.clone(), a.fps).await;
                }
                Err(_) if start.elapsed() < Duration::from_secs(300) => {
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
                Err(e) => panic!("the server never took a session: {e}"),
            }
        };
        let load_alone = load_average();
        let t = Instant::now();
        let runs = futures_util::future::join_all(
            (0..a.sessions).map(|_| session(url.clone(), frames.clone(), a.fps)),
        )
        .await;
        let wall = t.elapsed().as_secs_f64();
        let equal = runs.iter().filter(|r| r.poses == alone.poses).count();
        let concurrent = (a.sessions > 0).then(|| {
            json!({
                "wall_s": wall,
                "frames_per_s": (a.sessions * a.frames) as f64 / wall,
                "final": quantiles(runs.iter().flat_map(|r| r.latency.iter().copied())),
                "provisional": quantiles(runs.iter().flat_map(|r| r.provisional_latency.iter().copied())),
                "load_average_after": load_average(),
            })
        });
        json!({
            "cpu": wint3r::runtime::cpu::describe(),
            "models": a.models,
            "sessions": a.sessions, "frames": a.frames, "workers": a.workers,
            "threads": a.threads, "size": a.size, "fps_per_session": a.fps, "warmup": a.warmup,
            "sessions_equal_to_alone": equal,
            "load_average_before": load_before,
            "alone": {
                "final": quantiles(alone.latency.iter().copied()),
                "provisional": quantiles(alone.provisional_latency.iter().copied()),
                "load_average_after": load_alone,
                "provisional_to_final": provisional_to_final(&alone),
            },
            "concurrent": concurrent,
        })
    });
    let _ = stop_tx.send(());
    rt.block_on(server).unwrap().unwrap();
    println!("{report}");
    assert_eq!(
        report["sessions_equal_to_alone"], a.sessions,
        "a concurrent session's poses differ from one alone"
    );
}
