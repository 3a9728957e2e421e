//! Load on `wint3r serve`: concurrent live sessions on loopback, each streaming the same
//! frames; every session's poses must equal those of one session alone, and the latency of each
//! frame (sent → its final message) is reported as p50/p99.
//!
//! ```sh
//! cargo run --release --example serve_load -- --models onnx/tiny --frames-dir ../shared/data/room/rgb \
//!     --sessions 8 --frames 50 --workers 1 --threads 2 [--fps 0.5]
//! ```
//!
//! The server runs in this process on 127.0.0.1 with a port the OS picks; frames are the
//! folder's PNG/JPEG files in name order, repeated to `--frames`. Prints one JSON object.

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
}

/// One session: the poses (without the session's own fields) and each frame's latency.
async fn session(url: String, frames: Vec<Vec<u8>>, fps: f64) -> (Vec<Value>, Vec<f64>) {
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
    let (mut poses, mut latency) = (Vec::new(), Vec::new());
    while let Some(Ok(msg)) = rx.next().await {
        match msg {
            Message::Text(t) => {
                let mut v: Value = serde_json::from_str(&t).unwrap();
                match v["type"].as_str() {
                    Some("frame") => {
                        let i = v["index"].as_u64().unwrap() as usize;
                        latency.push(sent.lock().unwrap()[i].elapsed().as_secs_f64());
                        let m = v.as_object_mut().unwrap();
                        for k in ["type", "final", "dropped", "latency_seconds"] {
                            m.remove(k);
                        }
                        poses.push(v);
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
    (poses, latency)
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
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
            max_sessions: a.sessions.max(1),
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
        let (alone, alone_latency) = loop {
            match tokio_tungstenite::connect_async(url.clone()).await {
                Ok((ws, _)) => {
                    drop(ws);
                    break session(url.clone(), frames.clone(), a.fps).await;
                }
                Err(_) if start.elapsed() < Duration::from_secs(300) => {
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
                Err(e) => panic!("the server never took a session: {e}"),
            }
        };
        let t = Instant::now();
        let runs = futures_util::future::join_all(
            (0..a.sessions).map(|_| session(url.clone(), frames.clone(), a.fps)),
        )
        .await;
        let wall = t.elapsed().as_secs_f64();
        let equal = runs.iter().filter(|(p, _)| *p == alone).count();
        let mut lat: Vec<f64> = runs.iter().flat_map(|(_, l)| l.iter().copied()).collect();
        lat.sort_by(f64::total_cmp);
        let mut one = alone_latency.clone();
        one.sort_by(f64::total_cmp);
        json!({
            "cpu": wint3r::runtime::cpu::describe(),
            "sessions": a.sessions, "frames": a.frames, "workers": a.workers,
            "threads": a.threads, "size": a.size, "fps_per_session": a.fps,
            "sessions_equal_to_alone": equal,
            "alone": {"p50_s": quantile(&one, 0.5), "p99_s": quantile(&one, 0.99)},
            "concurrent": {
                "wall_s": wall,
                "frames_per_s": (a.sessions * a.frames) as f64 / wall,
                "p50_s": quantile(&lat, 0.5), "p99_s": quantile(&lat, 0.99),
            },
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
