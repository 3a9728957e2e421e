//! Fusion of the per-frame point maps into one cloud of multi-view tracks.
//!
//! Every frame's point map covers the surfaces it sees once more, so a per-frame cloud repeats
//! each surface once per frame, and each of its points has one observation. Here a point of
//! frame i is *observed* in frame j when it projects inside j's image at pixel q and j's own
//! point at q agrees with it: their depths in j's camera differ by at most
//! [`FuseOptions::depth_rtol`] of j's depth (the z-buffer test; a point hidden behind a nearer
//! surface in j fails it). The test is made both ways (q's point must come back to p in i), so
//! a pair of frames matches pixels one to one. Agreeing observations join one track
//! (union-find); a track never holds two observations of one frame, and at most
//! [`FuseOptions::max_track`] observations.
//!
//! A track becomes one point: the confidence-weighted mean of its observations' positions
//! (the confidence is the model's own inverse-uncertainty weight, so the mean averages the
//! frames' independent errors and leans on the surer ones; the highest-confidence point alone
//! would keep the whole error of one frame), with the colour and the confidence of its
//! highest-confidence observation (a real pixel's colour, and a confidence in the same units
//! as a per-frame point's, so `--conf-threshold` and the viewer's confidence slider mean the
//! same thing for both clouds). Every observation keeps its frame and pixel.
//!
//! Streaming: frames arrive in order, and each new frame is compared with the
//! [`FuseOptions::neighbours`] frames before it (its window and the windows before; a track
//! goes on across windows through chains of such pairs). Only those frames are held. When a
//! frame leaves the neighbourhood, every track whose newest observation is in it can grow no
//! more and comes out as a [`FusedPoint`]; the others live on in the newer frames. The
//! union-find keeps each track's root at its newest observation, so no live node ever points
//! into a frame that has left, and the frames' buffers are reused.

use ndarray::{ArrayView2, ArrayView3};
use rayon::prelude::*;

use crate::engine::frame::CropGeometry;
use crate::{Error, Result};

/// How the fusion decides that two pixels see the same point.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct FuseOptions {
    /// Two observations agree when their depths in the observing camera differ by at most this
    /// fraction of its depth.
    pub depth_rtol: f32,
    /// How many earlier frames each new frame is compared with.
    pub neighbours: usize,
    /// The most observations one track may have (bounds the memory of a camera that does not
    /// move; a longer run of agreeing frames starts a new track).
    pub max_track: usize,
}

impl Default for FuseOptions {
    fn default() -> Self {
        FuseOptions {
            depth_rtol: 0.02,
            neighbours: 8,
            max_track: 64,
        }
    }
}

/// A pinhole camera: world-to-camera `x ↦ R x + t`, focal lengths and principal point in model
/// pixels (continuous coordinates, pixel centres at +0.5).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub r: [[f64; 3]; 3],
    pub t: [f64; 3],
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Camera {
    /// The depth of a point in the camera: the third row of `R p + t`, in the same operations
    /// (and so the same bits) as [`project`]'s.
    fn depth(&self, p: [f32; 3]) -> f64 {
        let p = p.map(f64::from);
        let r = &self.r[2];
        r[0] * p[0] + r[1] * p[1] + r[2] * p[2] + self.t[2]
    }
}

/// One frame as the fusion takes it: world points (H, W, 3), confidence and colours, the pixels
/// the filters kept (absent: all with finite points), its camera and crop.
pub struct FuseFrame<'a> {
    pub index: u32,
    pub points_world: ArrayView3<'a, f32>,
    pub conf: ArrayView2<'a, f32>,
    pub colors: ArrayView3<'a, u8>,
    pub keep: Option<ArrayView2<'a, bool>>,
    pub camera: Camera,
    /// Maps the frame's pixels to the original image's, for the observations.
    pub crop: CropGeometry,
}

/// Where a track's point was seen: the frame and the pixel centre in the original image's
/// continuous coordinates (the COLMAP convention, see [`CropGeometry`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obs {
    pub frame: u32,
    pub x: f32,
    pub y: f32,
}

