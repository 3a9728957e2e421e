//! transforms.json in nerfstudio's format, the start for NeRF and Gaussian-splatting trainers
//! (nerfstudio, gsplat, and the 3DGS trainers that read it): per frame `file_path`,
//! `transform_matrix` and the pinhole intrinsics of the original image (`fl_x`, `fl_y`, `cx`,
//! `cy`, `w`, `h`), and `ply_file_path` = points.ply as the splats' initialisation.
//!
//! nerfstudio wants camera-to-world matrices with OpenGL camera axes (x right, y up, z back):
//! `transform_matrix = c2w · diag(1, −1, −1, 1)` of the OpenCV pose. The world itself stays the
//! model's (frame 0's camera, OpenCV axes), which is also points.ply's, so the points need no
//! change. `file_path` is relative to transforms.json: into the input folder when the caller
//! gave one; for a video, the decoded frame (original size) written as `images/NAME.png`; else
//! the bare image name.

use std::collections::BTreeMap;
use std::path::{Component, Path, PathBuf};

use serde_json::json;

use super::points::CloudHandoff;
use super::scene::SceneCameras;
use super::{FrameContext, RunSummary, SequenceInfo, Sink};
use crate::fs::atomic;
use crate::{Error, FrameResult, Result};

/// The folder beside transforms.json that decoded video frames are written to.
pub const IMAGES: &str = "images";

/// Writes transforms.json at finish (and at checkpoints, without `ply_file_path`).
pub struct Transforms {
    path: PathBuf,
    cloud: CloudHandoff,
    /// The input images' folder as seen from transforms.json's folder.
    images: Option<PathBuf>,
    cameras: SceneCameras,
    /// Frame index → the decoded frame written beside transforms.json (video input).
    written: BTreeMap<usize, PathBuf>,
}

impl Transforms {
    /// `images_dir`: the folder the input images are in, if any.
    pub(crate) fn new(path: PathBuf, cloud: CloudHandoff, images_dir: Option<&Path>) -> Transforms {
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let images = images_dir.map(|d| relative_to(d, &base));
        Transforms {
            path,
            cloud,
            images,
            cameras: SceneCameras::default(),
            written: BTreeMap::new(),
        }
    }

    fn write(&self, ply: Option<&Path>) -> Result<()> {
        let frames: Vec<_> = self
            .cameras
            .iter()
            .map(|c| {
                let m = c.c2w.matrix_rows();
                // Right-multiplying by diag(1, −1, −1, 1) negates the y and z columns.
                let gl: Vec<[f64; 4]> = m
                    .iter()
                    .map(|r| [r[0], -r[1], -r[2], r[3]].map(|v| v + 0.0))
                    .collect();
                let file = match (self.written.get(&c.index), &self.images) {
                    (Some(png), _) => png.clone(),
                    (None, Some(dir)) => dir.join(&c.name),
                    (None, None) => PathBuf::from(&c.name),
                };
                let k = &c.k;
                json!({
                    "file_path": file.to_string_lossy(),
                    "transform_matrix": gl,
                    "fl_x": k.fx, "fl_y": k.fy, "cx": k.cx, "cy": k.cy,
                    "w": k.width, "h": k.height,
                    "colmap_im_id": c.index + 1,
                })
            })
            .collect();
        let mut doc = json!({
            "camera_model": "OPENCV",
            "frames": frames,
        });
        if let Some(ply) = ply {
            let base = self.path.parent().unwrap_or(Path::new(""));
            doc["ply_file_path"] = json!(relative_to(ply, base).to_string_lossy());
        }
        let mut text =
            serde_json::to_string_pretty(&doc).map_err(|e| Error::Invalid(e.to_string()))?;
        text.push('\n');
        atomic::write_bytes(&self.path, text.as_bytes())
    }
}

/// `path` as seen from folder `base`: relative when both resolve, else absolute (or as given).
fn relative_to(path: &Path, base: &Path) -> PathBuf {
    let (Ok(p), Ok(b)) = (path.canonicalize(), base.canonicalize()) else {
        return std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    };
    let (pc, bc): (Vec<Component>, Vec<Component>) =
        (p.components().collect(), b.components().collect());
    let common = pc.iter().zip(&bc).take_while(|(a, b)| a == b).count();
    let mut out = PathBuf::new();
    for _ in common..bc.len() {
        out.push("..");
    }
    for c in &pc[common..] {
        out.push(c);
    }
    if out.as_os_str().is_empty() {
        out.push(".");
    }
    out
}

impl Sink for Transforms {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        if let Some(img) = &ctx.original {
            let rel = PathBuf::from(IMAGES).join(format!("{}.png", ctx.image_name));
            let path = self.path.parent().unwrap_or(Path::new("")).join(&rel);
            let mut png = Vec::new();
            img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                .map_err(|e| Error::io(&path, std::io::Error::other(e)))?;
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
            }
            atomic::write_bytes(&path, &png)?;
            self.written.insert(f.index, rel);
        }
        self.cameras.record(f, ctx)
    }

    fn checkpoint(&mut self, _summary: &RunSummary) -> Result<()> {
        self.write(None)
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        // Writers refuses nerfstudio without ply, so the cloud is points.ply.
        let cloud = self.cloud.get("transforms.json")?;
        self.write(cloud.ply_path())
    }
}
