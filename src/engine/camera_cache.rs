//! The camera head's key/value cache: every earlier window's keys and values, laid out so that
//! the graph reads it in place.
//!
//! Why this layout: the camera head attends over all earlier slots, and the cache is the only
//! thing of a stream that grows without bound (4 slots per window). If the cache had the graph's
//! per-window output layout, every window would have to split, transpose and concatenate all of
//! it (the cost of a window would grow with the sequence). Instead the cache is stored exactly as
//! the graph's inputs `past_keys.{l}` / `past_values.{l}` want it: one buffer per layer of shape
//! `[heads, capacity, head_dim]`, bound to the session without a copy. A window's output
//! `present_keys` / `present_values` (`[layers, heads, window, head_dim]`) is appended in place at
//! slots `len..len + window` of every (layer, head).
//!
//! The buffers hold `capacity >= len` slots and the graph gets `past_length = len`: it masks the
//! slots past `len` out, so the cache can grow geometrically (1.25x, in multiples of 64 slots),
//! which keeps appends amortised O(1) and the padding at most ~25%. Padding slots are zero (the
//! graph ignores them, but they must be finite).

//! The cache stores float32, or float16 for a camera head exported with `half-cache` (half the
//! memory per slot; the graph widens each layer's buffers to float32 before its attention). A
//! window's float32 keys and values are then rounded to nearest on append, and one beyond
//! float16's range is refused rather than stored as an infinity.

use std::ops::Range;

use half::f16;
use ndarray::{Array3, ArrayView3, ArrayView4};
use serde::Serialize;

use crate::{Error, Result};

/// Capacities are multiples of this many slots.
const GRANULE: usize = 64;

/// The element type of the cache: what the camera head's `past_keys.*` / `past_values.*` read.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum CacheDtype {
    #[default]
    Float32,
    Float16,
}

impl CacheDtype {
    /// From a manifest dtype (`float32`, `float16`); None for any other.
    pub fn from_manifest(dtype: &str) -> Option<CacheDtype> {
        match dtype {
            "float32" => Some(CacheDtype::Float32),
            "float16" => Some(CacheDtype::Float16),
            _ => None,
        }
    }

    /// The manifest's name for it.
    pub const fn name(self) -> &'static str {
        match self {
            CacheDtype::Float32 => "float32",
            CacheDtype::Float16 => "float16",
        }
    }

    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            CacheDtype::Float32 => 4,
            CacheDtype::Float16 => 2,
        }
    }
}

/// A type the cache stores: converted from the graph's float32 outputs.
trait Element: Copy + Default {
    /// `x` as stored, or None where `x` is finite and the type cannot hold it.
    fn store(x: f32) -> Option<Self>;
    /// Appends the little-endian bytes of `self`.
    fn put_le(self, out: &mut Vec<u8>);
    /// From `size_of::<Self>()` little-endian bytes.
    fn get_le(b: &[u8]) -> Self;
}

impl Element for f32 {
    fn store(x: f32) -> Option<f32> {
        Some(x)
    }

    fn put_le(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }

    fn get_le(b: &[u8]) -> f32 {
        f32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }
}

impl Element for f16 {
    fn store(x: f32) -> Option<f16> {
        let h = f16::from_f32(x); // round to nearest, ties to even
        (h.is_finite() || !x.is_finite()).then_some(h)
    }

    fn put_le(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }

    fn get_le(b: &[u8]) -> f16 {
        f16::from_le_bytes([b[0], b[1]])
    }
}

/// One buffer of keys and one of values per layer, of one element type.
#[derive(Clone, Debug)]
struct Layers<T> {
    keys: Vec<Vec<T>>,
    values: Vec<Vec<T>>,
}

/// The buffers in the cache's dtype.
#[derive(Clone, Debug)]
enum Store {
    Float32(Layers<f32>),
    Float16(Layers<f16>),
}

