//! Masks (`reconstruct --masks DIR`): one PNG per frame, the size of the frame's original
//! image, where a non-zero pixel (any colour channel; alpha is not read) is one whose points
//! are dropped from every point output. The model still sees the whole frame.
//!
//! A frame's mask is `DIR/<stem>.png`, the stem of the frame's name (`0001.jpg` → `0001.png`;
//! a video frame `frame_000012` → `frame_000012.png`). It goes through the frame's resize and
//! crop: a model pixel is masked when any original pixel its footprint overlaps is, so a thin
//! masked line survives a downscale. Model pixels in the black padding beyond the image are
//! never masked (they are outside what the mask describes).

use std::path::{Path, PathBuf};

use ndarray::Array2;

use crate::engine::frame::CropGeometry;
use crate::{Error, Result};

/// The folder of masks.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MaskDir {
    dir: PathBuf,
}

impl MaskDir {
    /// Refuses a path that is not a folder.
    pub fn new(dir: &Path) -> Result<MaskDir> {
        if !dir.is_dir() {
            return Err(Error::Invalid(format!(
                "--masks {}: not a folder (one PNG per frame, named like the frames)",
                dir.display()
            )));
        }
        Ok(MaskDir {
            dir: dir.to_path_buf(),
        })
    }

    /// The folder as recorded by a run, not checked (it may be gone since).
    pub fn at(dir: &Path) -> MaskDir {
        MaskDir {
            dir: dir.to_path_buf(),
        }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Where the mask of the frame named `name` is.
    pub fn path_for(&self, name: &str) -> PathBuf {
        let stem = Path::new(name)
            .file_stem()
            .map_or_else(|| name.to_string(), |s| s.to_string_lossy().into_owned());
        self.dir.join(format!("{stem}.png"))
    }

    /// The masked model pixels (H, W) of frame `name`, cut from its original image by
    /// `crop`. A missing, unreadable or mis-sized mask is an [`Error::Image`] naming the mask
    /// and the frame: a bad frame, which `--on-bad-frame` decides about.
    pub fn load(
        &self,
        name: &str,
        crop: &CropGeometry,
        size: (usize, usize),
    ) -> Result<Array2<bool>> {
        let path = self.path_for(name);
        let bad = |reason: String| Error::Image {
            path: path.clone(),
            reason: format!("mask of frame {name}: {reason}"),
        };
        if !path.is_file() {
            return Err(bad(
                "missing (--masks wants one PNG per frame, named <frame stem>.png)".into(),
            ));
        }
        let original = read_original(&path).map_err(bad)?;
        let (h, w) = original.dim();
        if (w as u32, h as u32) != crop.original_size() {
            return Err(bad(format!(
                "{w}×{h}, the frame is {}×{}",
                crop.orig_w, crop.orig_h
            )));
        }
        Ok(to_model(&original, crop, size))
    }
}

/// A mask file at its own size (H, W): true where any colour channel is non-zero.
pub fn read_original(path: &Path) -> std::result::Result<Array2<bool>, String> {
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
        .map_err(|e| format!("not a readable PNG: {e}"))?
        .to_rgb16();
    let (w, h) = img.dimensions();
    Ok(Array2::from_shape_fn((h as usize, w as usize), |(y, x)| {
        img.get_pixel(x as u32, y as u32).0.iter().any(|&c| c != 0)
    }))
}

/// The mask of the original image (H, W) at the model pixels (`size` = (W, H)) of `crop`:
/// a model pixel is masked when any original pixel its footprint overlaps is.
pub fn to_model(
    original: &Array2<bool>,
    crop: &CropGeometry,
    (w, h): (usize, usize),
) -> Array2<bool> {
    let (oh, ow) = original.dim();
    // Summed-area table: any masked pixel in a box in O(1).
    let mut sum = Array2::<u32>::zeros((oh + 1, ow + 1));
    for y in 0..oh {
        let mut row = 0u32;
        for x in 0..ow {
            row += u32::from(original[(y, x)]);
            sum[(y + 1, x + 1)] = sum[(y, x + 1)] + row;
        }
    }
    // The original pixels [lo, hi) a model interval [m, m + 1) overlaps, clamped to the image.
    let span = |m: usize, offset: i32, scale: f64, n: usize| {
        let a = (m as f64 + f64::from(offset)) / scale;
        let b = (m as f64 + 1.0 + f64::from(offset)) / scale;
        let lo = a.floor().max(0.0).min(n as f64) as usize;
        let hi = b.ceil().max(0.0).min(n as f64) as usize;
        (lo, hi)
    };
    let (sx, sy) = crop.scale();
    let cols: Vec<(usize, usize)> = (0..w).map(|u| span(u, crop.crop_x, sx, ow)).collect();
    Array2::from_shape_fn((h, w), |(v, u)| {
        let (y0, y1) = span(v, crop.crop_y, sy, oh);
        let (x0, x1) = cols[u];
        if y0 >= y1 || x0 >= x1 {
            return false;
        }
        sum[(y1, x1)] + sum[(y0, x0)] > sum[(y0, x1)] + sum[(y1, x0)]
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_keeps_the_mask_and_a_downscale_any_of_its_footprint() {
        let m = Array2::from_shape_fn((4, 6), |(y, x)| (x + 2 * y) % 5 == 0);
        assert_eq!(to_model(&m, &CropGeometry::identity(6, 4), (6, 4)), m);
        // 8×4 → 4×2: each model pixel covers 2×2 original ones.
        let mut m = Array2::from_elem((4, 8), false);
        m[(3, 5)] = true;
        let crop = CropGeometry {
            resized_w: 4,
            resized_h: 2,
            crop_x: 0,
            crop_y: 0,
            orig_w: 8,
            orig_h: 4,
        };
        let got = to_model(&m, &crop, (4, 2));
        let want = Array2::from_shape_fn((2, 4), |(v, u)| (v, u) == (1, 2));
        assert_eq!(got, want);
    }

    #[test]
    fn the_crop_offset_and_the_padding_move_with_the_frame() {
        // 640×480 → 512×384, keep 512×336 from row 24: original row y ↦ model row 0.8 y − 24.
        let m = Array2::from_shape_fn((480, 640), |(y, _)| y < 240);
        let crop = CropGeometry {
            resized_w: 512,
            resized_h: 384,
            crop_x: 0,
            crop_y: 24,
            orig_w: 640,
            orig_h: 480,
        };
        let got = to_model(&m, &crop, (512, 336));
        // Original rows below 240 are model rows below 0.8·240 − 24 = 168.
        for v in 0..336 {
            assert_eq!(got[(v, 100)], v < 168, "row {v}");
        }
        // Padding (negative offset) is never masked.
        let all = Array2::from_elem((4, 4), true);
        let crop = CropGeometry {
            resized_w: 4,
            resized_h: 4,
            crop_x: -2,
            crop_y: 0,
            orig_w: 4,
            orig_h: 4,
        };
        let got = to_model(&all, &crop, (8, 4));
        for u in 0..8 {
            assert_eq!(got[(0, u)], (2..6).contains(&u), "column {u}");
        }
    }

    #[test]
    fn missing_mis_sized_and_broken_masks_name_mask_and_frame() {
        let d = tempfile::tempdir().unwrap();
        let masks = MaskDir::new(d.path()).unwrap();
        let crop = CropGeometry::identity(6, 4);
        let e = masks.load("a.jpg", &crop, (6, 4)).unwrap_err();
        assert!(matches!(e, Error::Image { .. }));
        let e = e.to_string();
        assert!(
            e.contains("a.png") && e.contains("mask of frame a.jpg: missing"),
            "{e}"
        );
        image::GrayImage::new(5, 4)
            .save(d.path().join("b.png"))
            .unwrap();
        let e = masks.load("b.jpg", &crop, (6, 4)).unwrap_err().to_string();
        assert!(
            e.contains("mask of frame b.jpg: 5×4, the frame is 6×4"),
            "{e}"
        );
        std::fs::write(d.path().join("c.png"), b"not a png").unwrap();
        let e = masks.load("c.jpg", &crop, (6, 4)).unwrap_err().to_string();
        assert!(e.contains("not a readable PNG"), "{e}");
        // RGBA: colour decides, alpha does not.
        let mut img = image::RgbaImage::from_pixel(6, 4, image::Rgba([0, 0, 0, 255]));
        img.put_pixel(2, 1, image::Rgba([0, 0, 9, 0]));
        img.save(d.path().join("e.png")).unwrap();
        let got = masks.load("e.jpg", &crop, (6, 4)).unwrap();
        assert_eq!(got.iter().filter(|&&b| b).count(), 1);
        assert!(got[(1, 2)]);
        let e = MaskDir::new(&d.path().join("none"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("--masks") && e.contains("not a folder"), "{e}");
    }
}
