//! The binary message that follows a final frame's JSON on a live session: the frame's kept
//! world points, decimated to the client's point budget, in a layout a browser reads without
//! copying (`Float32Array` and `Uint8Array` views on the message's buffer).
//!
//! ```text
//! offset          size         what (all little-endian)
//! 0               4            magic "W3PT"
//! 4               4            u32 frame index (the JSON's "index")
//! 8               4            u32 N, points in this message
//! 12              4            u32 points of the frame that passed the filters (before decimation)
//! 16              12 N         f32 x, y, z per point: world coordinates (the first camera's frame, OpenCV axes)
//! 16 + 12 N       3 N          u8 r, g, b per point
//! ```
//!
//! The points are those `points.ply` gets from the frame (inside the filters' keep mask, with
//! finite coordinates), in row-major pixel order; above the budget every (K/N)-th is taken,
//! evenly over the frame, so the same frame and budget always give the same message.

use crate::FrameResult;
use crate::writers::FrameContext;

pub const MAGIC: [u8; 4] = *b"W3PT";
pub const HEADER_BYTES: usize = 16;

/// The message for frame `f` with at most `budget` points.
pub fn encode(f: &FrameResult, ctx: &FrameContext, budget: usize) -> Vec<u8> {
    let (h, w, _) = f.points_world.dim();
    let p = &f.points_world;
    let kept: Vec<(usize, usize)> = (0..h)
        .flat_map(|v| (0..w).map(move |u| (v, u)))
        .filter(|&(v, u)| {
            ctx.keep.as_ref().is_none_or(|k| k[(v, u)]) && (0..3).all(|c| p[(v, u, c)].is_finite())
        })
        .collect();
    let n = kept.len().min(budget);
    let pick = |i: usize| kept[i * kept.len() / n.max(1)];
    let mut out = Vec::with_capacity(HEADER_BYTES + 15 * n);
    out.extend_from_slice(&MAGIC);
    for v in [f.index, n, kept.len()] {
        out.extend_from_slice(&(v as u32).to_le_bytes());
    }
    for i in 0..n {
        let (v, u) = pick(i);
        for c in 0..3 {
            out.extend_from_slice(&p[(v, u, c)].to_le_bytes());
        }
    }
    for i in 0..n {
        let (v, u) = pick(i);
        out.extend((0..3).map(|c| ctx.colors[(v, u, c)]));
    }
    out
}

/// The same message with every other point (the first kept): half the bytes, the same frame
/// seen at half the density. A message that is not one is given back as it is.
pub fn halve(msg: &[u8]) -> Vec<u8> {
    let count = |at: usize| {
        msg.get(at..at + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    };
    let Some(n) = count(8).map(|n| n as usize) else {
        return msg.to_vec();
    };
    if msg[..4] != MAGIC || msg.len() != HEADER_BYTES + 15 * n {
        return msg.to_vec();
    }
    let keep = n.div_ceil(2);
    let mut out = Vec::with_capacity(HEADER_BYTES + 15 * keep);
    out.extend_from_slice(&msg[..8]);
    out.extend_from_slice(&(keep as u32).to_le_bytes());
    out.extend_from_slice(&msg[12..HEADER_BYTES]);
    let (xyz, rgb) = msg[HEADER_BYTES..].split_at(12 * n);
    for i in (0..n).step_by(2) {
        out.extend_from_slice(&xyz[12 * i..12 * i + 12]);
    }
    for i in (0..n).step_by(2) {
        out.extend_from_slice(&rgb[3 * i..3 * i + 3]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::writers::CropGeometry;
    use ndarray::{Array2, Array3};

    fn frame(h: usize, w: usize) -> (FrameResult, FrameContext) {
        let slot = crate::Slot {
            window: 0,
            position: 0,
        };
        let pts =
            Array3::from_shape_fn((h, w, 3), |(v, u, c)| (v * w + u) as f32 + c as f32 / 10.0);
        let f = FrameResult {
            index: 7,
            points_local: pts.clone(),
            conf: Array2::from_elem((h, w), 1.0),
            points_world: pts,
            pose: crate::Pose {
                t: [0.0; 3],
                q: [0.0, 0.0, 0.0, 1.0],
            },
            point_slot: slot,
            pose_slot: slot,
            tag: (),
        };
        let crop = CropGeometry {
            resized_w: w as u32,
            resized_h: h as u32,
            crop_x: 0,
            crop_y: 0,
            orig_w: w as u32,
            orig_h: h as u32,
        };
        let colors = Array3::from_shape_fn((h, w, 3), |(v, u, c)| (v * w + u + c) as u8);
        (f, FrameContext::new("f", crop, colors))
    }

    fn xs(msg: &[u8]) -> Vec<f32> {
        let n = u32::from_le_bytes(msg[8..12].try_into().unwrap()) as usize;
        (0..n)
            .map(|i| {
                let o = HEADER_BYTES + 12 * i;
                f32::from_le_bytes(msg[o..o + 4].try_into().unwrap())
            })
            .collect()
    }

    #[test]
    fn layout_and_budget() {
        let (f, mut ctx) = frame(4, 5);
        let mut keep = Array2::from_elem((4, 5), true);
        keep[(0, 1)] = false;
        ctx.keep = Some(keep);
        let all = encode(&f, &ctx, 1000);
        assert_eq!(&all[..4], b"W3PT");
        assert_eq!(u32::from_le_bytes(all[4..8].try_into().unwrap()), 7);
        assert_eq!(all.len(), HEADER_BYTES + 15 * 19);
        assert_eq!(u32::from_le_bytes(all[12..16].try_into().unwrap()), 19);
        assert!(!xs(&all).contains(&1.0), "the masked pixel is left out");
        // Colours follow the coordinates, in the same order.
        let rgb = &all[HEADER_BYTES + 12 * 19..];
        assert_eq!(&rgb[..3], &[0, 1, 2]);
        assert_eq!(&rgb[3..6], &[2, 3, 4]);
        let few = encode(&f, &ctx, 4);
        assert_eq!(xs(&few), vec![0.0, 5.0, 10.0, 15.0]);
        assert_eq!(
            encode(&f, &ctx, 4),
            few,
            "the same frame gives the same message"
        );
        let none = encode(&f, &ctx, 0);
        assert_eq!(none.len(), HEADER_BYTES);
    }

    #[test]
    fn halving_keeps_every_other_point_and_its_colour() {
        let (f, ctx) = frame(1, 5);
        let all = encode(&f, &ctx, 100);
        let half = halve(&all);
        assert_eq!(xs(&half), vec![0.0, 2.0, 4.0]);
        assert_eq!(&half[4..8], &all[4..8], "the frame index");
        assert_eq!(&half[12..16], &all[12..16], "the frame's own count");
        assert_eq!(&half[HEADER_BYTES + 36..], &[0, 1, 2, 2, 3, 4, 4, 5, 6]);
        assert_eq!(halve(&encode(&f, &ctx, 0)).len(), HEADER_BYTES);
        assert_eq!(halve(b"nonsense"), b"nonsense");
    }

    #[test]
    fn non_finite_points_are_left_out() {
        let (mut f, ctx) = frame(2, 2);
        f.points_world[(1, 1, 2)] = f32::NAN;
        let msg = encode(&f, &ctx, 100);
        assert_eq!(xs(&msg), vec![0.0, 1.0, 2.0]);
    }
}
