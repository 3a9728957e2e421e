//! `--emit jsonl`: one JSON line per frame on a stream (stdout) the moment the frame is final,
//! so that a robotics or AR pipeline can consume poses while the run goes on. A frame is final
//! once its last window has run: at most one window (two new frames) after it arrived.

use std::io::Write;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::writers::FrameContext;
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
        let [x, y, z, w] = f.pose.q.map(f64::from);
        let q = Quaternion::new(w, x, y, z);
        let norm = q.norm();
        if !(norm.is_finite() && norm > 1e-12) {
            return Err(Error::Frame {
                index: f.index,
                reason: format!("pose quaternion {:?} cannot be normalised", f.pose.q),
            });
        }
        let u = UnitQuaternion::new_unchecked(q / norm);
        let r = u.to_rotation_matrix().into_inner();
        let t = Vector3::from(f.pose.t.map(f64::from));
        let mut c2w = [[0.0, 0.0, 0.0, 1.0]; 4];
        for (i, row) in c2w.iter_mut().take(3).enumerate() {
            *row = [r[(i, 0)], r[(i, 1)], r[(i, 2)], t[i]];
        }
        let s = if u.w < 0.0 { -1.0 } else { 1.0 };
        let points = ctx.keep.as_ref().map_or_else(
            || f.points_world.len() / 3,
            |k| k.iter().filter(|&&b| b).count(),
        );
        let line = Line {
            index: f.index,
            image: &ctx.image_name,
            frame_number: ctx.frame_number,
            time: ctx.timestamp,
            c2w,
            quaternion: [s * u.i, s * u.j, s * u.k, s * u.w],
            focal: ctx.focal,
            points,
            window: f.pose_slot.window,
        };
        let io = |e: std::io::Error| Error::io("stdout (--emit jsonl)", e);
        let mut text = serde_json::to_vec(&line).map_err(|e| io(std::io::Error::other(e)))?;
        text.push(b'\n');
        self.out.write_all(&text).map_err(io)?;
        self.out.flush().map_err(io)
    }
}
