//! A live session: `GET /v1/stream` upgraded to a WebSocket. The client sends frames (one JPEG
//! or PNG per binary message) and `{"type":"end"}`; the server answers each frame as soon as its
//! first window ran with its provisional pose (`"final": false`, unless the client asked for
//! none), and as it becomes final with a text message, the `--emit jsonl` object plus
//! `"type": "frame"` and `"final": true`, and then a binary message of the frame's points
//! ([`super::points`]).
//!
//! The socket's task never runs model work: it checks each frame's header against the limits
//! and queues it ([`FrameQueue`]); the session's windows run on one worker instance, on a
//! blocking thread, through [`reconstruct::run_source_into`] — the same run as `wint3r
//! reconstruct`, so the poses are those of the command line on the same frames.

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::body::Bytes;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::{Value, json};
use tokio::sync::mpsc;

use super::app::{App, error_response, unavailable};
use super::limits::check_frame;
use super::metrics::{Stage, add};
use super::points;
use super::queue::{FrameQueue, Offer, Policy, Taken};
use super::workers::Lease;
use crate::engine::Provisional;
use crate::reconstruct::{self, Progress, ReconstructOptions};
use crate::sources::{Frame, Source};
use crate::writers::{FrameContext, RunSummary, SequenceInfo, Sink, camera_to_world, jsonl_object};
use crate::{Error, FrameResult, Result};

/// Points per frame when the client names no budget.
pub const DEFAULT_POINTS: usize = 20_000;

/// Close codes (RFC 6455 §7.4.1).
const NORMAL: u16 = 1000;
const GOING_AWAY: u16 = 1001;
const POLICY: u16 = 1008;
const TOO_BIG: u16 = 1009;
const INTERNAL: u16 = 1011;

/// Messages the worker may have ready before it waits for the socket (a slow reader slows
/// the worker, not the server's memory).
const OUT_CAPACITY: usize = 16;

#[derive(Debug, Deserialize)]
pub struct StreamQuery {
    /// `1` or `true`: a live camera (keep-newest queue, drops counted).
    live: Option<String>,
    /// Points per frame in the binary message; 0: no binary messages.
    points: Option<usize>,
    /// `0` or `false`: no provisional poses, only final frames.
    provisional: Option<String>,
}

/// A frame on its way from the socket to the worker.
struct Incoming {
    bytes: Bytes,
    /// Its place among the frames the client sent (refused ones included).
    number: usize,
    arrived: Instant,
}

enum Out {
    Text(String),
    Binary(Vec<u8>),
}

/// What the socket's task and the worker share.
struct Shared {
    queue: FrameQueue<Incoming>,
    /// Arrival of each queued frame by name, for its latency when it becomes final.
    arrivals: Mutex<HashMap<String, Instant>>,
    /// The worker waits for a frame (so a quiet client is idle, not waiting on a window).
    waiting: AtomicBool,
    refused: AtomicU64,
}

pub async fn stream(
    State(app): State<Arc<App>>,
    Query(q): Query<StreamQuery>,
    ws: WebSocketUpgrade,
) -> Response {
    let Some(workers) = app.workers() else {
        add(&app.metrics.sessions_refused, 1);
        return unavailable("the models are still opening: try again (see /readyz)");
    };
    let limits = &app.settings.limits;
    let budget = q.points.unwrap_or(DEFAULT_POINTS);
    if budget > limits.max_points {
        return error_response(
            axum::http::StatusCode::BAD_REQUEST,
            "bad_request",
            &format!(
                "points={budget} is over this server's {} (--max-points)",
                limits.max_points
            ),
        );
    }
    let live = matches!(q.live.as_deref(), Some("1" | "true" | "yes"));
    let provisional = !matches!(q.provisional.as_deref(), Some("0" | "false" | "no"));
    let Some(running) = app.drain.enter() else {
        add(&app.metrics.sessions_refused, 1);
        return unavailable("the server is shutting down");
    };
    let Some(slot) = app.admit_session() else {
        add(&app.metrics.sessions_refused, 1);
        return unavailable(&format!(
            "{} live sessions are open, this server's --max-sessions: try again later",
            limits.max_sessions
        ));
    };
    let max = limits.max_message_bytes;
    ws.max_message_size(max)
        .max_frame_size(max)
        .on_upgrade(move |socket| async move {
            let lease = workers.lease();
            let wants = Wants {
                live,
                budget,
                provisional,
            };
            session(socket, app, lease, wants).await;
            drop((slot, running));
        })
        .into_response()
}

