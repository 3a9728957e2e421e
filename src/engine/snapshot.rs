//! A stream's carried state as bytes, and back: what a run that can be resumed saves between
//! windows ([`crate::Stream::snapshot`], [`crate::Stream::restore`]).
//!
//! Between two calls a stream is fully described by: its counters (frames pushed, encoded and
//! emitted, windows run — which is also its place in the [`super::schedule`]), the sequence's
//! model size, the carried state tokens, the images not encoded yet and the encoder tokens a
//! later window still needs, the camera head's key/value cache, the frames not final yet (the
//! slots each has seen, its kept point map, confidence and pose) with their tags, and the anchor
//! (frame 0's raw pose). A [`Snapshot`] borrows all of it from the stream; [`Snapshot::encode`]
//! writes it as versioned little-endian bytes, every float bit for bit, so that a restored stream
//! goes on exactly as the saved one would have.
//!
//! The cache is the one part that grows with the sequence (4 slots a window), and it only ever
//! grows at its end: it is not in [`Snapshot::encode`]'s bytes, but read out in slot ranges
//! ([`Snapshot::cache_slots`]), so that a caller saving every few windows writes only the slots
//! added since its last save. [`SavedStream::decode`] reads the rest back, then
//! [`SavedStream::append_cache`] the cache's slot ranges in order, and
//! [`crate::Stream::restore`] checks that all of it fits the model and itself.
//!
//! The caller's tag of each pending frame goes through the caller's own codec
//! ([`ByteWriter`], [`ByteReader`]). Nothing here knows of files.

use ndarray::{Array, Array2, Array3, ArrayView, ArrayView2, ArrayView3, Dimension, IxDyn};

use crate::engine::camera_cache::{CacheDtype, CameraCache};
use crate::engine::frame::{Pose, Slot};
use crate::engine::merge::{Candidate, Kept, PendingFrame};
use crate::{Error, Result};

/// The version of [`Snapshot::encode`]'s layout; a different one is refused by
/// [`SavedStream::decode`].
pub const SNAPSHOT_VERSION: u32 = 1;

const MAGIC: &[u8; 8] = b"W3RSTRM\0";

/// A stream's counters: how far it is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    pub frames_pushed: usize,
    pub frames_encoded: usize,
    /// Windows run; with `frames_pushed` the stream's place in the schedule.
    pub windows: usize,
    /// Frames handed back final, which are frames `0..frames_emitted`.
    pub frames_emitted: usize,
}

/// A stream's carried state, borrowed from it between two calls ([`crate::Stream::snapshot`]).
pub struct Snapshot<'s, T> {
    pub(super) counters: Counters,
    pub(super) shape: Option<(usize, usize)>,
    pub(super) points: bool,
    pub(super) state: ArrayView2<'s, f32>,
    pub(super) images: Vec<(usize, ArrayView3<'s, f32>)>,
    pub(super) tokens: Vec<(usize, ArrayView3<'s, f32>)>,
    pub(super) cache: &'s CameraCache,
    pub(super) pending: Vec<(usize, &'s PendingFrame, &'s T)>,
    pub(super) anchor: Option<Pose>,
}

impl<T> Snapshot<'_, T> {
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Valid slots of the camera cache (4 per window run).
    pub fn cache_len(&self) -> usize {
        self.cache.len()
    }

    /// The cache's slots `from..to` as bytes, for [`SavedStream::append_cache`] (see
    /// [`CameraCache::slot_bytes`]). Panics past `cache_len()`.
    pub fn cache_slots(&self, from: usize, to: usize) -> Vec<u8> {
        self.cache.slot_bytes(from, to)
    }

    /// Everything but the cache's slots, as bytes; each pending frame's tag written by `tag`.
    pub fn encode(&self, mut tag: impl FnMut(&T, &mut ByteWriter)) -> Vec<u8> {
        let mut w = ByteWriter::default();
        w.bytes(MAGIC);
        w.u32(SNAPSHOT_VERSION);
        let c = self.counters;
        for v in [
            c.frames_pushed,
            c.frames_encoded,
            c.windows,
            c.frames_emitted,
        ] {
            w.usize(v);
        }
        w.bool(self.points);
        w.bool(self.shape.is_some());
        let (h, wd) = self.shape.unwrap_or((0, 0));
        w.usize(h);
        w.usize(wd);
        w.f32_array(&self.state);
        for maps in [&self.images, &self.tokens] {
            w.usize(maps.len());
            for (f, a) in maps {
                w.usize(*f);
                w.f32_array(a);
            }
        }
        let cache = self.cache;
        for v in [cache.layers(), cache.heads(), cache.head_dim()] {
            w.usize(v);
        }
        w.str(cache.dtype().name());
        w.usize(cache.len());
        w.usize(cache.capacity());
        w.bool(self.anchor.is_some());
        w.pose(&self.anchor.unwrap_or(Pose::IDENTITY));
        w.usize(self.pending.len());
        for (f, p, t) in &self.pending {
            w.usize(*f);
            w.usize(p.seen.len());
            for s in &p.seen {
                w.slot(s);
            }
            w.bool(p.kept.is_some());
            if let Some(k) = &p.kept {
                w.slot(&k.best.slot);
                w.f64(k.best.conf_sum);
                w.f32_array(&k.best.points.view());
                w.f32_array(&k.best.conf.view());
                w.slot(&k.pose_slot);
                w.pose(&k.pose);
            }
            tag(t, &mut w);
        }
        w.into_inner()
    }
}

