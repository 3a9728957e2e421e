//! `wint3r serve`, against a real server on 127.0.0.1 with a port the OS picks for the test:
//! a WebSocket client streams the shared room's frames and gets the poses of `wint3r
//! reconstruct` on the same frames, bit for bit; a job on a video the test makes with ffmpeg
//! gives the command line's files; each fault (bad messages, caps, idle, disconnects, tokens,
//! file names) is answered clearly and leaves the server healthy and other sessions' results
//! unchanged; SIGTERM during a job leaves its outputs for the frames it finished.
//! Every wait is bounded.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use wint3r::serve::{Limits, ServeOptions};

use crate::common;

pub(crate) const SESSION_DEADLINE: Duration = Duration::from_secs(240);

pub(crate) fn room_dir() -> PathBuf {
    let d = common::repo().join("../shared/data/room/rgb");
    assert!(
        d.join("0.png").is_file(),
        "{}: missing (the room frames live in shared/data/room/rgb)",
        d.display()
    );
    d
}

/// The room's frames in order, as files.
pub(crate) fn room_files() -> Vec<PathBuf> {
    let d = room_dir();
    let mut files: Vec<PathBuf> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    files.sort_by_key(|p| {
        p.file_stem()
            .and_then(|s| s.to_str())
            .and_then(|s| s.parse::<u32>().ok())
    });
    files
}

pub(crate) fn room_frames(n: usize) -> Vec<Vec<u8>> {
    room_files()
        .iter()
        .take(n)
        .map(|p| std::fs::read(p).unwrap())
        .collect()
}

pub(crate) fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

// ---------------------------------------------------------------------------------------------
// The server, in this process

pub(crate) struct TestServer {
    pub(crate) addr: SocketAddr,
    pub(crate) jobs: PathBuf,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<wint3r::Result<()>>>,
    _dir: tempfile::TempDir,
}

fn options(dir: &Path, limits: Limits, token: Option<&str>) -> ServeOptions {
    ServeOptions {
        models: common::tiny_dir(),
        addr: "127.0.0.1:0".parse().unwrap(),
        token: token.map(str::to_string),
        workers: 1,
        model: wint3r::ModelOptions {
            ort_lib: Some(common::ort_lib()),
            session: wint3r::runtime::SessionOptions {
                intra_threads: 2,
                ..Default::default()
            },
            ..Default::default()
        },
        jobs_dir: dir.join("jobs"),
        limits,
        reconstruct_args: Vec::new(),
        shutdown_grace: Duration::from_secs(60),
    }
}

impl TestServer {
    pub(crate) fn start(limits: Limits, token: Option<&str>) -> TestServer {
        TestServer::start_with(limits, token, &[])
    }

    /// With `reconstruct` options for every session and job.
    pub(crate) fn start_with(limits: Limits, token: Option<&str>, args: &[&str]) -> TestServer {
        let dir = tempfile::tempdir().unwrap();
        let mut opts = options(dir.path(), limits, token);
        opts.reconstruct_args = args.iter().map(Into::into).collect();
        let jobs = opts.jobs_dir.clone();
        let (addr_tx, addr_rx) = std::sync::mpsc::channel();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::spawn(move || {
            runtime().block_on(wint3r::serve::serve(
                opts,
                async {
                    let _ = stop_rx.await;
                },
                move |a| addr_tx.send(a).unwrap(),
            ))
        });
        let addr = addr_rx
            .recv_timeout(Duration::from_secs(60))
            .expect("the server binds");
        let server = TestServer {
            addr,
            jobs,
            stop: Some(stop_tx),
            thread: Some(thread),
            _dir: dir,
        };
        let auth: Vec<(&str, String)> = token
            .map(|t| vec![("Authorization", format!("Bearer {t}"))])
            .unwrap_or_default();
        let t = Instant::now();
        while http(addr, "GET", "/readyz", &auth, &[]).status != 200 {
            assert!(t.elapsed() < Duration::from_secs(120), "not ready in 120 s");
            std::thread::sleep(Duration::from_millis(50));
        }
        server
    }

    pub(crate) fn url(&self, query: &str) -> String {
        format!("ws://{}/v1/stream{query}", self.addr)
    }

    pub(crate) fn healthy(&self) {
        assert_eq!(http(self.addr, "GET", "/healthz", &[], &[]).status, 200);
    }

    pub(crate) fn metric(&self, name: &str) -> f64 {
        let m = http(self.addr, "GET", "/metrics", &[], &[]);
        let text = String::from_utf8(m.body).unwrap();
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{name} ")))
            .unwrap_or_else(|| panic!("{name} not in /metrics:\n{text}"))
            .parse()
            .unwrap()
    }
}

impl Drop for TestServer {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

// ---------------------------------------------------------------------------------------------
// A plain HTTP/1.1 client

pub(crate) struct Resp {
    pub(crate) status: u16,
    pub(crate) headers: Vec<(String, String)>,
    pub(crate) body: Vec<u8>,
}

impl Resp {
    pub(crate) fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }

    pub(crate) fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&self.body)))
    }
}

pub(crate) fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, String)],
    body: &[u8],
) -> Resp {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
    let mut req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    req.push_str("\r\n");
    // A server that refuses a body early may close before it is all sent: read its answer.
    let _ = s.write_all(req.as_bytes()).and_then(|()| s.write_all(body));
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("a response head");
    let head = String::from_utf8(raw[..split].to_vec()).unwrap();
    let mut lines = head.lines();
    let status = lines
        .next()
        .unwrap()
        .split(' ')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect();
    let mut body = raw[split + 4..].to_vec();
    let chunked = headers
        .iter()
        .any(|(k, v)| k.eq_ignore_ascii_case("transfer-encoding") && v.contains("chunked"));
    if chunked {
        let mut out = Vec::new();
        let mut rest = &body[..];
        loop {
            let eol = rest.windows(2).position(|w| w == b"\r\n").unwrap();
            let n = usize::from_str_radix(std::str::from_utf8(&rest[..eol]).unwrap().trim(), 16)
                .unwrap();
            if n == 0 {
                break;
            }
            out.extend_from_slice(&rest[eol + 2..eol + 2 + n]);
            rest = &rest[eol + 4 + n..];
        }
        body = out;
    }
    Resp {
        status,
        headers,
        body,
    }
}