/// One point of the fused cloud, with its observations in frame order.
#[derive(Clone, Debug, PartialEq)]
pub struct FusedPoint {
    pub xyz: [f32; 3],
    pub rgb: [u8; 3],
    pub conf: f32,
    pub track: Vec<Obs>,
}

/// Counts of a fusion: what came in, what came out, and how long the tracks are.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct FuseStats {
    pub frames: u64,
    /// Kept pixels that came in (the per-frame cloud's size).
    pub observations: u64,
    /// Points that came out (tracks).
    pub points: u64,
    /// `track_lengths[n]`: how many points have `n` observations (index 0 unused).
    pub track_lengths: Vec<u64>,
}

impl FuseStats {
    pub fn mean_track_length(&self) -> f64 {
        if self.points == 0 {
            0.0
        } else {
            self.observations as f64 / self.points as f64
        }
    }

    fn count(&mut self, len: usize) {
        if self.track_lengths.len() <= len {
            self.track_lengths.resize(len + 1, 0);
        }
        self.track_lengths[len] += 1;
        self.points += 1;
    }
}

const NONE: u32 = u32::MAX;

/// Pixels per parallel block of a frame pair's comparison (a few rows at 512×384).
const BLOCK: usize = 4096;

/// A track of more than one observation, held at its root (its newest observation).
struct Track {
    sum: [f64; 3],
    weight: f64,
    conf: f32,
    rgb: [u8; 3],
    /// In frame order, one per frame.
    obs: Vec<Obs>,
}

/// What a merge takes from each side: a track's totals and best observation, or a single
/// pixel's.
#[derive(Clone, Copy)]
struct Totals {
    sum: [f64; 3],
    weight: f64,
    conf: f32,
    rgb: [u8; 3],
}

/// A frame inside the neighbourhood, its maps row-major.
struct Held {
    index: u32,
    camera: Camera,
    crop: CropGeometry,
    xyz: Vec<[f32; 3]>,
    /// Depth in the frame's own camera; NaN where the pixel was not kept.
    depth: Vec<f32>,
    conf: Vec<f32>,
    rgb: Vec<[u8; 3]>,
}

impl Held {
    fn obs(&self, pix: usize, w: usize) -> Obs {
        let (u, v) = ((pix % w) as f64 + 0.5, (pix / w) as f64 + 0.5);
        let (x, y) = self.crop.model_to_original(u, v);
        Obs {
            frame: self.index,
            x: x as f32,
            y: y as f32,
        }
    }

    /// The one-observation totals of a pixel. The weight is the confidence, or 1 where that
    /// is not a positive finite number (so that the mean stays defined).
    fn single(&self, pix: usize) -> Totals {
        let c = self.conf[pix];
        let weight = if c.is_finite() && c > 0.0 {
            f64::from(c)
        } else {
            1.0
        };
        let p = self.xyz[pix].map(f64::from);
        Totals {
            sum: p.map(|x| x * weight),
            weight,
            conf: c,
            rgb: self.rgb[pix],
        }
    }
}

/// The streaming fusion; see the module docs.
///
/// Frame number `seq` (its arrival number) lives in ring slot `seq % ring`, where the ring has
/// a slot for each frame of the neighbourhood and one for the frame being added; node
/// `slot · H·W + pixel` is that pixel's union-find node, and the union-find is two flat arrays
/// over all nodes.
pub struct Fuser {
    opts: FuseOptions,
    /// (H, W) of the first frame; all must match.
    size: Option<(usize, usize)>,
    /// The ring's frames, by slot (allocated as first used, then reused).
    frames: Vec<Held>,
    /// The arrival number of the oldest held frame, and how many are held.
    first_seq: u64,
    held: usize,
    /// Union-find parent of each node (itself when a root).
    parent: Vec<u32>,
    /// The [`Track`] of a root with more than one observation, else [`NONE`].
    track: Vec<u32>,
    tracks: Vec<Track>,
    free_tracks: Vec<u32>,
    /// The agreeing pixel pairs of one frame pair, per block of pixels (reused).
    pairs: Vec<Vec<(u32, u32)>>,
    /// Where the newer frame's points fall in the older (pixel, depth), and the older's in the
    /// newer, for the pair being compared (reused).
    to_a: Vec<u32>,
    to_a_depth: Vec<f64>,
    to_b: Vec<u32>,
    to_b_depth: Vec<f64>,
    next_seq: u64,
    stats: FuseStats,
}

