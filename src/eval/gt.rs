//! Ground truth in the common forms, read into one shape: camera-to-world poses keyed by frame
//! index or by timestamp, and optionally per-frame depth and intrinsics.
//!
//! `--gt` may name
//! - a `.npz` file, or a directory holding `condition.npz`: `poses` (N,4,4) camera-to-world,
//!   and optionally `intrinsics` (N,3,3) and `depths` (N,H,W) in metres;
//! - another reconstruction directory (it has cameras.json): its poses, depth maps (at model
//!   resolution) and points.ply, so that one run can be scored against another;
//! - a TUM trajectory file (`timestamp tx ty tz qx qy qz qw`, camera-to-world, `#` comments);
//! - a directory with any of: `groundtruth.txt` or `trajectory.tum` (TUM), `poses/` (one
//!   camera-to-world 4×4 or 3×4 text file per frame), `depth/` (16-bit PNGs, divided by the
//!   depth scale, or float32 `.npy` in metres), `intrinsics.txt` (a 3×3 matrix or `fx fy cx cy`).
//!
//! Per-frame files are taken in natural file-name order, the i-th for the run's frame i.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix4, Quaternion, UnitQuaternion, Vector3};
use ndarray::{Array2, Array3, Axis, Ix2, Ix3};

use super::run_dir::RunDir;
use crate::sources::inputs::natural_cmp;
use crate::{Error, Result};

/// How ground-truth poses are matched to the run's frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Keys {
    /// Entry i is frame i.
    Index,
    /// By timestamp, within a tolerance (TUM's `associate.py`).
    Timestamp,
}

pub enum Depths {
    /// (N, H, W) metres, at the original images' resolution.
    Arrays(Array3<f32>),
    /// One file per frame; PNG values are divided by `png_scale`.
    Files { paths: Vec<PathBuf>, png_scale: f64 },
    /// Another run's maps, at model resolution.
    Run,
}

pub struct GroundTruth {
    /// What was read, for the report.
    pub describe: String,
    pub keys: Keys,
    /// (key, camera-to-world): key is the index or the timestamp.
    pub poses: Vec<(f64, Matrix4<f64>)>,
    pub depths: Option<Depths>,
    /// One per frame, or one for all.
    pub intrinsics: Option<Vec<Matrix3<f64>>>,
    /// Set when the ground truth is another run.
    pub run: Option<RunDir>,
}

impl GroundTruth {
    pub fn open(path: &Path, png_depth_scale: f64) -> Result<GroundTruth> {
        if path.is_file() {
            return if path.extension().is_some_and(|e| e == "npz") {
                read_npz(path)
            } else {
                let poses = read_tum(path)?;
                Ok(GroundTruth {
                    describe: format!("TUM trajectory {}", path.display()),
                    keys: Keys::Timestamp,
                    poses,
                    depths: None,
                    intrinsics: None,
                    run: None,
                })
            };
        }
        if !path.is_dir() {
            return Err(Error::Invalid(format!(
                "ground truth {}: no such file or directory",
                path.display()
            )));
        }
        if path.join("condition.npz").is_file() {
            return read_npz(&path.join("condition.npz"));
        }
        if path.join("cameras.json").is_file() {
            let run = RunDir::open(path)?;
            let poses = (0..run.frames.len())
                .map(|i| (i as f64, run.c2w(i)))
                .collect();
            return Ok(GroundTruth {
                describe: format!("reconstruction {}", path.display()),
                keys: Keys::Index,
                poses,
                depths: run.has_depth().then_some(Depths::Run),
                intrinsics: None,
                run: Some(run),
            });
        }
        read_components(path, png_depth_scale)
    }

    /// The ground-truth depth of the depth source's i-th frame, in metres; None past the end.
    pub fn depth(&self, i: usize) -> Result<Option<Array2<f32>>> {
        match &self.depths {
            None => Ok(None),
            Some(Depths::Arrays(a)) => {
                Ok((i < a.len_of(Axis(0))).then(|| a.index_axis(Axis(0), i).to_owned()))
            }
            Some(Depths::Files { paths, png_scale }) => match paths.get(i) {
                None => Ok(None),
                Some(p) => read_depth_file(p, *png_scale).map(Some),
            },
            Some(Depths::Run) => {
                let run = self.run.as_ref().expect("Depths::Run comes with its run");
                if i < run.frames.len() {
                    run.depth(i).map(Some)
                } else {
                    Ok(None)
                }
            }
        }
    }

