//! `wint3r reconstruct --live-view`: the live page ([`super::page`]) served read-only for one
//! run of the command line, on a small server of its own (a thread with its own async
//! runtime), fed by a [`Sink`] the run hands every final frame to.
//!
//! A viewer connects to `GET /v1/watch` (WebSocket) and gets the messages of a live session:
//! `ready`, then per final frame the `--emit jsonl` object with `"type": "frame"`, `"final":
//! true` and `dropped`, and its points message ([`super::points`]); `end` after the last.
//! One that connects late gets the frames so far first: the run keeps each frame's points
//! message, at most [`HISTORY_BYTES`] of them in all (past that, every kept frame is thinned to
//! half its points). The run never waits for a viewer: each has a bounded queue, and a frame
//! that finds it full is left out for that viewer and counted in its `dropped`. The server
//! stops when the run ends.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::Router;
use axum::extract::State;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use axum::routing::get;
use serde_json::{Value, json};
use tokio::sync::{mpsc, oneshot};

use super::page::{self, Mode};
use super::points;
use crate::writers::{FrameContext, RunSummary, SequenceInfo, Sink};
use crate::{Error, FrameResult, Result};

/// Points per frame sent to viewers (a live session's default budget).
pub const POINTS_PER_FRAME: usize = super::live::DEFAULT_POINTS;

/// The points messages the run keeps for viewers that connect late, in bytes.
pub const HISTORY_BYTES: usize = 64 << 20;

/// Messages a viewer may have waiting before the frames for it are left out.
const VIEWER_QUEUE: usize = 64;

/// After the run's last frame, how long viewers get to take what is queued for them.
const FAREWELL: Duration = Duration::from_secs(2);

/// A final frame as viewers get it.
struct Entry {
    /// The frame message, without the viewer's own `dropped`.
    json: String,
    points: Vec<u8>,
}

enum Note {
    Frame(Arc<Entry>),
    End(usize),
}

struct Viewer {
    tx: mpsc::Sender<Note>,
    /// Frames left out for this viewer because its queue was full.
    dropped: Arc<AtomicUsize>,
}

#[derive(Default)]
struct History {
    frames: Vec<Arc<Entry>>,
    bytes: usize,
    viewers: Vec<Viewer>,
    /// The run's frame count, once it ended.
    ended: Option<usize>,
}

/// What the run and the viewers share.
#[derive(Default)]
struct Hub {
    history: Mutex<History>,
    connected: AtomicUsize,
}

impl Hub {
    fn lock(&self) -> std::sync::MutexGuard<'_, History> {
        self.history.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Keeps a final frame and hands it to every viewer that has room for it.
    fn publish(&self, entry: Entry) {
        let entry = Arc::new(entry);
        let mut h = self.lock();
        h.bytes += entry.points.len();
        h.frames.push(entry.clone());
        while h.bytes > HISTORY_BYTES {
            let before = h.bytes;
            let thinned: Vec<Arc<Entry>> = h
                .frames
                .iter()
                .map(|e| {
                    Arc::new(Entry {
                        json: e.json.clone(),
                        points: points::halve(&e.points),
                    })
                })
                .collect();
            h.bytes = thinned.iter().map(|e| e.points.len()).sum();
            h.frames = thinned;
            if h.bytes >= before {
                break;
            }
        }
        h.viewers
            .retain(|v| match v.tx.try_send(Note::Frame(entry.clone())) {
                Ok(()) => true,
                Err(mpsc::error::TrySendError::Full(_)) => {
                    v.dropped.fetch_add(1, Ordering::SeqCst);
                    true
                }
                Err(mpsc::error::TrySendError::Closed(_)) => false,
            });
    }

    fn end(&self, frames: usize) {
        let mut h = self.lock();
        if h.ended.is_some() {
            return;
        }
        h.ended = Some(frames);
        // `end` must reach each viewer: one with a full queue is told when its socket closes.
        for v in h.viewers.drain(..) {
            let _ = v.tx.try_send(Note::End(frames));
        }
    }

    /// A new viewer: the frames so far, and its queue for those to come (none once the run
    /// ended), taken together so that no frame is missed or sent twice.
    fn join(
        &self,
    ) -> (
        Vec<Arc<Entry>>,
        Option<usize>,
        mpsc::Receiver<Note>,
        Arc<AtomicUsize>,
    ) {
        let (tx, rx) = mpsc::channel(VIEWER_QUEUE);
        let dropped = Arc::new(AtomicUsize::new(0));
        let mut h = self.lock();
        if h.ended.is_none() {
            h.viewers.push(Viewer {
                tx,
                dropped: dropped.clone(),
            });
        }
        (h.frames.clone(), h.ended, rx, dropped)
    }
}