fn close(code: u16, reason: &str) -> Message {
    Message::Close(Some(CloseFrame {
        code,
        reason: reason.into(),
    }))
}

fn error_message(code: &str, message: &str, frame: Option<usize>) -> String {
    let mut v = json!({"type": "error", "code": code, "message": message});
    if let Some(f) = frame {
        v["frame"] = json!(f);
    }
    v.to_string()
}

/// What the client asked for at connect.
#[derive(Clone, Copy)]
struct Wants {
    live: bool,
    /// Points per frame in the binary message.
    budget: usize,
    /// Provisional poses as well as final frames.
    provisional: bool,
}

async fn session(mut socket: WebSocket, app: Arc<App>, lease: Lease, wants: Wants) {
    let Wants { live, budget, .. } = wants;
    let id = app.next_session_id();
    let limits = app.settings.limits.clone();
    let policy = if live {
        Policy::KeepNewest
    } else {
        Policy::Block
    };
    let shared = Arc::new(Shared {
        queue: FrameQueue::new(limits.queue_frames, policy),
        arrivals: Mutex::new(HashMap::new()),
        waiting: AtomicBool::new(true),
        refused: AtomicU64::new(0),
    });
    app.register_session(id, {
        let s = shared.clone();
        Box::new(move || s.queue.len())
    });
    add(&app.metrics.sessions_started, 1);
    let hello = json!({
        "type": "ready",
        "session": id,
        "worker": lease.index(),
        "live": live,
        "points": budget,
        "provisional": wants.provisional,
        "queue_frames": limits.queue_frames,
        "max_message_bytes": limits.max_message_bytes,
        "max_frame_pixels": limits.max_frame_pixels,
        "idle_timeout_seconds": limits.idle_timeout.as_secs_f64(),
    });
    let (tx, mut rx) = mpsc::channel::<Out>(OUT_CAPACITY);
    let worker = {
        let (shared, app) = (shared.clone(), app.clone());
        let opts = app.session_options(id);
        tokio::task::spawn_blocking(move || work(&lease, &shared, &app, opts, wants, tx))
    };
    let mut client_gone = socket
        .send(Message::Text(hello.to_string().into()))
        .await
        .is_err();
    let mut ended = false;
    let mut pending: Option<Incoming> = None;
    let mut received = 0usize;
    let mut last = Instant::now();
    let mut farewell = (NORMAL, "end of the sequence".to_string());
    let stopping = app.drain.clone();
    let shutdown = stopping.stopped();
    tokio::pin!(shutdown);
    while !client_gone {
        let idle_at = tokio::time::Instant::from_std(last + limits.idle_timeout);
        tokio::select! {
            biased;
            out = rx.recv() => {
                let msg = match out {
                    Some(Out::Text(t)) => Message::Text(t.into()),
                    Some(Out::Binary(b)) => Message::Binary(b.into()),
                    // The worker is done and said so.
                    None => break,
                };
                last = Instant::now();
                client_gone = socket.send(msg).await.is_err();
            }
            () = &mut shutdown, if !ended => {
                ended = true;
                // A frame read but still waiting for room is queued first: the client sent
                // it before the stop, so it is finished too.
                if pending.is_none() {
                    shared.queue.end();
                }
                farewell = (GOING_AWAY, "the server is shutting down".into());
                let note = json!({"type": "shutdown", "message": "the server is shutting down: \
                    the frames queued are finished and sent, then the session closes"});
                client_gone = socket.send(Message::Text(note.to_string().into())).await.is_err();
            }
            () = shared.queue.room(), if pending.is_some() => {
                if let Some(item) = pending.take() {
                    pending = offer(&shared, &app, item);
                }
                if ended && pending.is_none() {
                    shared.queue.end();
                }
            }
            () = tokio::time::sleep_until(idle_at), if !ended => {
                let busy = !shared.waiting.load(Ordering::SeqCst) || shared.queue.len() > 0;
                if busy {
                    last = Instant::now();
                    continue;
                }
                let why = format!(
                    "no message for {} s (the server's --idle-timeout)",
                    limits.idle_timeout.as_secs_f64()
                );
                let _ = socket.send(Message::Text(error_message("idle_timeout", &why, None).into())).await;
                let _ = socket.send(close(POLICY, "idle timeout")).await;
                client_gone = true;
            }
            msg = socket.recv(), if pending.is_none() => {
                last = Instant::now();
                match msg {
                    Some(Ok(Message::Binary(bytes))) => {
                        let number = received;
                        received += 1;
                        if ended {
                            let text = error_message("frame_after_end", "a frame after {\"type\":\"end\"} is not part of the sequence: left out", Some(number));
                            shared.refused.fetch_add(1, Ordering::SeqCst);
                            add(&app.metrics.frames_refused, 1);
                            client_gone = socket.send(Message::Text(text.into())).await.is_err();
                            continue;
                        }
                        add(&app.metrics.frames_received, 1);
                        if let Err(r) = check_frame(&bytes, limits.max_frame_pixels) {
                            shared.refused.fetch_add(1, Ordering::SeqCst);
                            add(&app.metrics.frames_refused, 1);
                            let text = error_message(r.code(), &r.message(limits.max_frame_pixels), Some(number));
                            client_gone = socket.send(Message::Text(text.into())).await.is_err();
                            continue;
                        }
                        let item = Incoming { bytes, number, arrived: Instant::now() };
                        pending = offer(&shared, &app, item);
                    }
                    Some(Ok(Message::Text(text))) => {
                        match serde_json::from_str::<Value>(&text) {
                            Ok(v) if v.get("type").and_then(Value::as_str) == Some("end") => {
                                ended = true;
                                shared.queue.end();
                            }
                            Ok(_) => {
                                let t = error_message("bad_message", "unknown message: the client sends frames (binary) and {\"type\":\"end\"}", None);
                                client_gone = socket.send(Message::Text(t.into())).await.is_err();
                            }
                            Err(e) => {
                                let t = error_message("bad_message", &format!("a text message must be JSON ({e})"), None);
                                client_gone = socket.send(Message::Text(t.into())).await.is_err();
                            }
                        }
                    }
                    Some(Ok(Message::Ping(_) | Message::Pong(_))) => {}
                    Some(Ok(Message::Close(_))) | None => client_gone = true,
                    Some(Err(e)) => {
                        let text = e.to_string();
                        let (code, what) = if text.contains("too long") || text.contains("too big") || text.contains("Space limit") {
                            (TOO_BIG, format!("a message is over this server's {} bytes (--max-message-bytes)", limits.max_message_bytes))
                        } else {
                            (POLICY, format!("the connection failed: {text}"))
                        };
                        let code_name = if code == TOO_BIG { "message_too_big" } else { "protocol" };
                        let _ = socket.send(Message::Text(error_message(code_name, &what, None).into())).await;
                        let _ = socket.send(close(code, code_name)).await;
                        client_gone = true;
                    }
                }
            }
        }
    }
    if client_gone {
        // Nobody reads the results: the queued frames go, the window running finishes.
        shared.queue.abandon();
        drop(rx);
    } else {
        let _ = socket.send(close(farewell.0, &farewell.1)).await;
    }
    if worker.await.is_err() {
        // A panic on the worker is a bug; the session is over all the same.
        let _ = socket.send(close(INTERNAL, "internal error")).await;
    }
    shared.queue.close();
    app.unregister_session(id);
}