    pub fn depth_frames(&self) -> usize {
        match &self.depths {
            None => 0,
            Some(Depths::Arrays(a)) => a.len_of(Axis(0)),
            Some(Depths::Files { paths, .. }) => paths.len(),
            Some(Depths::Run) => self.run.as_ref().map_or(0, |r| r.frames.len()),
        }
    }

    pub fn intrinsics(&self, i: usize) -> Option<Matrix3<f64>> {
        let k = self.intrinsics.as_ref()?;
        if k.len() == 1 {
            Some(k[0])
        } else {
            k.get(i).copied()
        }
    }
}

fn invalid(path: &Path, reason: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("{}: {reason}", path.display()))
}

fn check_pose(path: &Path, what: &str, m: &Matrix4<f64>) -> Result<()> {
    if !m.iter().all(|v| v.is_finite()) {
        return Err(invalid(
            path,
            format!("{what}: pose is not finite: {:?}", m.transpose().as_slice()),
        ));
    }
    let r = m.fixed_view::<3, 3>(0, 0);
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err > 1e-3 {
        return Err(invalid(
            path,
            format!("{what}: rotation is not orthonormal (|RᵀR − I| = {err:.2e})"),
        ));
    }
    Ok(())
}

fn read_npz(path: &Path) -> Result<GroundTruth> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut zip = zip::ZipArchive::new(file)
        .map_err(|e| invalid(path, format!("not a .npz (zip) file: {e}")))?;
    let mut array = |name: &str| -> Result<Option<ndarray::ArrayD<f32>>> {
        let entry = format!("{name}.npy");
        let mut f = match zip.by_name(&entry) {
            Ok(f) => f,
            Err(zip::result::ZipError::FileNotFound) => return Ok(None),
            Err(e) => return Err(invalid(path, format!("{entry}: {e}"))),
        };
        let mut bytes = Vec::new();
        std::io::Read::read_to_end(&mut f, &mut bytes)
            .map_err(|e| invalid(path, format!("{entry}: {e}")))?;
        crate::fs::npy::from_bytes_f32(&bytes)
            .map(Some)
            .map_err(|e| invalid(path, format!("{entry}: {e}")))
    };
    let poses = array("poses")?.ok_or_else(|| invalid(path, "no `poses` array"))?;
    let intrinsics = array("intrinsics")?;
    let depths = array("depths")?;
    let poses = poses
        .into_dimensionality::<Ix3>()
        .ok()
        .filter(|p| p.shape()[1..] == [4, 4])
        .ok_or_else(|| invalid(path, "`poses` must be (N, 4, 4)"))?;
    let mut out = Vec::new();
    for (i, p) in poses.outer_iter().enumerate() {
        let m = Matrix4::from_fn(|a, b| f64::from(p[(a, b)]));
        check_pose(path, &format!("poses[{i}]"), &m)?;
        out.push((i as f64, m));
    }
    let intrinsics = match intrinsics {
        None => None,
        Some(k) => {
            let k = k
                .into_dimensionality::<Ix3>()
                .ok()
                .filter(|k| k.shape()[1..] == [3, 3])
                .ok_or_else(|| invalid(path, "`intrinsics` must be (N, 3, 3)"))?;
            Some(
                k.outer_iter()
                    .map(|k| Matrix3::from_fn(|a, b| f64::from(k[(a, b)])))
                    .collect(),
            )
        }
    };
    let depths = match depths {
        None => None,
        Some(d) => Some(Depths::Arrays(
            d.into_dimensionality::<Ix3>()
                .map_err(|_| invalid(path, "`depths` must be (N, H, W)"))?,
        )),
    };
    Ok(GroundTruth {
        describe: format!(
            "{} (poses{}{})",
            path.display(),
            if intrinsics.is_some() {
                ", intrinsics"
            } else {
                ""
            },
            if depths.is_some() { ", depths" } else { "" }
        ),
        keys: Keys::Index,
        poses: out,
        depths,
        intrinsics,
        run: None,
    })
}

/// Numbers of a text line, separated by spaces, tabs or commas (as `associate.py` reads them).
fn numbers(line: &str) -> std::result::Result<Vec<f64>, String> {
    line.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|w| !w.is_empty())
        .map(|w| {
            w.parse::<f64>()
                .map_err(|_| format!("{w:?} is not a number"))
        })
        .collect()
}

