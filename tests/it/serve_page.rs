//! The live page in headless Chromium, watched through the DevTools protocol: `wint3r serve`'s
//! `/` streaming Chromium's fake camera (a clip this test makes with ffmpeg from the sample
//! frames) until the page has drawn final frames and their points; `wint3r reconstruct
//! --live-view` sending every final frame with the JSON of `--emit jsonl`; a viewer that comes
//! late getting the frames so far, one that stalls never slowing the run, and the read-only page
//! drawing a run. Chromium's console is captured (`Runtime.consoleAPICalled`, `Log.entryAdded`,
//! exceptions) and shown when a wait fails. Everything is on 127.0.0.1 with ports the OS picks;
//! every wait is bounded, and the browser and the server are killed when a test ends.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use ndarray::{Array2, Array3};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::{self, Message};
use wint3r::serve::LiveView;
use wint3r::writers::{CropGeometry, FrameContext, RunSummary, SequenceInfo, Sink};
use wint3r::{FrameResult, Pose, Slot};

use crate::common;

/// Generous for a loaded 2-core machine, and still an end.
const BROWSER_START: Duration = Duration::from_secs(120);
const PAGE_DEADLINE: Duration = Duration::from_secs(300);

// ---------------------------------------------------------------------------------------------
// Headless Chromium over the DevTools protocol

/// A process started in a group of its own, killed with everything it started when dropped
/// (a test that fails half-way leaves nothing running).
struct Group(Child);

impl Group {
    fn spawn(cmd: &mut Command, what: &str) -> Group {
        Group(
            cmd.process_group(0)
                .spawn()
                .unwrap_or_else(|e| panic!("spawn {what}: {e}")),
        )
    }
}

impl Drop for Group {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            unsafe { libc::kill(-(self.0.id() as i32), libc::SIGKILL) };
        }
        let _ = self.0.wait();
    }
}

struct Browser {
    _process: Group,
    ws: tungstenite::WebSocket<TcpStream>,
    session: Option<String>,
    next_id: u64,
    /// The page's console, its log entries and uncaught exceptions, in order.
    console: Vec<String>,
    profile: tempfile::TempDir,
}

/// A WebSocket client on loopback whose reads give up after half a second (to be tried
/// again), once its handshake is done (within a minute).
fn websocket(url: &str) -> tungstenite::WebSocket<TcpStream> {
    let host = url.split('/').nth(2).unwrap();
    let stream = TcpStream::connect(host).unwrap_or_else(|e| panic!("{url}: {e}"));
    stream
        .set_read_timeout(Some(Duration::from_secs(60)))
        .unwrap();
    let (ws, _) = tungstenite::client(url, stream).unwrap_or_else(|e| panic!("{url}: {e}"));
    ws.get_ref()
        .set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    ws
}

/// The next message of a [`websocket`], or none when half a second passed without one.
fn next_message(
    ws: &mut tungstenite::WebSocket<TcpStream>,
) -> tungstenite::Result<Option<Message>> {
    match ws.read() {
        Ok(m) => Ok(Some(m)),
        Err(tungstenite::Error::Io(e))
            if matches!(
                e.kind(),
                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
            ) =>
        {
            Ok(None)
        }
        Err(e) => Err(e),
    }
}

