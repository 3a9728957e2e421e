//! The fusion as first written, kept as the reference its faster form must match bit for bit:
//! the same points, in the same order, with the same tracks, colours and confidences.

use std::collections::VecDeque;

use super::{Camera, FuseFrame, FuseOptions, FuseStats, FusedPoint, Obs};
use crate::engine::frame::CropGeometry;
use crate::{Error, Result};

trait Project {
    fn ref_point(&self, p: [f32; 3]) -> [f64; 3];
    fn ref_pixel(&self, p: [f32; 3], w: usize, h: usize) -> Option<(usize, f64)>;
}

impl Project for Camera {
    /// The point in camera coordinates.
    fn ref_point(&self, p: [f32; 3]) -> [f64; 3] {
        let p = p.map(f64::from);
        let r = &self.r;
        [0, 1, 2].map(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + self.t[i])
    }

    /// The pixel (column, row) a point falls in and its depth, if it is in front of the camera
    /// and inside a `w` × `h` image.
    fn ref_pixel(&self, p: [f32; 3], w: usize, h: usize) -> Option<(usize, f64)> {
        let [x, y, z] = self.ref_point(p);
        if z.is_nan() || z <= 0.0 {
            return None;
        }
        let u = (self.fx * x / z + self.cx).floor();
        let v = (self.fy * y / z + self.cy).floor();
        let inside = u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64;
        inside.then(|| (v as usize * w + u as usize, z))
    }
}

const NONE: u32 = u32::MAX;

/// A track of more than one observation, held at its root (its newest observation).
struct Track {
    sum: [f64; 3],
    weight: f64,
    conf: f32,
    rgb: [u8; 3],
    /// In frame order, one per frame.
    obs: Vec<Obs>,
}

/// A frame inside the neighbourhood.
struct Held {
    seq: u64,
    index: u32,
    camera: Camera,
    crop: CropGeometry,
    xyz: Vec<[f32; 3]>,
    /// Depth in the frame's own camera; NaN where the pixel was not kept.
    depth: Vec<f32>,
    conf: Vec<f32>,
    rgb: Vec<[u8; 3]>,
    /// Union-find parent of each pixel's node (itself when a root).
    parent: Vec<u32>,
    /// The [`Track`] of a root with more than one observation, else [`NONE`].
    track: Vec<u32>,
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
}

