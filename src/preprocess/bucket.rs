//! Steps 2-4: the long-edge resize, the choice of aspect bucket and the centre crop with black
//! padding.

use ndarray::Array3;

use super::resample::{Filter, resample};
use super::{CropGeometry, Size};

/// Size of a (w, h) image after the long-edge resize; `None` when a side would be 0 pixels.
pub fn resized_size(w: usize, h: usize, size: Size) -> Option<(usize, usize)> {
    let s = w.max(h);
    if s == 0 {
        return None;
    }
    // Python: int(round(x * 512 / S)); x * 512 is exact in f64, the division is correctly rounded.
    let side = |x: usize| ((x * size.0) as f64 / s as f64).round_ties_even() as usize;
    let (rw, rh) = (side(w), side(h));
    (rw > 0 && rh > 0).then_some((rw, rh))
}

/// Target (W, H) of a resized image: the first bucket whose ratio exceeds `long / short - 0.001`,
/// else the last (512×224 at 512); transposed for portrait images.
pub fn bucket_for_resized(rw: usize, rh: usize, size: Size) -> (usize, usize) {
    let portrait = rh > rw;
    let aspect = if portrait {
        rh as f64 / rw as f64
    } else {
        rw as f64 / rh as f64
    };
    let buckets = size.buckets();
    let (bw, bh) = buckets
        .iter()
        .copied()
        .find(|&(bw, bh)| bw as f64 / bh as f64 > aspect - 0.001)
        .unwrap_or(buckets[buckets.len() - 1]);
    if portrait { (bh, bw) } else { (bw, bh) }
}

/// Target (W, H) of an image of size (w, h) after EXIF orientation. Images too elongated to be
/// resized (see [`resized_size`]) get the widest bucket, the one their aspect would choose.
pub fn target_for(w: usize, h: usize, size: Size) -> (usize, usize) {
    match resized_size(w, h, size) {
        Some((rw, rh)) => bucket_for_resized(rw, rh, size),
        None if h > w => bucket_for_resized(1, size.0, size),
        None => bucket_for_resized(size.0, 1, size),
    }
}

/// Steps 2-4 on an RGB8 image: the (H, W, 3) model image and its geometry. `target` (W, H) must
/// be even and non-zero; `None` takes the image's own bucket.
pub fn resize_crop(
    img: &image::RgbImage,
    size: Size,
    target: Option<(usize, usize)>,
) -> std::result::Result<(Array3<u8>, CropGeometry), String> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (rw, rh) = resized_size(w, h, size).ok_or_else(|| {
        format!(
            "a {w}x{h} image is too elongated: resizing its long edge to {} leaves a side of 0 pixels",
            size.0
        )
    })?;
    let (tw, th) = target.unwrap_or_else(|| bucket_for_resized(rw, rh, size));
    if tw == 0 || th == 0 || tw % 2 == 1 || th % 2 == 1 {
        return Err(format!("target size {tw}x{th} must be even and non-zero"));
    }
    let filter = if w.max(h) > size.0 {
        Filter::Lanczos
    } else {
        Filter::Bicubic
    };
    let resized = resample(img.as_raw(), w, h, rw, rh, filter);
    let (x0, y0) = (
        (rw / 2) as i64 - (tw / 2) as i64,
        (rh / 2) as i64 - (th / 2) as i64,
    );
    let rgb = crop_or_pad(&resized, rw, rh, x0, y0, tw, th);
    // Sizes fit u32 (decoded images are bounded by PIXEL_LIMIT), offsets i32.
    let geometry = CropGeometry {
        orig_w: w as u32,
        orig_h: h as u32,
        resized_w: rw as u32,
        resized_h: rh as u32,
        crop_x: x0 as i32,
        crop_y: y0 as i32,
    };
    Ok((rgb, geometry))
}

/// The `tw × th` window at (x0, y0) of a packed RGB8 image, black outside it (Pillow's `crop`).
pub(super) fn crop_or_pad(
    src: &[u8],
    w: usize,
    h: usize,
    x0: i64,
    y0: i64,
    tw: usize,
    th: usize,
) -> Array3<u8> {
    let mut out = Array3::<u8>::zeros((th, tw, 3));
    // Columns of the window that fall inside the source.
    let xs = x0.max(0)..(x0 + tw as i64).min(w as i64);
    if xs.is_empty() {
        return out;
    }
    let dst = out.as_slice_mut().expect("fresh array is contiguous");
    for ty in 0..th {
        let sy = y0 + ty as i64;
        if sy < 0 || sy >= h as i64 {
            continue;
        }
        let (a, b) = (xs.start as usize, xs.end as usize);
        let s = (sy as usize * w + a) * 3;
        let d = (ty * tw + (xs.start - x0) as usize) * 3;
        dst[d..d + (b - a) * 3].copy_from_slice(&src[s..s + (b - a) * 3]);
    }
    out
}