impl Fuser {
    pub fn new(opts: FuseOptions) -> Fuser {
        Fuser {
            opts: FuseOptions {
                neighbours: opts.neighbours.max(1),
                max_track: opts.max_track.max(1),
                ..opts
            },
            size: None,
            frames: Vec::new(),
            first_seq: 0,
            held: 0,
            parent: Vec::new(),
            track: Vec::new(),
            tracks: Vec::new(),
            free_tracks: Vec::new(),
            pairs: Vec::new(),
            to_a: Vec::new(),
            to_a_depth: Vec::new(),
            to_b: Vec::new(),
            to_b_depth: Vec::new(),
            next_seq: 0,
            stats: FuseStats::default(),
        }
    }

    pub fn stats(&self) -> &FuseStats {
        &self.stats
    }

    /// Bytes held now: the frames of the neighbourhood, the union-find and the open tracks.
    pub fn held_bytes(&self) -> usize {
        let per_pixel = 12 + 4 + 4 + 3;
        let frames: usize = self
            .frames
            .iter()
            .map(|h| h.xyz.capacity() * per_pixel)
            .sum();
        let nodes = (self.parent.capacity() + self.track.capacity()) * 4;
        let pairs: usize = self.pairs.iter().map(|p| p.capacity() * 8).sum::<usize>()
            + (self.to_a.capacity() + self.to_b.capacity()) * 4
            + (self.to_a_depth.capacity() + self.to_b_depth.capacity()) * 8;
        let tracks: usize = self
            .tracks
            .iter()
            .map(|t| std::mem::size_of::<Track>() + t.obs.capacity() * 12)
            .sum();
        frames + nodes + pairs + tracks
    }

    /// Slots of the ring: the neighbourhood and the frame being added.
    fn ring(&self) -> usize {
        self.opts.neighbours + 1
    }

    fn slot(&self, seq: u64) -> usize {
        (seq % self.ring() as u64) as usize
    }

    fn pixels(&self) -> usize {
        self.size.map_or(0, |(h, w)| h * w)
    }

    /// The frame and pixel of a node.
    fn locate(&self, node: u32) -> (&Held, usize) {
        let hw = self.pixels();
        let (slot, pix) = (node as usize / hw, node as usize % hw);
        (&self.frames[slot], pix)
    }

    /// Adds a frame; every point that can grow no more goes to `out`. Frames must come in
    /// order, all of one size.
    pub fn push(
        &mut self,
        frame: &FuseFrame,
        out: &mut dyn FnMut(&FusedPoint) -> Result<()>,
    ) -> Result<()> {
        let (h, w, c) = frame.points_world.dim();
        let bad = |reason: String| Error::Frame {
            index: frame.index as usize,
            reason,
        };
        if c != 3 || frame.conf.dim() != (h, w) || frame.colors.dim() != (h, w, 3) {
            return Err(bad("fusion: the frame's maps do not agree in size".into()));
        }
        if frame.keep.is_some_and(|k| k.dim() != (h, w)) {
            return Err(bad("fusion: the keep mask does not fit the frame".into()));
        }
        match self.size {
            None => {
                let nodes = (self.opts.neighbours + 1) as u64 * (h * w) as u64;
                if nodes >= u64::from(NONE) {
                    return Err(bad(format!(
                        "fusion: {h}×{w} pixels in {} frames are too many to track",
                        self.opts.neighbours + 1
                    )));
                }
                self.size = Some((h, w));
                self.parent = vec![0; nodes as usize];
                self.track = vec![NONE; nodes as usize];
            }
            Some(s) if s != (h, w) => {
                return Err(bad(format!(
                    "fusion: the frame is {h}×{w}, the earlier ones {}×{}",
                    s.0, s.1
                )));
            }
            Some(_) => {}
        }
        if self.held > 0 {
            let last = &self.frames[self.slot(self.next_seq - 1)];
            if frame.index <= last.index {
                return Err(bad(format!(
                    "fusion: frame {} came after frame {}",
                    frame.index, last.index
                )));
            }
        }
        let seq = self.next_seq;
        self.next_seq += 1;
        if self.held == 0 {
            self.first_seq = seq;
        }
        let kept = self.hold(frame, seq);
        self.held += 1;
        self.stats.frames += 1;
        self.stats.observations += kept;
        for older in (self.first_seq..seq).rev() {
            self.match_pair(older, seq);
        }
        while self.held > self.opts.neighbours {
            self.evict(out)?;
        }
        Ok(())
    }

