//! COLMAP text model in `colmap/sparse/0/`: cameras.txt and images.txt from this sink,
//! points3D.txt from the point-cloud sink through [`write_points3d`].
//!
//! One PINHOLE camera per image (CAMERA_ID = IMAGE_ID = frame index + 1), sized to the
//! original image. Poses are world-to-camera with the quaternion w first, as COLMAP stores
//! them. POINTS2D lines are empty and points have empty tracks: this is an initialisation
//! for tools that read COLMAP models (e.g. Gaussian splatting), not a matched SfM model.
//! Comment headers are the ones COLMAP itself writes.

use std::collections::BTreeMap;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use super::intrinsics::{Intrinsics, model_intrinsics};
use super::ply::Vertex;
use super::pose::Rigid;
use super::{FrameContext, RunSummary, SequenceInfo, Sink, atomic, check_frame};
use crate::{FrameResult, Result};

/// Writes cameras.txt and images.txt at finish and at each checkpoint.
pub struct Colmap {
    dir: PathBuf,
    /// By frame index; a frame delivered twice keeps its last version.
    images: BTreeMap<usize, ImageRecord>,
}

struct ImageRecord {
    name: String,
    w2c: Rigid,
    camera: Intrinsics,
}

impl Colmap {
    /// `dir` is the model directory (`…/colmap/sparse/0`); it must exist.
    pub fn new(dir: PathBuf) -> Colmap {
        Colmap {
            dir,
            images: BTreeMap::new(),
        }
    }

    fn write(&self) -> Result<()> {
        atomic::write_with(&self.dir.join("cameras.txt"), |w| {
            writeln!(w, "# Camera list with one line of data per camera:")?;
            writeln!(w, "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]")?;
            writeln!(w, "# Number of cameras: {}", self.images.len())?;
            for (&index, im) in &self.images {
                let k = &im.camera;
                writeln!(
                    w,
                    "{} PINHOLE {} {} {} {} {} {}",
                    index + 1,
                    k.width,
                    k.height,
                    k.fx,
                    k.fy,
                    k.cx,
                    k.cy
                )?;
            }
            Ok(())
        })?;
        atomic::write_with(&self.dir.join("images.txt"), |w| {
            writeln!(w, "# Image list with two lines of data per image:")?;
            writeln!(
                w,
                "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME"
            )?;
            writeln!(w, "#   POINTS2D[] as (X, Y, POINT3D_ID)")?;
            writeln!(
                w,
                "# Number of images: {}, mean observations per image: 0",
                self.images.len()
            )?;
            for (&index, im) in &self.images {
                let [qw, qx, qy, qz] = im.w2c.wxyz();
                let [tx, ty, tz] = im.w2c.translation();
                let id = index + 1;
                writeln!(
                    w,
                    "{id} {qw} {qx} {qy} {qz} {tx} {ty} {tz} {id} {}",
                    im.name
                )?;
                // No 2D observations: the second line of each image is empty.
                writeln!(w)?;
            }
            Ok(())
        })
    }
}

/// COLMAP splits an images.txt line at spaces, so whitespace inside a name would corrupt
/// the line; it becomes '_'.
fn colmap_name(name: &str) -> String {
    name.chars()
        .map(|c| if c.is_whitespace() { '_' } else { c })
        .collect()
}

impl Sink for Colmap {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        check_frame(f, ctx)?;
        let w2c = Rigid::from_pose(&f.pose, f.index)?.inverse();
        let (k, _) = model_intrinsics(f, ctx);
        let camera = ctx.crop.intrinsics_to_original(&k);
        self.images.insert(
            f.index,
            ImageRecord {
                name: colmap_name(&ctx.image_name),
                w2c,
                camera,
            },
        );
        Ok(())
    }

    fn checkpoint(&mut self, _summary: &RunSummary) -> Result<()> {
        self.write()
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        self.write()
    }
}