/// Queues a frame under the session's policy; gives it back when the queue is full.
fn offer(shared: &Shared, app: &App, item: Incoming) -> Option<Incoming> {
    match shared.queue.offer(item) {
        Offer::Queued | Offer::Closed => None,
        Offer::QueuedDropping => {
            add(&app.metrics.frames_dropped, 1);
            None
        }
        Offer::Full(item) => Some(item),
    }
}

/// The worker thread: the session's whole run, then its summary.
fn work(
    lease: &Lease,
    shared: &Arc<Shared>,
    app: &Arc<App>,
    opts: ReconstructOptions,
    wants: Wants,
    tx: mpsc::Sender<Out>,
) {
    let mut source = NetSource {
        shared: shared.clone(),
        app: app.clone(),
        tx: tx.clone(),
        accepted: 0,
        returned: None,
    };
    let sink = FrameSink {
        shared: shared.clone(),
        app: app.clone(),
        tx: tx.clone(),
        budget: wants.budget,
    };
    let mut progress = ToClient {
        shared: shared.clone(),
        tx: tx.clone(),
        provisional: wants.provisional,
    };
    let never = AtomicBool::new(false);
    let result = reconstruct::run_source_into(
        lease.model(),
        &mut source,
        &opts,
        &never,
        &mut progress,
        Box::new(sink),
    );
    let dropped = shared.queue.dropped();
    let refused = shared.refused.load(Ordering::SeqCst);
    let end = match result {
        Ok(r) => json!({
            "type": "end", "frames": r.frames_written, "windows": r.windows,
            "dropped": dropped, "refused": refused,
        }),
        // A session whose client sent no frame (or only refused ones) is no failure.
        Err(_) if source.accepted == 0 => json!({
            "type": "end", "frames": 0, "windows": 0, "dropped": dropped, "refused": refused,
        }),
        Err(e) => json!({
            "type": "error", "code": "failed", "message": e.chain(),
            "dropped": dropped, "refused": refused,
        }),
    };
    let _ = tx.blocking_send(Out::Text(end.to_string()));
    let _ = std::fs::remove_dir_all(&opts.out);
}