    /// Every point still open goes to `out`; the fuser is empty again.
    pub fn finish(&mut self, out: &mut dyn FnMut(&FusedPoint) -> Result<()>) -> Result<()> {
        while self.held > 0 {
            self.evict(out)?;
        }
        Ok(())
    }

    /// Fills the frame's slot (reusing its buffers) and its nodes; returns how many pixels it
    /// keeps.
    fn hold(&mut self, f: &FuseFrame, seq: u64) -> u64 {
        let (h, w, _) = f.points_world.dim();
        let hw = h * w;
        let slot = self.slot(seq);
        if slot == self.frames.len() {
            self.frames.push(Held {
                index: f.index,
                camera: f.camera,
                crop: f.crop,
                xyz: Vec::with_capacity(hw),
                depth: Vec::with_capacity(hw),
                conf: Vec::with_capacity(hw),
                rgb: Vec::with_capacity(hw),
            });
        }
        let points = f.points_world.as_standard_layout();
        let conf = f.conf.as_standard_layout();
        let colors = f.colors.as_standard_layout();
        let keep = f.keep.as_ref().map(|k| k.as_standard_layout());
        // Standard layout: every one is a contiguous slice.
        let (points, conf, colors) = (
            points.as_slice().unwrap_or_default(),
            conf.as_slice().unwrap_or_default(),
            colors.as_slice().unwrap_or_default(),
        );
        let keep = keep.as_ref().map(|k| k.as_slice().unwrap_or_default());
        let held = &mut self.frames[slot];
        held.index = f.index;
        held.camera = f.camera;
        held.crop = f.crop;
        held.xyz.clear();
        held.depth.clear();
        held.conf.clear();
        held.rgb.clear();
        let mut kept_pixels = 0;
        for pix in 0..hw {
            let p = [points[3 * pix], points[3 * pix + 1], points[3 * pix + 2]];
            let kept = keep.is_none_or(|k| k[pix]) && p.iter().all(|x| x.is_finite());
            let z = f.camera.depth(p);
            let depth = if kept && z > 0.0 { z as f32 } else { f32::NAN };
            kept_pixels += u64::from(!depth.is_nan());
            held.xyz.push(p);
            held.depth.push(depth);
            held.rgb
                .push([colors[3 * pix], colors[3 * pix + 1], colors[3 * pix + 2]]);
        }
        held.conf.extend_from_slice(&conf[..hw]);
        let base = slot * hw;
        for (pix, (parent, track)) in self.parent[base..base + hw]
            .iter_mut()
            .zip(&mut self.track[base..base + hw])
            .enumerate()
        {
            *parent = (base + pix) as u32;
            *track = NONE;
        }
        kept_pixels
    }

