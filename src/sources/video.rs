//! Video files and live streams through the `ffmpeg` program.
//!
//! ffmpeg is spawned rather than linked: nothing to build against, every codec and input
//! (files, v4l2 cameras, RTSP/UDP, pipes) the installed build has, and a crash in a decoder
//! cannot take the reconstruction down. It writes each decoded frame to a pipe as raw rgb24
//! and, through its `showinfo` filter on stderr, the frame's size and presentation time.
//! `-autoscale 0` keeps each frame at its own size (ffmpeg would otherwise stretch frames after
//! a resolution change to the first one's size), so the first-frame bucket rule applies to
//! video as to images; `-fps_mode passthrough` keeps every decoded frame exactly once. A file's
//! rotation metadata (phone videos) is applied as ffmpeg's autorotation would, but before
//! `showinfo`, so the sizes it reports are those of the upright frames — as EXIF orientation
//! is for images.
//!
//! Two threads read ffmpeg's stdout and stderr; frames reach [`VideoSource::next_frame`]
//! through a [`Queue`]: a file is read at the reconstruction's pace, a live source at its own,
//! keeping the newest frame (see [`super::live_queue`]). Every wait is bounded: no frame for
//! `read_timeout` ends the run with an error saying the stream stalled.

use std::ffi::OsStr;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStderr, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use super::live_queue::{Policy, Popped, Queue};
use super::paths::Media;
use super::sampling::{Sampler, Sampling};
use super::{Frame, Source, SourceOptions};
use crate::{Error, Result};

/// Upstream's default `--interval` for video files.
pub const DEFAULT_EVERY: usize = 10;
/// How long ffprobe may take to describe a file.
const PROBE_TIMEOUT: Duration = Duration::from_secs(30);
/// ffmpeg's own error lines kept for messages.
const ERROR_LINES: usize = 6;

/// The program to run for `name` (`ffmpeg`, `ffprobe`): `WINT3R_FFMPEG` / `WINT3R_FFPROBE` if
/// set, else the name on `PATH`.
fn program(name: &str) -> PathBuf {
    let var = format!("WINT3R_{}", name.to_ascii_uppercase());
    std::env::var_os(var).map_or_else(|| PathBuf::from(name), PathBuf::from)
}

fn spawn(cmd: &mut Command, name: &str, input: &Path) -> Result<Child> {
    cmd.spawn().map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            Error::Invalid(format!(
                "{}: reading a video needs the `{name}` program, which is not installed: \
                 `apt-get install ffmpeg` (or scripts/setup-ffmpeg.sh), or set WINT3R_{} to it",
                input.display(),
                name.to_ascii_uppercase()
            ))
        } else {
            Error::Invalid(format!("{}: cannot run `{name}`: {e}", input.display()))
        }
    })
}

/// Waits for a child for at most `limit`, killing it after that; `None` when it was killed.
fn wait_bounded(child: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
    let deadline = Instant::now() + limit;
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return Some(status),
            Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(10)),
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                return None;
            }
        }
    }
}

/// What ffprobe says about a file's first video stream.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Probe {
    pub container: String,
    pub codec: String,
    pub width: u64,
    pub height: u64,
    /// Average frame rate; `None` when the container does not say.
    pub fps: Option<f64>,
    /// Frames in the stream, when the container says.
    pub frames: Option<u64>,
    /// Seconds: the stream's duration, else the container's.
    pub duration: Option<f64>,
    /// Display rotation in degrees (phone videos), 0 if none.
    pub rotation: f64,
}

fn rational(s: &str) -> Option<f64> {
    let (n, d) = s.split_once('/').unwrap_or((s, "1"));
    let (n, d): (f64, f64) = (n.trim().parse().ok()?, d.trim().parse().ok()?);
    (d != 0.0 && n > 0.0).then(|| n / d)
}

fn number(v: &Value) -> Option<f64> {
    v.as_f64()
        .or_else(|| v.as_str().and_then(|s| s.trim().parse().ok()))
}

/// Runs ffprobe on a file, for at most 30 s.
pub fn probe(path: &Path) -> Result<Probe> {
    probe_arg(&Media::of(path).ffmpeg_arg()?, path)
}