/// One layer's keys or values, `[heads, capacity, head_dim]`, as the graph reads them.
#[derive(Clone, Debug)]
pub enum LayerView<'a> {
    Float32(ArrayView3<'a, f32>),
    Float16(ArrayView3<'a, f16>),
}

impl LayerView<'_> {
    pub fn dim(&self) -> (usize, usize, usize) {
        match self {
            LayerView::Float32(a) => a.dim(),
            LayerView::Float16(a) => a.dim(),
        }
    }

    pub fn is_standard_layout(&self) -> bool {
        match self {
            LayerView::Float32(a) => a.is_standard_layout(),
            LayerView::Float16(a) => a.is_standard_layout(),
        }
    }

    /// The values widened to float32 (exact).
    pub fn to_f32(&self) -> Array3<f32> {
        match self {
            LayerView::Float32(a) => a.to_owned(),
            LayerView::Float16(a) => a.mapv(f16::to_f32),
        }
    }
}

/// Keys and values of the camera head's earlier windows, one `[heads, capacity, head_dim]` buffer
/// per layer; slot `s` of head `h` is at offset `(h * capacity + s) * head_dim`.
#[derive(Clone, Debug)]
pub struct CameraCache {
    layers: usize,
    heads: usize,
    head_dim: usize,
    /// Valid slots.
    len: usize,
    /// Allocated slots per (layer, head); slots `len..capacity` are zero.
    capacity: usize,
    store: Store,
}

impl CameraCache {
    /// An empty float32 cache (capacity 0) for `layers` = iterations × blocks.
    pub fn new(layers: usize, heads: usize, head_dim: usize) -> CameraCache {
        CameraCache::with_dtype(layers, heads, head_dim, CacheDtype::Float32)
    }

    /// An empty cache of `dtype`.
    pub fn with_dtype(
        layers: usize,
        heads: usize,
        head_dim: usize,
        dtype: CacheDtype,
    ) -> CameraCache {
        let store = match dtype {
            CacheDtype::Float32 => Store::Float32(Layers::new(layers)),
            CacheDtype::Float16 => Store::Float16(Layers::new(layers)),
        };
        CameraCache {
            layers,
            heads,
            head_dim,
            len: 0,
            capacity: 0,
            store,
        }
    }

    pub fn layers(&self) -> usize {
        self.layers
    }

    pub fn heads(&self) -> usize {
        self.heads
    }

    pub fn head_dim(&self) -> usize {
        self.head_dim
    }

    pub fn dtype(&self) -> CacheDtype {
        match self.store {
            Store::Float32(_) => CacheDtype::Float32,
            Store::Float16(_) => CacheDtype::Float16,
        }
    }

    /// Valid slots (the graph's `past_length`).
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Allocated slots per (layer, head), `>= len()`.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Bytes allocated for keys and values.
    pub fn bytes(&self) -> usize {
        match &self.store {
            Store::Float32(b) => b.bytes(),
            Store::Float16(b) => b.bytes(),
        }
    }