/// The live view of one run: serving from [`LiveView::start`] until dropped.
pub struct LiveView {
    addr: SocketAddr,
    hub: Arc<Hub>,
    stop: Option<oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl LiveView {
    /// Binds `addr` (port 0 picks one) and serves the page there. Only a loopback address:
    /// the view has no token, and anyone who reached it would see the reconstruction.
    pub fn start(addr: SocketAddr) -> Result<LiveView> {
        if !addr.ip().is_loopback() {
            return Err(Error::Invalid(format!(
                "--live-view {addr}: the live view serves only a loopback address (it has no \
                 token); from another machine, forward its port (`ssh -L 8090:127.0.0.1:8090 \
                 HOST` with --live-view 127.0.0.1:8090) or use `wint3r serve --token`"
            )));
        }
        let io = |e| Error::io(format!("--live-view {addr}"), e);
        let listener = std::net::TcpListener::bind(addr).map_err(io)?;
        listener.set_nonblocking(true).map_err(io)?;
        let addr = listener.local_addr().map_err(io)?;
        let hub = Arc::new(Hub::default());
        let (stop, stopped) = oneshot::channel::<()>();
        let router = Router::new()
            .merge(page::routes(Mode::Watch))
            .route("/v1/watch", get(watch))
            .with_state(hub.clone());
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| Error::io("the live view's async runtime", e))?;
        let served = hub.clone();
        let thread = std::thread::Builder::new()
            .name("wint3r-live-view".into())
            .spawn(move || {
                rt.block_on(async move {
                    let Ok(listener) = tokio::net::TcpListener::from_std(listener) else {
                        return;
                    };
                    let (quit, quitting) = oneshot::channel::<()>();
                    let server = axum::serve(listener, router).with_graceful_shutdown(async {
                        let _ = quitting.await;
                    });
                    let server = tokio::spawn(server.into_future());
                    let _ = stopped.await;
                    // The viewers take their last frames and `end`; then the server goes.
                    let t = Instant::now();
                    while served.connected.load(Ordering::SeqCst) > 0 && t.elapsed() < FAREWELL {
                        tokio::time::sleep(Duration::from_millis(20)).await;
                    }
                    let _ = quit.send(());
                    let _ = tokio::time::timeout(FAREWELL, server).await;
                });
                rt.shutdown_timeout(Duration::from_millis(100));
            })
            .map_err(|e| Error::io("the live view's thread", e))?;
        Ok(LiveView {
            addr,
            hub,
            stop: Some(stop),
            thread: Some(thread),
        })
    }

    /// Where it serves.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The sink the run hands its final frames to.
    pub fn sink(&self) -> Box<dyn Sink + Send> {
        Box::new(ViewSink {
            hub: self.hub.clone(),
            frames: 0,
        })
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        // A run that failed before its end still tells its viewers it is over.
        let frames = self.hub.lock().frames.len();
        self.hub.end(frames);
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct ViewSink {
    hub: Arc<Hub>,
    frames: usize,
}

impl Sink for ViewSink {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        let obj = super::live::final_frame(f, ctx)?;
        self.hub.publish(Entry {
            json: Value::Object(obj).to_string(),
            points: points::encode(f, ctx, POINTS_PER_FRAME),
        });
        self.frames += 1;
        Ok(())
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        self.hub.end(self.frames);
        Ok(())
    }
}

async fn watch(State(hub): State<Arc<Hub>>, ws: WebSocketUpgrade) -> Response {
    ws.on_upgrade(move |socket| async move {
        hub.connected.fetch_add(1, Ordering::SeqCst);
        viewer(socket, &hub).await;
        hub.connected.fetch_sub(1, Ordering::SeqCst);
    })
}

/// The frame message with this viewer's `dropped` (the shared text ends with its `}`).
fn with_dropped(json: &str, dropped: usize) -> String {
    let body = json.strip_suffix('}').unwrap_or(json);
    format!("{body},\"dropped\":{dropped}}}")
}

/// Whether the message went out.
async fn send(socket: &mut WebSocket, m: Message) -> bool {
    socket.send(m).await.is_ok()
}

async fn viewer(mut socket: WebSocket, hub: &Hub) {
    let (backlog, ended, mut rx, dropped) = hub.join();
    let hello = json!({
        "type": "ready",
        "mode": "watch",
        "points": POINTS_PER_FRAME,
        "frames_so_far": backlog.len(),
    });
    if !send(&mut socket, Message::Text(hello.to_string().into())).await {
        return;
    }
    let frame = |e: &Entry| {
        let text = with_dropped(&e.json, dropped.load(Ordering::SeqCst));
        [
            Message::Text(text.into()),
            Message::Binary(e.points.clone().into()),
        ]
    };
    for e in &backlog {
        for m in frame(e) {
            if !send(&mut socket, m).await {
                return;
            }
        }
    }
    drop(backlog);
    let mut end = ended;
    while end.is_none() {
        tokio::select! {
            note = rx.recv() => match note {
                Some(Note::Frame(e)) => {
                    for m in frame(&e) {
                        if !send(&mut socket, m).await {
                            return;
                        }
                    }
                }
                Some(Note::End(n)) => end = Some(n),
                // Dropped unsent (a full queue at the end): the run is over all the same.
                None => end = Some(hub.lock().ended.unwrap_or(0)),
            },
            msg = socket.recv() => match msg {
                // A viewer has nothing to say; it may only leave.
                Some(Ok(Message::Close(_)) | Err(_)) | None => return,
                Some(Ok(_)) => {}
            },
        }
    }
    let bye = json!({
        "type": "end",
        "frames": end.unwrap_or(0),
        "dropped": dropped.load(Ordering::SeqCst),
    });
    let _ = send(&mut socket, Message::Text(bye.to_string().into())).await;
    let close = Message::Close(Some(axum::extract::ws::CloseFrame {
        code: 1000,
        reason: "the run ended".into(),
    }));
    let _ = send(&mut socket, close).await;
}