/// [`probe`] on `arg`, ffprobe's argument for `path` ([`Media::ffmpeg_arg`]).
fn probe_arg(arg: &OsStr, path: &Path) -> Result<Probe> {
    let mut cmd = Command::new(program("ffprobe"));
    cmd.args([
        "-v",
        "error",
        "-print_format",
        "json",
        "-show_format",
        "-show_streams",
    ])
    .arg(arg)
    .stdin(Stdio::null())
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    let mut child = spawn(&mut cmd, "ffprobe", path)?;
    // Read both pipes on threads so a chatty ffprobe cannot block on a full pipe.
    let out = read_all(child.stdout.take());
    let err = read_all(child.stderr.take());
    let status = wait_bounded(&mut child, PROBE_TIMEOUT);
    let (out, err) = (
        out.join().unwrap_or_default(),
        err.join().unwrap_or_default(),
    );
    let Some(status) = status else {
        return Err(Error::Invalid(format!(
            "{}: ffprobe did not finish within {} s",
            path.display(),
            PROBE_TIMEOUT.as_secs()
        )));
    };
    let err = String::from_utf8_lossy(&err);
    if !status.success() {
        return Err(Error::Invalid(format!(
            "{}: not a readable video: {}",
            path.display(),
            last_lines(&err)
        )));
    }
    let v: Value = serde_json::from_slice(&out).map_err(|e| {
        Error::Invalid(format!(
            "{}: ffprobe gave no readable description: {e}",
            path.display()
        ))
    })?;
    let streams = v["streams"].as_array().cloned().unwrap_or_default();
    let Some(s) = streams.iter().find(|s| s["codec_type"] == "video") else {
        let kinds: Vec<&str> = streams
            .iter()
            .filter_map(|s| s["codec_type"].as_str())
            .collect();
        return Err(Error::Invalid(format!(
            "{}: no video stream (streams: {})",
            path.display(),
            if kinds.is_empty() {
                "none".to_string()
            } else {
                kinds.join(", ")
            }
        )));
    };
    let rotation = s["side_data_list"]
        .as_array()
        .and_then(|l| l.iter().find_map(|d| number(&d["rotation"])))
        .or_else(|| number(&s["tags"]["rotate"]))
        .unwrap_or(0.0);
    Ok(Probe {
        container: v["format"]["format_name"].as_str().unwrap_or("").into(),
        codec: s["codec_name"].as_str().unwrap_or("unknown").into(),
        width: s["width"].as_u64().unwrap_or(0),
        height: s["height"].as_u64().unwrap_or(0),
        fps: s["avg_frame_rate"].as_str().and_then(rational),
        frames: number(&s["nb_frames"]).map(|n| n as u64),
        duration: number(&s["duration"]).or_else(|| number(&v["format"]["duration"])),
        rotation,
    })
}

fn read_all<R: Read + Send + 'static>(r: Option<R>) -> std::thread::JoinHandle<Vec<u8>> {
    std::thread::spawn(move || {
        let mut buf = Vec::new();
        if let Some(mut r) = r {
            let _ = r.read_to_end(&mut buf);
        }
        buf
    })
}

fn last_lines(text: &str) -> String {
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let tail = &lines[lines.len().saturating_sub(ERROR_LINES)..];
    if tail.is_empty() {
        "no message from ffmpeg".into()
    } else {
        tail.join("; ")
    }
}

/// One line of ffmpeg's `showinfo` output, or a change of time base.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Meta {
    TimeBase(i64, i64),
    Frame {
        pts: Option<i64>,
        width: u32,
        height: u32,
    },
}

/// Parses what matters in one line of `ffmpeg -loglevel level+info` stderr.
fn parse_meta(line: &str) -> Option<Meta> {
    if !line.contains("Parsed_showinfo") {
        return None;
    }
    if let Some(rest) = line.split("config in time_base:").nth(1) {
        let tb = rest.split(',').next()?.trim();
        let (n, d) = tb.split_once('/')?;
        return Some(Meta::TimeBase(n.parse().ok()?, d.parse().ok()?));
    }
    let rest = line.split("] n:").nth(1)?;
    let field = |name: &str| {
        rest.split(name)
            .nth(1)
            .and_then(|v| v.split_whitespace().next())
    };
    let pts = field(" pts:")?.parse().ok();
    let (w, h) = field(" s:")?.split_once('x')?;
    Some(Meta::Frame {
        pts,
        width: w.parse().ok()?,
        height: h.parse().ok()?,
    })
}