const BOUNDARY: &str = "wint3r-test-7f3a9c";

/// A multipart/form-data body: fields, then files (field `file`).
pub(crate) fn multipart(fields: &[(&str, &str)], files: &[(&str, &[u8])]) -> Vec<u8> {
    let mut b = Vec::new();
    for (k, v) in fields {
        b.extend_from_slice(
            format!("--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{k}\"\r\n\r\n{v}\r\n")
                .as_bytes(),
        );
    }
    for (name, bytes) in files {
        b.extend_from_slice(
            format!(
                "--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"file\"; \
                 filename=\"{name}\"\r\nContent-Type: application/octet-stream\r\n\r\n"
            )
            .as_bytes(),
        );
        b.extend_from_slice(bytes);
        b.extend_from_slice(b"\r\n");
    }
    b.extend_from_slice(format!("--{BOUNDARY}--\r\n").as_bytes());
    b
}

pub(crate) fn post_job(addr: SocketAddr, body: &[u8], extra: &[(&str, String)]) -> Resp {
    let mut h = vec![(
        "Content-Type",
        format!("multipart/form-data; boundary={BOUNDARY}"),
    )];
    h.extend(extra.iter().cloned());
    http(addr, "POST", "/v1/reconstructions", &h, body)
}

/// `DELETE /v1/reconstructions/{id}`.
pub(crate) fn delete_job(addr: SocketAddr, id: &str) -> Resp {
    http(
        addr,
        "DELETE",
        &format!("/v1/reconstructions/{id}"),
        &[],
        &[],
    )
}

