//! Pillow 13's `ImagingResample`, bit for bit: separable Lanczos and bicubic passes through an
//! 8-bit intermediate with 22-bit fixed-point coefficients. Hand-written on purpose: no crate
//! reproduces Pillow's fixed-point passes (`fixtures_match_pillow` in tests/it/preprocess_parity.rs
//! pins it).

use rayon::prelude::*;

/// The two Pillow filters that upstream uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Filter {
    Bicubic,
    Lanczos,
}

impl Filter {
    fn support(self) -> f64 {
        match self {
            Filter::Bicubic => 2.0,
            Filter::Lanczos => 3.0,
        }
    }

    // The kernels are written as in Pillow (same operations, same order) so that the f64
    // coefficients, and thus their fixed-point roundings, are identical.
    fn eval(self, x: f64) -> f64 {
        match self {
            Filter::Bicubic => {
                const A: f64 = -0.5;
                let x = x.abs();
                if x < 1.0 {
                    ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
                } else if x < 2.0 {
                    (((x - 5.0) * x + 8.0) * x - 4.0) * A
                } else {
                    0.0
                }
            }
            Filter::Lanczos => {
                if (-3.0..3.0).contains(&x) {
                    sinc(x) * sinc(x / 3.0)
                } else {
                    0.0
                }
            }
        }
    }
}

pub(super) fn sinc(x: f64) -> f64 {
    if x == 0.0 {
        return 1.0;
    }
    let x = x * std::f64::consts::PI;
    x.sin() / x
}

/// Fractional bits of the fixed-point coefficients: 32 bits less 8 for the pixel value and 2 for
/// the overshoot of filters with negative lobes.
pub(super) const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Per output pixel: first input index, the coefficients (fixed point) for the inputs from there.
pub(super) struct Coeffs {
    bounds: Vec<(usize, usize)>,
    ksize: usize,
    kk: Vec<i32>,
}

/// Pillow's `precompute_coeffs` + `normalize_coeffs_8bpc` for the full input range.
pub(super) fn precompute_coeffs(in_size: usize, out_size: usize, filter: Filter) -> Coeffs {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = filter.support() * filterscale;
    let ksize = support.ceil() as usize * 2 + 1;
    let inv_filterscale = 1.0 / filterscale;
    let mut bounds = Vec::with_capacity(out_size);
    let mut kk = vec![0i32; out_size * ksize];
    let mut k = vec![0f64; ksize];
    for xx in 0..out_size {
        let center = (xx as f64 + 0.5) * scale;
        // C's (int) cast truncates toward zero; negative starts are clamped to 0 anyway.
        let xmin = ((center - support + 0.5) as i64).max(0);
        let xmax = ((center + support + 0.5) as i64).min(in_size as i64) - xmin;
        let n = xmax.max(0) as usize;
        let mut ww = 0.0;
        for (x, kx) in k.iter_mut().enumerate().take(n) {
            let w = filter.eval(((x as i64 + xmin) as f64 - center + 0.5) * inv_filterscale);
            *kx = w;
            ww += w;
        }
        let row = &mut kk[xx * ksize..xx * ksize + n];
        for (dst, &kx) in row.iter_mut().zip(&k[..n]) {
            let kx = if ww != 0.0 { kx / ww } else { kx };
            let scaled = kx * (1u32 << PRECISION_BITS) as f64;
            *dst = if kx < 0.0 {
                (-0.5 + scaled) as i32
            } else {
                (0.5 + scaled) as i32
            };
        }
        bounds.push((xmin as usize, n));
    }
    Coeffs { bounds, ksize, kk }
}

#[inline]
pub(super) fn clip8(acc: i32) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

pub(super) const HALF: i32 = 1 << (PRECISION_BITS - 1);