    /// Matches the pixels of two held frames (one to one, both ways) and joins their tracks:
    /// the projections and pairs are computed in parallel blocks of pixels, and the pairs
    /// joined in pixel order.
    fn match_pair(&mut self, older: u64, newer: u64) {
        let size = self.size.unwrap_or((0, 0));
        let rtol = f64::from(self.opts.depth_rtol);
        let (sa, sb) = (self.slot(older), self.slot(newer));
        let hw = size.0 * size.1;
        let blocks = hw.div_ceil(BLOCK);
        self.pairs.resize_with(blocks, Vec::new);
        for v in [&mut self.to_a, &mut self.to_b] {
            v.resize(hw, NONE);
        }
        for v in [&mut self.to_a_depth, &mut self.to_b_depth] {
            v.resize(hw, 0.0);
        }
        {
            let (a, b) = (&self.frames[sa], &self.frames[sb]);
            self.to_a
                .par_chunks_mut(BLOCK)
                .zip(self.to_a_depth.par_chunks_mut(BLOCK))
                .zip(b.xyz.par_chunks(BLOCK))
                .for_each(|((q, z), xyz)| project(&a.camera, xyz, size, q, z));
            let (to_a, to_a_depth) = (&self.to_a[..], &self.to_a_depth[..]);
            self.pairs[..blocks]
                .par_iter_mut()
                .zip(self.to_b.par_chunks_mut(BLOCK))
                .zip(self.to_b_depth.par_chunks_mut(BLOCK))
                .enumerate()
                .for_each(|(k, ((out, q), z))| {
                    let start = k * BLOCK;
                    project(&b.camera, &a.xyz[start..start + q.len()], size, q, z);
                    out.clear();
                    agreeing(a, b, start, (q, z), (to_a, to_a_depth), rtol, out);
                });
        }
        let pairs = std::mem::take(&mut self.pairs);
        let (ba, bb) = ((sa * hw) as u32, (sb * hw) as u32);
        for &(p, q) in pairs[..blocks].iter().flatten() {
            self.union(ba + p, bb + q);
        }
        self.pairs = pairs;
    }

    /// The totals and observation count of the track rooted at `root`.
    fn totals(&self, root: u32) -> (Totals, usize) {
        match self.track[root as usize] {
            NONE => {
                let (held, pix) = self.locate(root);
                (held.single(pix), 1)
            }
            t => {
                let t = &self.tracks[t as usize];
                let totals = Totals {
                    sum: t.sum,
                    weight: t.weight,
                    conf: t.conf,
                    rgb: t.rgb,
                };
                (totals, t.obs.len())
            }
        }
    }

    /// The frame-ordered observations of the track rooted at `root`: its record's, or (a
    /// singleton) its one observation.
    fn observations<'s>(&'s self, root: u32, one: &'s mut Obs) -> &'s [Obs] {
        match self.track[root as usize] {
            NONE => {
                let (held, pix) = self.locate(root);
                *one = held.obs(pix, self.size.map_or(1, |s| s.1));
                std::slice::from_ref(one)
            }
            t => &self.tracks[t as usize].obs,
        }
    }

