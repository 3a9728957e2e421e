//! `Stream`: everything that belongs to one sequence, fed one frame at a time.
//!
//! The stream keeps the encoder tokens of frames a later window still needs (each frame is
//! encoded exactly once), the carried state, the camera head's key/value cache (the only thing
//! that grows: one entry per slot) and the frames not final yet, each with the caller's tag.
//! `push` returns the frames that became final, `finish` the rest; [`Stream::provisional`] gives
//! the frames whose first window has just run their pose from it, a window before they are final.
//! It knows nothing of files or formats.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use ndarray::{Array2, Array3, ArrayView2, ArrayView3, Axis};

use crate::engine::camera_cache::{CacheDtype, CameraCache};
use crate::engine::finite::Site;
use crate::engine::frame::{FrameResult, Pose, Slot};
use crate::engine::geometry::relative_to;
use crate::engine::graphs::GraphKind;
use crate::engine::graphs::Graphs;
use crate::engine::merge::PendingFrame;
use crate::engine::schedule::{Schedule, Window};
use crate::engine::snapshot::{Counters, SavedStream, Snapshot};
use crate::{Error, Result};

/// The per-model constants a stream needs (from the manifest).
#[derive(Clone, Debug)]
pub struct StreamSpec {
    pub window: usize,
    pub stride: usize,
    pub patch_size: usize,
    /// Camera-head cache entry per slot: (layers = iterations × blocks, heads, head_dim).
    pub cache_layers: usize,
    pub cache_heads: usize,
    pub cache_head_dim: usize,
    /// What the camera head reads its cache in (float16 for a `half-cache` model directory).
    pub cache_dtype: CacheDtype,
    /// (state_size, dec_dim): the state before the first window.
    pub initial_state: Array2<f32>,
}

impl StreamSpec {
    /// Bytes the camera cache grows by per slot (keys and values).
    pub fn cache_bytes_per_slot(&self) -> usize {
        2 * self.cache_layers * self.cache_heads * self.cache_head_dim * self.cache_dtype.size()
    }
}

/// Counters of one stream, for reports and tests.
#[derive(Clone, Debug, Default)]
pub struct StreamStats {
    pub frames_pushed: usize,
    pub frames_encoded: usize,
    pub windows: usize,
    pub frames_emitted: usize,
    /// Wall time of the stream's own work outside the graph calls (stacking, caching, merge).
    pub orchestration: Duration,
    pub merge: Duration,
}

/// A frame's pose from the first window it is in, before the frame is final (see
/// [`Stream::provisional`]); upstream's first prediction of a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Provisional<'a, T> {
    /// Position of the frame in the input sequence (0-based).
    pub index: usize,
    /// Camera-to-world pose relative to frame 0, anchored exactly as a final pose is: the
    /// camera head's output for the frame in `slot`, re-anchored to frame 0's raw pose.
    pub pose: Pose,
    /// The slot that gave it, in the window run last (for a frame of a window's last
    /// positions).
    pub slot: Slot,
    /// What the caller pushed with the frame.
    pub tag: &'a T,
}

/// One sequence, fed one frame at a time; `T` is what the caller pushes with each frame and
/// gets back in its [`FrameResult`] (a name, the pixels, a timestamp; `()` for nothing).
pub struct Stream<'g, G: Graphs + ?Sized, T = ()> {
    graphs: &'g G,
    spec: &'g StreamSpec,
    schedule: Schedule,
    /// (height, width) of the sequence, fixed by the first frame.
    shape: Option<(usize, usize)>,
    /// Frames pushed but not encoded yet (encoded in one batch when their window runs).
    images: BTreeMap<usize, Array3<f32>>,
    /// Encoder tokens (rows, cols, enc_dim) of frames a later window still needs.
    tokens: BTreeMap<usize, Array3<f32>>,
    state: Array2<f32>,
    /// The camera head's keys/values of every earlier window, read in place by the graph.
    cache: CameraCache,
    /// Frames not final yet: their slots so far, and their tags.
    pending: BTreeMap<usize, (PendingFrame, T)>,
    anchor: Option<Pose>,
    next_emit: usize,
    finished: bool,
    /// Whether the point head runs (see [`Stream::poses_only`]).
    points: bool,
    stats: StreamStats,
}