/// Pillow's `ImagingResample` (Pillow 13, the pinned reference) for a packed RGB8 image,
/// bit-exact. Two separable passes through an 8-bit intermediate; a pass whose size does not
/// change is skipped, and no change at all is a copy. The horizontal pass runs first (only over
/// the rows the vertical pass reads) unless the height shrinks by more than twice as many pixels
/// as the width, then the vertical pass runs first. Pillow ≤ 12 always ran horizontal first;
/// the order changes the 8-bit rounding of the intermediate, so it matters for exactness.
///
/// Panics if `src` is not `w * h * 3` bytes or an output side is 0.
pub fn resample(
    src: &[u8],
    w: usize,
    h: usize,
    out_w: usize,
    out_h: usize,
    filter: Filter,
) -> Vec<u8> {
    assert_eq!(src.len(), w * h * 3, "resample: buffer is not {w}x{h} RGB");
    assert!(
        out_w > 0 && out_h > 0,
        "resample: empty output {out_w}x{out_h}"
    );
    let (need_h, need_v) = (out_w != w, out_h != h);
    if !need_h && !need_v {
        return src.to_vec();
    }
    let (dw, dh) = (w as i64 - out_w as i64, h as i64 - out_h as i64);
    let horizontal_first = !(dh > 0 && dh > dw * 2);
    let horiz = need_h.then(|| precompute_coeffs(w, out_w, filter));
    let vert = precompute_coeffs(h, out_h, filter);
    if horizontal_first {
        let (rows, offset) = match &horiz {
            Some(horiz) => {
                // Only the source rows that the vertical pass reads.
                let first = vert.bounds[0].0;
                let (last, n) = vert.bounds[out_h - 1];
                (
                    horizontal_pass(src, w, first..last + n, out_w, horiz),
                    first,
                )
            }
            None => (src.to_vec(), 0),
        };
        if !need_v {
            return rows;
        }
        vertical_pass(&rows, out_w, offset, out_h, &vert)
    } else {
        let cols = vertical_pass(src, w, 0, out_h, &vert);
        match &horiz {
            Some(horiz) => horizontal_pass(&cols, w, 0..out_h, out_w, horiz),
            None => cols,
        }
    }
}

/// Horizontal pass over source rows `rows` of a packed RGB8 image of width `w`.
pub(super) fn horizontal_pass(
    src: &[u8],
    w: usize,
    rows: std::ops::Range<usize>,
    out_w: usize,
    c: &Coeffs,
) -> Vec<u8> {
    let mut out = vec![0u8; rows.len() * out_w * 3];
    out.par_chunks_mut(out_w * 3)
        .enumerate()
        .for_each(|(r, line)| {
            let y = rows.start + r;
            let input = &src[y * w * 3..(y + 1) * w * 3];
            for (xx, px) in line.chunks_exact_mut(3).enumerate() {
                let (xmin, n) = c.bounds[xx];
                let k = &c.kk[xx * c.ksize..xx * c.ksize + n];
                let mut acc = [HALF; 3];
                for (p, &kx) in input[xmin * 3..(xmin + n) * 3].chunks_exact(3).zip(k) {
                    for ch in 0..3 {
                        acc[ch] = acc[ch].wrapping_add((p[ch] as i32).wrapping_mul(kx));
                    }
                }
                for ch in 0..3 {
                    px[ch] = clip8(acc[ch]);
                }
            }
        });
    out
}

/// Vertical pass of a packed RGB8 image of width `w` whose row 0 is source row `offset`.
pub(super) fn vertical_pass(
    src: &[u8],
    w: usize,
    offset: usize,
    out_h: usize,
    c: &Coeffs,
) -> Vec<u8> {
    let stride = w * 3;
    let mut out = vec![0u8; out_h * stride];
    // Row by row: each tap adds a whole source row into the accumulators. Wrapping integer
    // sums do not depend on their order, so this is the per-byte loop's result.
    out.par_chunks_mut(stride)
        .enumerate()
        .for_each_init(Vec::new, |acc, (yy, line)| {
            let (ymin, n) = c.bounds[yy];
            let k = &c.kk[yy * c.ksize..yy * c.ksize + n];
            let base = (ymin - offset) * stride;
            acc.clear();
            acc.resize(stride, HALF);
            for (j, &ky) in k.iter().enumerate() {
                let row = &src[base + j * stride..base + (j + 1) * stride];
                for (a, &p) in acc.iter_mut().zip(row) {
                    *a = a.wrapping_add((p as i32).wrapping_mul(ky));
                }
            }
            for (px, &a) in line.iter_mut().zip(acc.iter()) {
                *px = clip8(a);
            }
        });
    out
}