/// The streaming fusion as first written.
pub(super) struct Fuser {
    opts: FuseOptions,
    /// (H, W) of the first frame; all must match.
    size: Option<(usize, usize)>,
    held: VecDeque<Held>,
    spare: Vec<Held>,
    tracks: Vec<Track>,
    free_tracks: Vec<u32>,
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
            held: VecDeque::new(),
            spare: Vec::new(),
            tracks: Vec::new(),
            free_tracks: Vec::new(),
            next_seq: 0,
            stats: FuseStats::default(),
        }
    }

    pub fn stats(&self) -> &FuseStats {
        &self.stats
    }

    /// Slots of the node ring: the neighbourhood and the frame being added.
    fn ring(&self) -> u64 {
        self.opts.neighbours as u64 + 1
    }

    fn pixels(&self) -> usize {
        self.size.map_or(0, |(h, w)| h * w)
    }

    /// Node id of pixel `pix` of the frame with sequence number `seq`.
    fn node(&self, seq: u64, pix: usize) -> u32 {
        ((seq % self.ring()) as usize * self.pixels() + pix) as u32
    }

    /// Position in `held` and pixel of a node.
    fn locate(&self, node: u32) -> (usize, usize) {
        let hw = self.pixels();
        let (slot, pix) = (node as usize / hw, node as usize % hw);
        let first = self.held[0].seq;
        let ring = self.ring();
        let pos = (slot as u64 + ring - first % ring) % ring;
        (pos as usize, pix)
    }

    fn parent(&self, node: u32) -> u32 {
        let (pos, pix) = self.locate(node);
        self.held[pos].parent[pix]
    }

    fn find(&mut self, mut node: u32) -> u32 {
        loop {
            let p = self.parent(node);
            if p == node {
                return node;
            }
            let gp = self.parent(p);
            let (pos, pix) = self.locate(node);
            self.held[pos].parent[pix] = gp;
            node = p;
        }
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
            }
            Some(s) if s != (h, w) => {
                return Err(bad(format!(
                    "fusion: the frame is {h}×{w}, the earlier ones {}×{}",
                    s.0, s.1
                )));
            }
            Some(_) => {}
        }
        if let Some(last) = self.held.back()
            && frame.index <= last.index
        {
            return Err(bad(format!(
                "fusion: frame {} came after frame {}",
                frame.index, last.index
            )));
        }
        let seq = self.next_seq;
        self.next_seq += 1;
        let held = self.hold(frame, seq);
        self.stats.frames += 1;
        self.stats.observations += held.depth.iter().filter(|d| !d.is_nan()).count() as u64;
        self.held.push_back(held);
        let newest = self.held.len() - 1;
        for older in (0..newest).rev() {
            self.match_pair(older, newest);
        }
        while self.held.len() > self.opts.neighbours {
            self.evict(out)?;
        }
        Ok(())
    }

    /// Every point still open goes to `out`; the fuser is empty again.
    pub fn finish(&mut self, out: &mut dyn FnMut(&FusedPoint) -> Result<()>) -> Result<()> {
        while !self.held.is_empty() {
            self.evict(out)?;
        }
        Ok(())
    }

    /// The frame's buffers, filled (reusing a spare frame's allocation).
    fn hold(&mut self, f: &FuseFrame, seq: u64) -> Held {
        let (h, w, _) = f.points_world.dim();
        let mut held = self.spare.pop().unwrap_or_else(|| Held {
            seq,
            index: 0,
            camera: f.camera,
            crop: f.crop,
            xyz: Vec::new(),
            depth: Vec::new(),
            conf: Vec::new(),
            rgb: Vec::new(),
            parent: Vec::new(),
            track: Vec::new(),
        });
        held.seq = seq;
        held.index = f.index;
        held.camera = f.camera;
        held.crop = f.crop;
        held.xyz.clear();
        held.depth.clear();
        held.conf.clear();
        held.rgb.clear();
        held.parent.clear();
        held.track.clear();
        let base = self.node(seq, 0);
        for v in 0..h {
            for u in 0..w {
                let p = [0, 1, 2].map(|c| f.points_world[(v, u, c)]);
                let kept = f.keep.is_none_or(|k| k[(v, u)]) && p.iter().all(|x| x.is_finite());
                let z = f.camera.ref_point(p)[2];
                held.xyz.push(p);
                held.depth
                    .push(if kept && z > 0.0 { z as f32 } else { f32::NAN });
                held.conf.push(f.conf[(v, u)]);
                held.rgb.push([0, 1, 2].map(|c| f.colors[(v, u, c)]));
                held.parent.push(base + (v * w + u) as u32);
                held.track.push(NONE);
            }
        }
        held
    }

    /// Matches the pixels of two held frames (one to one, both ways) and joins their tracks.
    fn match_pair(&mut self, older: usize, newer: usize) {
        let (h, w) = self.size.unwrap_or((0, 0));
        let rtol = f64::from(self.opts.depth_rtol);
        let agree = |z: f64, d: f32| (z - f64::from(d)).abs() <= rtol * f64::from(d);
        let mut pairs = Vec::new();
        {
            let (a, b) = (&self.held[older], &self.held[newer]);
            for p in 0..h * w {
                if a.depth[p].is_nan() {
                    continue;
                }
                let Some((q, z)) = b.camera.ref_pixel(a.xyz[p], w, h) else {
                    continue;
                };
                if b.depth[q].is_nan() || !agree(z, b.depth[q]) {
                    continue;
                }
                match a.camera.ref_pixel(b.xyz[q], w, h) {
                    Some((back, z)) if back == p && agree(z, a.depth[p]) => pairs.push((p, q)),
                    _ => {}
                }
            }
        }
        let (sa, sb) = (self.held[older].seq, self.held[newer].seq);
        for (p, q) in pairs {
            let (na, nb) = (self.node(sa, p), self.node(sb, q));
            self.union(na, nb);
        }
    }

    /// The track rooted at `root`: its record, or (a singleton) its one observation.
    fn observations(&self, root: u32) -> (u32, Obs) {
        let (pos, pix) = self.locate(root);
        let w = self.size.map_or(1, |s| s.1);
        (self.held[pos].track[pix], self.held[pos].obs(pix, w))
    }

    fn slice<'a>(&'a self, view: &'a (u32, Obs)) -> &'a [Obs] {
        match view.0 {
            NONE => std::slice::from_ref(&view.1),
            t => &self.tracks[t as usize].obs,
        }
    }

    /// Joins the tracks of `a` (older frame) and `b` (the newest frame) unless that would put
    /// two observations of one frame, or more than `max_track`, into one track.
    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return;
        }
        let (va, vb) = (self.observations(ra), self.observations(rb));
        let (oa, ob) = (self.slice(&va), self.slice(&vb));
        if oa.len() + ob.len() > self.opts.max_track || !disjoint(oa, ob) {
            return;
        }
        // The root stays at the newest observation: `rb`'s frame is the newest held one.
        let ta = self.take_track(ra);
        let tb = self.take_track(rb);
        let merged = merge(ta, tb);
        let (pa, xa) = self.locate(ra);
        self.held[pa].parent[xa] = rb;
        let id = match self.free_tracks.pop() {
            Some(id) => {
                self.tracks[id as usize] = merged;
                id
            }
            None => {
                self.tracks.push(merged);
                (self.tracks.len() - 1) as u32
            }
        };
        let (pb, xb) = self.locate(rb);
        self.held[pb].track[xb] = id;
    }

    /// The track at a root, as an owned record (a singleton's made from its pixel); the slot
    /// it had is freed.
    fn take_track(&mut self, root: u32) -> Track {
        let (pos, pix) = self.locate(root);
        let w = self.size.map_or(1, |s| s.1);
        let held = &mut self.held[pos];
        let t = std::mem::replace(&mut held.track[pix], NONE);
        if t != NONE {
            self.free_tracks.push(t);
            return std::mem::replace(&mut self.tracks[t as usize], EMPTY_TRACK);
        }
        single(held, pix, w)
    }

    /// Sends out every track whose newest observation is in the oldest held frame, and drops
    /// that frame.
    fn evict(&mut self, out: &mut dyn FnMut(&FusedPoint) -> Result<()>) -> Result<()> {
        let Some(seq) = self.held.front().map(|h| h.seq) else {
            return Ok(());
        };
        let w = self.size.map_or(1, |s| s.1);
        let mut result = Ok(());
        for pix in 0..self.held[0].depth.len() {
            if self.held[0].depth[pix].is_nan() {
                continue;
            }
            let node = self.node(seq, pix);
            if self.find(node) != node {
                continue;
            }
            let t = std::mem::replace(&mut self.held[0].track[pix], NONE);
            let track = if t == NONE {
                single(&self.held[0], pix, w)
            } else {
                self.free_tracks.push(t);
                std::mem::replace(&mut self.tracks[t as usize], EMPTY_TRACK)
            };
            self.stats.count(track.obs.len());
            let inv = 1.0 / track.weight;
            let point = FusedPoint {
                xyz: track.sum.map(|s| (s * inv) as f32),
                rgb: track.rgb,
                conf: track.conf,
                track: track.obs,
            };
            if result.is_ok() {
                result = out(&point);
            }
        }
        if let Some(h) = self.held.pop_front() {
            self.spare.push(h);
        }
        if self.held.is_empty() {
            self.tracks.clear();
            self.free_tracks.clear();
        }
        result
    }
}

