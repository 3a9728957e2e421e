//! Where frames come from: a [`Source`] hands out decoded RGB frames one at a time, with a name,
//! and for video its frame number and presentation time. It knows nothing of the model.
//!
//! - [`images::ImageSource`]: a folder, glob or list of image files ([`crate::sources::inputs`]).
//! - [`video::VideoSource`]: anything the `ffmpeg` program opens — a video file, a camera
//!   (`/dev/video0`), a stream URL (`rtsp://`, `udp://`), a named pipe, or `-` for stdin.
//!
//! [`open`] picks one for an input. An embedder with its own camera can implement [`Source`] or
//! wrap any iterator of frames with [`from_frames`], and hand it to
//! [`crate::reconstruct::run_source`].

pub mod images;
pub mod inputs;
pub mod live_queue;
pub mod names;
pub mod own_outputs;
pub mod paths;
pub mod sampling;
pub mod video;

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use crate::Result;

pub use sampling::Sampling;

/// One decoded frame.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Upright RGB pixels (EXIF orientation or the video's rotation applied).
    pub image: image::RgbImage,
    /// Name in the outputs (cameras.json, COLMAP): the file name, or `frame_NNNNNN` for video.
    pub name: String,
    /// Names the frame in error messages: the image's path, or the video and frame number.
    pub label: String,
    /// Position among the frames the source decoded (before sampling); `None` for images.
    pub frame_number: Option<u64>,
    /// Presentation time in seconds, from the stream; `None` for images.
    pub timestamp: Option<f64>,
}

/// A sequence of frames. `next_frame` returns `None` at the end of the source; an `Err` for one
/// frame (an unreadable image) may be followed by more frames, while a source that failed as a
/// whole (a corrupt video) returns its error once and then `None`.
pub trait Source {
    /// The next frame; a source that waits for frames (a live stream) gives up with `None`
    /// soon after `stop` is set.
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<Result<Frame>>;
    /// How many frames the source will give, when known (progress only).
    fn expected_frames(&self) -> Option<usize>;
    /// What the source is and what it did so far, for run.json.
    fn record(&self) -> serde_json::Value;
    /// What the user should know about the input that is no error (e.g. a folder named like
    /// an image, left out).
    fn warnings(&self) -> Vec<String> {
        Vec::new()
    }
    /// Moves past the next `n` frames without giving them: a resumed run's source skips what
    /// the run it resumes had read. `unreadable` of them could not be read then; the record
    /// counts them as then. The default reads the frames and drops them (a video is decoded:
    /// its frames are only known by decoding); an error when the source ends before.
    fn skip(&mut self, n: usize, unreadable: usize, stop: &AtomicBool) -> Result<()> {
        let _ = unreadable;
        for k in 0..n {
            if self.next_frame(stop).is_none() {
                return Err(crate::Error::Invalid(format!(
                    "the input ended after {k} frames; the saved run had read {n}"
                )));
            }
        }
        Ok(())
    }
}

impl<S: Source + ?Sized> Source for Box<S> {
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<Result<Frame>> {
        (**self).next_frame(stop)
    }

    fn expected_frames(&self) -> Option<usize> {
        (**self).expected_frames()
    }

    fn record(&self) -> serde_json::Value {
        (**self).record()
    }

    fn warnings(&self) -> Vec<String> {
        (**self).warnings()
    }

    fn skip(&mut self, n: usize, unreadable: usize, stop: &AtomicBool) -> Result<()> {
        (**self).skip(n, unreadable, stop)
    }
}

/// What to read and which frames to keep; each source applies the options it can.
#[derive(Clone, Debug)]
pub struct SourceOptions {
    /// `None`: every 10th frame of a video file (upstream's `--interval`), every image of a
    /// folder, every frame of a live source (its queue keeps the newest when the model is ready).
    pub every: Option<usize>,
    /// Keep frames at this rate, by their timestamps (video only).
    pub fps: Option<f64>,
    pub max_frames: Option<usize>,
    /// Stop at the first frame this many seconds after the first one (stream time; video only).
    pub duration: Option<f64>,
    /// Longest wait for a frame from ffmpeg before the stream counts as stalled.
    pub read_timeout: Duration,
}

impl Default for SourceOptions {
    fn default() -> Self {
        SourceOptions {
            every: None,
            fps: None,
            max_frames: None,
            duration: None,
            read_timeout: Duration::from_secs(10),
        }
    }
}

/// Containers read as video when the input is a file with one of these extensions.
pub const VIDEO_EXTENSIONS: [&str; 23] = [
    "mp4", "m4v", "mov", "mkv", "webm", "avi", "mpg", "mpeg", "ts", "mts", "m2ts", "flv", "wmv",
    "ogv", "3gp", "nut", "y4m", "mjpeg", "mjpg", "h264", "h265", "hevc", "ivf",
];

/// Audio files, read through ffmpeg too, so that one without a video stream is named as such.
const AUDIO_EXTENSIONS: [&str; 8] = ["m4a", "mp3", "wav", "aac", "flac", "ogg", "opus", "wma"];

/// How an input is read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputKind {
    /// A folder, glob or list of images.
    Images,
    /// A video file: every frame is decoded, none dropped.
    VideoFile,
    /// A camera, URL, named pipe or stdin: frames come at the source's pace, the newest is kept.
    Live,
}

/// Classifies an input by its name and file type, without opening it.
pub fn input_kind(input: &Path) -> InputKind {
    // Stdin, a URL or a device (see [`paths`]); a local path by its file type.
    if !matches!(paths::Media::of(input), paths::Media::Local(_)) {
        return InputKind::Live;
    }
    match std::fs::metadata(input) {
        Ok(md) if md.is_file() => {
            let video = input.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                VIDEO_EXTENSIONS
                    .iter()
                    .chain(&AUDIO_EXTENSIONS)
                    .any(|v| v.eq_ignore_ascii_case(e))
            });
            if video {
                InputKind::VideoFile
            } else {
                InputKind::Images
            }
        }
        Ok(md) if !md.is_dir() => InputKind::Live,
        // Not there: a glob or a missing folder, which the image listing reports.
        _ => InputKind::Images,
    }
}

/// Opens the source for an input (see [`input_kind`]).
pub fn open(input: &Path, opts: &SourceOptions) -> Result<Box<dyn Source>> {
    match input_kind(input) {
        InputKind::Images => Ok(Box::new(images::ImageSource::open(input, opts)?)),
        kind => Ok(Box::new(video::VideoSource::open(
            input,
            kind == InputKind::Live,
            opts,
        )?)),
    }
}

/// A source over frames an embedder already has (its own camera, frames in memory).
pub fn from_frames<I>(frames: I) -> impl Source
where
    I: Iterator<Item = Result<Frame>>,
{
    FromFrames { frames, given: 0 }
}

struct FromFrames<I> {
    frames: I,
    given: usize,
}

impl<I: Iterator<Item = Result<Frame>>> Source for FromFrames<I> {
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<Result<Frame>> {
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            return None;
        }
        let f = self.frames.next()?;
        self.given += 1;
        Some(f)
    }

    fn expected_frames(&self) -> Option<usize> {
        None
    }

    fn record(&self) -> serde_json::Value {
        serde_json::json!({"kind": "frames", "frames_given": self.given})
    }
}

/// The frames of a source as an iterator (never stopped from outside).
pub fn frames(mut source: impl Source) -> impl Iterator<Item = Result<Frame>> {
    let never = AtomicBool::new(false);
    std::iter::from_fn(move || source.next_frame(&never))
}
