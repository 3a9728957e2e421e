//! COLMAP's text model: cameras.txt, images.txt and points3D.txt, with the comment headers
//! COLMAP itself writes, every number as `Display` writes it ([`number_text`]).

use std::io::{Result, Write};

use super::super::number_text::{push_f32, push_f64, push_u64};
use super::{Encoding, ImageRecord, Point2d, PointRow};

pub(super) struct Text;

impl Encoding for Text {
    fn extension(&self) -> &'static str {
        "txt"
    }

    fn heads_state_figures(&self) -> bool {
        true
    }

    fn cameras(&self, w: &mut dyn Write, cameras: &[(usize, &ImageRecord)]) -> Result<()> {
        writeln!(w, "# Camera list with one line of data per camera:")?;
        writeln!(w, "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]")?;
        writeln!(w, "# Number of cameras: {}", cameras.len())?;
        for &(id, im) in cameras {
            let k = &im.camera;
            writeln!(
                w,
                "{id} PINHOLE {} {} {} {} {} {}",
                k.width, k.height, k.fx, k.fy, k.cx, k.cy
            )?;
        }
        Ok(())
    }

    fn images_head(&self, w: &mut dyn Write, images: usize, observations: u64) -> Result<()> {
        let per_image = if images == 0 {
            0.0
        } else {
            observations as f64 / images as f64
        };
        writeln!(w, "# Image list with two lines of data per image:")?;
        writeln!(
            w,
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME"
        )?;
        writeln!(w, "#   POINTS2D[] as (X, Y, POINT3D_ID)")?;
        writeln!(
            w,
            "# Number of images: {images}, mean observations per image: {per_image}"
        )
    }

    fn image_head(
        &self,
        w: &mut dyn Write,
        id: usize,
        im: &ImageRecord,
        _points2d: usize,
    ) -> Result<()> {
        let [qw, qx, qy, qz] = im.w2c.wxyz();
        let [tx, ty, tz] = im.w2c.translation();
        writeln!(
            w,
            "{id} {qw} {qx} {qy} {qz} {tx} {ty} {tz} {id} {}",
            im.name
        )
    }

    /// X Y POINT3D_ID, after a space but the first of its line.
    fn point2d(&self, out: &mut Vec<u8>, index: usize, &(x, y, id): &Point2d) {
        if index > 0 {
            out.push(b' ');
        }
        push_f32(out, x);
        out.push(b' ');
        push_f32(out, y);
        out.push(b' ');
        push_u64(out, id);
    }

    fn image_tail(&self, w: &mut dyn Write) -> Result<()> {
        w.write_all(b"\n")
    }

    fn points_head(
        &self,
        w: &mut dyn Write,
        count: u64,
        mean_track: f64,
        mean_error: f64,
    ) -> Result<()> {
        writeln!(w, "# 3D point list with one line of data per point:")?;
        writeln!(
            w,
            "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"
        )?;
        writeln!(
            w,
            "# Number of points: {count}, mean track length: {mean_track}"
        )?;
        writeln!(w, "# Mean reprojection error: {mean_error} px")
    }

    /// id, xyz, rgb, the mean error (-1 without one) and the track.
    fn point(&self, out: &mut Vec<u8>, r: &PointRow) {
        push_u64(out, r.id);
        for c in r.vertex.xyz {
            out.push(b' ');
            push_f32(out, c);
        }
        for c in r.vertex.rgb {
            out.push(b' ');
            push_u64(out, c.into());
        }
        out.push(b' ');
        match r.error {
            Some(e) => push_f64(out, e),
            None => out.extend_from_slice(b"-1"),
        }
        for &(image, idx) in r.track {
            out.push(b' ');
            push_u64(out, image.into());
            out.push(b' ');
            push_u64(out, idx.into());
        }
        out.push(b'\n');
    }
}
