//! recording.rrd and `--rerun-connect` (cargo feature `rerun`): the run as a Rerun recording,
//! written to a file or streamed to a running viewer, the same data either way.
//!
//! Per final frame, on the `frame` sequence timeline (the frame index) and, where the frame
//! has a timestamp, also the `time` timeline (seconds, a duration):
//!
//! ```text
//! world                  ViewCoordinates RDF (static): the world is the first camera's, OpenCV axes
//! world/points           Points3D: the points the frame contributes after the filters, world
//!                        coordinates and colours (points.ply's of the frame with --no-fuse)
//! world/camera           Transform3D: camera-to-world (cameras.json's c2w), translation and
//!                        unit quaternion
//! world/camera           Pinhole: the frame's camera at model resolution (cameras.json's
//!                        model_intrinsics), camera axes RDF
//! world/camera/image     EncodedImage: the model-resolution RGB the points come from, JPEG
//! ```
//!
//! The file is written to `.recording.rrd.<random>.tmp` in the output folder and renamed to
//! recording.rrd at finish, so a killed run leaves no half-written recording (a resumed run
//! feeds its saved frames through the writers again and writes the whole file).
//!
//! A viewer is given [`CONNECT_WAIT`] to answer at `begin`; one that does not, or that goes
//! away during the run, is told as a warning and the run goes on without it. At finish the
//! stream is flushed for at most [`FLUSH_WAIT`].

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rerun::external::re_uri::{ProxyUri, RedapUri};
use rerun::log::LogMsg;
use rerun::sink::{GrpcSink, GrpcSinkConnectionState, LogSink, SinkFlushError};
use rerun::{
    Color, EncodedImage, MediaType, Pinhole, Points3D, Quaternion, RecordingStream,
    RecordingStreamBuilder, Transform3D, ViewCoordinates,
};
use tempfile::NamedTempFile;

use super::intrinsics::model_intrinsics;
use super::pose::Rigid;
use super::{FrameContext, RunSummary, SequenceInfo, Sink, check_frame};
use crate::{Error, FrameResult, Result};

/// The recording's application id, as the viewer lists it.
pub const APPLICATION_ID: &str = "wint3r";
/// What `--rerun-connect` without an address connects to: the address a Rerun viewer listens
/// on by default (`rerun` prints it at start).
pub const DEFAULT_CONNECT_URL: &str = rerun::DEFAULT_CONNECT_URL;
/// How long `begin` waits for a viewer to accept the connection.
pub const CONNECT_WAIT: Duration = Duration::from_secs(3);
/// How long `finish` waits for a viewer to take what is still queued.
pub const FLUSH_WAIT: Duration = Duration::from_secs(10);
/// Quality of the frames' JPEG images.
const JPEG_QUALITY: u8 = 90;

/// `--rerun-connect`'s address as the SDK takes it: a Rerun URL
/// (`rerun+http://HOST:PORT/proxy`) as it is, or `HOST:PORT` for that URL.
pub fn connect_url(addr: &str) -> Result<String> {
    let url = if addr.contains("://") {
        addr.to_string()
    } else {
        format!("rerun+http://{addr}/proxy")
    };
    match url.parse::<RedapUri>() {
        Ok(RedapUri::Proxy(_)) => Ok(url),
        _ => Err(Error::Invalid(format!(
            "--rerun-connect {addr}: not a Rerun viewer's address (HOST:PORT, or a URL such as \
             {DEFAULT_CONNECT_URL})"
        ))),
    }
}

/// Writes recording.rrd, or streams to a viewer; see the module docs.
pub struct RerunRecording {
    /// None once finished or given up.
    rec: Option<RecordingStream>,
    target: Target,
    warnings: Vec<String>,
}