/// A stream's carried state read back from [`Snapshot::encode`]'s bytes and the cache's slots,
/// for [`crate::Stream::restore`].
pub struct SavedStream<T> {
    pub(super) counters: Counters,
    pub(super) shape: Option<(usize, usize)>,
    pub(super) points: bool,
    pub(super) state: Array2<f32>,
    pub(super) images: Vec<(usize, Array3<f32>)>,
    pub(super) tokens: Vec<(usize, Array3<f32>)>,
    pub(super) cache: CameraCache,
    /// The cache's slots at the snapshot (those appended must come to this).
    pub(super) cache_len: usize,
    pub(super) pending: Vec<(usize, PendingFrame, T)>,
    pub(super) anchor: Option<Pose>,
}

impl<T> SavedStream<T> {
    /// Reads what [`Snapshot::encode`] wrote, each pending frame's tag by `tag`; the cache comes
    /// empty, with the saved capacity, for [`SavedStream::append_cache`]. Bytes of another
    /// layout version, cut short, or with anything after the end are refused.
    pub fn decode(
        bytes: &[u8],
        mut tag: impl FnMut(&mut ByteReader<'_>) -> Result<T>,
    ) -> Result<SavedStream<T>> {
        let mut r = ByteReader::new(bytes, "saved stream");
        if r.take(MAGIC.len())? != MAGIC {
            return Err(r.bad("not a saved stream (wrong magic bytes)"));
        }
        let version = r.u32()?;
        if version != SNAPSHOT_VERSION {
            return Err(r.bad(&format!(
                "layout version {version}; this build reads version {SNAPSHOT_VERSION}"
            )));
        }
        let counters = Counters {
            frames_pushed: r.usize()?,
            frames_encoded: r.usize()?,
            windows: r.usize()?,
            frames_emitted: r.usize()?,
        };
        let points = r.bool()?;
        let has_shape = r.bool()?;
        let shape = (r.usize()?, r.usize()?);
        let shape = has_shape.then_some(shape);
        let state = r.f32_array::<ndarray::Ix2>()?;
        let mut maps = [Vec::new(), Vec::new()];
        for m in &mut maps {
            for _ in 0..r.count()? {
                let f = r.usize()?;
                m.push((f, r.f32_array::<ndarray::Ix3>()?));
            }
        }
        let [images, tokens] = maps;
        let (layers, heads, head_dim) = (r.usize()?, r.usize()?, r.usize()?);
        let dtype = r.string()?;
        let dtype = CacheDtype::from_manifest(&dtype)
            .ok_or_else(|| r.bad(&format!("camera cache dtype {dtype:?}")))?;
        let cache_len = r.usize()?;
        let capacity = r.usize()?;
        if capacity < cache_len {
            return Err(r.bad("camera cache capacity below its length"));
        }
        let mut cache = CameraCache::with_dtype(layers, heads, head_dim, dtype);
        // The graph sees the capacity (its past_keys' length): the restored cache has the same.
        let bytes_per_slot = 2usize
            .saturating_mul(layers)
            .saturating_mul(heads)
            .saturating_mul(head_dim)
            .saturating_mul(dtype.size());
        if capacity.saturating_mul(bytes_per_slot) > isize::MAX as usize {
            return Err(r.bad("camera cache capacity overflows"));
        }
        cache.reserve(capacity)?;
        if cache.capacity() != capacity {
            return Err(r.bad(&format!(
                "camera cache capacity {capacity} is not one the cache grows to"
            )));
        }
        let has_anchor = r.bool()?;
        let anchor = r.pose()?;
        let anchor = has_anchor.then_some(anchor);
        let mut pending = Vec::new();
        for _ in 0..r.count()? {
            let f = r.usize()?;
            let mut seen = Vec::new();
            for _ in 0..r.count()? {
                seen.push(r.slot()?);
            }
            let kept = if r.bool()? {
                let slot = r.slot()?;
                let conf_sum = r.f64()?;
                let points = r.f32_array::<ndarray::Ix3>()?;
                let conf = r.f32_array::<ndarray::Ix2>()?;
                let pose_slot = r.slot()?;
                let pose = r.pose()?;
                Some(Kept {
                    best: Candidate {
                        slot,
                        points,
                        conf,
                        conf_sum,
                    },
                    pose_slot,
                    pose,
                })
            } else {
                None
            };
            let t = tag(&mut r)?;
            pending.push((f, PendingFrame { kept, seen }, t));
        }
        if !r.is_empty() {
            return Err(r.bad("bytes after the end"));
        }
        Ok(SavedStream {
            counters,
            shape,
            points,
            state,
            images,
            tokens,
            cache,
            cache_len,
            pending,
            anchor,
        })
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Slots the cache had at the snapshot.
    pub fn cache_len(&self) -> usize {
        self.cache_len
    }

    /// Slots appended so far.
    pub fn cache_restored(&self) -> usize {
        self.cache.len()
    }

    /// Appends the next `slots` slots of the cache from [`Snapshot::cache_slots`]' bytes.
    pub fn append_cache(&mut self, slots: usize, bytes: &[u8]) -> Result<()> {
        if self.cache.len() + slots > self.cache_len {
            return Err(Error::Invalid(format!(
                "saved stream: {} camera cache slots given for {} saved",
                self.cache.len() + slots,
                self.cache_len
            )));
        }
        self.cache.append_slot_bytes(slots, bytes)
    }
}

/// Little-endian bytes of a saved stream (and of its callers' records).
#[derive(Default)]
pub struct ByteWriter(Vec<u8>);

impl ByteWriter {
    pub fn into_inner(self) -> Vec<u8> {
        self.0
    }

    pub fn bytes(&mut self, b: &[u8]) {
        self.0.extend_from_slice(b);
    }

    pub fn u8(&mut self, v: u8) {
        self.0.push(v);
    }

    pub fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }

    pub fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }

    pub fn usize(&mut self, v: usize) {
        self.u64(v as u64);
    }

    pub fn bool(&mut self, v: bool) {
        self.u8(u8::from(v));
    }

    pub fn f32(&mut self, v: f32) {
        self.bytes(&v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.bytes(&v.to_le_bytes());
    }

    /// A length, then UTF-8.
    pub fn str(&mut self, s: &str) {
        self.usize(s.len());
        self.bytes(s.as_bytes());
    }

    /// A byte string: its length, then the bytes.
    pub fn blob(&mut self, b: &[u8]) {
        self.usize(b.len());
        self.bytes(b);
    }

    pub fn opt_u64(&mut self, v: Option<u64>) {
        self.bool(v.is_some());
        self.u64(v.unwrap_or(0));
    }

    pub fn opt_f64(&mut self, v: Option<f64>) {
        self.bool(v.is_some());
        self.f64(v.unwrap_or(0.0));
    }

    pub fn slot(&mut self, s: &Slot) {
        self.usize(s.window);
        self.usize(s.position);
    }

    pub fn pose(&mut self, p: &Pose) {
        for v in p.t.iter().chain(&p.q) {
            self.f32(*v);
        }
    }

    /// The number of axes, each axis' length, then the values in logical (row-major) order.
    pub fn f32_array<D: Dimension>(&mut self, a: &ArrayView<'_, f32, D>) {
        self.shape(a.shape());
        self.0.reserve(a.len() * 4);
        for v in a.iter() {
            self.f32(*v);
        }
    }

    /// As [`ByteWriter::f32_array`], of bytes.
    pub fn u8_array<D: Dimension>(&mut self, a: &ArrayView<'_, u8, D>) {
        self.shape(a.shape());
        match a.as_slice() {
            Some(s) => self.bytes(s),
            None => self.0.extend(a.iter()),
        }
    }

    fn shape(&mut self, shape: &[usize]) {
        self.usize(shape.len());
        for d in shape {
            self.usize(*d);
        }
    }
}

/// Reads what [`ByteWriter`] wrote; every read past the end is an error naming `what`.
pub struct ByteReader<'a> {
    bytes: &'a [u8],
    at: usize,
    what: &'a str,
}