impl<'g, G: Graphs + ?Sized, T> Stream<'g, G, T> {
    pub fn new(graphs: &'g G, spec: &'g StreamSpec) -> Result<Stream<'g, G, T>> {
        Ok(Stream {
            graphs,
            spec,
            schedule: Schedule::new(spec.window, spec.stride)?,
            shape: None,
            images: BTreeMap::new(),
            tokens: BTreeMap::new(),
            state: spec.initial_state.clone(),
            cache: CameraCache::with_dtype(
                spec.cache_layers,
                spec.cache_heads,
                spec.cache_head_dim,
                spec.cache_dtype,
            ),
            pending: BTreeMap::new(),
            anchor: None,
            next_emit: 0,
            finished: false,
            points: true,
            stats: StreamStats::default(),
        })
    }

    /// A stream that does not run the point head, for callers that want only the trajectory:
    /// it saves the point head's time (about a tenth of a full-size fp32 frame). Frames come
    /// out with their poses and empty (0 × 0) point and confidence maps, and so without what
    /// is estimated from a point map (intrinsics); their point slot is then the earliest.
    pub fn poses_only(mut self) -> Self {
        self.points = false;
        self
    }

    /// (height, width) of the sequence's model images, fixed by the first frame; None before it.
    pub fn shape(&self) -> Option<(usize, usize)> {
        self.shape
    }

    pub fn stats(&self) -> &StreamStats {
        &self.stats
    }

    /// Slots in the camera cache (4 per window run).
    pub fn cache_slots(&self) -> usize {
        self.cache.len()
    }

    /// Bytes held by the camera cache (allocated: valid slots and padding).
    pub fn cache_bytes(&self) -> usize {
        self.cache.bytes()
    }

    /// The camera cache (for tests and diagnostics).
    pub fn camera_cache(&self) -> &CameraCache {
        &self.cache
    }

    /// Adds the next frame: a normalised (3, H, W) image, and the `tag` its result comes back
    /// with. Returns the frames that became final.
    ///
    /// Every frame must have the first frame's size, a multiple of the patch size.
    pub fn push(&mut self, image: ArrayView3<'_, f32>, tag: T) -> Result<Vec<FrameResult<T>>> {
        if self.finished {
            return Err(Error::Invalid("push after finish".into()));
        }
        let index = self.stats.frames_pushed;
        let (c, h, w) = image.dim();
        let p = self.spec.patch_size;
        if c != 3 || h == 0 || w == 0 || h % p != 0 || w % p != 0 {
            return Err(Error::Frame {
                index,
                reason: format!(
                    "image tensor is {c}x{h}x{w}; expected 3xHxW with H, W multiples of {p}"
                ),
            });
        }
        match self.shape {
            None => self.shape = Some((h, w)),
            Some((h0, w0)) if (h0, w0) != (h, w) => {
                return Err(Error::Frame {
                    index,
                    reason: format!(
                        "image is {w}x{h}; this sequence is {w0}x{h0} (set by frame 0)"
                    ),
                });
            }
            Some(_) => {}
        }
        self.images.insert(index, image.to_owned());
        self.pending.insert(index, (PendingFrame::new(), tag));
        self.stats.frames_pushed += 1;
        match self.schedule.on_arrival(self.stats.frames_pushed) {
            Some(window) => self.run_window(&window, None),
            None => Ok(Vec::new()),
        }
    }

    /// The frames the window run last gave their first slot and that are not final: each with
    /// that window's pose for it. The pose a frame ends with comes from its newest window, a
    /// window later (or this one, for the last frames of a sequence that ends where no padded
    /// window follows); this one is there as soon as its first window ran, for a caller that
    /// shows a pose before the frame is final.
    ///
    /// The list describes the stream as it is: it holds the same frames until the next window
    /// runs, so a caller takes it after a [`Stream::push`] that ran a window (`stats().windows`
    /// grew). Empty before the first window and after [`Stream::finish`] (every frame is final
    /// then). Frames that only one window has, frame 0 and 1 of window 0 with upstream's
    /// schedule, are final at once and never in it.
    pub fn provisional(&self) -> Vec<Provisional<'_, T>> {
        let (Some(anchor), Some(last)) = (self.anchor, self.stats.windows.checked_sub(1)) else {
            return Vec::new();
        };
        self.pending
            .iter()
            .filter_map(|(&index, (pending, tag))| {
                let first = pending.slots().first()?;
                if first.window != last {
                    return None;
                }
                Some(Provisional {
                    index,
                    pose: relative_to(&anchor, &pending.pose()?),
                    slot: pending.pose_slot()?,
                    tag,
                })
            })
            .collect()
    }

    /// Ends the sequence: runs the padded windows left and returns every frame not yet final.
    pub fn finish(&mut self) -> Result<Vec<FrameResult<T>>> {
        if self.finished {
            return Ok(Vec::new());
        }
        self.finished = true;
        let n = self.stats.frames_pushed;
        let mut out = Vec::new();
        for window in self.schedule.on_finish(n, self.stats.windows)? {
            out.extend(self.run_window(&window, Some(n))?);
        }
        out.extend(self.emit_upto(n)?);
        Ok(out)
    }

    /// Encodes, in one batch, the frames of `window` that no earlier window had.
    fn encode_new(&mut self, window: &Window) -> Result<Duration> {
        let mut fresh: Vec<usize> = window.frames.clone();
        fresh.dedup(); // padded copies of the last frame are adjacent
        fresh.retain(|f| !self.tokens.contains_key(f));
        if fresh.is_empty() {
            return Ok(Duration::ZERO);
        }
        let views: Vec<ArrayView3<f32>> = fresh
            .iter()
            .map(|f| {
                self.images
                    .get(f)
                    .map(|a| a.view())
                    .ok_or_else(|| missing(*f, "image"))
            })
            .collect::<Result<_>>()?;
        let batch = ndarray::stack(Axis(0), &views).map_err(|e| Error::Internal(e.to_string()))?;
        let t = Instant::now();
        let encoded = self.graphs.encode(batch.view())?;
        let elapsed = t.elapsed();
        if encoded.shape()[0] != fresh.len() {
            return Err(Error::Graph {
                graph: "encoder".into(),
                reason: format!("{} frames in, {} out", fresh.len(), encoded.shape()[0]),
            });
        }
        let site = Site {
            graph: GraphKind::Encoder,
            window: window.index,
            frames: &fresh,
        };
        site.check("tokens", encoded.view().into_dyn(), true)?;
        for (i, f) in fresh.iter().enumerate() {
            self.tokens
                .insert(*f, encoded.index_axis(Axis(0), i).to_owned());
            self.images.remove(f);
        }
        self.stats.frames_encoded += fresh.len();
        Ok(elapsed)
    }

    fn run_window(
        &mut self,
        window: &Window,
        n_known: Option<usize>,
    ) -> Result<Vec<FrameResult<T>>> {
        let start = Instant::now();
        let mut in_graphs = self.encode_new(window)?;
        let views: Vec<ArrayView3<f32>> = window
            .frames
            .iter()
            .map(|f| {
                self.tokens
                    .get(f)
                    .map(|a| a.view())
                    .ok_or_else(|| missing(*f, "tokens"))
            })
            .collect::<Result<_>>()?;
        let tokens = ndarray::stack(Axis(0), &views).map_err(|e| Error::Internal(e.to_string()))?;

        // Each graph's outputs are checked before anything reads them, so that the error names
        // the first graph at fault.
        let site = |graph| Site {
            graph,
            window: window.index,
            frames: &window.frames,
        };
        // The checks count as orchestration, not as graph time.
        let t = Instant::now();
        let dec = self.graphs.decode(tokens.view(), self.state.view())?;
        in_graphs += t.elapsed();
        let decoder = site(GraphKind::DecoderStep);
        decoder.check("state_out", dec.state.view().into_dyn(), false)?;
        decoder.check("feat_final", dec.feat_final.view().into_dyn(), true)?;
        decoder.check("feat_global", dec.feat_global.view().into_dyn(), true)?;
        decoder.check("camera", dec.camera.view().into_dyn(), true)?;
        let pts = if self.points {
            let t = Instant::now();
            let pts = self
                .graphs
                .point_head(dec.feat_global.view(), dec.feat_final.view())?;
            in_graphs += t.elapsed();
            site(GraphKind::PointHead).check("points", pts.points.view().into_dyn(), true)?;
            site(GraphKind::PointHead).check("conf", pts.conf.view().into_dyn(), true)?;
            Some(pts)
        } else {
            None
        };
        let t = Instant::now();
        let cam = self.graphs.camera_head(dec.camera.view(), &self.cache)?;
        in_graphs += t.elapsed();
        let camera = site(GraphKind::CameraHead);
        camera.check("poses", cam.poses.view().into_dyn(), true)?;
        // Keys and values are (layers, heads, window, head_dim): no per-frame leading axis.
        camera.check("present_keys", cam.keys.view().into_dyn(), false)?;
        camera.check("present_values", cam.values.view().into_dyn(), false)?;

        let (w, s) = (self.spec.window, self.spec);
        let kv = (s.cache_layers, s.cache_heads, w, s.cache_head_dim);
        if cam.keys.dim() != kv || cam.values.dim() != kv || cam.poses.dim() != (w, 7) {
            return Err(Error::Graph {
                graph: "camera_head".into(),
                reason: format!(
                    "outputs {:?} {:?} {:?} do not fit the manifest",
                    cam.poses.dim(),
                    cam.keys.dim(),
                    cam.values.dim()
                ),
            });
        }
        // The state is replaced once per window; the cache grows by this window's slots.
        self.state = dec.state;
        self.cache.append(cam.keys.view(), cam.values.view())?;

        let merge_start = Instant::now();
        for (frame, slot) in window.slots() {
            let j = slot.position;
            let row: Vec<f32> = cam.poses.row(j).to_vec();
            let pose = Pose::from_slice(&row);
            let (points, conf) = match &pts {
                Some(p) => (
                    p.points.index_axis(Axis(0), j).to_owned(),
                    p.conf.index_axis(Axis(0), j).to_owned(),
                ),
                None => (Array3::zeros((0, 0, 3)), Array2::zeros((0, 0))),
            };
            self.pending
                .get_mut(&frame)
                .ok_or_else(|| missing(frame, "pending slot list"))?
                .0
                .add(slot, points, conf, pose)?;
        }
        if window.index == 0 {
            // Frame 0 appears only in window 0: its raw pose is the anchor of every pose.
            self.anchor = self.pending.get(&0).and_then(|(p, _)| p.pose());
        }
        self.stats.windows += 1;
        let next_start = (window.index + 1) * self.spec.stride;
        self.tokens.retain(|f, _| *f >= next_start);
        let upto = match n_known {
            Some(n) => self.schedule.final_after(window.index, Some(n)).end,
            None => next_start,
        };
        let out = self.emit_upto(upto)?;
        self.stats.merge += merge_start.elapsed();
        self.stats.orchestration += start.elapsed().saturating_sub(in_graphs);
        Ok(out)
    }

    fn emit_upto(&mut self, upto: usize) -> Result<Vec<FrameResult<T>>> {
        let mut out = Vec::new();
        let Some(anchor) = self.anchor else {
            return Ok(out);
        };
        while self.next_emit < upto.min(self.stats.frames_pushed) {
            let f = self.next_emit;
            let (pending, tag) = self
                .pending
                .remove(&f)
                .ok_or_else(|| missing(f, "pending slot list"))?;
            out.push(pending.finish(f, &anchor, tag)?);
            self.next_emit += 1;
            self.stats.frames_emitted += 1;
        }
        Ok(out)
    }
}