const EMPTY_TRACK: Track = Track {
    sum: [0.0; 3],
    weight: 0.0,
    conf: 0.0,
    rgb: [0; 3],
    obs: Vec::new(),
};

/// The one-observation track of a pixel. The weight is the confidence, or 1 where that is not
/// a positive finite number (so that the mean stays defined).
fn single(held: &Held, pix: usize, w: usize) -> Track {
    let c = held.conf[pix];
    let weight = if c.is_finite() && c > 0.0 {
        f64::from(c)
    } else {
        1.0
    };
    let p = held.xyz[pix].map(f64::from);
    Track {
        sum: p.map(|x| x * weight),
        weight,
        conf: c,
        rgb: held.rgb[pix],
        obs: vec![held.obs(pix, w)],
    }
}

fn merge(mut a: Track, mut b: Track) -> Track {
    let best = if b.conf > a.conf { &b } else { &a };
    let (conf, rgb) = (best.conf, best.rgb);
    let frame = |o: Option<&Obs>| o.map(|o| o.frame);
    let obs = if frame(a.obs.last()) < frame(b.obs.first()) {
        // The common case, a track growing by the newest frame: appended in place.
        a.obs.append(&mut b.obs);
        a.obs
    } else if frame(b.obs.last()) < frame(a.obs.first()) {
        b.obs.append(&mut a.obs);
        b.obs
    } else {
        let mut obs = Vec::with_capacity(a.obs.len() + b.obs.len());
        let (mut i, mut j) = (0, 0);
        while i < a.obs.len() || j < b.obs.len() {
            let take_a = j == b.obs.len() || (i < a.obs.len() && a.obs[i].frame < b.obs[j].frame);
            if take_a {
                obs.push(a.obs[i]);
                i += 1;
            } else {
                obs.push(b.obs[j]);
                j += 1;
            }
        }
        obs
    };
    Track {
        sum: [0, 1, 2].map(|k| a.sum[k] + b.sum[k]),
        weight: a.weight + b.weight,
        conf,
        rgb,
        obs,
    }
}

/// Whether two frame-ordered observation lists share no frame.
fn disjoint(a: &[Obs], b: &[Obs]) -> bool {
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
