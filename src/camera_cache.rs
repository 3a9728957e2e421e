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

use ndarray::{ArrayView3, ArrayView4};

use crate::{Error, Result};

/// Capacities are multiples of this many slots.
const GRANULE: usize = 64;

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
    keys: Vec<Vec<f32>>,
    values: Vec<Vec<f32>>,
}

impl CameraCache {
    /// An empty cache (capacity 0) for `layers` = iterations × blocks.
    pub fn new(layers: usize, heads: usize, head_dim: usize) -> CameraCache {
        CameraCache {
            layers,
            heads,
            head_dim,
            len: 0,
            capacity: 0,
            keys: vec![Vec::new(); layers],
            values: vec![Vec::new(); layers],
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
        self.keys
            .iter()
            .chain(&self.values)
            .map(|b| b.capacity() * std::mem::size_of::<f32>())
            .sum()
    }

    /// Layer `l`'s keys, `[heads, capacity, head_dim]` (the graph input `past_keys.{l}`).
    ///
    /// Panics if `l >= layers()`, like slice indexing.
    pub fn keys(&self, l: usize) -> ArrayView3<'_, f32> {
        self.view(&self.keys[l])
    }

    /// Layer `l`'s values, `[heads, capacity, head_dim]` (the graph input `past_values.{l}`).
    ///
    /// Panics if `l >= layers()`, like slice indexing.
    pub fn values(&self, l: usize) -> ArrayView3<'_, f32> {
        self.view(&self.values[l])
    }

    fn view<'a>(&self, buf: &'a [f32]) -> ArrayView3<'a, f32> {
        ArrayView3::from_shape((self.heads, self.capacity, self.head_dim), buf)
            .expect("a layer buffer always holds heads * capacity * head_dim values")
    }

    /// Appends one window's keys and values, each `[layers, heads, window, head_dim]`, at slots
    /// `len..len + window`, growing the buffers first if they are full.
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
        let end = self
            .len
            .checked_add(w)
            .ok_or_else(|| Error::Invalid("camera cache: slot count overflows".into()))?;
        if end > self.capacity {
            self.grow(end)?;
        }
        let (cap, hd, start) = (self.capacity, self.head_dim, self.len);
        for (bufs, present) in [
            (&mut self.keys, &present_keys),
            (&mut self.values, &present_values),
        ] {
            for (layer, buf) in bufs.iter_mut().enumerate() {
                for head in 0..h {
                    let at = (head * cap + start) * hd;
                    let dst = &mut buf[at..at + w * hd];
                    let src = present.slice(ndarray::s![layer, head, .., ..]);
                    match src.as_slice() {
                        Some(s) => dst.copy_from_slice(s),
                        None => dst.iter_mut().zip(src.iter()).for_each(|(o, x)| *o = *x),
                    }
                }
            }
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
        let (old_cap, hd, len) = (self.capacity, self.head_dim, self.len);
        if size > isize::MAX as usize / std::mem::size_of::<f32>() {
            return Err(overflow());
        }
        // One layer buffer at a time, so the peak is the old cache plus one new buffer.
        for buf in self.keys.iter_mut().chain(self.values.iter_mut()) {
            let mut new = vec![0.0f32; size];
            for head in 0..self.heads {
                let (from, to) = (head * old_cap * hd, head * cap * hd);
                new[to..to + len * hd].copy_from_slice(&buf[from..from + len * hd]);
            }
            *buf = new;
        }
        self.capacity = cap;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array4, ShapeBuilder};

    const L: usize = 3;
    const H: usize = 2;
    const D: usize = 5;

    /// A distinct value for every (slot, layer, head, dim); values are the negated keys.
    fn code(slot: usize, l: usize, h: usize, d: usize) -> f32 {
        1.0 + (slot * 1000 + l * 100 + h * 10 + d) as f32
    }

    /// The window of `w` slots starting at slot `first`.
    fn window(first: usize, w: usize) -> (Array4<f32>, Array4<f32>) {
        let k = Array4::from_shape_fn((L, H, w, D), |(l, h, j, d)| code(first + j, l, h, d));
        let v = k.mapv(|x| -x);
        (k, v)
    }

    fn check(c: &CameraCache) {
        assert!(c.capacity() >= c.len());
        assert_eq!(c.capacity() % GRANULE, 0);
        assert_eq!(c.bytes(), 2 * L * H * c.capacity() * D * 4);
        for l in 0..L {
            let (k, v) = (c.keys(l), c.values(l));
            assert_eq!(k.dim(), (H, c.capacity(), D));
            assert!(k.is_standard_layout() && v.is_standard_layout());
            for h in 0..H {
                for s in 0..c.capacity() {
                    for d in 0..D {
                        let want = if s < c.len() { code(s, l, h, d) } else { 0.0 };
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
    fn empty_cache_has_no_capacity() {
        let c = CameraCache::new(L, H, D);
        assert_eq!((c.len(), c.capacity(), c.bytes()), (0, 0, 0));
        assert!(c.is_empty());
        assert_eq!(c.keys(0).dim(), (H, 0, D));
        check(&c);
    }

    #[test]
    fn appends_across_growths_keep_every_slot_in_place() {
        let mut c = CameraCache::new(L, H, D);
        let mut capacities = vec![];
        while c.len() < 700 {
            let (k, v) = window(c.len(), 4);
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
}