/// The session's frames as a [`Source`]: taken from the queue, decoded here on the worker.
struct NetSource {
    shared: Arc<Shared>,
    app: Arc<App>,
    tx: mpsc::Sender<Out>,
    accepted: usize,
    /// When the last frame was handed to the run: the time to the next call is its step.
    returned: Option<Instant>,
}

impl Source for NetSource {
    fn next_frame(&mut self, _stop: &AtomicBool) -> Option<Result<Frame>> {
        if let Some(t) = self.returned.take() {
            self.app
                .metrics
                .observe(Stage::Step, t.elapsed().as_secs_f64());
        }
        loop {
            self.shared.waiting.store(true, Ordering::SeqCst);
            let item = match self.shared.queue.take(Duration::from_millis(200)) {
                Taken::Item(i) => i,
                Taken::End => return None,
                Taken::TimedOut => continue,
            };
            self.shared.waiting.store(false, Ordering::SeqCst);
            let m = &self.app.metrics;
            m.observe(Stage::Queue, item.arrived.elapsed().as_secs_f64());
            let name = format!("frame_{:06}", item.number);
            let t = Instant::now();
            match crate::preprocess::decode_rgb(&item.bytes, Path::new(&name)) {
                Ok(image) => {
                    m.observe(Stage::Decode, t.elapsed().as_secs_f64());
                    self.accepted += 1;
                    self.shared
                        .arrivals
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .insert(name.clone(), item.arrived);
                    self.returned = Some(Instant::now());
                    return Some(Ok(Frame {
                        image,
                        label: name.clone(),
                        name,
                        frame_number: None,
                        timestamp: None,
                    }));
                }
                Err(e) => {
                    self.shared.refused.fetch_add(1, Ordering::SeqCst);
                    add(&m.frames_refused, 1);
                    let why = format!("left out: {e}");
                    let text = error_message("bad_frame", &why, Some(item.number));
                    let _ = self.tx.blocking_send(Out::Text(text));
                }
            }
        }
    }

