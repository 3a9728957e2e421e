//! Step 5: normalisation with the ImageNet statistics, channel-first.

use ndarray::{Array3, ArrayView3};

/// ImageNet channel means (RGB), as torchvision gets them: f64 values rounded to f32.
pub const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB).
pub const STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Step 5: (H, W, 3) u8 → (3, H, W) f32, `(v / 255 - mean) / std` with f32 operations in
/// torchvision's order, so the result is bit-identical to `Normalize(ToTensor(img))`.
pub fn normalise(rgb: ArrayView3<u8>) -> Array3<f32> {
    let (h, w, _) = rgb.dim();
    Array3::from_shape_fn((3, h, w), |(c, y, x)| {
        (rgb[[y, x, c]] as f32 / 255.0 - MEAN[c]) / STD[c]
    })
}