/// The filters that turn a frame upright for a display rotation in degrees (as ffprobe gives
/// it, counter-clockwise), the way ffmpeg's autorotation does.
fn upright_filters(rotation: f64) -> &'static str {
    let r = rotation.rem_euclid(360.0);
    if (r - 90.0).abs() < 1.0 {
        "transpose=cclock,"
    } else if (r - 180.0).abs() < 1.0 {
        "hflip,vflip,"
    } else if (r - 270.0).abs() < 1.0 {
        "transpose=clock,"
    } else {
        ""
    }
}

/// What the reader threads found out, shared with the source.
#[derive(Default)]
struct Shared {
    decoded: AtomicU64,
    kept: AtomicU64,
    errors: Mutex<Vec<String>>,
    /// The codec named in ffmpeg's stream line (for live sources, which are not probed).
    codec: Mutex<Option<String>>,
    size: Mutex<Option<(u32, u32)>>,
}

impl Shared {
    fn error_text(&self) -> String {
        let e = self.errors.lock().unwrap_or_else(|e| e.into_inner());
        if e.is_empty() {
            "no message from ffmpeg".into()
        } else {
            e.join("; ")
        }
    }
}

/// A video file or live stream decoded by ffmpeg (see the module docs).
pub struct VideoSource {
    input: PathBuf,
    live: bool,
    probe: Option<Probe>,
    sampling: Sampling,
    opts: SourceOptions,
    child: Arc<Mutex<Child>>,
    queue: Arc<Queue<Frame, Result<()>>>,
    shared: Arc<Shared>,
    given: usize,
    done: bool,
}

impl VideoSource {
    /// Starts ffmpeg on `input`; `live` reads at the source's pace and keeps the newest frame.
    pub fn open(input: &Path, live: bool, opts: &SourceOptions) -> Result<VideoSource> {
        let sampling = match (opts.every, opts.fps) {
            (Some(_), Some(_)) => {
                return Err(Error::Invalid(
                    "--every and --fps both choose frames: give one".into(),
                ));
            }
            (_, Some(f)) if !(f.is_finite() && f > 0.0) => {
                return Err(Error::Invalid(format!("--fps {f}: must be above 0")));
            }
            (_, Some(f)) => Sampling::Fps(f),
            (Some(0), _) => {
                return Err(Error::Invalid("--every/--stride must be at least 1".into()));
            }
            (Some(n), _) => Sampling::Every(n),
            // A live source is already thinned to the model's pace by its queue.
            (None, None) => Sampling::Every(if live { 1 } else { DEFAULT_EVERY }),
        };
        if opts.max_frames == Some(0) {
            return Err(Error::Invalid("--max-frames must be at least 1".into()));
        }
        if let Some(d) = opts.duration
            && !(d.is_finite() && d > 0.0)
        {
            return Err(Error::Invalid(format!("--duration {d}: must be above 0")));
        }
        // What ffmpeg opens, decided once from the argument as given (see [`super::paths`]).
        let media = Media::of(input);
        let arg = media.ffmpeg_arg()?;
        let probe = if live {
            None
        } else {
            Some(probe_arg(&arg, input)?)
        };
        let stdin = media == Media::Stdin;
        let mut cmd = Command::new(program("ffmpeg"));
        if !stdin {
            cmd.arg("-nostdin");
        }
        cmd.args(["-hide_banner", "-nostats", "-loglevel", "level+info"]);
        if live {
            // No frame-rate probing (20 frames by default): a live source's first frames are
            // handed out as they come, and a stream that sends a few frames then stalls is
            // read up to the stall. Slice threads only: frame threads would hold frames back
            // (one per thread) until later ones arrive.
            cmd.args(["-fpsprobesize", "0", "-thread_type", "slice"]);
        } else {
            // A file's damage ends the run at the damaged frame; a live stream's glitch does not.
            cmd.arg("-xerror");
        }
        let rotation = probe.as_ref().map_or(0.0, |p| p.rotation);
        let filters = format!("{}showinfo", upright_filters(rotation));
        cmd.arg("-noautorotate").arg("-i").arg(&arg).args([
            "-map",
            "0:v:0",
            "-vf",
            &filters,
            "-fps_mode",
            "passthrough",
            "-autoscale",
            "0",
            // Each frame leaves ffmpeg's output buffer at once, not when 32 KiB have gathered.
            "-flush_packets",
            "1",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-",
        ]);
        cmd.stdin(if stdin {
            Stdio::inherit()
        } else {
            Stdio::null()
        })
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
        // Its own process group: Ctrl-C reaches this program, which then stops ffmpeg itself
        // after finishing the frames it has.
        #[cfg(unix)]
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        let mut child = spawn(&mut cmd, "ffmpeg", input)?;
        let (stdout, stderr) = (child.stdout.take(), child.stderr.take());
        let child = Arc::new(Mutex::new(child));
        let queue = Arc::new(Queue::new(
            1,
            if live {
                Policy::KeepNewest
            } else {
                Policy::Block
            },
        ));
        let shared = Arc::new(Shared::default());
        let (meta_tx, meta_rx) = mpsc::channel();
        if let Some(stderr) = stderr {
            let shared = shared.clone();
            std::thread::spawn(move || read_stderr(stderr, meta_tx, &shared));
        }
        if let Some(stdout) = stdout {
            let reader = Reader {
                input: input.to_path_buf(),
                sampler: Sampler::new(sampling),
                duration: opts.duration,
                probe: probe.clone(),
                queue: queue.clone(),
                shared: shared.clone(),
                child: child.clone(),
            };
            std::thread::spawn(move || reader.run(stdout, meta_rx));
        }
        Ok(VideoSource {
            input: input.to_path_buf(),
            live,
            probe,
            sampling,
            opts: opts.clone(),
            child,
            queue,
            shared,
            given: 0,
            done: false,
        })
    }