pub fn read_tum(path: &Path) -> Result<Vec<(f64, Matrix4<f64>)>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut out: Vec<(f64, Matrix4<f64>)> = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let at = |r: String| invalid(path, format!("line {}: {r}", n + 1));
        let v = numbers(line).map_err(at)?;
        if v.len() != 8 {
            return Err(at(format!(
                "{} values, expected 8 (timestamp tx ty tz qx qy qz qw)",
                v.len()
            )));
        }
        if !v.iter().all(|x| x.is_finite()) {
            return Err(at(format!("not finite: {line}")));
        }
        let q = Quaternion::new(v[7], v[4], v[5], v[6]);
        if q.norm().is_nan() || q.norm() <= 1e-9 {
            return Err(at("the quaternion is zero".to_string()));
        }
        let r = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
        m.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&Vector3::new(v[1], v[2], v[3]));
        if out.iter().any(|(t, _)| *t == v[0]) {
            return Err(at(format!("timestamp {} appears twice", v[0])));
        }
        out.push((v[0], m));
    }
    if out.is_empty() {
        return Err(invalid(
            path,
            "no poses (expected lines `timestamp tx ty tz qx qy qz qw`)",
        ));
    }
    Ok(out)
}

fn sorted_files(dir: &Path, exts: &[&str]) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| exts.contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    files.sort_by(|a, b| {
        natural_cmp(
            &a.file_name().unwrap_or_default().to_string_lossy(),
            &b.file_name().unwrap_or_default().to_string_lossy(),
        )
    });
    Ok(files)
}

fn read_pose_file(path: &Path) -> Result<Matrix4<f64>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let v = numbers(&text).map_err(|r| invalid(path, r))?;
    if v.len() != 16 && v.len() != 12 {
        return Err(invalid(
            path,
            format!(
                "{} numbers, expected a 4×4 or 3×4 camera-to-world matrix",
                v.len()
            ),
        ));
    }
    let mut m = Matrix4::identity();
    for (i, x) in v.iter().enumerate() {
        m[(i / 4, i % 4)] = *x;
    }
    check_pose(path, "pose", &m)?;
    Ok(m)
}

fn read_intrinsics(path: &Path) -> Result<Matrix3<f64>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let v = numbers(&text).map_err(|r| invalid(path, r))?;
    let k = match v.len() {
        9 => Matrix3::from_row_slice(&v),
        4 => Matrix3::new(v[0], 0.0, v[2], 0.0, v[1], v[3], 0.0, 0.0, 1.0),
        n => {
            return Err(invalid(
                path,
                format!("{n} numbers, expected a 3×3 matrix or `fx fy cx cy`"),
            ));
        }
    };
    if !(k.iter().all(|x| x.is_finite()) && k[(0, 0)] > 0.0 && k[(1, 1)] > 0.0) {
        return Err(invalid(path, "focal lengths must be positive and finite"));
    }
    Ok(k)
}

fn read_depth_file(path: &Path, png_scale: f64) -> Result<Array2<f32>> {
    let is_npy = path.extension().is_some_and(|e| e == "npy");
    if is_npy {
        return crate::fs::npy::read_f32(path)?
            .into_dimensionality::<Ix2>()
            .map_err(|_| invalid(path, "expected a 2-D H×W depth map"));
    }
    let img = image::open(path)
        .map_err(|e| invalid(path, format!("cannot read the depth image: {e}")))?;
    let image::DynamicImage::ImageLuma16(img) = img else {
        return Err(invalid(
            path,
            format!("depth PNG must be 16-bit grey, found {:?}", img.color()),
        ));
    };
    let (w, h) = img.dimensions();
    // 0 is "no measurement" (TUM, ScanNet, 7-Scenes): NaN keeps it out of every mask.
    Ok(Array2::from_shape_fn((h as usize, w as usize), |(v, u)| {
        let d = img.get_pixel(u as u32, v as u32).0[0];
        if d == 0 {
            f32::NAN
        } else {
            (f64::from(d) / png_scale) as f32
        }
    }))
}