enum Target {
    /// The temp file the recording is written to, and the name it gets at finish.
    /// None once persisted.
    File {
        temp: Option<NamedTempFile>,
        path: PathBuf,
    },
    /// A viewer, the sink that holds the connection (None once given up), and whether the
    /// viewer answered.
    Viewer {
        url: String,
        sink: Option<Arc<GrpcSink>>,
        connected: bool,
    },
}

impl RerunRecording {
    /// A recording written to `path` at finish (through a temp file beside it).
    pub fn file(path: &Path) -> Result<RerunRecording> {
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        let name = path
            .file_name()
            .map_or("recording.rrd".into(), |n| n.to_string_lossy().into_owned());
        let mut builder = tempfile::Builder::new();
        let prefix = format!(".{name}.");
        builder.prefix(&prefix).suffix(".tmp");
        // The mode a plain `File::create` gives, as every other output has.
        #[cfg(unix)]
        builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
        let temp = builder.tempfile_in(dir).map_err(|e| Error::io(path, e))?;
        // Enabled whatever the RERUN environment variable says: the user asked for the file.
        let rec = RecordingStreamBuilder::new(APPLICATION_ID)
            .enabled(true)
            .save(temp.path())
            .map_err(|e| Error::io(path, std::io::Error::other(e.to_string())))?;
        Ok(RerunRecording {
            rec: Some(rec),
            target: Target::File {
                temp: Some(temp),
                path: path.to_path_buf(),
            },
            warnings: Vec::new(),
        })
    }

    /// A recording streamed to the viewer at `url` (see [`connect_url`]); nothing is sent
    /// before `begin` has seen the viewer answer.
    pub fn connect(url: &str) -> Result<RerunRecording> {
        let url = connect_url(url)?;
        let uri: ProxyUri = match url.parse::<RedapUri>() {
            Ok(RedapUri::Proxy(uri)) => uri,
            _ => {
                return Err(Error::Invalid(format!(
                    "--rerun-connect {url}: not a proxy URL"
                )));
            }
        };
        let sink = Arc::new(GrpcSink::new(uri));
        let rec = RecordingStreamBuilder::new(APPLICATION_ID)
            .enabled(true)
            .buffered()
            .map_err(|e| Error::Invalid(format!("--rerun-connect {url}: {e}")))?;
        Ok(RerunRecording {
            rec: Some(rec),
            target: Target::Viewer {
                url,
                sink: Some(sink),
                connected: false,
            },
            warnings: Vec::new(),
        })
    }

    /// For a viewer: whether it is (still) there; when not, a warning and the end of
    /// streaming (the file is always there).
    fn viewer_there(&mut self) -> bool {
        let Target::Viewer {
            url,
            sink,
            connected,
        } = &mut self.target
        else {
            return true;
        };
        let (Some(rec), Some(s)) = (&self.rec, sink.as_ref()) else {
            return false;
        };
        let lost = if !*connected {
            let start = Instant::now();
            while matches!(s.status(), GrpcSinkConnectionState::Connecting { .. })
                && start.elapsed() < CONNECT_WAIT
            {
                std::thread::sleep(Duration::from_millis(20));
            }
            match s.status() {
                GrpcSinkConnectionState::Connected => {
                    *connected = true;
                    // Only now the stream gets the sink: nothing is queued for a viewer that
                    // is not there.
                    rec.set_sink(Box::new(Shared(s.clone())));
                    None
                }
                _ => Some(format!(
                    "no Rerun viewer answered at {url} within {} s: the run goes on without \
                     streaming to it (start one with `rerun`, or check --rerun-connect)",
                    CONNECT_WAIT.as_secs()
                )),
            }
        } else if let GrpcSinkConnectionState::Disconnected(why) = s.status() {
            let why = why
                .err()
                .map_or("it closed the connection".into(), |e| e.to_string());
            Some(format!(
                "the Rerun viewer at {url} went away ({why}): the run goes on without streaming \
                 to it"
            ))
        } else {
            None
        };
        let Some(warning) = lost else {
            return true;
        };
        self.warnings.push(warning);
        self.rec = None;
        // Its drop waits up to a few seconds for a connection that may never come: not on
        // the run's time.
        if let Some(s) = sink.take() {
            std::thread::spawn(move || drop(s));
        }
        false
    }