    fn stop_ffmpeg(&mut self) {
        self.done = true;
        self.queue.close();
        let mut child = self.child.lock().unwrap_or_else(|e| e.into_inner());
        let _ = child.kill();
        let _ = child.wait();
    }

    /// Frames the live queue replaced before the reconstruction took them.
    pub fn frames_dropped(&self) -> u64 {
        self.queue.dropped()
    }
}

impl Drop for VideoSource {
    fn drop(&mut self) {
        self.stop_ffmpeg();
    }
}

impl Iterator for VideoSource {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Result<Frame>> {
        self.next_frame(&AtomicBool::new(false))
    }
}

impl Source for VideoSource {
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<Result<Frame>> {
        if self.done {
            return None;
        }
        if self.opts.max_frames.is_some_and(|m| self.given >= m) {
            self.stop_ffmpeg();
            return None;
        }
        let deadline = Instant::now() + self.opts.read_timeout;
        // Short waits, so that a stop request is seen while a live source is quiet.
        let popped = loop {
            if stop.load(Ordering::SeqCst) {
                self.stop_ffmpeg();
                return None;
            }
            let left = deadline.saturating_duration_since(Instant::now());
            match self.queue.pop(left.min(Duration::from_millis(100))) {
                Popped::TimedOut if left.is_zero() => break None,
                Popped::TimedOut => continue,
                other => break Some(other),
            }
        };
        match popped {
            Some(Popped::Item(f)) => {
                self.given += 1;
                Some(Ok(f))
            }
            Some(Popped::Last(Err(e))) => {
                self.stop_ffmpeg();
                Some(Err(e))
            }
            Some(Popped::Last(Ok(()))) | Some(Popped::TimedOut) => {
                self.stop_ffmpeg();
                None
            }
            None => {
                let n = self.shared.decoded.load(Ordering::SeqCst);
                self.stop_ffmpeg();
                Some(Err(Error::Invalid(format!(
                    "{}: no frame for {} s after {n} decoded frames: the stream stalled \
                     (--read-timeout){}",
                    self.input.display(),
                    self.opts.read_timeout.as_secs_f64(),
                    if n == 0 {
                        format!(" or cannot be opened; ffmpeg: {}", self.shared.error_text())
                    } else {
                        String::new()
                    }
                ))))
            }
        }
    }

    fn expected_frames(&self) -> Option<usize> {
        let p = self.probe.as_ref()?;
        let n = p
            .frames
            .or_else(|| Some((p.duration? * p.fps?).round() as u64))?;
        let kept = match self.sampling {
            Sampling::Every(k) => n.div_ceil(k as u64),
            Sampling::Fps(f) => match (p.duration, p.fps) {
                (Some(d), Some(src)) if f < src => (d * f).ceil() as u64,
                _ => n,
            },
        } as usize;
        Some(self.opts.max_frames.map_or(kept, |m| kept.min(m)))
    }