impl Browser {
    /// Chromium on about:blank with the flags of `scripts/chromium-headless.sh` (no network,
    /// WebGL on SwiftShader) and, given a clip, a fake camera playing it and granted without a
    /// prompt. Attached to its page with the console captured before any page loads.
    fn launch(camera: Option<&Path>) -> Browser {
        common::chromium_installed();
        let profile = tempfile::tempdir().unwrap();
        let mut cmd = Command::new("chromium");
        cmd.args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--hide-scrollbars",
            // A busy machine must not slow the page's timers or rendering down.
            "--disable-background-timer-throttling",
            "--disable-renderer-backgrounding",
            "--disable-backgrounding-occluded-windows",
            "--autoplay-policy=no-user-gesture-required",
            "--window-size=1024,768",
            "--remote-debugging-port=0",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()));
        if let Some(clip) = camera {
            cmd.args([
                "--use-fake-device-for-media-stream",
                "--use-fake-ui-for-media-stream",
            ])
            .arg(format!(
                "--use-file-for-fake-video-capture={}",
                clip.display()
            ));
        }
        let stderr = std::fs::File::create(profile.path().join("chromium.log")).unwrap();
        // Its own process group: the renderer and GPU processes go with it.
        let mut child = Group::spawn(
            cmd.arg("about:blank")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(stderr),
            "chromium",
        );
        let port_file = profile.path().join("DevToolsActivePort");
        let t = Instant::now();
        let (port, path) = loop {
            let text = std::fs::read_to_string(&port_file).unwrap_or_default();
            let mut lines = text.lines();
            if let (Some(p), Some(path)) = (lines.next(), lines.next()) {
                break (p.parse::<u16>().unwrap(), path.to_string());
            }
            if let Some(status) = child.0.try_wait().unwrap() {
                let log = std::fs::read_to_string(profile.path().join("chromium.log"));
                panic!("chromium exited ({status}) before it listened: {log:?}");
            }
            assert!(
                t.elapsed() < BROWSER_START,
                "chromium wrote no DevToolsActivePort in {BROWSER_START:?}"
            );
            std::thread::sleep(Duration::from_millis(100));
        };
        let ws = websocket(&format!("ws://127.0.0.1:{port}{path}"));
        eprintln!(
            "chromium: DevTools up {:.1} s after its start",
            t.elapsed().as_secs_f64()
        );
        let mut b = Browser {
            _process: child,
            ws,
            session: None,
            next_id: 1,
            console: Vec::new(),
            profile,
        };
        let targets = b.call("Target.getTargets", json!({}));
        let page = targets["targetInfos"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["type"] == "page")
            .expect("a page target")["targetId"]
            .clone();
        let attached = b.call(
            "Target.attachToTarget",
            json!({"targetId": page, "flatten": true}),
        );
        b.session = Some(attached["sessionId"].as_str().unwrap().to_string());
        for domain in ["Runtime.enable", "Log.enable", "Page.enable"] {
            b.call(domain, json!({}));
        }
        b
    }

    fn log(&self) -> String {
        let chromium =
            std::fs::read_to_string(self.profile.path().join("chromium.log")).unwrap_or_default();
        let tail: String = chromium
            .chars()
            .rev()
            .take(4000)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        format!(
            "the page's console:\n  {}\nchromium's stderr (end):\n{tail}",
            self.console.join("\n  ")
        )
    }

    fn event(&mut self, v: &Value) {
        let p = &v["params"];
        let line = match v["method"].as_str() {
            Some("Runtime.consoleAPICalled") => {
                let args: Vec<String> = p["args"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .map(|a| {
                        a.get("value")
                            .map(|x| x.to_string())
                            .or_else(|| a["description"].as_str().map(str::to_string))
                            .unwrap_or_default()
                    })
                    .collect();
                format!(
                    "console.{}: {}",
                    p["type"].as_str().unwrap_or(""),
                    args.join(" ")
                )
            }
            Some("Log.entryAdded") => format!(
                "log {}: {} {}",
                p["entry"]["level"].as_str().unwrap_or(""),
                p["entry"]["text"].as_str().unwrap_or(""),
                p["entry"]["url"].as_str().unwrap_or("")
            ),
            Some("Runtime.exceptionThrown") => format!(
                "exception: {} {}",
                p["exceptionDetails"]["text"].as_str().unwrap_or(""),
                p["exceptionDetails"]["exception"]["description"]
                    .as_str()
                    .unwrap_or("")
            ),
            _ => return,
        };
        self.console.push(line);
    }

    /// One DevTools command, answered within a minute.
    fn call(&mut self, method: &str, params: Value) -> Value {
        let id = self.next_id;
        self.next_id += 1;
        let mut msg = json!({"id": id, "method": method, "params": params});
        if let Some(s) = &self.session {
            msg["sessionId"] = json!(s);
        }
        self.ws.send(Message::Text(msg.to_string().into())).unwrap();
        let t = Instant::now();
        loop {
            if t.elapsed() > Duration::from_secs(60) {
                panic!("{method}: no answer in 60 s\n{}", self.log());
            }
            match next_message(&mut self.ws) {
                Ok(Some(Message::Text(text))) => {
                    let v: Value = serde_json::from_str(&text).unwrap();
                    if v["id"] == id {
                        if let Some(e) = v.get("error") {
                            panic!("{method}: {e}\n{}", self.log());
                        }
                        return v["result"].clone();
                    }
                    self.event(&v);
                }
                Ok(_) => {}
                Err(e) => panic!("{method}: the DevTools connection: {e}\n{}", self.log()),
            }
        }
    }

    fn navigate(&mut self, url: &str) {
        self.call("Page.navigate", json!({ "url": url }));
    }

    /// A JavaScript expression's value (awaited when it is a promise).
    fn eval(&mut self, expression: &str) -> Value {
        let r = self.call(
            "Runtime.evaluate",
            json!({"expression": expression, "returnByValue": true, "awaitPromise": true}),
        );
        if let Some(e) = r.get("exceptionDetails") {
            panic!("{expression}: {e}\n{}", self.log());
        }
        r["result"]["value"].clone()
    }

    /// The page's `wint3rLive` with its status line, polled until `done` holds of it.
    fn wait_live(&mut self, what: &str, within: Duration, done: impl Fn(&Value) -> bool) -> Value {
        let expr = "window.wint3rLive ? JSON.stringify({...wint3rLive, dom: {final: \
                    document.getElementById('final').textContent, points: \
                    document.getElementById('points').textContent}, errors: \
                    [...wint3rLive.errors, ...viewerErrors].map(String)}) : 'null'";
        let t = Instant::now();
        let mut last = Value::Null;
        while t.elapsed() < within {
            let text = self.eval(expr);
            last = serde_json::from_str(text.as_str().unwrap_or("null")).unwrap_or(Value::Null);
            if done(&last) {
                return last;
            }
            std::thread::sleep(Duration::from_millis(500));
        }
        panic!(
            "{what}: not in {within:?}; the page: {last}\n{}",
            self.log()
        );
    }

    fn screenshot(&mut self, png: &Path) {
        let r = self.call("Page.captureScreenshot", json!({"format": "png"}));
        let bytes = decode_base64(r["data"].as_str().unwrap());
        std::fs::write(png, bytes).unwrap();
    }
}