    fn describe(&self) -> String {
        match &self.target {
            Target::File { path, .. } => path.display().to_string(),
            Target::Viewer { url, .. } => format!("the Rerun viewer at {url}"),
        }
    }

    fn log_frame(&self, rec: &RecordingStream, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        let c2w = Rigid::from_pose(&f.pose, f.index)?;
        let (k, _) = model_intrinsics(f, ctx);
        let (h, w, _) = f.points_world.dim();
        let mut positions = Vec::new();
        let mut colors = Vec::new();
        // The kept pixels with finite points, row-major: what points.ply takes of the frame.
        for v in 0..h {
            for u in 0..w {
                if ctx.keep.as_ref().is_some_and(|k| !k[(v, u)]) {
                    continue;
                }
                let p = &f.points_world;
                let xyz = [p[(v, u, 0)], p[(v, u, 1)], p[(v, u, 2)]];
                if !xyz.iter().all(|c| c.is_finite()) {
                    continue;
                }
                let c = &ctx.colors;
                positions.push(xyz);
                colors.push(Color::from_rgb(c[(v, u, 0)], c[(v, u, 1)], c[(v, u, 2)]));
            }
        }
        let mut jpeg = Vec::new();
        let rgb = ctx.colors.as_standard_layout();
        let pixels = rgb.as_slice().unwrap_or_default();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, JPEG_QUALITY)
            .encode(pixels, w as u32, h as u32, image::ExtendedColorType::Rgb8)
            .map_err(|e| Error::Frame {
                index: f.index,
                reason: format!("JPEG of the frame for the Rerun recording: {e}"),
            })?;

        rec.reset_time();
        rec.set_time_sequence("frame", f.index as i64);
        if let Some(ts) = ctx.timestamp.filter(|t| t.is_finite()) {
            rec.set_duration_secs("time", ts);
        }
        let t = c2w.translation().map(|x| x as f32);
        let q = c2w.xyzw().map(|x| x as f32);
        let failed = |e: rerun::RecordingStreamError| Error::Frame {
            index: f.index,
            reason: format!("{}: {e}", self.describe()),
        };
        rec.log(
            "world/points",
            &Points3D::new(positions).with_colors(colors),
        )
        .map_err(failed)?;
        rec.log(
            "world/camera",
            &Transform3D::from_translation_rotation(t, Quaternion::from_xyzw(q)),
        )
        .map_err(failed)?;
        // Column-major: the columns of K are (fx, 0, 0), (0, fy, 0), (cx, cy, 1).
        let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
        rec.log(
            "world/camera",
            &Pinhole::new([[fx, 0.0, 0.0], [0.0, fy, 0.0], [cx, cy, 1.0]])
                .with_resolution([k.width as f32, k.height as f32])
                .with_camera_xyz(rerun::components::ViewCoordinates::RDF),
        )
        .map_err(failed)?;
        rec.log(
            "world/camera/image",
            &EncodedImage::from_file_contents(jpeg).with_media_type(MediaType::JPEG),
        )
        .map_err(failed)?;
        Ok(())
    }
}

/// The viewer's sink, shared so that its connection state stays readable.
struct Shared(Arc<GrpcSink>);

impl LogSink for Shared {
    fn send(&self, msg: LogMsg) {
        self.0.send(msg);
    }

    fn flush_blocking(&self, timeout: Duration) -> std::result::Result<(), SinkFlushError> {
        self.0.flush_blocking(timeout)
    }

    fn default_batcher_config(&self) -> rerun::log::ChunkBatcherConfig {
        self.0.default_batcher_config()
    }
}