/// Saving and restoring the carried state (see [`crate::engine::snapshot`]).
impl<'g, G: Graphs + ?Sized, T> Stream<'g, G, T> {
    /// The stream's carried state, borrowed: what [`Stream::restore`] needs to go on exactly
    /// as this stream would from here. Between any two calls, before [`Stream::finish`].
    pub fn snapshot(&self) -> Result<Snapshot<'_, T>> {
        if self.finished {
            return Err(Error::Invalid("snapshot of a finished stream".into()));
        }
        Ok(Snapshot {
            counters: Counters {
                frames_pushed: self.stats.frames_pushed,
                frames_encoded: self.stats.frames_encoded,
                windows: self.stats.windows,
                frames_emitted: self.next_emit,
            },
            shape: self.shape,
            points: self.points,
            state: self.state.view(),
            images: self.images.iter().map(|(f, a)| (*f, a.view())).collect(),
            tokens: self.tokens.iter().map(|(f, a)| (*f, a.view())).collect(),
            cache: &self.cache,
            pending: self.pending.iter().map(|(f, (p, t))| (*f, p, t)).collect(),
            anchor: self.anchor,
        })
    }

    /// A stream that goes on from a saved one: the next frame pushed is frame
    /// `frames_pushed` of the saved sequence. Refused, naming what does not fit, when the saved
    /// state is not one this model's stream can be in (another model's sizes, a cache short of
    /// its slots, counters off the schedule, frames missing).
    pub fn restore(
        graphs: &'g G,
        spec: &'g StreamSpec,
        saved: SavedStream<T>,
    ) -> Result<Stream<'g, G, T>> {
        let mut s = Stream::new(graphs, spec)?;
        let bad = |reason: String| Error::Invalid(format!("saved stream: {reason}"));
        let c = saved.counters;
        if saved.state.dim() != spec.initial_state.dim() {
            return Err(bad(format!(
                "state tokens {:?}; this model's are {:?}",
                saved.state.dim(),
                spec.initial_state.dim()
            )));
        }
        let cache = &saved.cache;
        let want = (spec.cache_layers, spec.cache_heads, spec.cache_head_dim);
        let got = (cache.layers(), cache.heads(), cache.head_dim());
        if got != want || cache.dtype() != spec.cache_dtype {
            return Err(bad(format!(
                "camera cache of (layers, heads, head_dim) {got:?} in {}; this model's is \
                 {want:?} in {}",
                cache.dtype().name(),
                spec.cache_dtype.name()
            )));
        }
        if cache.len() != saved.cache_len || saved.cache_len != c.windows * spec.window {
            return Err(bad(format!(
                "camera cache has {} slots of {} saved, for {} windows of {}",
                cache.len(),
                saved.cache_len,
                c.windows,
                spec.window
            )));
        }
        if s.schedule.on_finish(c.frames_pushed, c.windows).is_err()
            || c.frames_emitted > c.frames_pushed
            || c.frames_encoded > c.frames_pushed
        {
            return Err(bad(format!(
                "{} windows, {} frames pushed, {} encoded and {} final is no place in the \
                 schedule",
                c.windows, c.frames_pushed, c.frames_encoded, c.frames_emitted
            )));
        }
        let pending: Vec<usize> = saved.pending.iter().map(|(f, _, _)| *f).collect();
        if pending != (c.frames_emitted..c.frames_pushed).collect::<Vec<_>>() {
            return Err(bad(format!(
                "frames {pending:?} pending; expected {}..{}",
                c.frames_emitted, c.frames_pushed
            )));
        }
        if saved.shape.is_some() != (c.frames_pushed > 0)
            || saved.anchor.is_some() != (c.windows > 0)
        {
            return Err(bad(
                "the sequence's size or anchor does not fit its counters".into(),
            ));
        }
        let (h, w) = saved.shape.unwrap_or((0, 0));
        let p = spec.patch_size;
        for (f, a) in &saved.images {
            if *f >= c.frames_pushed || a.dim() != (3, h, w) {
                return Err(bad(format!("image of frame {f} is {:?}", a.dim())));
            }
        }
        for (f, a) in &saved.tokens {
            if *f >= c.frames_pushed || (a.dim().0, a.dim().1) != (h / p, w / p) {
                return Err(bad(format!("tokens of frame {f} are {:?}", a.dim())));
            }
        }
        s.shape = saved.shape;
        s.points = saved.points;
        s.state = saved.state;
        s.images = saved.images.into_iter().collect();
        s.tokens = saved.tokens.into_iter().collect();
        s.cache = saved.cache;
        s.pending = saved
            .pending
            .into_iter()
            .map(|(f, p, t)| (f, (p, t)))
            .collect();
        s.anchor = saved.anchor;
        s.next_emit = c.frames_emitted;
        s.stats = StreamStats {
            frames_pushed: c.frames_pushed,
            frames_encoded: c.frames_encoded,
            windows: c.windows,
            frames_emitted: c.frames_emitted,
            ..StreamStats::default()
        };
        Ok(s)
    }
}

