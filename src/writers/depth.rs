//! Per-frame maps at model resolution, written atomically as each frame arrives:
//! `depth/NNNNNN.npy` (float32 H×W, the local z of the point map), `conf/NNNNNN.npy`
//! (float32 H×W confidence) and `depth/NNNNNN.png`, a 16-bit grayscale preview of the depth.
//!
//! Preview mapping, per frame: a pixel is valid when its depth is finite and > 0. With
//! `d_min`, `d_max` the smallest and largest valid depths, a valid depth d becomes
//! `1 + round(65534 · (d − d_min) / (d_max − d_min))` (near = dark, far = bright; all 65535
//! when `d_min = d_max`) and an invalid pixel becomes 0. The range differs per frame, so the
//! PNG is for looking at; the .npy holds the values.

use std::path::PathBuf;

use image::ImageEncoder;
use image::codecs::png::PngEncoder;
use ndarray::{Array2, Axis};

use super::{FrameContext, RunSummary, SequenceInfo, Sink, check_frame, frame_stem};
use crate::fs::atomic;
use crate::fs::npy;
use crate::{Error, FrameResult, Result};

/// Writes depth/ and conf/ files per frame.
pub struct DepthMaps {
    depth_dir: PathBuf,
    conf_dir: PathBuf,
}

impl DepthMaps {
    /// Both directories must exist.
    pub fn new(depth_dir: PathBuf, conf_dir: PathBuf) -> DepthMaps {
        DepthMaps {
            depth_dir,
            conf_dir,
        }
    }
}

/// The local z of the point map: the depth map written.
pub(crate) fn depth_of<T>(f: &FrameResult<T>) -> Array2<f32> {
    f.points_local.index_axis(Axis(2), 2).to_owned()
}

/// The 16-bit preview values of a depth map (see the module docs).
pub(crate) fn preview(depth: &Array2<f32>) -> Array2<u16> {
    let valid = |d: f32| d.is_finite() && d > 0.0;
    let (lo, hi) = depth
        .iter()
        .copied()
        .filter(|&d| valid(d))
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), d| {
            (lo.min(d), hi.max(d))
        });
    let span = f64::from(hi) - f64::from(lo);
    depth.mapv(|d| {
        if !valid(d) {
            0
        } else if span > 0.0 {
            (1.0 + (65534.0 * (f64::from(d) - f64::from(lo)) / span).round()) as u16
        } else {
            u16::MAX
        }
    })
}

fn encode_png16(values: &Array2<u16>, path: &std::path::Path) -> Result<Vec<u8>> {
    let (h, w) = values.dim();
    let bad = |reason: String| Error::Image {
        path: path.to_path_buf(),
        reason,
    };
    let (w32, h32) = (u32::try_from(w), u32::try_from(h));
    let (Ok(w32), Ok(h32)) = (w32, h32) else {
        return Err(bad(format!("{w}×{h} is too large for PNG")));
    };
    // PngEncoder takes 16-bit samples in native byte order and swaps them itself.
    let raw: Vec<u8> = values.iter().flat_map(|v| v.to_ne_bytes()).collect();
    let mut out = Vec::new();
    PngEncoder::new(&mut out)
        .write_image(&raw, w32, h32, image::ExtendedColorType::L16)
        .map_err(|e| bad(e.to_string()))?;
    Ok(out)
}

impl Sink for DepthMaps {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        check_frame(f, ctx)?;
        let stem = frame_stem(f.index);
        let depth = depth_of(f);
        npy::write_f32(
            &self.depth_dir.join(format!("{stem}.npy")),
            depth.view().into_dyn(),
        )?;
        npy::write_f32(
            &self.conf_dir.join(format!("{stem}.npy")),
            f.conf.view().into_dyn(),
        )?;
        let png_path = self.depth_dir.join(format!("{stem}.png"));
        let png = encode_png16(&preview(&depth), &png_path)?;
        atomic::write_bytes(&png_path, &png)
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{context, frame};
    use super::*;
    use ndarray::arr2;

    #[test]
    fn preview_mapping() {
        let d = arr2(&[[1.0, 2.0, 3.0], [f32::NAN, 0.0, -1.0]]);
        assert_eq!(preview(&d), arr2(&[[1, 32768, 65535], [0, 0, 0]]));
        assert_eq!(preview(&arr2(&[[2.0f32, 2.0]])), arr2(&[[65535, 65535]]));
        assert_eq!(preview(&arr2(&[[f32::INFINITY]])), arr2(&[[0]]));
    }

    #[test]
    fn writes_npy_and_png_per_frame() {
        let dir = tempfile::tempdir().unwrap();
        let (dd, cd) = (dir.path().join("depth"), dir.path().join("conf"));
        std::fs::create_dir_all(&dd).unwrap();
        std::fs::create_dir_all(&cd).unwrap();
        let mut s = DepthMaps::new(dd.clone(), cd.clone());
        let f = frame(7, 3, 4);
        s.frame(&f, &context(7, 3, 4)).unwrap();
        let depth = npy::read_f32(&dd.join("000007.npy")).unwrap();
        assert_eq!(depth.shape(), &[3, 4]);
        assert_eq!(depth[[2, 1]], f.points_local[(2, 1, 2)]);
        let conf = npy::read_f32(&cd.join("000007.npy")).unwrap();
        assert_eq!(conf, f.conf.clone().into_dyn());
        let img = image::open(dd.join("000007.png")).unwrap().into_luma16();
        assert_eq!(img.dimensions(), (4, 3));
        let want = preview(&f.points_local.index_axis(Axis(2), 2).to_owned());
        assert_eq!(img.get_pixel(1, 2).0[0], want[(2, 1)]);
        assert_eq!(img.get_pixel(0, 0).0[0], 1);
        assert_eq!(img.get_pixel(3, 2).0[0], 65535);
    }
}