impl<'a> ByteReader<'a> {
    pub fn new(bytes: &'a [u8], what: &'a str) -> ByteReader<'a> {
        ByteReader { bytes, at: 0, what }
    }

    /// An error naming what is read and where.
    pub fn bad(&self, reason: &str) -> Error {
        Error::Invalid(format!("{}: {reason} (at byte {})", self.what, self.at))
    }

    pub fn is_empty(&self) -> bool {
        self.at == self.bytes.len()
    }

    pub fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self
            .at
            .checked_add(n)
            .filter(|e| *e <= self.bytes.len())
            .ok_or_else(|| self.bad(&format!("cut short ({n} bytes wanted)")))?;
        let b = &self.bytes[self.at..end];
        self.at = end;
        Ok(b)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N]> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }

    pub fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }

    pub fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.array()?))
    }

    pub fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.array()?))
    }

    pub fn usize(&mut self) -> Result<usize> {
        let v = self.u64()?;
        usize::try_from(v).map_err(|_| self.bad(&format!("{v} does not fit this machine")))
    }

    /// A count of items that follow: at most one per remaining byte, so that a bad count is
    /// an error and not an allocation.
    pub fn count(&mut self) -> Result<usize> {
        let n = self.usize()?;
        if n > self.bytes.len() - self.at {
            return Err(self.bad(&format!("cut short: a count of {n} beyond the bytes left")));
        }
        Ok(n)
    }

    pub fn bool(&mut self) -> Result<bool> {
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            b => Err(self.bad(&format!("{b} is no boolean"))),
        }
    }

    pub fn f32(&mut self) -> Result<f32> {
        Ok(f32::from_le_bytes(self.array()?))
    }

    pub fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.array()?))
    }

    pub fn string(&mut self) -> Result<String> {
        let n = self.count()?;
        let b = self.take(n)?;
        String::from_utf8(b.to_vec()).map_err(|_| self.bad("a string that is not UTF-8"))
    }

    pub fn blob(&mut self) -> Result<&'a [u8]> {
        let n = self.count()?;
        self.take(n)
    }

    pub fn opt_u64(&mut self) -> Result<Option<u64>> {
        let some = self.bool()?;
        let v = self.u64()?;
        Ok(some.then_some(v))
    }

    pub fn opt_f64(&mut self) -> Result<Option<f64>> {
        let some = self.bool()?;
        let v = self.f64()?;
        Ok(some.then_some(v))
    }

    pub fn slot(&mut self) -> Result<Slot> {
        Ok(Slot {
            window: self.usize()?,
            position: self.usize()?,
        })
    }

    pub fn pose(&mut self) -> Result<Pose> {
        let mut v = [0f32; 7];
        for x in &mut v {
            *x = self.f32()?;
        }
        Ok(Pose::from_slice(&v))
    }

    /// An array of `D`'s number of axes, as [`ByteWriter::f32_array`] wrote it.
    pub fn f32_array<D: Dimension>(&mut self) -> Result<Array<f32, D>> {
        let (shape, n) = self.shape::<D>(4)?;
        let raw = self.take(n * 4)?;
        let data = raw
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        self.to_array(shape, data)
    }

    /// As [`ByteReader::f32_array`], of bytes.
    pub fn u8_array<D: Dimension>(&mut self) -> Result<Array<u8, D>> {
        let (shape, n) = self.shape::<D>(1)?;
        let data = self.take(n)?.to_vec();
        self.to_array(shape, data)
    }

    /// The shape, and its element count checked against the bytes left.
    fn shape<D: Dimension>(&mut self, size: usize) -> Result<(Vec<usize>, usize)> {
        let ndim = self.usize()?;
        if D::NDIM.is_some_and(|d| d != ndim) || ndim > 8 {
            return Err(self.bad(&format!("an array of {ndim} axes")));
        }
        let shape: Vec<usize> = (0..ndim).map(|_| self.usize()).collect::<Result<_>>()?;
        let n = shape
            .iter()
            .try_fold(1usize, |a, d| a.checked_mul(*d))
            .filter(|n| n.saturating_mul(size) <= self.bytes.len() - self.at)
            .ok_or_else(|| {
                self.bad(&format!(
                    "cut short: an array of shape {shape:?} beyond the bytes left"
                ))
            })?;
        Ok((shape, n))
    }

    fn to_array<A, D: Dimension>(&self, shape: Vec<usize>, data: Vec<A>) -> Result<Array<A, D>> {
        Array::from_shape_vec(IxDyn(&shape), data)
            .ok()
            .and_then(|a| a.into_dimensionality::<D>().ok())
            .ok_or_else(|| self.bad(&format!("an array of shape {shape:?}")))
    }
}