impl Sink for RerunRecording {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        if !self.viewer_there() {
            return Ok(());
        }
        if let Some(rec) = &self.rec {
            rec.log_static("world", &ViewCoordinates::RDF())
                .map_err(|e| Error::Invalid(format!("{}: {e}", self.describe())))?;
        }
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        check_frame(f, ctx)?;
        if !self.viewer_there() {
            return Ok(());
        }
        let Some(rec) = self.rec.clone() else {
            return Ok(());
        };
        self.log_frame(&rec, f, ctx)
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        let Some(rec) = self.rec.take() else {
            return Ok(());
        };
        match &mut self.target {
            Target::File { temp, path } => {
                let path: &Path = path;
                let failed = |e: String| Error::io(path, std::io::Error::other(e));
                rec.flush_blocking().map_err(|e| failed(e.to_string()))?;
                // Ends the file: the sink's writer thread writes the footer and closes it.
                rec.finalize_deferred_sinks();
                drop(rec);
                let temp = temp
                    .take()
                    .ok_or_else(|| failed("the recording was finished before".into()))?;
                temp.as_file().sync_all().map_err(|e| Error::io(path, e))?;
                temp.persist(path).map_err(|e| Error::io(path, e.error))?;
                if let Some(dir) = path.parent().and_then(|d| std::fs::File::open(d).ok()) {
                    let _ = dir.sync_all();
                }
            }
            Target::Viewer { url, sink, .. } => match rec.flush_with_timeout(FLUSH_WAIT) {
                Ok(()) => drop(rec),
                Err(SinkFlushError::Timeout) => {
                    self.warnings.push(format!(
                        "the Rerun viewer at {url} did not take the last frames within {} s: \
                         they are not sent",
                        FLUSH_WAIT.as_secs()
                    ));
                    // Dropping the stream would wait for the viewer without a bound.
                    std::mem::forget(rec);
                    if let Some(s) = sink.take() {
                        std::mem::forget(s);
                    }
                }
                Err(e) => {
                    self.warnings.push(format!(
                        "the Rerun viewer at {url} did not take the last frames: {e}"
                    ));
                    drop(rec);
                }
            },
        }
        Ok(())
    }

    fn warnings(&mut self) -> Vec<String> {
        std::mem::take(&mut self.warnings)
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{context, frame};
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn the_recording_appears_only_at_finish() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("recording.rrd");
        let mut r = RerunRecording::file(&path).unwrap();
        r.begin(&SequenceInfo::default()).unwrap();
        for i in 0..2 {
            r.frame(&frame(i, 3, 4), &context(i, 3, 4)).unwrap();
        }
        let during = names(dir.path());
        assert_eq!(during.len(), 1);
        assert!(
            during[0].starts_with(".recording.rrd.") && during[0].ends_with(".tmp"),
            "{during:?}"
        );
        r.finish(&RunSummary::default()).unwrap();
        assert_eq!(names(dir.path()), ["recording.rrd"]);
        // An rrd stream begins with its magic.
        assert_eq!(&std::fs::read(&path).unwrap()[..4], b"RRF2");
        assert!(r.warnings().is_empty());
        // A run that never finishes leaves nothing.
        let other = tempfile::tempdir().unwrap();
        drop(RerunRecording::file(&other.path().join("recording.rrd")).unwrap());
        assert!(names(other.path()).is_empty());
    }

    #[test]
    fn addresses() {
        assert_eq!(DEFAULT_CONNECT_URL, crate::cli::DEFAULT_RERUN_URL);
        assert_eq!(
            connect_url("127.0.0.1:9999").unwrap(),
            "rerun+http://127.0.0.1:9999/proxy"
        );
        assert_eq!(
            connect_url(DEFAULT_CONNECT_URL).unwrap(),
            DEFAULT_CONNECT_URL
        );
        for bad in ["http://[::1", "samples/scene", "rerun+http://h:1/catalog"] {
            let err = connect_url(bad).unwrap_err().to_string();
            assert!(err.contains("--rerun-connect"), "{bad}: {err}");
        }
    }
}