    /// Layer `l`'s keys, `[heads, capacity, head_dim]` (the graph input `past_keys.{l}`).
    ///
    /// Panics if `l >= layers()`, like slice indexing.
    pub fn keys(&self, l: usize) -> LayerView<'_> {
        match &self.store {
            Store::Float32(b) => LayerView::Float32(self.view(&b.keys[l])),
            Store::Float16(b) => LayerView::Float16(self.view(&b.keys[l])),
        }
    }

    /// Layer `l`'s values, `[heads, capacity, head_dim]` (the graph input `past_values.{l}`).
    ///
    /// Panics if `l >= layers()`, like slice indexing.
    pub fn values(&self, l: usize) -> LayerView<'_> {
        match &self.store {
            Store::Float32(b) => LayerView::Float32(self.view(&b.values[l])),
            Store::Float16(b) => LayerView::Float16(self.view(&b.values[l])),
        }
    }

    fn view<'a, T>(&self, buf: &'a [T]) -> ArrayView3<'a, T> {
        ArrayView3::from_shape((self.heads, self.capacity, self.head_dim), buf)
            .expect("a layer buffer always holds heads * capacity * head_dim values")
    }

    /// Appends one window's keys and values, each `[layers, heads, window, head_dim]`, at slots
    /// `len..len + window`, growing the buffers first if they are full. On an error the cache is
    /// unchanged.
    pub fn append(
        &mut self,
        present_keys: ArrayView4<'_, f32>,
        present_values: ArrayView4<'_, f32>,
    ) -> Result<()> {
        let (l, h, w, d) = present_keys.dim();
        if (l, h, d) != (self.layers, self.heads, self.head_dim)
            || present_values.dim() != present_keys.dim()
        {
            return Err(Error::Graph {
                graph: "camera_head".into(),
                reason: format!(
                    "present_keys {:?} and present_values {:?} do not fit the cache's [{}, {}, window, {}]",
                    present_keys.shape(),
                    present_values.shape(),
                    self.layers,
                    self.heads,
                    self.head_dim
                ),
            });
        }
        // Before anything changes: a value the cache's type cannot hold is refused.
        match &self.store {
            Store::Float32(_) => Layers::<f32>::check(&present_keys, &present_values)?,
            Store::Float16(_) => Layers::<f16>::check(&present_keys, &present_values)?,
        }
        let end = self
            .len
            .checked_add(w)
            .ok_or_else(|| Error::Invalid("camera cache: slot count overflows".into()))?;
        if end > self.capacity {
            self.grow(end)?;
        }
        let (cap, hd, start) = (self.capacity, self.head_dim, self.len);
        match &mut self.store {
            Store::Float32(b) => b.write(&present_keys, &present_values, cap, hd, start),
            Store::Float16(b) => b.write(&present_keys, &present_values, cap, hd, start),
        }
        self.len = end;
        Ok(())
    }

    /// Makes room for at least `slots` slots without further reallocation (capacity rounded
    /// up to a multiple of 64); the extra slots are zero padding, masked out by the graph.
    pub fn reserve(&mut self, slots: usize) -> Result<()> {
        if slots > self.capacity {
            let cap = slots
                .checked_next_multiple_of(GRANULE)
                .ok_or_else(|| Error::Invalid("camera cache: capacity overflows".into()))?;
            self.realloc(cap)?;
        }
        Ok(())
    }

    /// Reallocates every buffer with room for at least `needed` slots: the larger of `needed`
    /// and 1.25x the current capacity, rounded up to a multiple of 64. Copies head by head (the
    /// stride between heads changes); the new slots are zero.
    fn grow(&mut self, needed: usize) -> Result<()> {
        let target = needed.max(self.capacity + self.capacity / 4);
        self.reserve(target)
    }

    /// Moves every buffer to a zeroed one of `cap >= len` slots.
    fn realloc(&mut self, cap: usize) -> Result<()> {
        let overflow = || Error::Invalid("camera cache: capacity overflows".into());
        let size = self
            .heads
            .checked_mul(cap)
            .and_then(|x| x.checked_mul(self.head_dim))
            .ok_or_else(overflow)?;
        if size > isize::MAX as usize / self.dtype().size() {
            return Err(overflow());
        }
        let (heads, old_cap, hd, len) = (self.heads, self.capacity, self.head_dim, self.len);
        match &mut self.store {
            Store::Float32(b) => b.realloc(heads, old_cap, cap, hd, len),
            Store::Float16(b) => b.realloc(heads, old_cap, cap, hd, len),
        }
        self.capacity = cap;
        Ok(())
    }
}

impl CameraCache {
    /// Slots `from..to` of every layer, as raw little-endian bytes in the cache's dtype: for
    /// each layer its keys then its values, each head by head, slot by slot. What a saved
    /// stream keeps of the cache ([`crate::engine::snapshot`]), exact in either dtype; read
    /// back by [`CameraCache::append_slot_bytes`].
    ///
    /// Panics if `from > to` or `to > len()`, like slice indexing.
    pub fn slot_bytes(&self, from: usize, to: usize) -> Vec<u8> {
        assert!(
            from <= to && to <= self.len,
            "slots {from}..{to} of {}",
            self.len
        );
        let size = self.dtype().size();
        let mut out =
            Vec::with_capacity(2 * self.layers * self.heads * (to - from) * self.head_dim * size);
        let (cap, hd) = (self.capacity, self.head_dim);
        match &self.store {
            Store::Float32(b) => b.raw(cap, hd, self.heads, from..to, &mut out),
            Store::Float16(b) => b.raw(cap, hd, self.heads, from..to, &mut out),
        }
        out
    }