/// Writes points3D.txt atomically: POINT3D_ID (from 1), X Y Z, R G B, ERROR 0, empty track.
/// `count` goes into the header and must equal the number of points the iterator yields.
pub(crate) fn write_points3d(
    path: &Path,
    count: u64,
    points: impl Iterator<Item = io::Result<Vertex>>,
) -> Result<()> {
    atomic::write_with(path, |w| {
        writeln!(w, "# 3D point list with one line of data per point:")?;
        writeln!(
            w,
            "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"
        )?;
        writeln!(w, "# Number of points: {count}, mean track length: 0")?;
        let mut n = 0u64;
        for p in points {
            let p = p?;
            n += 1;
            let ([x, y, z], [r, g, b]) = (p.xyz, p.rgb);
            writeln!(w, "{n} {x} {y} {z} {r} {g} {b} 0")?;
        }
        if n != count {
            return Err(io::Error::other(format!(
                "{n} points written, header says {count}"
            )));
        }
        Ok(())
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::super::test_util::{FOCAL, context, frame, pose};
    use super::*;
    use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3};

    /// Data lines of a COLMAP text file after checking its exact comment header.
    fn data_lines<'a>(text: &'a str, header: &[&str]) -> Vec<&'a str> {
        let lines: Vec<&str> = text.split('\n').collect();
        assert_eq!(&lines[..header.len()], header);
        assert_eq!(lines.last(), Some(&""), "file ends with a newline");
        lines[header.len()..lines.len() - 1].to_vec()
    }

    pub(crate) fn parse_points3d(text: &str) -> Vec<Vertex> {
        let n = text.lines().filter(|l| !l.starts_with('#')).count();
        let header = [
            "# 3D point list with one line of data per point:",
            "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
            &format!("# Number of points: {n}, mean track length: 0"),
        ];
        data_lines(text, &header)
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let t: Vec<&str> = l.split(' ').collect();
                assert_eq!(t.len(), 8, "{l}");
                assert_eq!(t[0].parse::<usize>().unwrap(), i + 1);
                assert_eq!(t[7], "0");
                let f = |j: usize| t[j].parse::<f32>().unwrap();
                let c = |j: usize| t[j].parse::<u8>().unwrap();
                Vertex {
                    xyz: [f(1), f(2), f(3)],
                    rgb: [c(4), c(5), c(6)],
                    conf: 0.0,
                }
            })
            .collect()
    }

    fn c2w_matrix(i: usize) -> Matrix4<f64> {
        let p = pose(i);
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            f64::from(p.q[3]),
            f64::from(p.q[0]),
            f64::from(p.q[1]),
            f64::from(p.q[2]),
        ));
        let mut m = q.to_homogeneous();
        m.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&Vector3::from(p.t.map(f64::from)));
        m
    }

    #[test]
    fn cameras_and_images_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = Colmap::new(dir.path().to_path_buf());
        c.begin(&SequenceInfo::default()).unwrap();
        // Out of order on purpose: files list images by id.
        for i in [2, 0, 1] {
            let mut ctx = context(i, 6, 8);
            if i == 1 {
                ctx.image_name = "has space.jpg".into();
            }
            c.frame(&frame(i, 6, 8), &ctx).unwrap();
        }
        c.finish(&RunSummary::default()).unwrap();

        let cams = std::fs::read_to_string(dir.path().join("cameras.txt")).unwrap();
        let header = [
            "# Camera list with one line of data per camera:",
            "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
            "# Number of cameras: 3",
        ];
        let cams = data_lines(&cams, &header);
        assert_eq!(cams.len(), 3);
        for (i, l) in cams.iter().enumerate() {
            let t: Vec<&str> = l.split(' ').collect();
            assert_eq!(
                &t[..4],
                &[(i + 1).to_string().as_str(), "PINHOLE", "16", "12"]
            );
            let p: Vec<f64> = t[4..].iter().map(|s| s.parse().unwrap()).collect();
            // Original is twice the model size: focal and principal point double.
            assert_eq!(p, vec![2.0 * FOCAL, 2.0 * FOCAL, 8.0, 6.0]);
        }

        let imgs = std::fs::read_to_string(dir.path().join("images.txt")).unwrap();
        let header = [
            "# Image list with two lines of data per image:",
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
            "#   POINTS2D[] as (X, Y, POINT3D_ID)",
            "# Number of images: 3, mean observations per image: 0",
        ];
        let lines = data_lines(&imgs, &header);
        assert_eq!(lines.len(), 6);
        for (i, pair) in lines.chunks(2).enumerate() {
            assert_eq!(pair[1], "", "empty POINTS2D line");
            let t: Vec<&str> = pair[0].split(' ').collect();
            assert_eq!(t.len(), 10);
            assert_eq!(t[0], (i + 1).to_string());
            assert_eq!(t[8], t[0]);
            let name = if i == 1 {
                "has_space.jpg".to_string()
            } else {
                format!("img_{i:03}.jpg")
            };
            assert_eq!(t[9], name);
            let v: Vec<f64> = t[1..8].iter().map(|s| s.parse().unwrap()).collect();
            assert!(((v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + v[3] * v[3]) - 1.0).abs() < 1e-12);
            assert!(v[0] >= 0.0);
            let q = UnitQuaternion::from_quaternion(Quaternion::new(v[0], v[1], v[2], v[3]));
            let mut w2c = q.to_homogeneous();
            w2c.fixed_view_mut::<3, 1>(0, 3)
                .copy_from(&Vector3::new(v[4], v[5], v[6]));
            // w2c · c2w = I: the written pose is the inverse of the model's camera-to-world.
            let err = (w2c * c2w_matrix(i) - Matrix4::identity()).abs().max();
            assert!(err < 1e-6, "frame {i}: {err}");
        }
    }

    #[test]
    fn points3d_count_mismatch_fails_without_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("points3D.txt");
        let v = Vertex {
            xyz: [1.0, 2.0, 3.0],
            rgb: [4, 5, 6],
            conf: 1.0,
        };
        assert!(write_points3d(&p, 2, std::iter::once(Ok(v))).is_err());
        assert!(!p.exists());
        write_points3d(&p, 1, std::iter::once(Ok(v))).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.ends_with("\n1 1 2 3 4 5 6 0\n"), "{text}");
        assert_eq!(parse_points3d(&text).len(), 1);
    }
}
