//! Step 5: normalisation with the ImageNet statistics, channel-first.

use ndarray::{Array3, ArrayView3};

/// ImageNet channel means (RGB), as torchvision gets them: f64 values rounded to f32.
pub const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB).
pub const STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Step 5: (H, W, 3) u8 → (3, H, W) f32, `(v / 255 - mean) / std` with f32 operations in
/// torchvision's order, so the result is bit-identical to `Normalize(ToTensor(img))`. The
/// value depends only on the byte and its channel, so each of the 3 × 256 is computed once.
pub fn normalise(rgb: ArrayView3<u8>) -> Array3<f32> {
    let (h, w, c) = rgb.dim();
    assert!(c >= 3, "normalise: the image has {c} channels, not 3");
    let table: [[f32; 256]; 3] = std::array::from_fn(|c| {
        std::array::from_fn(|v| (v as u8 as f32 / 255.0 - MEAN[c]) / STD[c])
    });
    let rgb = rgb.as_standard_layout();
    let src = rgb.as_slice().expect("standard layout");
    let mut out = vec![0f32; 3 * h * w];
    let (r, gb) = out.split_at_mut(h * w);
    let (g, b) = gb.split_at_mut(h * w);
    for (((px, r), g), b) in src.chunks_exact(c).zip(r).zip(g).zip(b) {
        *r = table[0][usize::from(px[0])];
        *g = table[1][usize::from(px[1])];
        *b = table[2][usize::from(px[2])];
    }
    Array3::from_shape_vec((3, h, w), out).expect("3 × h × w values")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_gives_the_formula_for_every_byte_and_channel() {
        // Every byte in every channel, in an image stored transposed (not standard layout).
        let rgb = Array3::from_shape_fn((3, 256, 3), |(y, x, c)| ((x + 85 * c + y) % 256) as u8);
        let view = rgb.view().permuted_axes([1, 0, 2]);
        let got = normalise(view);
        for ((c, y, x), v) in got.indexed_iter() {
            let byte = view[[y, x, c]];
            let want = (byte as f32 / 255.0 - MEAN[c]) / STD[c];
            assert_eq!(v.to_bits(), want.to_bits(), "byte {byte} channel {c}");
        }
    }
}