    /// Joins the tracks of `a` (older frame) and `b` (the newest frame) unless that would put
    /// two observations of one frame, or more than `max_track`, into one track.
    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (find(&mut self.parent, a), find(&mut self.parent, b));
        if ra == rb {
            return;
        }
        let (ta, la) = self.totals(ra);
        let (tb, lb) = self.totals(rb);
        if la + lb > self.opts.max_track {
            return;
        }
        let (mut one_a, mut one_b) = (EMPTY_OBS, EMPTY_OBS);
        {
            let oa = self.observations(ra, &mut one_a);
            let ob = self.observations(rb, &mut one_b);
            if !disjoint(oa, ob) {
                return;
            }
        }
        let (ida, idb) = (self.track[ra as usize], self.track[rb as usize]);
        let mut take = |id: u32| std::mem::take(&mut self.tracks[id as usize].obs);
        let obs = match (ida, idb) {
            (NONE, NONE) if one_a.frame < one_b.frame => vec![one_a, one_b],
            (NONE, NONE) => vec![one_b, one_a],
            (NONE, ib) => insert(take(ib), one_a),
            (ia, NONE) => insert(take(ia), one_b),
            (ia, ib) => merge(take(ia), take(ib)),
        };
        let best = if tb.conf > ta.conf { tb } else { ta };
        let track = Track {
            sum: [0, 1, 2].map(|k| ta.sum[k] + tb.sum[k]),
            weight: ta.weight + tb.weight,
            conf: best.conf,
            rgb: best.rgb,
            obs,
        };
        let id = match (ida, idb) {
            (NONE, NONE) => self.new_track(track),
            (id, NONE) | (NONE, id) => {
                self.tracks[id as usize] = track;
                id
            }
            (ia, ib) => {
                self.free_tracks.push(ia);
                self.tracks[ib as usize] = track;
                ib
            }
        };
        // The root stays at the newest observation: `rb`'s frame is the newest held one.
        self.parent[ra as usize] = rb;
        self.track[ra as usize] = NONE;
        self.track[rb as usize] = id;
    }

    fn new_track(&mut self, track: Track) -> u32 {
        match self.free_tracks.pop() {
            Some(id) => {
                self.tracks[id as usize] = track;
                id
            }
            None => {
                self.tracks.push(track);
                (self.tracks.len() - 1) as u32
            }
        }
    }

    /// Sends out every track whose newest observation is in the oldest held frame, and drops
    /// that frame.
    fn evict(&mut self, out: &mut dyn FnMut(&FusedPoint) -> Result<()>) -> Result<()> {
        if self.held == 0 {
            return Ok(());
        }
        let slot = self.slot(self.first_seq);
        let (hw, w) = (self.pixels(), self.size.map_or(1, |s| s.1));
        let base = slot * hw;
        let mut result = Ok(());
        // One point handed out at a time, its track's buffer reused: most tracks hold one
        // observation, and a vector allocated for each was much of the eviction's time.
        let mut point = FusedPoint {
            xyz: [0.0; 3],
            rgb: [0; 3],
            conf: 0.0,
            track: Vec::new(),
        };
        for pix in 0..hw {
            if self.frames[slot].depth[pix].is_nan() {
                continue;
            }
            let node = (base + pix) as u32;
            if find(&mut self.parent, node) != node {
                continue;
            }
            let t = std::mem::replace(&mut self.track[node as usize], NONE);
            point.track.clear();
            let (sum, weight) = if t == NONE {
                let held = &self.frames[slot];
                let s = held.single(pix);
                point.track.push(held.obs(pix, w));
                (point.rgb, point.conf) = (s.rgb, s.conf);
                (s.sum, s.weight)
            } else {
                self.free_tracks.push(t);
                let track = std::mem::replace(&mut self.tracks[t as usize], EMPTY_TRACK);
                point.track.extend_from_slice(&track.obs);
                (point.rgb, point.conf) = (track.rgb, track.conf);
                (track.sum, track.weight)
            };
            self.stats.count(point.track.len());
            let inv = 1.0 / weight;
            point.xyz = sum.map(|s| (s * inv) as f32);
            if result.is_ok() {
                result = out(&point);
            }
        }
        self.held -= 1;
        self.first_seq += 1;
        if self.held == 0 {
            self.tracks.clear();
            self.free_tracks.clear();
        }
        result
    }
}

/// The root of a node's set, halving the path on the way.
fn find(parent: &mut [u32], mut node: u32) -> u32 {
    loop {
        let p = parent[node as usize];
        if p == node {
            return node;
        }
        let gp = parent[p as usize];
        parent[node as usize] = gp;
        node = p;
    }
}

/// Where points fall in a camera: for each point the pixel (row-major in an `h` × `w` image) or
/// [`NONE`] where it is behind the camera or outside, and its depth. The operations are
/// those of [`Camera::depth`] and a pinhole's division (the same bits as the first form of
/// this code, which the tests keep), written without branches so that they vectorise.
#[inline(always)]
fn project_port(
    cam: &Camera,
    xyz: &[[f32; 3]],
    (h, w): (usize, usize),
    q: &mut [u32],
    z: &mut [f64],
) {
    let (wf, hf) = (w as f64, h as f64);
    let (r, t) = (&cam.r, &cam.t);
    for ((p, q), z) in xyz.iter().zip(q).zip(z) {
        let p = p.map(f64::from);
        let x = r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0];
        let y = r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1];
        let d = r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2];
        let u = cam.fx * x / d + cam.cx;
        let v = cam.fy * y / d + cam.cy;
        // Not NaN and > 0; inside, the casts truncate to the floors and `floor(x) < w` exactly when
        // `x < w` for a whole `w`.
        let inside = d > 0.0 && u >= 0.0 && v >= 0.0 && u < wf && v < hf;
        let pix = (v as i32 as u32)
            .wrapping_mul(w as u32)
            .wrapping_add(u as i32 as u32);
        *q = if inside { pix } else { NONE };
        *z = d;
    }
}