    fn record(&self) -> Value {
        let size = *self.shared.size.lock().unwrap_or_else(|e| e.into_inner());
        let codec = self.shared.codec.lock().unwrap_or_else(|e| e.into_inner());
        let sampling = match self.sampling {
            Sampling::Every(n) => json!({"every": n}),
            Sampling::Fps(f) => json!({"fps": f}),
        };
        let mut r = json!({
            "kind": if self.live { "live" } else { "video" },
            "input": self.input.display().to_string(),
            "sampling": sampling,
            "frame_size": size.map(|(w, h)| [w, h]),
            "frames_decoded": self.shared.decoded.load(Ordering::SeqCst),
            "frames_kept": self.shared.kept.load(Ordering::SeqCst),
            "frames_dropped": self.queue.dropped(),
            "frames_given": self.given,
        });
        if let Some(p) = &self.probe {
            r["container"] = json!(p.container);
            r["codec"] = json!(p.codec);
            r["width"] = json!(p.width);
            r["height"] = json!(p.height);
            r["fps"] = json!(p.fps);
            r["duration"] = json!(p.duration);
            r["rotation"] = json!(p.rotation);
        } else {
            r["codec"] = json!(*codec);
        }
        if let Some(d) = self.opts.duration {
            r["duration_limit"] = json!(d);
        }
        r
    }
}

fn read_stderr(stderr: ChildStderr, meta: mpsc::Sender<Meta>, shared: &Shared) {
    let mut r = BufReader::new(stderr);
    let mut line = Vec::new();
    loop {
        line.clear();
        match r.read_until(b'\n', &mut line) {
            Ok(0) | Err(_) => return,
            Ok(_) => {}
        }
        let text = String::from_utf8_lossy(&line);
        let text = text.trim_end();
        if let Some(m) = parse_meta(text) {
            let _ = meta.send(m);
        } else if text.contains("[error]") || text.contains("[fatal]") {
            let mut e = shared.errors.lock().unwrap_or_else(|e| e.into_inner());
            if e.len() < ERROR_LINES {
                e.push(text.replace("[error] ", "").replace("[fatal] ", ""));
            }
        } else if let Some(rest) = text.split(": Video: ").nth(1)
            && text.contains("Stream #0")
        {
            let mut c = shared.codec.lock().unwrap_or_else(|e| e.into_inner());
            c.get_or_insert_with(|| rest.split([' ', ',']).next().unwrap_or("").into());
        }
    }
}

/// The stdout thread: frames from the pipe, sized by their showinfo line, sampled, queued.
struct Reader {
    input: PathBuf,
    sampler: Sampler,
    duration: Option<f64>,
    probe: Option<Probe>,
    queue: Arc<Queue<Frame, Result<()>>>,
    shared: Arc<Shared>,
    child: Arc<Mutex<Child>>,
}

impl Reader {
    fn run(mut self, stdout: ChildStdout, meta: mpsc::Receiver<Meta>) {
        let last = self.frames(stdout, &meta);
        self.queue.push_last(last);
    }

    fn invalid(&self, what: String) -> Error {
        Error::Invalid(format!("{}: {what}", self.input.display()))
    }