    /// Appends `slots` slots from the bytes [`CameraCache::slot_bytes`] gave for them, growing
    /// the buffers as [`CameraCache::append`] does. On an error the cache is unchanged.
    pub fn append_slot_bytes(&mut self, slots: usize, bytes: &[u8]) -> Result<()> {
        let size = self.dtype().size();
        let want = 2 * self.layers * self.heads * slots * self.head_dim * size;
        if bytes.len() != want {
            return Err(Error::Invalid(format!(
                "camera cache: {} bytes for {slots} slots; expected {want}",
                bytes.len()
            )));
        }
        let end = self
            .len
            .checked_add(slots)
            .ok_or_else(|| Error::Invalid("camera cache: slot count overflows".into()))?;
        if end > self.capacity {
            self.grow(end)?;
        }
        let (cap, hd, heads, start) = (self.capacity, self.head_dim, self.heads, self.len);
        match &mut self.store {
            Store::Float32(b) => b.unraw(cap, hd, heads, start..start + slots, bytes),
            Store::Float16(b) => b.unraw(cap, hd, heads, start..start + slots, bytes),
        }
        self.len = end;
        Ok(())
    }
}

impl<T: Element> Layers<T> {
    /// Appends `slots` of every (layer, head) to `out`, keys then values per layer.
    fn raw(&self, cap: usize, hd: usize, heads: usize, slots: Range<usize>, out: &mut Vec<u8>) {
        for (k, v) in self.keys.iter().zip(&self.values) {
            for buf in [k, v] {
                for head in 0..heads {
                    let at = head * cap * hd;
                    for x in &buf[at + slots.start * hd..at + slots.end * hd] {
                        x.put_le(out);
                    }
                }
            }
        }
    }

    /// Writes `slots` of every (layer, head) from bytes laid out as `raw` gives them (their
    /// length checked by the caller).
    fn unraw(&mut self, cap: usize, hd: usize, heads: usize, slots: Range<usize>, bytes: &[u8]) {
        let mut chunks = bytes.chunks_exact(size_of::<T>());
        for (k, v) in self.keys.iter_mut().zip(self.values.iter_mut()) {
            for buf in [k, v] {
                for head in 0..heads {
                    let at = head * cap * hd;
                    for o in &mut buf[at + slots.start * hd..at + slots.end * hd] {
                        *o = T::get_le(chunks.next().expect("length checked"));
                    }
                }
            }
        }
    }
}

impl<T: Element> Layers<T> {
    fn new(layers: usize) -> Layers<T> {
        Layers {
            keys: vec![Vec::new(); layers],
            values: vec![Vec::new(); layers],
        }
    }

    fn bytes(&self) -> usize {
        let buffers = self.keys.iter().chain(&self.values);
        buffers.map(|b| b.capacity() * size_of::<T>()).sum()
    }

    /// Ok if `T` holds every value of the window's keys and values; else the first it cannot.
    fn check(keys: &ArrayView4<'_, f32>, values: &ArrayView4<'_, f32>) -> Result<()> {
        for (name, present) in [("present_keys", keys), ("present_values", values)] {
            if let Some(((l, h, s, d), x)) = present
                .indexed_iter()
                .find(|(_, x)| T::store(**x).is_none())
            {
                return Err(Error::Graph {
                    graph: "camera_head".into(),
                    reason: format!(
                        "{name}[{l}, {h}, {s}, {d}] = {x:e} is beyond the float16 cache's range \
                         (±65504); use the model directory this half-cache one was made from"
                    ),
                });
            }
        }
        Ok(())
    }

    /// Writes the window's keys and values ([layers, heads, window, head_dim], checked) at slots
    /// `start..` of every (layer, head), converted to `T`.
    fn write(
        &mut self,
        keys: &ArrayView4<'_, f32>,
        values: &ArrayView4<'_, f32>,
        cap: usize,
        hd: usize,
        start: usize,
    ) {
        for (bufs, present) in [(&mut self.keys, keys), (&mut self.values, values)] {
            let (_, h, w, _) = present.dim();
            for (layer, buf) in bufs.iter_mut().enumerate() {
                for head in 0..h {
                    let at = (head * cap + start) * hd;
                    let dst = &mut buf[at..at + w * hd];
                    let src = present.slice(ndarray::s![layer, head, .., ..]);
                    for (o, x) in dst.iter_mut().zip(src.iter()) {
                        *o = T::store(*x).unwrap_or_default();
                    }
                }
            }
        }
    }