/// Polls a job until it is no longer queued or running.
pub(crate) fn wait_job(addr: SocketAddr, id: &str) -> Value {
    let t = Instant::now();
    loop {
        let r = http(addr, "GET", &format!("/v1/reconstructions/{id}"), &[], &[]);
        assert_eq!(r.status, 200);
        let v = r.json();
        if !matches!(v["state"].as_str(), Some("queued" | "running")) {
            return v;
        }
        assert!(t.elapsed() < SESSION_DEADLINE, "job {id} still {v}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

// ---------------------------------------------------------------------------------------------
// A WebSocket client

enum Send {
    Frame(Vec<u8>),
    Text(String),
    End,
    /// Stop sending, wait this long, then close the connection without a word.
    Vanish(Duration),
}

#[derive(Debug, Default)]
struct Session {
    ready: Option<Value>,
    /// The final frames.
    frames: Vec<Value>,
    /// The provisional poses (`"final": false`).
    provisional: Vec<Value>,
    /// (final, index) of every frame message, in the order they came.
    order: Vec<(bool, u64)>,
    points: Vec<Vec<u8>>,
    errors: Vec<Value>,
    end: Option<Value>,
    close: Option<u16>,
}

async fn run_session(url: &str, token: Option<&str>, sends: Vec<Send>) -> Session {
    let mut req = url.into_client_request().unwrap();
    if let Some(t) = token {
        req.headers_mut()
            .insert("Authorization", format!("Bearer {t}").parse().unwrap());
    }
    let (ws, _) = tokio_tungstenite::connect_async(req)
        .await
        .expect("connect");
    let (mut tx, mut rx) = ws.split();
    let sender = tokio::spawn(async move {
        for s in sends {
            let sent = match s {
                Send::Frame(b) => tx.send(Message::Binary(b.into())).await,
                Send::Text(t) => tx.send(Message::Text(t.into())).await,
                Send::End => tx.send(Message::Text(r#"{"type":"end"}"#.into())).await,
                Send::Vanish(d) => {
                    tokio::time::sleep(d).await;
                    return true;
                }
            };
            if sent.is_err() {
                return false;
            }
        }
        false
    });
    let mut out = Session::default();
    let vanished = {
        let read = async {
            while let Some(msg) = rx.next().await {
                match msg {
                    Ok(Message::Text(t)) => {
                        let v: Value = serde_json::from_str(&t).unwrap();
                        match v["type"].as_str() {
                            Some("ready") => out.ready = Some(v),
                            Some("frame") => {
                                let last = v["final"] != false;
                                out.order.push((last, v["index"].as_u64().unwrap()));
                                if last {
                                    out.frames.push(v);
                                } else {
                                    out.provisional.push(v);
                                }
                            }
                            Some("error") => out.errors.push(v),
                            Some("end") => out.end = Some(v),
                            _ => {}
                        }
                    }
                    Ok(Message::Binary(b)) => out.points.push(b.to_vec()),
                    Ok(Message::Close(c)) => {
                        out.close = c.map(|c| u16::from(c.code));
                        break;
                    }
                    Ok(_) => {}
                    Err(_) => break,
                }
            }
        };
        tokio::pin!(read);
        let mut sender = sender;
        tokio::select! {
            () = &mut read => false,
            v = &mut sender => {
                // Sent all: read on to the end; vanished: drop the connection here.
                let vanished = v.unwrap_or(false);
                if !vanished {
                    read.await;
                }
                vanished
            }
        }
    };
    assert!(!vanished || out.end.is_none(), "vanished after the end");
    out
}

fn session(url: &str, token: Option<&str>, sends: Vec<Send>) -> Session {
    let rt = runtime();
    rt.block_on(async {
        tokio::time::timeout(SESSION_DEADLINE, run_session(url, token, sends))
            .await
            .expect("the session ends in time")
    })
}

fn frames_then_end(frames: &[Vec<u8>]) -> Vec<Send> {
    let mut s: Vec<Send> = frames.iter().cloned().map(Send::Frame).collect();
    s.push(Send::End);
    s
}

/// A frame message as `--emit jsonl` prints it: without the session's own fields, nor the
/// image name (the command line names files; a session, `frame_NNNNNN`).
pub(crate) fn pose_fields(v: &Value) -> Value {
    let mut v = v.clone();
    let m = v.as_object_mut().unwrap();
    for k in ["type", "final", "dropped", "latency_seconds", "image"] {
        m.remove(k);
    }
    v
}

/// `wint3r reconstruct INPUT --emit jsonl` on the tiny model, the lines as they came.
pub(crate) fn reference(input: &Path, extra: &[&str]) -> Vec<Value> {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let mut args: Vec<std::ffi::OsString> = vec![
        "reconstruct".into(),
        input.into(),
        "--models".into(),
        common::tiny_dir().into(),
        "--out".into(),
        out.into(),
        "--emit".into(),
        "jsonl".into(),
        "--threads".into(),
        "2".into(),
        "--quiet".into(),
        "--ort-lib".into(),
        common::ort_lib().into(),
    ];
    args.extend(extra.iter().map(Into::into));
    let run = common::cli::wint3r(args);
    assert_eq!(run.code, Some(0), "{}", run.describe());
    run.stdout
        .lines()
        .map(|l| pose_fields(&serde_json::from_str(l).unwrap()))
        .collect()
}

fn poses(s: &Session) -> Vec<Value> {
    s.frames.iter().map(pose_fields).collect()
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

// ---------------------------------------------------------------------------------------------
// Live sessions

#[test]
fn a_live_session_gives_the_poses_of_reconstruct_and_the_points_in_the_documented_layout() {
    let server = TestServer::start(Limits::default(), None);
    let frames = room_frames(8);
    let budget = 5000;
    let got = session(
        &server.url(&format!("?points={budget}")),
        None,
        frames_then_end(&frames),
    );
    let want = reference(&room_dir(), &[]);
    assert_eq!(want.len(), 8);
    assert_eq!(poses(&got), want, "the session's poses are reconstruct's");
    assert!(got.frames.iter().all(|f| f["final"] == true));
    assert_eq!(got.end.as_ref().unwrap()["frames"], 8, "{:?}", got.end);
    assert_eq!(got.close, Some(1000));
    assert_eq!(got.points.len(), 8, "a points message per frame");
    for (f, p) in got.frames.iter().zip(&got.points) {
        assert_eq!(&p[..4], b"W3PT");
        assert_eq!(u64::from(u32_at(p, 4)), f["index"].as_u64().unwrap());
        let n = u32_at(p, 8) as usize;
        let kept = u32_at(p, 12) as u64;
        assert_eq!(
            kept,
            f["points"].as_u64().unwrap(),
            "kept = the JSON's count"
        );
        assert_eq!(n as u64, kept.min(budget as u64));
        assert_eq!(p.len(), 16 + 15 * n);
        let xyz: Vec<f32> = (0..3 * n)
            .map(|i| f32::from_le_bytes(p[16 + 4 * i..20 + 4 * i].try_into().unwrap()))
            .collect();
        assert!(xyz.iter().all(|c| c.is_finite()));
    }
    assert!(server.metric("wint3r_frames_final_total") >= 8.0);
    assert_eq!(server.metric("wint3r_sessions_active"), 0.0);
}

/// Four room frames: the session every fault is followed by, whose results must not change.
fn check_other_session(server: &TestServer, want: &[Value]) {
    server.healthy();
    let got = session(
        &server.url("?points=0"),
        None,
        frames_then_end(&room_frames(4)),
    );
    assert_eq!(poses(&got), want, "another session's results changed");
}

fn jpeg(png: &[u8]) -> Vec<u8> {
    let img = image::load_from_memory(png).unwrap().to_rgb8();
    let mut out = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut out),
        image::ImageFormat::Jpeg,
    )
    .unwrap();
    out
}

#[test]
fn faults_are_answered_and_leave_the_server_serving() {
    let limits = Limits {
        max_sessions: 2,
        max_message_bytes: 1 << 20,
        idle_timeout: Duration::from_secs(2),
        ..Limits::default()
    };
    let server = TestServer::start(limits, None);
    let frames = room_frames(4);
    let first4 = tempfile::tempdir().unwrap();
    for (i, f) in frames.iter().enumerate() {
        std::fs::write(first4.path().join(format!("{i}.png")), f).unwrap();
    }
    let want = reference(first4.path(), &[]);
    check_other_session(&server, &want);

    // Text that is not JSON, and JSON that is no message, in the middle: answered, ignored.
    let mut sends: Vec<Send> = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        sends.push(Send::Frame(f.clone()));
        if i == 1 {
            sends.push(Send::Text("hello, not json".into()));
            sends.push(Send::Text(r#"{"type":"bogus"}"#.into()));
        }
    }
    sends.push(Send::End);
    let got = session(&server.url("?points=0"), None, sends);
    assert_eq!(got.errors.len(), 2, "{:?}", got.errors);
    assert!(got.errors.iter().all(|e| e["code"] == "bad_message"));
    assert_eq!(
        poses(&got),
        want,
        "the frames around bad text are reconstructed"
    );
    check_other_session(&server, &want);

    // A truncated JPEG and a truncated PNG: each refused by number, the rest go on.
    let whole = jpeg(&frames[0]);
    let mut sends = vec![
        Send::Frame(whole[..whole.len() / 2].to_vec()),
        Send::Frame(frames[1][..frames[1].len() / 3].to_vec()),
    ];
    sends.extend(frames_then_end(&frames));
    let got = session(&server.url("?points=0"), None, sends);
    let refused: Vec<(u64, &str)> = got
        .errors
        .iter()
        .map(|e| (e["frame"].as_u64().unwrap(), e["code"].as_str().unwrap()))
        .collect();
    assert_eq!(
        refused,
        [(0, "bad_frame"), (1, "bad_frame")],
        "{:?}",
        got.errors
    );
    assert!(
        got.errors[0]["message"]
            .as_str()
            .unwrap()
            .contains("truncated")
    );
    assert_eq!(poses(&got), want);
    assert_eq!(got.end.as_ref().unwrap()["refused"], 2);
    check_other_session(&server, &want);

    // A message over the cap: told, closed with 1009.
    let got = session(
        &server.url(""),
        None,
        vec![Send::Frame(vec![0u8; (1 << 20) + 1])],
    );
    // The socket may no longer take a close frame after the oversized read: then it drops.
    assert!(matches!(got.close, None | Some(1009)), "{got:?}");
    assert_eq!(got.errors[0]["code"], "message_too_big", "{got:?}");
    check_other_session(&server, &want);

    // A frame after `end`: refused, the sequence is what came before.
    let mut sends = frames_then_end(&frames);
    sends.push(Send::Frame(frames[0].clone()));
    let got = session(&server.url("?points=0"), None, sends);
    assert_eq!(poses(&got), want);
    assert!(
        got.errors.iter().any(|e| e["code"] == "frame_after_end"),
        "{:?}",
        got.errors
    );
    check_other_session(&server, &want);

    // An idle connection: closed after the timeout, with the reason.
    let t = Instant::now();
    let got = session(&server.url(""), None, vec![]);
    assert!(t.elapsed() >= Duration::from_secs(2) && t.elapsed() < Duration::from_secs(30));
    assert_eq!(got.close, Some(1008));
    assert_eq!(got.errors[0]["code"], "idle_timeout");
    check_other_session(&server, &want);

    // A client that vanishes mid-window: the session is freed, the server goes on.
    let mut sends: Vec<Send> = frames.iter().take(3).cloned().map(Send::Frame).collect();
    sends.push(Send::Vanish(Duration::from_millis(300)));
    let _ = session(&server.url(""), None, sends);
    let t = Instant::now();
    while server.metric("wint3r_sessions_active") != 0.0 {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the session was not freed"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    check_other_session(&server, &want);

    // Sessions beyond --max-sessions: 503 with Retry-After, while two are open.
    let t = Instant::now();
    while server.metric("wint3r_sessions_active") != 0.0 {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the last session was not freed"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let rt = runtime();
    rt.block_on(async {
        let a = tokio_tungstenite::connect_async(server.url(""))
            .await
            .unwrap();
        let b = tokio_tungstenite::connect_async(server.url(""))
            .await
            .unwrap();
        match tokio_tungstenite::connect_async(server.url("")).await {
            Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
                assert_eq!(r.status(), 503);
                assert_eq!(r.headers()["retry-after"], "5");
                let body = String::from_utf8(r.body().clone().unwrap()).unwrap();
                assert!(body.contains("--max-sessions"), "{body}");
            }
            other => panic!("a third session: {:?}", other.map(|_| ())),
        }
        drop((a, b));
    });
    let t = Instant::now();
    while server.metric("wint3r_sessions_active") != 0.0 {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the sessions were not freed"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    check_other_session(&server, &want);
    assert!(server.metric("wint3r_sessions_refused_total") >= 1.0);
}

#[test]
fn a_resolution_change_mid_stream_is_taken_as_reconstruct_takes_it() {
    let server = TestServer::start(Limits::default(), None);
    let dir = tempfile::tempdir().unwrap();
    let mut frames = room_frames(6);
    // Frame 3 at another size (and aspect): cropped and padded to the sequence's target.
    let img = image::load_from_memory(&frames[3]).unwrap();
    let smaller = img.resize_exact(300, 280, image::imageops::FilterType::Triangle);
    let mut png = Vec::new();
    smaller
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    frames[3] = png;
    for (i, f) in frames.iter().enumerate() {
        std::fs::write(dir.path().join(format!("{i}.png")), f).unwrap();
    }
    let want = reference(dir.path(), &[]);
    let got = session(&server.url("?points=0"), None, frames_then_end(&frames));
    assert_eq!(poses(&got), want);
    server.healthy();
}

#[test]
fn a_wrong_or_missing_token_is_refused_with_401() {
    let server = TestServer::start(Limits::default(), Some("s3cret"));
    for auth in [vec![], vec![("Authorization", "Bearer wrong".to_string())]] {
        for path in ["/healthz", "/metrics", "/v1/reconstructions/x"] {
            let r = http(server.addr, "GET", path, &auth, &[]);
            assert_eq!(r.status, 401, "{path}");
            assert_eq!(r.header("www-authenticate"), Some("Bearer"));
        }
        let r = post_job(server.addr, &multipart(&[], &[]), &auth);
        assert_eq!(r.status, 401);
    }
    let ok = [("Authorization", "Bearer s3cret".to_string())];
    assert_eq!(http(server.addr, "GET", "/healthz", &ok, &[]).status, 200);
    let rt = runtime();
    rt.block_on(async {
        let mut req = server.url("").into_client_request().unwrap();
        req.headers_mut()
            .insert("Authorization", "Bearer nope".parse().unwrap());
        match tokio_tungstenite::connect_async(req).await {
            Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status(), 401),
            other => panic!("a wrong token: {:?}", other.map(|_| ())),
        }
        let url = server.url("?access_token=s3cret&points=0");
        let (ws, _) = tokio_tungstenite::connect_async(url)
            .await
            .expect("token in the query");
        drop(ws);
    });
    let got = session(
        &server.url("?points=0"),
        Some("s3cret"),
        frames_then_end(&room_frames(2)),
    );
    assert_eq!(got.end.unwrap()["frames"], 2);
}

#[test]
fn a_non_loopback_address_without_a_token_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut opts = options(dir.path(), Limits::default(), None);
    opts.addr = "0.0.0.0:0".parse().unwrap();
    let err = opts.check().unwrap_err().to_string();
    assert!(err.contains("--token"), "{err}");
    opts.token = Some("t".into());
    opts.check().unwrap();
}

// ---------------------------------------------------------------------------------------------
// Jobs

pub(crate) fn ffmpeg(args: &[&str]) {
    let out = Command::new("ffmpeg")
        .args(["-nostdin", "-hide_banner", "-loglevel", "error", "-y"])
        .args(args)
        .output()
        .unwrap_or_else(|e| {
            panic!("cannot run ffmpeg ({e}): install it with scripts/setup-ffmpeg.sh")
        });
    assert!(
        out.status.success(),
        "ffmpeg {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The room's frames as a lossless video (FFV1 in Matroska).
fn room_video(dir: &Path) -> PathBuf {
    let video = dir.join("room.mkv");
    let pattern = room_dir().join("%d.png");
    ffmpeg(&[
        "-framerate",
        "10",
        "-start_number",
        "0",
        "-i",
        pattern.to_str().unwrap(),
        "-c:v",
        "ffv1",
        "-pix_fmt",
        "bgr0",
        video.to_str().unwrap(),
    ]);
    video
}

/// Files of a zip by name.
fn unzip(bytes: &[u8]) -> Vec<(String, Vec<u8>)> {
    let mut z = zip::ZipArchive::new(std::io::Cursor::new(bytes)).unwrap();
    let mut out = Vec::new();
    for i in 0..z.len() {
        let mut f = z.by_index(i).unwrap();
        let mut b = Vec::new();
        f.read_to_end(&mut b).unwrap();
        out.push((f.name().unwrap().to_string(), b));
    }
    out
}

#[test]
fn a_job_on_an_uploaded_video_gives_the_files_of_the_command_line() {
    let server = TestServer::start(Limits::default(), None);
    let dir = tempfile::tempdir().unwrap();
    let video = room_video(dir.path());
    let bytes = std::fs::read(&video).unwrap();
    let body = multipart(
        &[
            ("every", "1"),
            ("max-depth", "0"),
            ("no-edge-filter", "true"),
        ],
        &[("clip.mkv", &bytes)],
    );
    let r = post_job(server.addr, &body, &[]);
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    let id = r.json()["id"].as_str().unwrap().to_string();
    let job = wait_job(server.addr, &id);
    assert_eq!(job["state"], "done", "{job}");
    assert_eq!(job["frames_written"], 8);

    let cli = dir.path().join("cli");
    let run = common::cli::wint3r([
        "reconstruct".into(),
        video.clone().into_os_string(),
        "--models".into(),
        common::tiny_dir().into_os_string(),
        "--out".into(),
        cli.clone().into_os_string(),
        "--every".into(),
        "1".into(),
        "--max-depth".into(),
        "0".into(),
        "--no-edge-filter".into(),
        "--threads".into(),
        "2".into(),
        "--quiet".into(),
        "--ort-lib".into(),
        common::ort_lib().into_os_string(),
    ]);
    assert_eq!(run.code, Some(0), "{}", run.describe());
    let get = |name: &str| {
        let r = http(
            server.addr,
            "GET",
            &format!("/v1/reconstructions/{id}/files/{name}"),
            &[],
            &[],
        );
        assert_eq!(
            r.status,
            200,
            "{name}: {}",
            String::from_utf8_lossy(&r.body)
        );
        r.body
    };
    for name in [
        "points.ply",
        "cameras.json",
        "trajectory.tum",
        "scene.glb",
        "preview.png",
    ] {
        assert!(
            job["files"].as_array().unwrap().iter().any(|f| f == name),
            "{job}"
        );
        let (got, want) = (get(name), std::fs::read(cli.join(name)).unwrap());
        let at = got.iter().zip(&want).position(|(a, b)| a != b);
        assert!(
            got == want,
            "{name} differs from the CLI's: {} and {} bytes, first at {at:?}",
            got.len(),
            want.len()
        );
    }
    let colmap = unzip(&get("colmap.zip"));
    let names: Vec<&str> = colmap.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "colmap/sparse/0/cameras.bin",
            "colmap/sparse/0/images.bin",
            "colmap/sparse/0/points3D.bin"
        ]
    );
    for (n, b) in &colmap {
        assert!(*b == std::fs::read(cli.join(n)).unwrap(), "{n} differs");
    }
    let run_json: Value = serde_json::from_slice(&get("run.json")).unwrap();
    assert_eq!(run_json["complete"], true);
    assert_eq!(run_json["frames"], 8);
    // Not an output name: no path is made of it.
    for bad in ["..%2Fjob.json", "job.json", "out", "%2Fetc%2Fpasswd"] {
        let r = http(
            server.addr,
            "GET",
            &format!("/v1/reconstructions/{id}/files/{bad}"),
            &[],
            &[],
        );
        assert_eq!(r.status, 404, "{bad}");
    }
    assert_eq!(delete_job(server.addr, &id).status, 204);
    assert!(!server.jobs.join(&id).exists());
    assert_eq!(
        http(
            server.addr,
            "GET",
            &format!("/v1/reconstructions/{id}"),
            &[],
            &[]
        )
        .status,
        404
    );
}

#[test]
fn client_file_names_never_reach_a_path_and_bad_uploads_are_refused() {
    let limits = Limits {
        max_upload_bytes: 3 << 20,
        ..Limits::default()
    };
    let server = TestServer::start(limits, None);
    let frames = room_frames(3);
    let names = ["../../escaped.png", "/tmp/abs.png", "a/../../b.png"];
    let files: Vec<(&str, &[u8])> = names
        .iter()
        .zip(&frames)
        .map(|(n, f)| (*n, f.as_slice()))
        .collect();
    let r = post_job(
        server.addr,
        &multipart(&[("outputs", "cameras,run")], &files),
        &[],
    );
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    let id = r.json()["id"].as_str().unwrap().to_string();
    let job = wait_job(server.addr, &id);
    assert_eq!(job["state"], "done", "{job}");
    let stored: Vec<&str> = job["inputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["stored_as"].as_str().unwrap())
        .collect();
    assert_eq!(stored, ["000000.png", "000001.png", "000002.png"]);
    let client: Vec<&str> = job["inputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["client_name"].as_str().unwrap())
        .collect();
    assert_eq!(client, names, "the client's names are kept as data");
    let mut listing: Vec<String> = std::fs::read_dir(server.jobs.join(&id).join("input"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    listing.sort();
    assert_eq!(listing, stored);
    assert!(
        !server.jobs.join("escaped.png").exists()
            && !server.jobs.parent().unwrap().join("escaped.png").exists()
    );
    assert!(
        !Path::new("/tmp/abs.png").exists() || std::fs::read("/tmp/abs.png").unwrap() != frames[1]
    );

    // Refusals, each with its status and a message that says what to do.
    let mut big_png = b"\x89PNG\r\n\x1a\n".to_vec();
    big_png.resize(3 << 20, 0);
    let cases: [(Vec<u8>, u16, &str); 5] = [
        (
            multipart(&[("out", "/etc")], &[("a.png", &frames[0])]),
            400,
            "server",
        ),
        (
            multipart(&[("bogus", "1")], &[("a.png", &frames[0])]),
            400,
            "unknown option",
        ),
        (
            multipart(&[], &[("run.sh", b"#!/bin/sh\n")]),
            415,
            "not a JPEG or PNG",
        ),
        (multipart(&[], &[]), 400, "no file"),
        (
            multipart(&[], &[("a.png", &frames[0]), ("b.png", &big_png)]),
            413,
            "--max-upload-bytes",
        ),
    ];
    for (body, status, needle) in cases {
        let r = post_job(server.addr, &body, &[]);
        let text = String::from_utf8_lossy(&r.body).to_string();
        assert_eq!(r.status, status, "{text}");
        assert!(text.contains(needle), "{needle:?} not in {text}");
    }
    let left: Vec<_> = std::fs::read_dir(&server.jobs)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left.len(), 1, "a refused upload leaves nothing: {left:?}");
    server.healthy();
}

/// SIGTERM to the real binary while a job runs: it exits 0, and the job's outputs are those of
/// `reconstruct` on the frames it finished.
/// `DIR/long.mkv`: 120 frames of ffmpeg's test pattern at 160×120, lossless (a job that runs
/// long enough to be caught running).
pub(crate) fn long_video(dir: &Path) -> PathBuf {
    let video = dir.join("long.mkv");
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "testsrc=size=160x120:rate=10",
        "-frames:v",
        "120",
        "-c:v",
        "ffv1",
        video.to_str().unwrap(),
    ]);
    video
}

/// `wint3r serve` in a process of its own (a signal is for the whole process), on the tiny
/// model, one worker, a free port on 127.0.0.1; killed on drop if it is still running.
pub(crate) struct ChildServer {
    pub(crate) addr: SocketAddr,
    child: std::process::Child,
}

impl ChildServer {
    pub(crate) fn spawn(jobs: &Path, extra: &[&str]) -> ChildServer {
        let mut child = Command::new(env!("CARGO_BIN_EXE_wint3r"))
            .args([
                "serve",
                "--addr",
                "127.0.0.1:0",
                "--workers",
                "1",
                "--threads",
                "2",
            ])
            .arg("--models")
            .arg(common::tiny_dir())
            .arg("--jobs-dir")
            .arg(jobs)
            .arg("--ort-lib")
            .arg(common::ort_lib())
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        std::io::BufRead::read_line(&mut stdout, &mut line).unwrap();
        let addr: SocketAddr = line
            .trim()
            .strip_prefix("listening on http://")
            .unwrap_or_else(|| panic!("{line:?}"))
            .parse()
            .unwrap();
        let server = ChildServer { addr, child };
        let t = Instant::now();
        while http(addr, "GET", "/readyz", &[], &[]).status != 200 {
            assert!(t.elapsed() < Duration::from_secs(120), "not ready in 120 s");
            std::thread::sleep(Duration::from_millis(50));
        }
        server
    }

    pub(crate) fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Waits (at most 120 s) for the process to exit, after a signal; its status and stderr.
    pub(crate) fn wait(&mut self) -> (std::process::ExitStatus, String) {
        let t = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if t.elapsed() > Duration::from_secs(120) {
                let _ = self.child.kill();
                panic!("no exit 120 s after SIGTERM");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let mut err = String::new();
        self.child
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut err)
            .unwrap();
        (status, err)
    }

    pub(crate) fn sigterm_and_wait(&mut self) -> (std::process::ExitStatus, String) {
        unsafe { libc::kill(self.pid(), libc::SIGTERM) };
        self.wait()
    }
}

impl Drop for ChildServer {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

#[test]
fn sigterm_during_a_job_leaves_complete_outputs_for_its_finished_frames() {
    let dir = tempfile::tempdir().unwrap();
    let video = long_video(dir.path());
    let jobs = dir.path().join("jobs");
    let mut server = ChildServer::spawn(&jobs, &[]);
    let addr = server.addr;
    let bytes = std::fs::read(&video).unwrap();
    let body = multipart(&[("every", "1"), ("size", "160")], &[("long.mkv", &bytes)]);
    let r = post_job(addr, &body, &[]);
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    let id = r.json()["id"].as_str().unwrap().to_string();
    let t = Instant::now();
    loop {
        let v = http(addr, "GET", &format!("/v1/reconstructions/{id}"), &[], &[]).json();
        assert!(
            matches!(v["state"].as_str(), Some("queued" | "running")),
            "{v}: the job must still run at the signal"
        );
        if v["frames_done"].as_u64().unwrap() >= 6 {
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(120));
        std::thread::sleep(Duration::from_millis(20));
    }
    let (status, err) = server.sigterm_and_wait();
    assert!(status.success(), "{status:?}\n{err}");

    let record: Value =
        serde_json::from_slice(&std::fs::read(jobs.join(&id).join("job.json")).unwrap()).unwrap();
    assert_eq!(record["state"], "stopped", "{record}");
    let n = record["frames_written"].as_u64().unwrap() as usize;
    assert!((6..300).contains(&n), "{record}");
    let out = jobs.join(&id).join("out");
    let run: Value = serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(run["complete"], false);
    assert_eq!(run["frames"], n);
    // The same frames through the command line: the same cameras and trajectory.
    let cli = dir.path().join("cli");
    let run = common::cli::wint3r([
        "reconstruct".into(),
        video.into_os_string(),
        "--models".into(),
        common::tiny_dir().into_os_string(),
        "--out".into(),
        cli.clone().into_os_string(),
        "--every".into(),
        "1".into(),
        "--size".into(),
        "160".into(),
        "--max-frames".into(),
        n.to_string().into(),
        "--threads".into(),
        "2".into(),
        "--quiet".into(),
        "--ort-lib".into(),
        common::ort_lib().into_os_string(),
    ]);
    assert_eq!(run.code, Some(0), "{}", run.describe());
    for name in ["cameras.json", "trajectory.tum", "points.ply"] {
        assert!(
            std::fs::read(out.join(name)).unwrap() == std::fs::read(cli.join(name)).unwrap(),
            "{name} differs from reconstruct on the first {n} frames"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Provisional poses

/// The model's graphs, keeping each window's camera-head poses.
struct Recording<'g> {
    inner: &'g wint3r::runtime::OrtGraphs,
    poses: std::sync::Mutex<Vec<ndarray::Array2<f32>>>,
}

impl wint3r::engine::Graphs for Recording<'_> {
    fn encode(&self, images: ndarray::ArrayView4<'_, f32>) -> wint3r::Result<ndarray::Array4<f32>> {
        self.inner.encode(images)
    }

    fn decode(
        &self,
        tokens: ndarray::ArrayView4<'_, f32>,
        state: ndarray::ArrayView2<'_, f32>,
    ) -> wint3r::Result<wint3r::engine::DecoderOut> {
        self.inner.decode(tokens, state)
    }

    fn point_head(
        &self,
        feat_global: ndarray::ArrayView4<'_, f32>,
        feat_final: ndarray::ArrayView4<'_, f32>,
    ) -> wint3r::Result<wint3r::engine::PointsOut> {
        self.inner.point_head(feat_global, feat_final)
    }

    fn camera_head(
        &self,
        camera: ndarray::ArrayView2<'_, f32>,
        cache: &wint3r::engine::camera_cache::CameraCache,
    ) -> wint3r::Result<wint3r::engine::CameraOut> {
        let out = self.inner.camera_head(camera, cache)?;
        self.poses.lock().unwrap().push(out.poses.clone());
        Ok(out)
    }
}

/// The room's first `n` frames through the tiny model in this process: each window's raw
/// camera-head poses.
fn camera_head_poses(n: usize) -> Vec<ndarray::Array2<f32>> {
    let opts = wint3r::ModelOptions {
        ort_lib: Some(common::ort_lib()),
        session: wint3r::runtime::SessionOptions {
            intra_threads: 2,
            ..Default::default()
        },
        ..Default::default()
    };
    let model = wint3r::Model::open(&common::tiny_dir(), &opts).unwrap();
    let graphs = Recording {
        inner: model.graphs(),
        poses: Default::default(),
    };
    let mut stream: wint3r::Stream<'_, Recording<'_>> =
        wint3r::Stream::new(&graphs, model.spec()).unwrap();
    let files = room_files();
    let frames = wint3r::preprocess::load_sequence(&files[..n], Default::default()).unwrap();
    for f in &frames {
        stream.push(f.tensor.view(), ()).unwrap();
    }
    stream.finish().unwrap();
    drop(stream);
    graphs.poses.into_inner().unwrap()
}

/// A message's (c2w, quaternion) as numbers.
fn c2w_of(v: &Value) -> ([[f64; 4]; 4], [f64; 4]) {
    (
        serde_json::from_value(v["c2w"].clone()).unwrap(),
        serde_json::from_value(v["quaternion"].clone()).unwrap(),
    )
}

/// (translation distance, rotation angle in degrees) between two camera-to-world poses.
fn pose_distance(a: &Value, b: &Value) -> (f64, f64) {
    let ((ma, qa), (mb, qb)) = (c2w_of(a), c2w_of(b));
    let d: f64 = (0..3)
        .map(|i| (ma[i][3] - mb[i][3]).powi(2))
        .sum::<f64>()
        .sqrt();
    // 2 atan2(|p − q|, |p + q|) is the angle between the quaternions; twice that, the
    // rotations'. Exact 0 for equal ones (an arccosine near 1 is not).
    let s = (0..4).map(|i| qa[i] * qb[i]).sum::<f64>().signum();
    let norm = |sign: f64| {
        (0..4)
            .map(|i| (qa[i] + sign * s * qb[i]).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    (d, (4.0 * norm(-1.0).atan2(norm(1.0))).to_degrees())
}

/// A session on the room's 8 frames sends, for each frame whose first window ran before its
/// last, its pose from that window before its final message, then the final one, whose fields
/// are `reconstruct`'s as before. Exactly: the provisional pose is the camera head's output for
/// the frame in its first window, re-anchored to frame 0 as cameras.json does, and the final
/// pose its last window's. Prints how far the provisional poses are from the final ones.
#[test]
fn a_live_session_sends_each_frames_first_window_pose_before_its_final_one() {
    let server = TestServer::start(Limits::default(), None);
    let frames = room_frames(8);
    let got = session(&server.url("?points=0"), None, frames_then_end(&frames));
    assert_eq!(got.ready.as_ref().unwrap()["provisional"], true);
    assert_eq!(poses(&got), reference(&room_dir(), &[]), "finals unchanged");
    assert!(got.points.is_empty());

    // Windows run on arrival at frames 3, 5, 7: frames 2..8 each get a provisional pose.
    let indices: Vec<u64> = got
        .provisional
        .iter()
        .map(|v| v["index"].as_u64().unwrap())
        .collect();
    assert_eq!(indices, (2..8).collect::<Vec<u64>>());
    let mut keys: Vec<String> = got.provisional[0]
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect();
    keys.sort();
    let want_keys = [
        "c2w",
        "dropped",
        "final",
        "image",
        "index",
        "latency_seconds",
    ];
    let want_keys: Vec<&str> = want_keys
        .into_iter()
        .chain(["quaternion", "type", "window"])
        .collect();
    assert_eq!(keys, want_keys);
    for (i, &index) in indices.iter().enumerate() {
        let p = got.order.iter().position(|o| *o == (false, index)).unwrap();
        let f = got.order.iter().position(|o| *o == (true, index)).unwrap();
        assert!(p < f, "frame {index}: provisional before final");
        let v = &got.provisional[i];
        assert_eq!(v["image"], format!("frame_{index:06}"));
        assert_eq!(v["window"], (index - 2) / 2);
        assert!(v["latency_seconds"].as_f64().unwrap() >= 0.0);
    }

    // Against the camera head's own outputs, through the same anchoring and normalisation.
    let windows = camera_head_poses(8);
    let raw = |t: usize, j: usize| wint3r::Pose::from_slice(&windows[t].row(j).to_vec());
    let anchor = raw(0, 0);
    // Compared as JSON text read back, as the messages were: equal text, equal numbers.
    let expect = |t: usize, index: usize| {
        let pose = wint3r::engine::geometry::relative_to(&anchor, &raw(t, index - 2 * t));
        let (c2w, q) = wint3r::writers::camera_to_world(&pose, index).unwrap();
        let text = serde_json::json!({"c2w": c2w, "quaternion": q}).to_string();
        serde_json::from_str::<Value>(&text).unwrap()
    };
    let fields = |v: &Value| serde_json::json!({"c2w": v["c2w"], "quaternion": v["quaternion"]});
    for v in &got.provisional {
        let index = v["index"].as_u64().unwrap() as usize;
        let want = expect((index - 2) / 2, index);
        assert_eq!(fields(v), want, "provisional {index}");
    }
    for v in &got.frames {
        let index = v["index"].as_u64().unwrap() as usize;
        let last = v["window"].as_u64().unwrap() as usize;
        assert_eq!(last, (index / 2).min(2), "frame {index}: its last window");
        assert_eq!(fields(v), expect(last, index), "final {index}");
    }

    // How far: the translation against the trajectory's extent (the largest distance between
    // two final camera centres), and the rotation angle.
    let extent = got
        .frames
        .iter()
        .flat_map(|a| got.frames.iter().map(move |b| pose_distance(a, b).0))
        .fold(0.0, f64::max);
    for v in &got.provisional {
        let index = v["index"].as_u64().unwrap() as usize;
        let (d, angle) = pose_distance(v, &got.frames[index]);
        println!(
            "frame {index}: provisional (window {}) to final (window {}): {d:.4} ({:.1}% of the \
             extent {extent:.4}), {angle:.3} deg",
            v["window"],
            got.frames[index]["window"],
            100.0 * d / extent
        );
        // The last two frames end with the window they began in (no padded window follows 8).
        if index >= 6 {
            assert_eq!((d, angle), (0.0, 0.0), "frame {index}");
        }
    }
}

/// `?provisional=0`: only the final frames, as before provisional poses.
#[test]
fn provisional_0_sends_only_final_frames() {
    let server = TestServer::start(Limits::default(), None);
    let frames = room_frames(6);
    let got = session(
        &server.url("?points=0&provisional=0"),
        None,
        frames_then_end(&frames),
    );
    assert_eq!(got.ready.as_ref().unwrap()["provisional"], false);
    assert!(got.provisional.is_empty(), "{:?}", got.provisional);
    assert_eq!(got.frames.len(), 6);
    assert!(got.order.iter().all(|(last, _)| *last));
}
