//! What one client may ask of the service, each limit with the error it gets past it: live
//! sessions at once (`--max-sessions`, then HTTP 503 with `Retry-After`), a WebSocket message's
//! size, a frame's resolution, an upload's size, a connection's idle time, and the disk the
//! jobs may fill.

use std::io::Cursor;
use std::time::Duration;

#[derive(Clone, Debug)]
pub struct Limits {
    /// Live sessions open at once; the next is refused with 503.
    pub max_sessions: usize,
    /// Largest WebSocket message (one encoded frame), bytes.
    pub max_message_bytes: usize,
    /// Largest frame, in pixels (width × height of the encoded image).
    pub max_frame_pixels: u64,
    /// Largest job upload (all its files and fields), bytes.
    pub max_upload_bytes: u64,
    /// A live session with no message from the client and no result sent for this long is
    /// closed.
    pub idle_timeout: Duration,
    /// The jobs folder (uploads and outputs) may not grow past this; uploads beyond are
    /// refused with 507, and a job that starts over it fails.
    pub max_job_bytes: u64,
    /// Frames a live session's queue holds (its policy says what happens past it).
    pub queue_frames: usize,
    /// Largest point budget a client may ask per frame (`?points=`).
    pub max_points: usize,
    /// Jobs waiting to start; a submission past it is refused with 503.
    pub max_queued_jobs: usize,
}

impl Default for Limits {
    fn default() -> Limits {
        Limits {
            max_sessions: 4,
            max_message_bytes: 16 << 20,
            // 8K UHD.
            max_frame_pixels: 7680 * 4320,
            max_upload_bytes: 2 << 30,
            idle_timeout: Duration::from_secs(30),
            max_job_bytes: 20 << 30,
            queue_frames: 4,
            max_points: 200_000,
            max_queued_jobs: 64,
        }
    }
}

/// Seconds a refused client is told to wait (`Retry-After`).
pub const RETRY_AFTER_SECONDS: u64 = 5;

/// Why a frame was refused before it reached the model.
#[derive(Debug, PartialEq)]
pub enum FrameRefusal {
    /// Not a JPEG or PNG, or its header does not parse.
    NotAnImage(String),
    TooLarge {
        width: u32,
        height: u32,
    },
}

impl FrameRefusal {
    pub fn code(&self) -> &'static str {
        match self {
            FrameRefusal::NotAnImage(_) => "bad_frame",
            FrameRefusal::TooLarge { .. } => "frame_too_large",
        }
    }

    pub fn message(&self, max_pixels: u64) -> String {
        match self {
            FrameRefusal::NotAnImage(why) => format!("not a readable JPEG or PNG: {why}"),
            FrameRefusal::TooLarge { width, height } => format!(
                "{width}×{height} is {} pixels, over this server's {max_pixels} \
                 (--max-frame-pixels): send smaller frames",
                u64::from(*width) * u64::from(*height)
            ),
        }
    }
}

/// The size a frame's header states, read without decoding its pixels; JPEG and PNG only.
pub fn check_frame(bytes: &[u8], max_pixels: u64) -> Result<(u32, u32), FrameRefusal> {
    let reader = image::ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| FrameRefusal::NotAnImage(e.to_string()))?;
    match reader.format() {
        Some(image::ImageFormat::Jpeg | image::ImageFormat::Png) => {}
        Some(f) => {
            return Err(FrameRefusal::NotAnImage(format!(
                "{f:?} is not taken, only JPEG and PNG"
            )));
        }
        None => return Err(FrameRefusal::NotAnImage("unknown format".into())),
    }
    let (width, height) = reader
        .into_dimensions()
        .map_err(|e| FrameRefusal::NotAnImage(e.to_string()))?;
    if u64::from(width) * u64::from(height) > max_pixels {
        return Err(FrameRefusal::TooLarge { width, height });
    }
    Ok((width, height))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(w: u32, h: u32) -> Vec<u8> {
        let mut out = Vec::new();
        image::RgbImage::new(w, h)
            .write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
            .unwrap();
        out
    }

    #[test]
    fn frames_by_header() {
        assert_eq!(check_frame(&png(8, 6), 48), Ok((8, 6)));
        assert_eq!(
            check_frame(&png(8, 7), 48),
            Err(FrameRefusal::TooLarge {
                width: 8,
                height: 7
            })
        );
        assert!(matches!(
            check_frame(b"{\"type\":\"end\"}", 48),
            Err(FrameRefusal::NotAnImage(_))
        ));
        assert!(matches!(
            check_frame(&png(8, 6)[..20], 48),
            Err(FrameRefusal::NotAnImage(_))
        ));
    }
}