fn decode_base64(text: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        _ => 63,
    };
    let digits: Vec<u8> = text.bytes().filter(|&c| c != b'=').map(value).collect();
    digits
        .chunks(4)
        .flat_map(|g| {
            let n = g
                .iter()
                .enumerate()
                .fold(0u32, |n, (i, &d)| n | u32::from(d) << (18 - 6 * i));
            let bytes = n.to_be_bytes();
            bytes[1..g.len()].to_vec()
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// `wint3r serve` and the fake camera's clip

/// The sample frames as a Y4M clip at 320×240 (what Chromium's fake camera plays, in a loop).
fn camera_clip(dir: &Path) -> PathBuf {
    sample_clip(&dir.join("camera.y4m"), 5, &[])
}

/// The eight sample frames at `rate` frames per second and 320×240, in `clip` (its extension
/// names the container), with ffmpeg's further `args`.
fn sample_clip(clip: &Path, rate: u32, args: &[&str]) -> PathBuf {
    let pattern = common::repo().join("samples/scene/%06d.jpg");
    let out = Command::new("ffmpeg")
        .args(["-nostdin", "-hide_banner", "-loglevel", "error", "-y"])
        .args(["-framerate", &rate.to_string(), "-start_number", "0", "-i"])
        .arg(&pattern)
        .args(["-vf", "scale=320:240", "-pix_fmt", "yuv420p"])
        .args(args)
        .arg(clip)
        .output()
        .expect("ffmpeg: install it with scripts/setup-ffmpeg.sh (or `make test`)");
    assert!(
        out.status.success(),
        "ffmpeg: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    clip.to_path_buf()
}

/// `wint3r serve` on a free loopback port, killed when dropped.
struct Server {
    _child: Group,
    addr: SocketAddr,
    token: String,
    _dir: tempfile::TempDir,
}

impl Server {
    fn start() -> Server {
        let dir = tempfile::tempdir().unwrap();
        let token = "page-test-token".to_string();
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_wint3r"));
        cmd.arg("serve")
            .arg("--models")
            .arg(common::tiny_dir())
            .arg("--ort-lib")
            .arg(common::ort_lib())
            .args(["--addr", "127.0.0.1:0", "--workers", "1", "--threads", "2"])
            .args(["--token", &token, "--jobs-dir"])
            .arg(dir.path().join("jobs"))
            // Smaller frames: the page's counters grow sooner on a busy machine.
            .args(["--size", "256", "--no-edge-filter"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        let mut child = Group::spawn(&mut cmd, "wint3r serve");
        let (tx, rx) = mpsc::channel();
        let stdout = child.0.stdout.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let line = rx
            .recv_timeout(Duration::from_secs(120))
            .expect("`listening on` from wint3r serve");
        let addr = line
            .strip_prefix("listening on http://")
            .unwrap_or_else(|| panic!("{line}"))
            .parse()
            .unwrap();
        let server = Server {
            _child: child,
            addr,
            token,
            _dir: dir,
        };
        let t = Instant::now();
        while server.get("/readyz").0 != 200 {
            assert!(t.elapsed() < Duration::from_secs(120), "not ready in 120 s");
            std::thread::sleep(Duration::from_millis(100));
        }
        server
    }

    /// `GET path` with the token: the status and the body.
    fn get(&self, path: &str) -> (u16, String) {
        get(self.addr, path, Some(&self.token))
    }

    fn metric(&self, name: &str) -> f64 {
        let (_, text) = self.get("/metrics");
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{name} ")))
            .unwrap_or_else(|| panic!("{name} not in /metrics"))
            .parse()
            .unwrap()
    }
}

/// HTTP/1.0 `GET`, so the body ends with the connection.
fn get(addr: SocketAddr, path: &str, token: Option<&str>) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let auth = token.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
    write!(s, "GET {path} HTTP/1.0\r\nHost: {addr}\r\n{auth}\r\n").unwrap();
    let mut raw = String::new();
    s.read_to_string(&mut raw).unwrap();
    let status = raw
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = raw
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    (status, body)
}

/// The fake camera streamed by the page until `frames` are final: the page's numbers.
fn stream_camera(server: &Server, b: &mut Browser, frames: u64) -> Value {
    let page = format!(
        "http://{}/?access_token={}#camera&rate=2",
        server.addr, server.token
    );
    let t = Instant::now();
    b.navigate(&page);
    b.wait_live("the page opens a session", PAGE_DEADLINE, |v| {
        matches!(v["state"].as_str(), Some("open" | "streaming"))
            || !v["errors"].as_array().is_none_or(Vec::is_empty)
    });
    let opened = t.elapsed();
    let v = b.wait_live("final frames drawn", PAGE_DEADLINE, |v| {
        v["framesFinal"].as_u64() >= Some(frames)
            || !v["errors"].as_array().is_none_or(Vec::is_empty)
    });
    eprintln!(
        "the page: session open {:.1} s, {frames} frames final {:.1} s after it loaded",
        opened.as_secs_f64(),
        t.elapsed().as_secs_f64()
    );
    v
}

#[test]
fn the_live_page_streams_the_webcam_and_draws_each_final_frame() {
    let dir = tempfile::tempdir().unwrap();
    let clip = camera_clip(dir.path());
    let server = Server::start();
    // The page, its scripts and its socket all need the token; the page passes it on.
    assert_eq!(get(server.addr, "/", None).0, 401);
    let (status, page) = server.get("/");
    assert_eq!(status, 200);
    assert!(page.contains("wint3rLive"), "{page:.200}");
    assert_eq!(server.get("/live/three.module.min.js").0, 200);

    let mut b = Browser::launch(Some(&clip));
    let first = stream_camera(&server, &mut b, 2);
    assert_eq!(first["errors"], json!([]), "{first}\n{}", b.log());
    // The counters keep growing as the camera goes on, points with them.
    let want = first["framesFinal"].as_u64().unwrap() + 3;
    let later = b.wait_live("more final frames", PAGE_DEADLINE, |v| {
        v["framesFinal"].as_u64() >= Some(want)
            && v["pointsDrawn"].as_u64() > first["pointsDrawn"].as_u64()
    });
    assert_eq!(later["errors"], json!([]), "{later}\n{}", b.log());
    let n = later["framesFinal"].as_u64().unwrap();
    let points = later["pointsDrawn"].as_u64().unwrap();
    assert!(points >= 1000 * n, "{points} points for {n} frames");
    assert_eq!(later["dom"]["final"].as_str(), Some(n.to_string().as_str()));
    assert!(
        later["lastLatency"].as_f64().is_some_and(|s| s > 0.0),
        "{later}"
    );
    assert!(later["sent"].as_u64() >= Some(n), "{later}");
    assert_eq!(later["mode"], "stream");
    // The server saw them: frames in from the page, final ones out.
    assert!(server.metric("wint3r_frames_received_total") >= n as f64);
    assert!(server.metric("wint3r_frames_final_total") >= n as f64);
    assert!(server.metric("wint3r_sessions_started_total") >= 1.0);

    // Stop: the session ends with the frames sent.
    b.eval("document.getElementById('stop').click()");
    let ended = b.wait_live("the camera's session ends", PAGE_DEADLINE, |v| {
        !v["end"].is_null()
    });
    assert!(ended["end"]["frames"].as_u64() >= Some(n), "{ended}");

    // A video file: a new session of every frame in order at the page's rate of its time
    // (2 per second of a 4-second clip), none dropped.
    let video = sample_clip(
        &dir.path().join("clip.webm"),
        2,
        &["-c:v", "libvpx", "-b:v", "2M"],
    );
    let root = b.call("DOM.getDocument", json!({}))["root"]["nodeId"].clone();
    let input = b.call(
        "DOM.querySelector",
        json!({"nodeId": root, "selector": "#file"}),
    )["nodeId"]
        .clone();
    b.call(
        "DOM.setFileInputFiles",
        json!({"nodeId": input, "files": [video.to_str().unwrap()]}),
    );
    let done = b.wait_live("the video's session ends", PAGE_DEADLINE, |v| {
        !v["end"].is_null() || !v["errors"].as_array().is_none_or(Vec::is_empty)
    });
    assert_eq!(done["errors"], json!([]), "{done}\n{}", b.log());
    assert_eq!(done["sent"], 8, "{done}");
    assert_eq!(done["end"]["frames"], 8, "{done}");
    assert_eq!(done["end"]["dropped"], 0, "{done}");
    assert_eq!(done["framesFinal"], 8, "{done}");
}

/// docs/live.png: the page mid-stream (`make docs-live`).
#[test]
#[ignore = "writes docs/live.png: make docs-live"]
fn docs_live_png() {
    let dir = tempfile::tempdir().unwrap();
    let clip = camera_clip(dir.path());
    let server = Server::start();
    let mut b = Browser::launch(Some(&clip));
    b.call(
        "Emulation.setDeviceMetricsOverride",
        json!({"width": 1024, "height": 768, "deviceScaleFactor": 1, "mobile": false}),
    );
    stream_camera(&server, &mut b, 6);
    std::thread::sleep(Duration::from_secs(1));
    b.screenshot(&common::repo().join("docs/live.png"));
}

// ---------------------------------------------------------------------------------------------
// `wint3r reconstruct --live-view`

/// Reads a watch socket to its `end`: the frame messages and the points messages.
fn watch_all(addr: SocketAddr, within: Duration) -> (Value, Vec<Value>, Vec<Vec<u8>>, Value) {
    let mut ws = websocket(&format!("ws://{addr}/v1/watch"));
    let (mut ready, mut frames, mut points) = (Value::Null, Vec::new(), Vec::new());
    let t = Instant::now();
    loop {
        assert!(
            t.elapsed() < within,
            "no `end` in {within:?}: {} frames",
            frames.len()
        );
        match next_message(&mut ws) {
            Ok(Some(Message::Text(text))) => {
                let v: Value = serde_json::from_str(&text).unwrap();
                match v["type"].as_str() {
                    Some("ready") => ready = v,
                    Some("frame") => frames.push(v),
                    Some("end") => return (ready, frames, points, v),
                    _ => panic!("unexpected {v}"),
                }
            }
            Ok(Some(Message::Binary(b))) => points.push(b.to_vec()),
            Ok(_) => {}
            Err(e) => panic!("the watch socket: {e}"),
        }
    }
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

/// The frame message less what the live view adds to the `--emit jsonl` object.
fn as_jsonl(v: &Value) -> Value {
    let mut v = v.clone();
    let m = v.as_object_mut().unwrap();
    assert_eq!(m.remove("type"), Some(json!("frame")));
    assert_eq!(m.remove("final"), Some(json!(true)));
    assert_eq!(
        m.remove("dropped"),
        Some(json!(0)),
        "a reader that keeps up"
    );
    v
}

#[test]
fn live_view_sends_every_final_frame_of_a_run_with_the_json_of_emit_jsonl() {
    let dir = tempfile::tempdir().unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_wint3r"));
    cmd.arg("reconstruct")
        .arg(common::repo().join("samples/scene"))
        .arg("--models")
        .arg(common::tiny_dir())
        .arg("--ort-lib")
        .arg(common::ort_lib())
        .arg("--out")
        .arg(dir.path().join("out"))
        .args([
            "--outputs",
            "run",
            "--emit",
            "jsonl",
            "--quiet",
            "--no-edge-filter",
        ])
        .args(["--live-view", "127.0.0.1:0"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = Group::spawn(&mut cmd, "wint3r reconstruct");
    let stdout = child.0.stdout.take().unwrap();
    let out = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = BufReader::new(stdout).read_to_string(&mut s);
        s
    });
    let (tx, rx) = mpsc::channel();
    let stderr = child.0.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let t = Instant::now();
    let addr: SocketAddr = loop {
        let line = rx
            .recv_timeout(Duration::from_secs(120).saturating_sub(t.elapsed()))
            .expect("`live view on` on stderr");
        if let Some(a) = line.strip_prefix("live view on http://") {
            break a.parse().unwrap();
        }
    };
    assert!(addr.ip().is_loopback() && addr.port() != 0);
    let (ready, frames, points, end) = watch_all(addr, PAGE_DEADLINE);
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.0.try_wait().unwrap() {
            break s;
        }
        assert!(t.elapsed() < PAGE_DEADLINE, "the run did not end");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(
        status.success(),
        "{status}: {:?}",
        rx.try_iter().collect::<Vec<_>>()
    );
    let lines: Vec<Value> = out
        .join()
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 8, "every sample frame is final once");
    assert_eq!(ready["mode"], "watch");
    let got: Vec<Value> = frames.iter().map(as_jsonl).collect();
    assert_eq!(got, lines, "the live view's frames are --emit jsonl's");
    assert_eq!(end["frames"], 8);
    assert_eq!(points.len(), 8, "a points message after each frame");
    for (p, f) in points.iter().zip(&lines) {
        assert_eq!(&p[..4], b"W3PT");
        assert_eq!(u64::from(u32_at(p, 4)), f["index"].as_u64().unwrap());
        assert_eq!(u64::from(u32_at(p, 12)), f["points"].as_u64().unwrap());
        let n = u32_at(p, 8) as usize;
        assert_eq!(p.len(), 16 + 15 * n);
        assert!(n > 0 && n <= wint3r::serve::DEFAULT_POINTS);
    }
    // The run is over, and so is its server.
    assert!(
        TcpStream::connect(addr).is_err(),
        "the live view outlived its run"
    );
}

/// A frame of a synthetic run: a plane of `W`×`H` points 2 in front of camera `i`, which sits
/// 0.3·i along x.
fn synthetic(i: usize) -> (FrameResult, FrameContext) {
    const W: usize = 40;
    const H: usize = 30;
    let x = 0.3 * i as f32;
    let world = Array3::from_shape_fn((H, W, 3), |(v, u, c)| match c {
        0 => x + (u as f32 - 20.0) / 20.0,
        1 => (v as f32 - 15.0) / 20.0,
        _ => 2.0,
    });
    let slot = Slot {
        window: i,
        position: 0,
    };
    let f = FrameResult {
        index: i,
        points_local: world.clone(),
        conf: Array2::from_elem((H, W), 1.0),
        points_world: world,
        pose: Pose {
            t: [x, 0.0, 0.0],
            q: [0.0, 0.0, 0.0, 1.0],
        },
        point_slot: slot,
        pose_slot: slot,
        tag: (),
    };
    let crop = CropGeometry {
        resized_w: W as u32,
        resized_h: H as u32,
        crop_x: 0,
        crop_y: 0,
        orig_w: W as u32,
        orig_h: H as u32,
    };
    let colours = Array3::from_shape_fn((H, W, 3), |(v, u, c)| {
        [200, (u * 6) as u8, (v * 8) as u8][c]
    });
    (f, FrameContext::new(format!("{i:03}.png"), crop, colours))
}

fn feed(sink: &mut dyn Sink, frames: std::ops::Range<usize>) {
    for i in frames {
        let (f, ctx) = synthetic(i);
        sink.frame(&f, &ctx).unwrap();
    }
}

#[test]
fn a_late_viewer_gets_the_frames_so_far_and_a_stalled_one_never_slows_the_run() {
    let view = LiveView::start("127.0.0.1:0".parse().unwrap()).unwrap();
    let addr = view.addr();
    let refused = LiveView::start("0.0.0.0:0".parse().unwrap());
    assert!(
        matches!(refused, Err(wint3r::Error::Invalid(ref m)) if m.contains("loopback")),
        "a live view beyond loopback is refused"
    );
    let mut sink = view.sink();
    sink.begin(&SequenceInfo::default()).unwrap();
    // A viewer that connects and never reads: its socket's buffers fill, then its queue.
    let stalled = TcpStream::connect(addr).unwrap();
    let (stalled, _) =
        tungstenite::client(format!("ws://{addr}/v1/watch").as_str(), stalled).unwrap();
    feed(&mut *sink, 0..3);
    // Late: these three come from what the run kept.
    let late = std::thread::spawn(move || watch_all(addr, PAGE_DEADLINE));
    std::thread::sleep(Duration::from_millis(300));
    let t = Instant::now();
    feed(&mut *sink, 3..400);
    let fed = t.elapsed();
    assert!(
        fed < Duration::from_secs(20),
        "397 frames took {fed:?} beside a stalled viewer"
    );
    sink.finish(&RunSummary::default()).unwrap();
    let (_, frames, points, end) = late.join().unwrap();
    assert_eq!(end["frames"], 400);
    let dropped = end["dropped"].as_u64().unwrap() as usize;
    assert_eq!(
        frames.len() + dropped,
        400,
        "each frame sent or counted as dropped"
    );
    assert_eq!(points.len(), frames.len());
    let indices: Vec<u64> = frames
        .iter()
        .map(|f| f["index"].as_u64().unwrap())
        .collect();
    assert_eq!(&indices[..3], &[0, 1, 2], "the frames before it connected");
    assert!(
        indices.windows(2).all(|w| w[0] < w[1]),
        "in order, none twice"
    );
    assert_eq!(frames[1]["image"], "001.png");
    assert_eq!(u32_at(&points[1], 8), 1200, "every point of a small frame");
    drop(stalled);
    drop(view);
    assert!(
        TcpStream::connect(addr).is_err(),
        "the server stops with the run"
    );
}

#[test]
fn the_read_only_page_draws_a_run_in_chromium() {
    let view = LiveView::start("127.0.0.1:0".parse().unwrap()).unwrap();
    let mut sink = view.sink();
    sink.begin(&SequenceInfo::default()).unwrap();
    feed(&mut *sink, 0..4);
    let mut b = Browser::launch(None);
    b.navigate(&format!("http://{}/", view.addr()));
    let first = b.wait_live("the frames so far", PAGE_DEADLINE, |v| {
        v["framesFinal"].as_u64() >= Some(4)
    });
    assert_eq!(first["mode"], "watch");
    // A provisional pose of the next frame (as `wint3r serve` may send) is drawn as one until
    // the final one replaces it, and is no result.
    let c2w = "[[1,0,0,1.2],[0,1,0,0],[0,0,1,0],[0,0,0,1]]";
    b.eval(&format!(
        "wint3rLive.receive({{type: 'frame', final: false, index: 4, c2w: {c2w}}})"
    ));
    let during = b.wait_live("a provisional camera", PAGE_DEADLINE, |v| {
        v["provisional"] == 1
    });
    assert_eq!(during["framesFinal"], 4);
    assert_eq!(
        b.eval("document.getElementById('camera').offsetParent === null"),
        true,
        "no camera or video controls"
    );
    feed(&mut *sink, 4..6);
    sink.finish(&RunSummary::default()).unwrap();
    let done = b.wait_live("the run's end", PAGE_DEADLINE, |v| !v["end"].is_null());
    assert_eq!(done["framesFinal"], 6);
    assert_eq!(
        done["provisional"], 0,
        "the final frame 4 replaced its provisional one"
    );
    assert_eq!(done["pointsDrawn"], 6 * 1200);
    assert_eq!(done["dropped"], 0);
    assert_eq!(done["errors"], json!([]), "{}", b.log());
    assert_eq!(done["dom"]["final"], "6");
}
