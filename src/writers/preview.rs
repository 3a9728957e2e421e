//! preview.png: a rendered oblique view of the points and the camera path, 1024×768, so that a
//! run on a server leaves something to glance at. Orthographic, from above and behind the
//! first camera (30° up, 35° to the side, in the y-up axes of [`super::scene`]); points are
//! 2×2 splats with a depth test; frustums and the path are drawn over them, blue → red.
//! The view frames the central 98% of the points and the cameras ([`central_box`]), so a few
//! far outliers do not shrink the scene to a dot.

use std::path::PathBuf;

use image::{ImageEncoder, RgbImage, codecs::png::PngEncoder};
use nalgebra::{Point3, Vector3};

use super::points::CloudHandoff;
use super::scene::{
    FRUSTUM_EDGES, SceneCameras, central_box, frustum_corners, frustum_size, gl_centre, gl_matrix,
    gl_point, path_colour,
};
use super::{FrameContext, RunSummary, SequenceInfo, Sink};
use crate::fs::atomic;
use crate::{Error, FrameResult, Result};

pub(crate) const WIDTH: u32 = 1024;
pub(crate) const HEIGHT: u32 = 768;
pub(crate) const BACKGROUND: [u8; 3] = [24, 24, 28];

/// Writes preview.png at finish.
pub struct Preview {
    path: PathBuf,
    cloud: CloudHandoff,
    cameras: SceneCameras,
}

impl Preview {
    pub(crate) fn new(path: PathBuf, cloud: CloudHandoff) -> Preview {
        Preview {
            path,
            cloud,
            cameras: SceneCameras::default(),
        }
    }
}

impl Sink for Preview {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        self.cameras.record(f, ctx)
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        let cloud = self.cloud.get("preview.png")?;
        let image = render(&cloud, &self.cameras)?;
        let mut png = Vec::new();
        PngEncoder::new(&mut png)
            .write_image(
                image.as_raw(),
                WIDTH,
                HEIGHT,
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|e| Error::Invalid(format!("preview.png: {e}")))?;
        atomic::write_bytes(&self.path, &png)
    }
}

/// The orthographic view: screen axes and depth axis in glTF world axes.
struct View {
    centre: Vector3<f64>,
    right: Vector3<f64>,
    up: Vector3<f64>,
    forward: Vector3<f64>,
    scale: f64,
}

impl View {
    fn oblique(centre: Vector3<f64>) -> View {
        let (az, el) = (35f64.to_radians(), 30f64.to_radians());
        // From the centre towards the eye: behind (+z) and above (+y) the first camera.
        let to_eye = Vector3::new(az.sin() * el.cos(), el.sin(), az.cos() * el.cos());
        let forward = -to_eye;
        let right = forward.cross(&Vector3::y()).normalize();
        let up = right.cross(&forward);
        View {
            centre,
            right,
            up,
            forward,
            scale: 1.0,
        }
    }

    /// (x right, y up, depth) relative to the centre, in world units.
    fn project(&self, p: Vector3<f64>) -> [f64; 3] {
        let d = p - self.centre;
        [d.dot(&self.right), d.dot(&self.up), d.dot(&self.forward)]
    }

    /// Pixel coordinates (x right, y down) and depth.
    fn pixel(&self, p: Vector3<f64>) -> (f64, f64, f64) {
        let [x, y, z] = self.project(p);
        (
            f64::from(WIDTH) / 2.0 + x * self.scale,
            f64::from(HEIGHT) / 2.0 - y * self.scale,
            z,
        )
    }
}

fn gl(p: [f32; 3]) -> Vector3<f64> {
    Vector3::from(gl_point(p).map(f64::from))
}

pub(crate) fn render(
    cloud: &super::points::FinishedCloud,
    cams: &SceneCameras,
) -> Result<RgbImage> {
    let (centre, half) = central_box(cloud, cams)?;
    let centres: Vec<Vector3<f64>> = cams
        .iter()
        .map(|c| Vector3::from(gl_centre(&c.c2w).map(f64::from)))
        .collect();
    let mut view = View::oblique(centre);
    // Fit the central box's corners and the camera centres.
    let (mut half_w, mut half_h) = (1e-9f64, 1e-9f64);
    let corners = (0..8).map(|i| {
        let s = |b: usize| if i >> b & 1 == 1 { 1.0 } else { -1.0 };
        centre + Vector3::new(s(0) * half.x, s(1) * half.y, s(2) * half.z)
    });
    for p in corners.chain(centres.iter().copied()) {
        let [x, y, _] = view.project(p);
        half_w = half_w.max(x.abs());
        half_h = half_h.max(y.abs());
    }
    view.scale = 0.48 * (f64::from(WIDTH) / half_w).min(f64::from(HEIGHT) / half_h);

    let mut image = RgbImage::from_pixel(WIDTH, HEIGHT, image::Rgb(BACKGROUND));
    let mut depth = vec![f64::INFINITY; (WIDTH * HEIGHT) as usize];
    for p in cloud.vertices()? {
        let v = p?;
        let (x, y, z) = view.pixel(gl(v.xyz));
        if !(x.is_finite() && y.is_finite()) {
            continue;
        }
        let (x0, y0) = (x.floor() as i64, y.floor() as i64);
        for (px, py) in [(x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1)] {
            if px < 0 || py < 0 || px >= i64::from(WIDTH) || py >= i64::from(HEIGHT) {
                continue;
            }
            let at = (py as u32 * WIDTH + px as u32) as usize;
            if z < depth[at] {
                depth[at] = z;
                image.put_pixel(px as u32, py as u32, image::Rgb(v.rgb));
            }
        }
    }
    let n = cams.len();
    let size = frustum_size((centre, half), cams);
    for (i, c) in cams.iter().enumerate() {
        let colour = path_colour(i, n);
        let m = gl_matrix(&c.c2w);
        let corners =
            frustum_corners(&c.k, size).map(|p| (m * Point3::from(p).to_homogeneous()).xyz());
        for (a, b) in FRUSTUM_EDGES {
            line(&mut image, &view, corners[a], corners[b], colour, 0);
        }
        if i > 0 {
            line(&mut image, &view, centres[i - 1], centres[i], colour, 1);
        }
    }
    Ok(image)
}

/// Draws a segment `thick` pixels to each side, over whatever is there.
fn line(
    image: &mut RgbImage,
    view: &View,
    a: Vector3<f64>,
    b: Vector3<f64>,
    colour: [u8; 3],
    thick: i64,
) {
    let (ax, ay, _) = view.pixel(a);
    let (bx, by, _) = view.pixel(b);
    if !(ax.is_finite() && ay.is_finite() && bx.is_finite() && by.is_finite()) {
        return;
    }
    let steps = (bx - ax).abs().max((by - ay).abs()).ceil().clamp(1.0, 1e5) as i64;
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        let (x, y) = ((ax + t * (bx - ax)) as i64, (ay + t * (by - ay)) as i64);
        for dx in -thick..=thick {
            for dy in -thick..=thick {
                let (px, py) = (x + dx, y + dy);
                if px >= 0 && py >= 0 && px < i64::from(WIDTH) && py < i64::from(HEIGHT) {
                    image.put_pixel(px as u32, py as u32, image::Rgb(colour));
                }
            }
        }
    }
}