fn read_components(dir: &Path, png_scale: f64) -> Result<GroundTruth> {
    let mut parts = Vec::new();
    let tum = ["groundtruth.txt", "trajectory.tum"]
        .iter()
        .map(|n| dir.join(n))
        .find(|p| p.is_file());
    let (keys, poses) = if let Some(tum) = tum {
        parts.push(
            tum.file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned(),
        );
        (Keys::Timestamp, read_tum(&tum)?)
    } else if dir.join("poses").is_dir() {
        parts.push("poses/".into());
        let files = sorted_files(&dir.join("poses"), &["txt"])?;
        let poses = files
            .iter()
            .enumerate()
            .map(|(i, f)| Ok((i as f64, read_pose_file(f)?)))
            .collect::<Result<Vec<_>>>()?;
        (Keys::Index, poses)
    } else {
        return Err(Error::Invalid(format!(
            "ground truth {}: no poses found (expected condition.npz, cameras.json, groundtruth.txt, trajectory.tum or poses/)",
            dir.display()
        )));
    };
    if poses.is_empty() {
        return Err(invalid(dir, "no pose files in poses/"));
    }
    let depths = if dir.join("depth").is_dir() {
        parts.push("depth/".into());
        let paths = sorted_files(&dir.join("depth"), &["png", "npy"])?;
        Some(Depths::Files { paths, png_scale })
    } else {
        None
    };
    let intrinsics = if dir.join("intrinsics.txt").is_file() {
        parts.push("intrinsics.txt".into());
        Some(vec![read_intrinsics(&dir.join("intrinsics.txt"))?])
    } else {
        None
    };
    Ok(GroundTruth {
        describe: format!("{} ({})", dir.display(), parts.join(", ")),
        keys,
        poses,
        depths,
        intrinsics,
        run: None,
    })
}

/// Timestamps of the run's frames from a file: `timestamp [name]` per line (TUM's `rgb.txt`
/// form; `#` comments). With names, frames are matched by image file name, else by order.
pub fn read_frame_times(path: &Path, images: &[String]) -> Result<Vec<f64>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut rows: Vec<(f64, Option<String>)> = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut words = line.split_whitespace();
        let t = words.next().unwrap_or_default();
        let t: f64 = t
            .parse()
            .ok()
            .filter(|t: &f64| t.is_finite())
            .ok_or_else(|| invalid(path, format!("line {}: {t:?} is not a timestamp", n + 1)))?;
        let name = words.next().map(|w| {
            Path::new(w)
                .file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned()
        });
        rows.push((t, name));
    }
    if rows.iter().all(|r| r.1.is_some()) && !rows.is_empty() {
        images
            .iter()
            .map(|img| {
                rows.iter()
                    .find(|r| r.1.as_deref() == Some(img.as_str()))
                    .map(|r| r.0)
                    .ok_or_else(|| invalid(path, format!("no timestamp for image {img:?}")))
            })
            .collect()
    } else if rows.len() >= images.len() {
        Ok(rows.iter().take(images.len()).map(|r| r.0).collect())
    } else {
        Err(invalid(
            path,
            format!("{} timestamps for {} frames", rows.len(), images.len()),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tum_lines_become_poses_and_bad_ones_name_their_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("gt.txt");
        std::fs::write(
            &p,
            "# t x y z qx qy qz qw\n1.5 1 2 3 0 0 0 2\n1.6,0,0,0,0,0,1,0\n",
        )
        .unwrap();
        let poses = read_tum(&p).unwrap();
        assert_eq!(poses.len(), 2);
        assert_eq!(poses[0].0, 1.5);
        assert_eq!(poses[0].1[(0, 3)], 1.0);
        assert!((poses[1].1[(0, 0)] + 1.0).abs() < 1e-15, "180° about z");
        std::fs::write(&p, "1 0 0 0 0 0 0 1\n2 nan 0 0 0 0 0 1\n").unwrap();
        let e = read_tum(&p).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("not finite"), "{e}");
        std::fs::write(&p, "1 0 0 0 0 0 1\n").unwrap();
        assert!(read_tum(&p).unwrap_err().to_string().contains("7 values"));
    }

    #[test]
    fn frame_times_by_name_or_by_order() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rgb.txt");
        std::fs::write(&p, "# timestamp filename\n10.0 rgb/b.png\n11.0 rgb/a.png\n").unwrap();
        let names = vec!["a.png".to_string(), "b.png".to_string()];
        assert_eq!(read_frame_times(&p, &names).unwrap(), vec![11.0, 10.0]);
        std::fs::write(&p, "10.0\n11.0\n12.0\n").unwrap();
        assert_eq!(read_frame_times(&p, &names).unwrap(), vec![10.0, 11.0]);
        std::fs::write(&p, "10.0\n").unwrap();
        assert!(read_frame_times(&p, &names).is_err());
    }
}