fn missing(frame: usize, what: &str) -> Error {
    Error::Internal(format!("frame {frame}: {what} missing"))
}

/// A view of the carried state (for tests and diagnostics).
impl<G: Graphs + ?Sized, T> Stream<'_, G, T> {
    pub fn state(&self) -> ArrayView2<'_, f32> {
        self.state.view()
    }

    /// Frames whose tokens are held for a later window.
    pub fn cached_token_frames(&self) -> Vec<usize> {
        self.tokens.keys().copied().collect()
    }

    pub fn pending_frames(&self) -> usize {
        self.pending.len()
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Mutex;

    use ndarray::{Array4, ArrayView4};

    use super::*;
    use crate::engine::graphs::{CameraOut, DecoderOut, PointsOut};
    use crate::engine::snapshot::SavedStream;

    const P: usize = 16;

    /// Graphs that carry each frame's index from its image to its camera token, and give every
    /// (window, position) its own pose, rotation included; the camera head's outputs are kept.
    #[derive(Default)]
    struct Fake {
        poses: Mutex<Vec<Array2<f32>>>,
    }

    impl Graphs for Fake {
        fn encode(&self, images: ArrayView4<'_, f32>) -> Result<Array4<f32>> {
            let n = images.shape()[0];
            Ok(Array4::from_shape_fn((n, 1, 1, 1), |(i, ..)| {
                images[[i, 0, 0, 0]]
            }))
        }

        fn decode(
            &self,
            tokens: ArrayView4<'_, f32>,
            state: ArrayView2<'_, f32>,
        ) -> Result<DecoderOut> {
            let w = tokens.shape()[0];
            let feat = Array4::from_shape_fn((w, 1, 1, 1), |(j, ..)| tokens[[j, 0, 0, 0]]);
            Ok(DecoderOut {
                state: state.to_owned() + 1.0,
                feat_final: feat.clone(),
                feat_global: feat,
                camera: Array2::from_shape_fn((w, 2), |(j, c)| {
                    if c == 0 {
                        tokens[[j, 0, 0, 0]]
                    } else {
                        state[[0, 0]]
                    }
                }),
            })
        }

        fn point_head(
            &self,
            fg: ArrayView4<'_, f32>,
            _ff: ArrayView4<'_, f32>,
        ) -> Result<PointsOut> {
            let f = fg.shape()[0];
            Ok(PointsOut {
                points: Array4::from_elem((f, P, P, 3), 1.0),
                conf: ndarray::Array3::from_shape_fn((f, P, P), |(j, ..)| 1.0 + fg[[j, 0, 0, 0]]),
            })
        }

        fn camera_head(
            &self,
            camera: ArrayView2<'_, f32>,
            _cache: &CameraCache,
        ) -> Result<CameraOut> {
            let w = camera.nrows();
            // A pose that differs with the frame, the window and the position.
            let poses = Array2::from_shape_fn((w, 7), |(j, c)| {
                let (f, t) = (camera[[j, 0]], camera[[j, 1]]);
                let x = f * 0.37 + t * 0.11 + j as f32 * 0.05 + c as f32 * 0.29;
                if c == 6 { 1.0 + 0.5 * x.cos() } else { x.sin() }
            });
            self.poses.lock().unwrap().push(poses.clone());
            Ok(CameraOut {
                poses,
                keys: Array4::zeros((1, 1, w, 2)),
                values: Array4::zeros((1, 1, w, 2)),
            })
        }
    }

    fn spec() -> StreamSpec {
        StreamSpec {
            window: 4,
            stride: 2,
            patch_size: P,
            cache_layers: 1,
            cache_heads: 1,
            cache_head_dim: 2,
            cache_dtype: CacheDtype::default(),
            initial_state: Array2::zeros((1, 2)),
        }
    }

    fn image(i: usize) -> Array3<f32> {
        Array3::from_elem((3, P, P), i as f32)
    }

    /// The camera head's raw pose for window `t`, position `j`.
    fn raw(fake: &Fake, t: usize, j: usize) -> Pose {
        Pose::from_slice(&fake.poses.lock().unwrap()[t].row(j).to_vec())
    }

    /// What `provisional` lists, owned.
    fn listed(s: &Stream<'_, Fake, String>) -> Vec<(usize, Pose, Slot, String)> {
        s.provisional()
            .into_iter()
            .map(|p| (p.index, p.pose, p.slot, p.tag.clone()))
            .collect()
    }

    /// Each frame is provisional once, right after its first window, with that window's camera
    /// head output for it re-anchored to frame 0, bit for bit; frames in their second window,
    /// and frames 0 and 1 (final after window 0, their only one), never are; a final pose is its
    /// last window's.
    #[test]
    fn a_provisional_pose_is_the_first_windows_anchored() {
        let (fake, spec) = (Fake::default(), spec());
        for n in [1, 3, 4, 5, 8, 9] {
            fake.poses.lock().unwrap().clear();
            let mut s: Stream<'_, Fake, String> = Stream::new(&fake, &spec).unwrap();
            let mut seen: Vec<(usize, Pose, Slot)> = Vec::new();
            let mut finals = Vec::new();
            for i in 0..n {
                let windows = s.stats().windows;
                finals.extend(s.push(image(i).view(), format!("f{i}")).unwrap());
                if s.stats().windows == windows {
                    continue;
                }
                let t = s.stats().windows - 1;
                let anchor = raw(&fake, 0, 0);
                let got = listed(&s);
                // Window t holds frames 2t..2t+4; the last two are new to it.
                let want: Vec<usize> = (2 * t + 2..2 * t + 4).collect();
                assert_eq!(
                    got.iter().map(|g| g.0).collect::<Vec<_>>(),
                    want,
                    "n {n}, window {t}"
                );
                for (index, pose, slot, tag) in got {
                    let j = index - 2 * t;
                    assert_eq!(
                        slot,
                        Slot {
                            window: t,
                            position: j
                        }
                    );
                    assert_eq!(pose, relative_to(&anchor, &raw(&fake, t, j)));
                    assert_eq!(tag, format!("f{index}"));
                    assert!(!finals.iter().any(|f| f.index == index));
                    assert!(!seen.iter().any(|p| p.0 == index), "frame {index} twice");
                    seen.push((index, pose, slot));
                }
            }
            finals.extend(s.finish().unwrap());
            assert!(
                s.provisional().is_empty(),
                "nothing is provisional after finish"
            );
            assert_eq!(finals.len(), n);
            assert!(
                seen.iter().all(|p| p.0 >= 2),
                "frames 0 and 1 are never provisional"
            );
            // Frame 0's newest slot is the anchor (its last padded copy for n < 4).
            let a = finals[0].pose_slot;
            let anchor = raw(&fake, a.window, a.position);
            for f in &finals {
                let last = f.pose_slot;
                assert_eq!(
                    f.pose,
                    relative_to(&anchor, &raw(&fake, last.window, last.position))
                );
                // A later window gives the final pose, except where none comes: with n a
                // multiple of the stride no padded window follows, and the last two frames end
                // with the pose of their one window, their provisional pose.
                if let Some((_, pose, slot)) = seen.iter().find(|p| p.0 == f.index) {
                    if n % 2 == 0 && f.index + 2 >= n {
                        assert_eq!((last, f.pose), (*slot, *pose), "n {n}, frame {}", f.index);
                    } else {
                        assert!(last.window > slot.window, "n {n}, frame {}", f.index);
                        assert_ne!(*pose, f.pose);
                    }
                }
            }
        }
    }

    #[test]
    fn nothing_is_provisional_before_the_first_window() {
        let (fake, spec) = (Fake::default(), spec());
        let mut s: Stream<'_, Fake, String> = Stream::new(&fake, &spec).unwrap();
        for i in 0..3 {
            assert!(s.push(image(i).view(), String::new()).unwrap().is_empty());
            assert!(s.provisional().is_empty());
        }
    }

    /// A stream restored from its snapshot lists the same provisional frames, and goes on to the
    /// same ones.
    #[test]
    fn a_restored_stream_lists_the_same_provisional_frames() {
        let spec = spec();
        for cut in [4, 5, 6, 7] {
            let fake = Fake::default();
            let mut s: Stream<'_, Fake, String> = Stream::new(&fake, &spec).unwrap();
            for i in 0..cut {
                s.push(image(i).view(), format!("f{i}")).unwrap();
            }
            let snap = s.snapshot().unwrap();
            let bytes = snap.encode(|t, w| w.str(t));
            let cache = snap.cache_slots(0, snap.cache_len());
            let slots = snap.cache_len();
            drop(snap);
            let mut saved = SavedStream::decode(&bytes, |r| r.string()).unwrap();
            saved.append_cache(slots, &cache).unwrap();
            let other = Fake::default();
            *other.poses.lock().unwrap() = fake.poses.lock().unwrap().clone();
            let mut r = Stream::restore(&other, &spec, saved).unwrap();
            assert_eq!(listed(&r), listed(&s), "cut {cut}");
            for i in cut..cut + 4 {
                s.push(image(i).view(), format!("f{i}")).unwrap();
                r.push(image(i).view(), format!("f{i}")).unwrap();
                assert_eq!(listed(&r), listed(&s), "cut {cut}, frame {i}");
            }
        }
    }
}