    /// Reads until the end of the stream: `Ok` for a clean end, else what went wrong.
    fn frames(&mut self, stdout: ChildStdout, meta: &mpsc::Receiver<Meta>) -> Result<()> {
        let mut r = BufReader::with_capacity(1 << 20, stdout);
        let mut time_base = None;
        let (mut first_time, mut last_time) = (None, None);
        loop {
            let n = self.shared.decoded.load(Ordering::SeqCst);
            // Each frame's showinfo line comes before its pixels; none when ffmpeg has ended.
            // (A stalled ffmpeg is stopped by the consumer's read timeout, which ends this.)
            let (pts, w, h) = loop {
                match meta.recv() {
                    Ok(Meta::TimeBase(a, b)) => time_base = Some((a, b)),
                    Ok(Meta::Frame { pts, width, height }) => break (pts, width, height),
                    Err(_) => break (None, 0, 0),
                }
            };
            if w == 0 || h == 0 {
                break;
            }
            if u64::from(w) * u64::from(h) > crate::preprocess::PIXEL_LIMIT {
                return Err(self.invalid(format!("frame {n} is {w}x{h} pixels, too large")));
            }
            let mut buf = vec![0u8; w as usize * h as usize * 3];
            if let Err(e) = r.read_exact(&mut buf) {
                // Cut short: ffmpeg stopped (-xerror) at a frame it could not decode.
                let why = if e.kind() == std::io::ErrorKind::UnexpectedEof {
                    String::new()
                } else {
                    format!("{e}; ")
                };
                return Err(self.invalid(format!(
                    "decoding stopped at frame {n}: {why}ffmpeg: {}",
                    self.shared.error_text()
                )));
            }
            let image = image::RgbImage::from_raw(w, h, buf).expect("buffer of w*h*3 bytes");
            let time = match (pts, time_base) {
                (Some(p), Some((a, b))) if b != 0 => Some(p as f64 * a as f64 / b as f64),
                _ => None,
            };
            if let (Some(limit), Some(t)) = (self.duration, time) {
                let t0 = *first_time.get_or_insert(t);
                if t - t0 >= limit {
                    self.kill();
                    return Ok(());
                }
            }
            self.shared.decoded.fetch_add(1, Ordering::SeqCst);
            *self.shared.size.lock().unwrap_or_else(|e| e.into_inner()) =
                Some((image.width(), image.height()));
            last_time = time.or(last_time);
            if !self.sampler.keep(n, time) {
                continue;
            }
            self.shared.kept.fetch_add(1, Ordering::SeqCst);
            let frame = Frame {
                image,
                name: format!("frame_{n:06}"),
                label: format!("{} frame {n}", self.input.display()),
                frame_number: Some(n),
                timestamp: time,
            };
            if !self.queue.push(frame) {
                self.kill();
                return Ok(());
            }
        }
        let n = self.shared.decoded.load(Ordering::SeqCst);
        let status = {
            let mut child = self.child.lock().unwrap_or_else(|e| e.into_inner());
            wait_bounded(&mut child, Duration::from_secs(5))
        };
        if !status.is_some_and(|s| s.success()) {
            return Err(self.invalid(if n == 0 {
                format!("ffmpeg decoded no frame: {}", self.shared.error_text())
            } else {
                format!(
                    "decoding stopped at frame {n} (frames 0 to {} were read): {}",
                    n - 1,
                    self.shared.error_text()
                )
            }));
        }
        if n == 0 {
            return Err(self.invalid("the video has no frames".into()));
        }
        // A cut file ends early without a decoding error: compare with the length it states.
        if let (Some(p), Some(t)) = (&self.probe, last_time) {
            let step = p.fps.map_or(0.0, |f| 1.0 / f);
            if let Some(d) = p.duration
                && t + step < d - 1.0
            {
                return Err(self.invalid(format!(
                    "the stream ends at frame {} ({t:.3} s) but the file says it lasts {d:.3} s: \
                     it is truncated or damaged after frame {}",
                    n - 1,
                    n - 1
                )));
            }
        }
        Ok(())
    }

    fn kill(&self) {
        let mut child = self.child.lock().unwrap_or_else(|e| e.into_inner());
        let _ = child.kill();
        let _ = child.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn showinfo_lines() {
        let l = "[Parsed_showinfo_0 @ 0x55] [info] n:  17 pts:   1700 pts_time:1.7     pos: 1 \
                 fmt:yuv444p sar:1/1 s:96x64 i:P";
        let want = |pts| Meta::Frame {
            pts,
            width: 96,
            height: 64,
        };
        assert_eq!(parse_meta(l), Some(want(Some(1700))));
        let l = "[Parsed_showinfo_0 @ 0x55] [info] n:   0 pts:NOPTS pts_time:NOPTS pos: 1 s:96x64";
        assert_eq!(parse_meta(l), Some(want(None)));
        let l = "[Parsed_showinfo_0 @ 0x5] [info] config in time_base: 1/10240, frame_rate: 10/1";
        assert_eq!(parse_meta(l), Some(Meta::TimeBase(1, 10240)));
        assert_eq!(parse_meta("[h264 @ 0x5] [error] n: 3 pts: 4"), None);
        assert_eq!(
            parse_meta("[Parsed_showinfo_0 @ 0x5] [info] color_range:pc"),
            None
        );
    }

    #[test]
    fn rationals() {
        assert_eq!(rational("30000/1001"), Some(30000.0 / 1001.0));
        assert_eq!(rational("0/0"), None);
        assert_eq!(rational("25"), Some(25.0));
    }
}
