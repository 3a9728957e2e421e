//! COLMAP's binary model: cameras.bin, images.bin and points3D.bin, little-endian as COLMAP
//! writes them (`WriteBinaryLittleEndian` in its reconstruction I/O): per camera its id (u32),
//! model id (i32, PINHOLE = 1), width and height (u64) and parameters (f64); per image its id
//! (u32), quaternion and translation (f64, w first), camera id (u32), name ending in a NUL,
//! the count of its 2D points (u64) and each as x, y (f64) and POINT3D_ID (u64); per point
//! its id (u64), xyz (f64), rgb (u8), error (f64), track length (u64) and each observation as
//! IMAGE_ID and POINT2D_IDX (u32). Each file starts with its count (u64).

use std::io::{Result, Write};

use super::{Encoding, ImageRecord, Point2d, PointRow};

/// COLMAP's model id of PINHOLE (fx, fy, cx, cy).
const PINHOLE: i32 = 1;

pub(super) struct Binary;

impl Encoding for Binary {
    fn extension(&self) -> &'static str {
        "bin"
    }

    fn heads_state_figures(&self) -> bool {
        false
    }

    fn cameras(&self, w: &mut dyn Write, cameras: &[(usize, &ImageRecord)]) -> Result<()> {
        w.write_all(&(cameras.len() as u64).to_le_bytes())?;
        for &(id, im) in cameras {
            let k = &im.camera;
            w.write_all(&id_u32(id)?.to_le_bytes())?;
            w.write_all(&PINHOLE.to_le_bytes())?;
            w.write_all(&u64::from(k.width).to_le_bytes())?;
            w.write_all(&u64::from(k.height).to_le_bytes())?;
            for p in [k.fx, k.fy, k.cx, k.cy] {
                w.write_all(&p.to_le_bytes())?;
            }
        }
        Ok(())
    }

    fn images_head(&self, w: &mut dyn Write, images: usize, _observations: u64) -> Result<()> {
        w.write_all(&(images as u64).to_le_bytes())
    }

    fn image_head(
        &self,
        w: &mut dyn Write,
        id: usize,
        im: &ImageRecord,
        points2d: usize,
    ) -> Result<()> {
        let id = id_u32(id)?;
        w.write_all(&id.to_le_bytes())?;
        for v in im.w2c.wxyz().into_iter().chain(im.w2c.translation()) {
            w.write_all(&v.to_le_bytes())?;
        }
        w.write_all(&id.to_le_bytes())?;
        // A file name holds no NUL; the name is the one written to images.txt.
        w.write_all(im.name.as_bytes())?;
        w.write_all(&[0])?;
        w.write_all(&(points2d as u64).to_le_bytes())
    }

    fn point2d(&self, out: &mut Vec<u8>, _index: usize, &(x, y, id): &Point2d) {
        out.extend_from_slice(&f64::from(x).to_le_bytes());
        out.extend_from_slice(&f64::from(y).to_le_bytes());
        out.extend_from_slice(&id.to_le_bytes());
    }

    fn image_tail(&self, _w: &mut dyn Write) -> Result<()> {
        Ok(())
    }

    fn points_head(
        &self,
        w: &mut dyn Write,
        count: u64,
        _mean_track: f64,
        _mean_error: f64,
    ) -> Result<()> {
        w.write_all(&count.to_le_bytes())
    }

    fn point(&self, out: &mut Vec<u8>, r: &PointRow) {
        out.extend_from_slice(&r.id.to_le_bytes());
        for c in r.vertex.xyz {
            out.extend_from_slice(&f64::from(c).to_le_bytes());
        }
        out.extend_from_slice(&r.vertex.rgb);
        out.extend_from_slice(&r.error.unwrap_or(-1.0).to_le_bytes());
        out.extend_from_slice(&(r.track.len() as u64).to_le_bytes());
        for &(image, idx) in r.track {
            out.extend_from_slice(&image.to_le_bytes());
            out.extend_from_slice(&idx.to_le_bytes());
        }
    }
}

/// COLMAP's camera and image ids are u32.
fn id_u32(id: usize) -> Result<u32> {
    u32::try_from(id).map_err(|_| std::io::Error::other(format!("image id {id} exceeds u32")))
}