    fn expected_frames(&self) -> Option<usize> {
        None
    }

    fn record(&self) -> Value {
        json!({"kind": "live session", "frames_given": self.accepted})
    }
}

/// Each final frame to the client: its JSON, then its points.
struct FrameSink {
    shared: Arc<Shared>,
    app: Arc<App>,
    tx: mpsc::Sender<Out>,
    budget: usize,
}

/// A final frame's `frame` message: its `--emit jsonl` object with `"type": "frame"` and
/// `"final": true` (a session adds its own fields; the live view sends it as it is).
pub(super) fn final_frame(
    f: &FrameResult,
    ctx: &FrameContext,
) -> Result<serde_json::Map<String, Value>> {
    let mut obj = jsonl_object(f, ctx)?;
    obj.insert("type".into(), json!("frame"));
    obj.insert("final".into(), json!(true));
    Ok(obj)
}

fn gone() -> Error {
    Error::io(
        "live session client",
        std::io::Error::from(std::io::ErrorKind::BrokenPipe),
    )
}

impl Sink for FrameSink {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        let mut obj = final_frame(f, ctx)?;
        obj.insert("dropped".into(), json!(self.shared.queue.dropped()));
        let arrived = self
            .shared
            .arrivals
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(&ctx.image_name);
        if let Some(t) = arrived {
            let s = t.elapsed().as_secs_f64();
            obj.insert("latency_seconds".into(), json!(s));
            self.app.metrics.observe(Stage::Final, s);
        }
        let text = Value::Object(obj).to_string();
        self.tx.blocking_send(Out::Text(text)).map_err(|_| gone())?;
        if self.budget > 0 {
            let msg = points::encode(f, ctx, self.budget);
            self.tx
                .blocking_send(Out::Binary(msg))
                .map_err(|_| gone())?;
        }
        add(&self.app.metrics.frames_final, 1);
        Ok(())
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        Ok(())
    }
}

/// The run's warnings and provisional poses, to the client.
struct ToClient {
    shared: Arc<Shared>,
    tx: mpsc::Sender<Out>,
    /// Whether the client takes provisional poses.
    provisional: bool,
}

impl Progress for ToClient {
    fn warning(&mut self, message: &str) {
        let text = json!({"type": "warning", "message": message}).to_string();
        let _ = self.tx.blocking_send(Out::Text(text));
    }

    /// The pose only: the frame's focal length and points come from the point map its final
    /// message is made from, a window later.
    fn provisional(&mut self, p: &Provisional<'_, String>) {
        if !self.provisional {
            return;
        }
        // A pose that is no rigid transform fails the frame when it is final; nothing to show.
        let Ok((c2w, quaternion)) = camera_to_world(&p.pose, p.index) else {
            return;
        };
        let arrived = self
            .shared
            .arrivals
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(p.tag.as_str())
            .copied();
        let mut v = json!({
            "type": "frame", "final": false, "index": p.index, "image": p.tag,
            "c2w": c2w, "quaternion": quaternion, "window": p.slot.window,
            "dropped": self.shared.queue.dropped(),
        });
        if let Some(t) = arrived {
            v["latency_seconds"] = json!(t.elapsed().as_secs_f64());
        }
        let _ = self.tx.blocking_send(Out::Text(v.to_string()));
    }
}
