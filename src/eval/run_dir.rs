//! A directory that `wint3r reconstruct` wrote, read back for scoring: poses and intrinsics from
//! cameras.json, completeness from run.json, depth and confidence maps, and points.ply.

use std::path::{Path, PathBuf};

use nalgebra::Matrix4;
use ndarray::{Array2, Ix2};
use serde::Deserialize;

use super::ply::{self, Cloud};
use crate::writers::{CropGeometry, Intrinsics};
use crate::{Error, Result};

#[derive(Deserialize)]
struct CamerasFile {
    format: String,
    frames: Vec<CameraRecord>,
}

#[derive(Clone, Debug, Deserialize)]
pub struct CameraRecord {
    pub index: usize,
    pub image: String,
    #[serde(default)]
    pub timestamp: Option<f64>,
    pub c2w: [[f64; 4]; 4],
    pub intrinsics: Intrinsics,
    pub model_intrinsics: Intrinsics,
}

#[derive(Deserialize)]
struct RunFile {
    complete: bool,
    #[serde(default)]
    masks: Option<MasksRecord>,
}

#[derive(Deserialize)]
struct MasksRecord {
    dir: PathBuf,
}

pub struct RunDir {
    pub dir: PathBuf,
    /// run.json's `complete` (false when it is missing: nothing says the run finished).
    pub complete: bool,
    pub frames: Vec<CameraRecord>,
    /// The folder of the masks the run dropped pixels by (run.json's `masks`), if any.
    pub masks: Option<PathBuf>,
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_slice(&bytes).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))
}

impl RunDir {
    pub fn open(dir: &Path) -> Result<RunDir> {
        let cameras = dir.join("cameras.json");
        if !cameras.is_file() {
            return Err(Error::Invalid(format!(
                "{}: not a reconstruction directory (no cameras.json; `wint3r reconstruct` writes it)",
                dir.display()
            )));
        }
        let file: CamerasFile = read_json(&cameras)?;
        if file.format != "wint3r-cameras" {
            return Err(Error::Invalid(format!(
                "{}: format {:?}, expected \"wint3r-cameras\"",
                cameras.display(),
                file.format
            )));
        }
        let run = dir.join("run.json");
        let (complete, masks) = match run.is_file() {
            true => {
                let f = read_json::<RunFile>(&run)?;
                (f.complete, f.masks.map(|m| m.dir))
            }
            false => (false, None),
        };
        for (i, f) in file.frames.iter().enumerate() {
            if f.index != i {
                return Err(Error::Invalid(format!(
                    "{}: frame {i} of the list has index {} (frames must be 0, 1, 2, … in order)",
                    cameras.display(),
                    f.index
                )));
            }
            if !f.c2w.iter().flatten().all(|v| v.is_finite()) {
                return Err(Error::Invalid(format!(
                    "{}: frame {i}: c2w is not finite",
                    cameras.display()
                )));
            }
        }
        Ok(RunDir {
            dir: dir.to_path_buf(),
            complete,
            frames: file.frames,
            masks,
        })
    }

    pub fn c2w(&self, i: usize) -> Matrix4<f64> {
        let r = &self.frames[i].c2w;
        Matrix4::from_fn(|a, b| r[a][b])
    }

    /// The resize and crop that took the original image to the model image, recovered from the
    /// two intrinsics cameras.json records (`fx_orig = fx_model / s_x`, `cx_orig = (cx_model +
    /// crop_x) / s_x`); sizes and offsets are whole pixels, so rounding removes the float error.
    pub fn crop(&self, i: usize) -> Result<CropGeometry> {
        let (o, m) = (&self.frames[i].intrinsics, &self.frames[i].model_intrinsics);
        let (sx, sy) = (m.fx / o.fx, m.fy / o.fy);
        if !(sx.is_finite() && sy.is_finite() && sx > 0.0 && sy > 0.0) {
            return Err(Error::Invalid(format!(
                "{}: frame {i}: intrinsics give no resize factor (fx {} → {}, fy {} → {})",
                self.dir.join("cameras.json").display(),
                o.fx,
                m.fx,
                o.fy,
                m.fy
            )));
        }
        let resized_w = (f64::from(o.width) * sx).round() as u32;
        let resized_h = (f64::from(o.height) * sy).round() as u32;
        let (sx, sy) = (
            f64::from(resized_w) / f64::from(o.width),
            f64::from(resized_h) / f64::from(o.height),
        );
        Ok(CropGeometry {
            resized_w,
            resized_h,
            crop_x: (o.cx * sx - m.cx).round() as i32,
            crop_y: (o.cy * sy - m.cy).round() as i32,
            orig_w: o.width,
            orig_h: o.height,
        })
    }

    fn map(&self, sub: &str, i: usize) -> Result<Array2<f32>> {
        let path = self.dir.join(sub).join(format!("{i:06}.npy"));
        let m = &self.frames[i].model_intrinsics;
        let a = crate::fs::npy::read_f32(&path)?
            .into_dimensionality::<Ix2>()
            .map_err(|_| Error::Invalid(format!("{}: expected a 2-D H×W map", path.display())))?;
        if a.dim() != (m.height as usize, m.width as usize) {
            return Err(Error::Invalid(format!(
                "{}: map is {:?} (H, W), cameras.json says the model image is {}×{}",
                path.display(),
                a.dim(),
                m.height,
                m.width
            )));
        }
        Ok(a)
    }

    pub fn has_depth(&self) -> bool {
        self.dir.join("depth").join("000000.npy").is_file()
    }

    pub fn depth(&self, i: usize) -> Result<Array2<f32>> {
        self.map("depth", i)
    }

    pub fn conf(&self, i: usize) -> Result<Array2<f32>> {
        self.map("conf", i)
    }

    pub fn has_cloud(&self) -> bool {
        self.dir.join("points.ply").is_file()
    }

    pub fn cloud(&self) -> Result<Cloud> {
        ply::read(&self.dir.join("points.ply"))
    }
}
