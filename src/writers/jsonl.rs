//! `--emit jsonl`: one JSON line per frame on a stream (stdout) the moment the frame is final,
//! so that a robotics or AR pipeline can consume poses while the run goes on. A frame is final
//! once its last window has run: at most one window (two new frames) after it arrived.

use std::io::Write;

use serde::Serialize;

use super::FrameContext;
use super::pose::Rigid;
use crate::{Error, FrameResult, Result};

/// Writes one line per final frame and flushes it.
pub struct JsonLines {
    out: Box<dyn Write + Send>,
}

#[derive(Serialize)]
struct Line<'a> {
    index: usize,
    image: &'a str,
    /// Frame number in the video (decoding order); null for images.
    frame_number: Option<u64>,
    /// Presentation time in seconds; null for images.
    time: Option<f64>,
    /// Row-major camera-to-world, OpenCV axes, world = the first frame's camera.
    c2w: [[f64; 4]; 4],
    /// Unit quaternion x, y, z, w (w ≥ 0) of the same rotation.
    quaternion: [f64; 4],
    /// Focal length in model pixels, estimated from the frame's point map.
    focal: Option<f64>,
    /// Points of this frame that pass the filters.
    points: usize,
    /// The window whose camera head gave the pose.
    window: usize,
}

impl JsonLines {
    pub fn new(out: Box<dyn Write + Send>) -> JsonLines {
        JsonLines { out }
    }

    pub fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        let io = |e: std::io::Error| Error::io("stdout (--emit jsonl)", e);
        let mut text =
            serde_json::to_vec(&line(f, ctx)?).map_err(|e| io(std::io::Error::other(e)))?;
        text.push(b'\n');
        self.out.write_all(&text).map_err(io)?;
        self.out.flush().map_err(io)
    }
}

/// A final frame's `--emit jsonl` object, for a caller that sends it elsewhere than a line
/// (the service adds its own fields to it).
pub fn object(
    f: &FrameResult,
    ctx: &FrameContext,
) -> Result<serde_json::Map<String, serde_json::Value>> {
    match serde_json::to_value(line(f, ctx)?) {
        Ok(serde_json::Value::Object(m)) => Ok(m),
        Ok(_) => Err(Error::Internal("a JSON line is not an object".into())),
        Err(e) => Err(Error::Internal(format!("a JSON line: {e}"))),
    }
}

fn line<'a>(f: &FrameResult, ctx: &'a FrameContext) -> Result<Line<'a>> {
    // The same normalised pose, matrix and quaternion as cameras.json's.
    let c2w = Rigid::from_pose(&f.pose, f.index)?;
    let points = ctx.keep.as_ref().map_or_else(
        || f.points_world.len() / 3,
        |k| k.iter().filter(|&&b| b).count(),
    );
    Ok(Line {
        index: f.index,
        image: &ctx.image_name,
        frame_number: ctx.frame_number,
        time: ctx.timestamp,
        c2w: c2w.matrix_rows(),
        quaternion: c2w.xyzw(),
        focal: ctx.focal,
        points,
        window: f.pose_slot.window,
    })
}