    /// Moves every buffer to a zeroed one of `heads` × `cap` × `hd` values (checked by the
    /// caller), keeping the first `len` of the `old_cap` slots of every head. One buffer at a
    /// time, so the peak is the old cache plus one new buffer.
    fn realloc(&mut self, heads: usize, old_cap: usize, cap: usize, hd: usize, len: usize) {
        for buf in self.keys.iter_mut().chain(self.values.iter_mut()) {
            let mut new = vec![T::default(); heads * cap * hd];
            for head in 0..heads {
                let (from, to) = (head * old_cap * hd, head * cap * hd);
                new[to..to + len * hd].copy_from_slice(&buf[from..from + len * hd]);
            }
            *buf = new;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array4, ShapeBuilder};

    const L: usize = 3;
    const H: usize = 2;
    const D: usize = 5;

    /// A distinct value for every (slot, layer, head, dim); values are the negated keys. In a
    /// float16 cache the values are a thousandth of these (float16 holds up to 65504).
    fn code(dtype: CacheDtype, slot: usize, l: usize, h: usize, d: usize) -> f32 {
        let x = 1.0 + (slot * 1000 + l * 100 + h * 10 + d) as f32;
        match dtype {
            CacheDtype::Float32 => x,
            CacheDtype::Float16 => x * 1e-3,
        }
    }

    /// What a cache of `dtype` holds for `x`.
    fn stored(dtype: CacheDtype, x: f32) -> f32 {
        match dtype {
            CacheDtype::Float32 => x,
            CacheDtype::Float16 => f16::from_f32(x).to_f32(),
        }
    }

    /// The window of `w` slots starting at slot `first`, for a float32 cache.
    fn window(first: usize, w: usize) -> (Array4<f32>, Array4<f32>) {
        window_in(CacheDtype::Float32, first, w)
    }

    fn window_in(dtype: CacheDtype, first: usize, w: usize) -> (Array4<f32>, Array4<f32>) {
        let k = Array4::from_shape_fn((L, H, w, D), |(l, h, j, d)| code(dtype, first + j, l, h, d));
        let v = k.mapv(|x| -x);
        (k, v)
    }

    fn check(c: &CameraCache) {
        let dtype = c.dtype();
        assert!(c.capacity() >= c.len());
        assert_eq!(c.capacity() % GRANULE, 0);
        assert_eq!(c.bytes(), 2 * L * H * c.capacity() * D * dtype.size());
        for l in 0..L {
            let (kv, vv) = (c.keys(l), c.values(l));
            assert_eq!(kv.dim(), (H, c.capacity(), D));
            assert!(kv.is_standard_layout() && vv.is_standard_layout());
            let (k, v) = (kv.to_f32(), vv.to_f32());
            for h in 0..H {
                for s in 0..c.capacity() {
                    for d in 0..D {
                        let want = if s < c.len() {
                            stored(dtype, code(dtype, s, l, h, d))
                        } else {
                            0.0
                        };
                        assert_eq!(k[[h, s, d]], want, "key l{l} h{h} s{s} d{d}");
                        assert_eq!(v[[h, s, d]], -want, "value l{l} h{h} s{s} d{d}");
                        // The graph's addressing: (h * C + s) * hd.
                        let flat = k.as_slice().unwrap()[(h * c.capacity() + s) * D + d];
                        assert_eq!(flat, want);
                    }
                }
            }
        }
    }

    #[test]
    fn slot_bytes_read_back_exactly_in_either_dtype() {
        for dtype in [CacheDtype::Float32, CacheDtype::Float16] {
            let mut c = CameraCache::with_dtype(L, H, D, dtype);
            for _ in 0..30 {
                let (k, v) = window_in(dtype, c.len(), 4);
                c.append(k.view(), v.view()).unwrap();
            }
            // Read out in two ranges, as a save every few windows does, into a cache reserved
            // to the same capacity.
            let (a, b) = (c.slot_bytes(0, 52), c.slot_bytes(52, 120));
            assert_eq!(a.len(), 2 * L * H * 52 * D * dtype.size());
            let mut r = CameraCache::with_dtype(L, H, D, dtype);
            r.reserve(c.capacity()).unwrap();
            r.append_slot_bytes(52, &a).unwrap();
            r.append_slot_bytes(68, &b).unwrap();
            assert_eq!((r.len(), r.capacity()), (c.len(), c.capacity()));
            check(&r);
            for l in 0..L {
                assert_eq!(r.keys(l).to_f32(), c.keys(l).to_f32());
                assert_eq!(r.values(l).to_f32(), c.values(l).to_f32());
            }
            assert_eq!(r.slot_bytes(0, 120), c.slot_bytes(0, 120));
            // A length that does not fit the slots changes nothing.
            assert!(r.append_slot_bytes(4, &a[..10]).is_err());
            assert_eq!(r.len(), 120);
        }
    }

    #[test]
    fn empty_cache_has_no_capacity() {
        let c = CameraCache::new(L, H, D);
        assert_eq!((c.len(), c.capacity(), c.bytes()), (0, 0, 0));
        assert!(c.is_empty());
        assert_eq!(c.keys(0).dim(), (H, 0, D));
        check(&c);
    }

    #[test]
    fn appends_across_growths_keep_every_slot_in_place() {
        for dtype in [CacheDtype::Float32, CacheDtype::Float16] {
            grows_keeping_slots(dtype);
        }
    }

    fn grows_keeping_slots(dtype: CacheDtype) {
        let mut c = CameraCache::with_dtype(L, H, D, dtype);
        assert_eq!(c.dtype(), dtype);
        let mut capacities = vec![];
        while c.len() < 700 {
            let (k, v) = window_in(dtype, c.len(), 4);
            c.append(k.view(), v.view()).unwrap();
            if capacities.last() != Some(&c.capacity()) {
                capacities.push(c.capacity());
                check(&c);
            }
        }
        check(&c);
        // 64, then 1.25x rounded up to 64 slots.
        assert_eq!(capacities, [64, 128, 192, 256, 320, 448, 576, 768]);
        // Padding stays bounded: at most 25% plus one granule.
        assert!(c.capacity() <= c.len() + c.len() / 4 + GRANULE);
    }

    #[test]
    fn large_and_non_contiguous_windows() {
        let mut c = CameraCache::new(L, H, D);
        let (k, v) = window(0, 3);
        c.append(k.view(), v.view()).unwrap();
        // A window larger than the growth step: capacity jumps straight to what it needs.
        let (k, v) = window(3, 200);
        c.append(k.view(), v.view()).unwrap();
        assert_eq!((c.len(), c.capacity()), (203, 256));
        check(&c);
        // Present tensors in another memory layout (Fortran order) are copied element-wise.
        let (k, v) = window(203, 7);
        let (kf, vf) = (
            Array4::from_shape_vec(k.raw_dim().f(), k.t().iter().copied().collect()).unwrap(),
            Array4::from_shape_vec(v.raw_dim().f(), v.t().iter().copied().collect()).unwrap(),
        );
        assert_eq!(kf, k);
        assert!(!kf.is_standard_layout());
        c.append(kf.view(), vf.view()).unwrap();
        assert_eq!(c.len(), 210);
        check(&c);
        // A zero-slot window changes nothing.
        let (k, v) = window(210, 0);
        c.append(k.view(), v.view()).unwrap();
        assert_eq!((c.len(), c.capacity()), (210, 256));
        check(&c);
    }

    #[test]
    fn reserve_pads_with_zeros_and_keeps_slots() {
        let mut c = CameraCache::new(L, H, D);
        c.reserve(1).unwrap();
        assert_eq!((c.len(), c.capacity()), (0, 64));
        check(&c);
        let (k, v) = window(0, 10);
        c.append(k.view(), v.view()).unwrap();
        c.reserve(65).unwrap();
        assert_eq!((c.len(), c.capacity()), (10, 128));
        check(&c);
        c.reserve(5).unwrap();
        assert_eq!(c.capacity(), 128, "reserve never shrinks");
        // Appends fill the reserved room without growing.
        for _ in 0..29 {
            let (k, v) = window(c.len(), 4);
            c.append(k.view(), v.view()).unwrap();
        }
        assert_eq!((c.len(), c.capacity()), (126, 128));
        check(&c);
        assert!(c.reserve(usize::MAX).is_err());
        assert!(c.reserve(1 << 60).is_err());
        check(&c);
    }

    #[test]
    fn shape_errors_are_errors_and_leave_the_cache_unchanged() {
        let mut c = CameraCache::new(L, H, D);
        let (k, v) = window(0, 4);
        c.append(k.view(), v.view()).unwrap();
        let bad = [
            Array4::<f32>::zeros((L + 1, H, 4, D)),
            Array4::zeros((L, H - 1, 4, D)),
            Array4::zeros((L, H, 4, D + 1)),
            Array4::zeros((0, 0, 0, 0)),
        ];
        for b in &bad {
            for (k, v) in [
                (b.view(), v.view()),
                (k.view(), b.view()),
                (b.view(), b.view()),
            ] {
                let err = c.append(k, v).unwrap_err().to_string();
                assert!(
                    err.contains("camera_head") && err.contains("present_keys"),
                    "{err}"
                );
            }
        }
        // Keys and values of different window sizes.
        let (k5, _) = window(4, 5);
        assert!(c.append(k5.view(), v.view()).is_err());
        assert_eq!((c.len(), c.capacity()), (4, 64));
        check(&c);
    }

    #[test]
    fn a_float16_cache_rounds_to_nearest_and_takes_half_the_bytes() {
        let mut c16 = CameraCache::with_dtype(L, H, D, CacheDtype::Float16);
        let mut c32 = CameraCache::new(L, H, D);
        // 1 + 2^-11 is a tie between 1 and the next float16 (1 + 2^-10): to even, 1.
        let tie = 1.0 + 2f32.powi(-11);
        let k = Array4::from_elem((L, H, 4, D), tie);
        let v = Array4::from_elem((L, H, 4, D), 0.1f32);
        c16.append(k.view(), v.view()).unwrap();
        c32.append(k.view(), v.view()).unwrap();
        assert_eq!(c16.bytes() * 2, c32.bytes());
        let (k16, v16) = (c16.keys(1).to_f32(), c16.values(1).to_f32());
        assert_eq!(k16[[1, 3, 4]], 1.0);
        assert_eq!(v16[[0, 0, 0]], f16::from_f32(0.1).to_f32());
        assert!((v16[[0, 0, 0]] - 0.1).abs() < 0.1 * 2f32.powi(-11));
        assert!(matches!(c16.keys(0), LayerView::Float16(_)));
        assert!(matches!(c32.keys(0), LayerView::Float32(_)));
    }

    #[test]
    fn a_value_beyond_float16_is_refused_and_leaves_the_cache_unchanged() {
        let mut c = CameraCache::with_dtype(L, H, D, CacheDtype::Float16);
        let (k, v) = window_in(CacheDtype::Float16, 0, 4);
        c.append(k.view(), v.view()).unwrap();
        // The largest float16 is 65504; 65519 still rounds down to it, 65520 does not.
        let (mut k, v) = window_in(CacheDtype::Float16, 4, 4);
        k[[0, 0, 0, 0]] = 65519.0;
        c.append(k.view(), v.view()).unwrap();
        assert_eq!(c.keys(0).to_f32()[[0, 4, 0]], 65504.0);
        let (k, mut v) = window_in(CacheDtype::Float16, 8, 4);
        v[[2, 1, 3, 4]] = -7.0e4;
        let err = c.append(k.view(), v.view()).unwrap_err().to_string();
        assert!(
            err.contains("camera_head")
                && err.contains("present_values[2, 1, 3, 4]")
                && err.contains("float16"),
            "{err}"
        );
        assert_eq!((c.len(), c.capacity()), (8, 64));
        assert!(
            c.values(2)
                .to_f32()
                .iter()
                .skip(8 * D)
                .take(56 * D)
                .all(|x| *x == 0.0)
        );
        // Infinities and NaN are not a range error here: the graphs' outputs are checked for
        // them where they are read, with the frame they belong to.
        let (mut k, v) = window_in(CacheDtype::Float16, 8, 4);
        k[[0, 0, 0, 0]] = f32::INFINITY;
        assert!(c.append(k.view(), v.view()).is_ok());
    }
}