/// [`project_port`] compiled for the widest vectors this CPU has (same bits on every path: Rust
/// neither fuses nor reorders float operations, whatever the target features).
fn project(cam: &Camera, xyz: &[[f32; 3]], size: (usize, usize), q: &mut [u32], z: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f")]
        fn avx512(
            cam: &Camera,
            xyz: &[[f32; 3]],
            size: (usize, usize),
            q: &mut [u32],
            z: &mut [f64],
        ) {
            project_port(cam, xyz, size, q, z)
        }
        #[target_feature(enable = "avx2")]
        fn avx2(
            cam: &Camera,
            xyz: &[[f32; 3]],
            size: (usize, usize),
            q: &mut [u32],
            z: &mut [f64],
        ) {
            project_port(cam, xyz, size, q, z)
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F, checked on the line above.
            return unsafe { avx512(cam, xyz, size, q, z) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked on the line above.
            return unsafe { avx2(cam, xyz, size, q, z) };
        }
    }
    project_port(cam, xyz, size, q, z)
}

/// The pixels `p` of `a` in `block` (starting at pixel `start`) that agree with a pixel `q` of
/// `b` both ways, as (p, q) in order; see the module docs. `to_b` and `to_b_depth`: where the
/// block's points fall in `b` (from [`project`]); `to_a`, `to_a_depth`: where all of `b`'s
/// points fall in `a`.
#[allow(clippy::too_many_arguments)]
fn agreeing(
    a: &Held,
    b: &Held,
    start: usize,
    (to_b, to_b_depth): (&[u32], &[f64]),
    (to_a, to_a_depth): (&[u32], &[f64]),
    rtol: f64,
    out: &mut Vec<(u32, u32)>,
) {
    let agree = |z: f64, d: f32| (z - f64::from(d)).abs() <= rtol * f64::from(d);
    let depth = &a.depth[start..start + to_b.len()];
    for (i, ((&dp, &q), &z)) in depth.iter().zip(to_b).zip(to_b_depth).enumerate() {
        if dp.is_nan() || q == NONE {
            continue;
        }
        let dq = b.depth[q as usize];
        if dq.is_nan() || !agree(z, dq) {
            continue;
        }
        let p = (start + i) as u32;
        if to_a[q as usize] == p && agree(to_a_depth[q as usize], dp) {
            out.push((p, q));
        }
    }
}

const EMPTY_OBS: Obs = Obs {
    frame: 0,
    x: 0.0,
    y: 0.0,
};

const EMPTY_TRACK: Track = Track {
    sum: [0.0; 3],
    weight: 0.0,
    conf: 0.0,
    rgb: [0; 3],
    obs: Vec::new(),
};

/// A frame-ordered list with one more observation, of a frame it does not have.
fn insert(mut obs: Vec<Obs>, o: Obs) -> Vec<Obs> {
    if obs.last().is_none_or(|l| l.frame < o.frame) {
        // The common case, a track growing by the newest frame.
        obs.push(o);
    } else {
        let at = obs.partition_point(|x| x.frame < o.frame);
        obs.insert(at, o);
    }
    obs
}

/// Two frame-ordered lists of no common frame as one.
fn merge(mut a: Vec<Obs>, mut b: Vec<Obs>) -> Vec<Obs> {
    let frame = |o: Option<&Obs>| o.map(|o| o.frame);
    if frame(a.last()) < frame(b.first()) {
        a.append(&mut b);
        a
    } else if frame(b.last()) < frame(a.first()) {
        b.append(&mut a);
        b
    } else {
        let mut obs = Vec::with_capacity(a.len() + b.len());
        let (mut i, mut j) = (0, 0);
        while i < a.len() || j < b.len() {
            let take_a = j == b.len() || (i < a.len() && a[i].frame < b[j].frame);
            if take_a {
                obs.push(a[i]);
                i += 1;
            } else {
                obs.push(b[j]);
                j += 1;
            }
        }
        obs
    }
}

/// Whether two frame-ordered observation lists share no frame.
fn disjoint(a: &[Obs], b: &[Obs]) -> bool {
    let frame = |o: Option<&Obs>| o.map(|o| o.frame);
    if frame(a.last()) < frame(b.first()) || frame(b.last()) < frame(a.first()) {
        return true;
    }
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        match a[i].frame.cmp(&b[j].frame) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => return false,
        }
    }
    true
}

#[cfg(test)]
mod reference;
#[cfg(test)]
mod tests;
