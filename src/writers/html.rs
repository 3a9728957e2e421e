//! view.html: one self-contained page that shows the point cloud, the camera frustums and the
//! path in any browser, offline (no server, no network): orbit/pan/zoom, point size, a
//! confidence slider, and a click on a camera names its frame and image.
//!
//! three.js (r170, vendored with its licence in `viewer/`) is embedded at build time and
//! loaded through an import map of `data:` URLs; the points follow as one base64 block of
//! 20-byte records (position f32×3 in glTF axes, colour u8×4, confidence f32), streamed from
//! the finished cloud, and the cameras as JSON. Size: about 27 bytes a point plus 0.95 MB.

use std::io::{self, Write};
use std::path::PathBuf;

use serde_json::json;

use super::points::CloudHandoff;
use super::scene::{
    SceneCameras, central_box, frustum_corners, frustum_size, gl_centre, gl_matrix, gl_point,
    path_colour,
};
use super::{FrameContext, RunSummary, SequenceInfo, Sink};
use crate::fs::atomic;
use crate::{Error, FrameResult, Result};

const TEMPLATE: &str = include_str!("../../viewer/view.html");
/// The vendored three.js and its orbit controls, also inlined by the live page
/// (`serve::page`): one copy in the binary.
pub(crate) const THREE: &str = include_str!("../../viewer/three.module.min.js");
pub(crate) const ORBIT_CONTROLS: &str = include_str!("../../viewer/OrbitControls.js");

/// Writes view.html at finish.
pub struct WebViewer {
    path: PathBuf,
    cloud: CloudHandoff,
    cameras: SceneCameras,
}

impl WebViewer {
    pub(crate) fn new(path: PathBuf, cloud: CloudHandoff) -> WebViewer {
        WebViewer {
            path,
            cloud,
            cameras: SceneCameras::default(),
        }
    }
}

impl Sink for WebViewer {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        self.cameras.record(f, ctx)
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        let cloud = self.cloud.get("view.html")?;
        let cams = &self.cameras;
        let (centre, half) = central_box(&cloud, cams)?;
        let depth = frustum_size((centre, half), cams);
        let n = cams.len();
        let cameras: Vec<_> = cams
            .iter()
            .enumerate()
            .map(|(i, c)| {
                json!({
                    "index": c.index,
                    "name": c.name,
                    "matrix": gl_matrix(&c.c2w).as_slice(),
                    "corners": frustum_corners(&c.k, depth),
                    "centre": gl_centre(&c.c2w),
                    "colour": path_colour(i, n),
                })
            })
            .collect();
        let radius = half.norm().max(depth);
        let scene = json!({
            "cameras": cameras,
            "centre": [centre.x, centre.y, centre.z],
            "radius": radius,
        });
        let scene =
            script_json(&serde_json::to_string(&scene).map_err(|e| Error::Invalid(e.to_string()))?);
        // Split first: a frame's name that spells a placeholder is only text.
        let (head, tail) = TEMPLATE
            .split_once("{{POINTS}}")
            .ok_or_else(|| Error::Invalid("viewer template has no {{POINTS}}".into()))?;
        let head = head
            .replacen("{{THREE}}", &base64(THREE.as_bytes()), 1)
            .replacen("{{ORBIT}}", &base64(ORBIT_CONTROLS.as_bytes()), 1)
            .replacen("{{SCENE}}", &scene, 1);
        let mut points = cloud.vertices()?;
        let mut failure = None;
        let res = atomic::write_with(&self.path, |w| {
            w.write_all(head.as_bytes())?;
            let mut enc = Base64Writer::new(&mut *w);
            let mut rec = [0u8; 20];
            for p in points.by_ref() {
                let v = match p {
                    Ok(v) => v,
                    Err(e) => {
                        failure = Some(e);
                        return Err(io::Error::other("point cloud unreadable"));
                    }
                };
                for (i, c) in gl_point(v.xyz).iter().enumerate() {
                    rec[4 * i..4 * i + 4].copy_from_slice(&c.to_le_bytes());
                }
                rec[12..15].copy_from_slice(&v.rgb);
                rec[15] = 255;
                rec[16..20].copy_from_slice(&v.conf.to_le_bytes());
                enc.write(&rec)?;
            }
            enc.finish()?;
            drop(enc);
            w.write_all(tail.as_bytes())
        });
        match failure {
            Some(e) => Err(e),
            None => res,
        }
    }
}

/// JSON text made safe inside a `<script>` element: with no `<` in it, no name can end the
/// element (`</script>`) or turn on the parser's escaped states (`<!--`, `<script`); `>` and
/// `&` go the same way. `\u003c` and the others read back as the same characters.
fn script_json(json: &str) -> String {
    json.replace('<', r"\u003c")
        .replace('>', r"\u003e")
        .replace('&', r"\u0026")
}

const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

/// Standard base64 with padding (RFC 4648 §4).
fn base64(bytes: &[u8]) -> String {
    let mut out = Vec::with_capacity(bytes.len().div_ceil(3) * 4);
    let mut enc = Base64Writer::new(&mut out);
    // Writing to a Vec cannot fail.
    let _ = enc.write(bytes).and_then(|()| enc.finish());
    String::from_utf8(out).unwrap_or_default()
}

/// Streams base64: whole 3-byte groups as they come, the padded rest at `finish`.
struct Base64Writer<W: Write> {
    out: W,
    pending: Vec<u8>,
    line: Vec<u8>,
}

impl<W: Write> Base64Writer<W> {
    fn new(out: W) -> Self {
        Base64Writer {
            out,
            pending: Vec::with_capacity(3),
            line: Vec::with_capacity(1 << 16),
        }
    }

    fn group(&mut self, g: &[u8]) {
        let b = [g[0], *g.get(1).unwrap_or(&0), *g.get(2).unwrap_or(&0)];
        let n = u32::from(b[0]) << 16 | u32::from(b[1]) << 8 | u32::from(b[2]);
        for k in 0..4 {
            let c = if k <= g.len() {
                ALPHABET[(n >> (18 - 6 * k) & 63) as usize]
            } else {
                b'='
            };
            self.line.push(c);
        }
    }

    fn write(&mut self, mut bytes: &[u8]) -> io::Result<()> {
        while !bytes.is_empty() {
            let take = (3 - self.pending.len()).min(bytes.len());
            self.pending.extend_from_slice(&bytes[..take]);
            bytes = &bytes[take..];
            if self.pending.len() == 3 {
                let g = std::mem::take(&mut self.pending);
                self.group(&g);
                self.pending = g;
                self.pending.clear();
            }
            if self.line.len() >= 1 << 16 {
                self.out.write_all(&self.line)?;
                self.line.clear();
            }
        }
        Ok(())
    }

    fn finish(&mut self) -> io::Result<()> {
        if !self.pending.is_empty() {
            let g = std::mem::take(&mut self.pending);
            self.group(&g);
        }
        self.out.write_all(&self.line)?;
        self.line.clear();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc_4648_vectors() {
        for (plain, coded) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(plain.as_bytes()), coded, "{plain:?}");
        }
        // Streamed in odd pieces: the same text.
        let data: Vec<u8> = (0..=255u8).cycle().take(70_001).collect();
        let mut out = Vec::new();
        let mut w = Base64Writer::new(&mut out);
        for piece in data.chunks(7) {
            w.write(piece).unwrap();
        }
        w.finish().unwrap();
        assert_eq!(String::from_utf8(out).unwrap(), base64(&data));
    }

    #[test]
    fn names_in_the_scene_cannot_leave_its_script_element() {
        let name = "</script><!--<script>{{POINTS}}&\"'\n.png";
        let text = script_json(&serde_json::to_string(&json!({ "name": name })).unwrap());
        assert!(!text.contains(['<', '>', '&']), "{text}");
        let back: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(back["name"], name);
    }

    #[test]
    fn template_has_every_placeholder_once() {
        for key in ["{{THREE}}", "{{ORBIT}}", "{{SCENE}}", "{{POINTS}}"] {
            assert_eq!(TEMPLATE.matches(key).count(), 1, "{key}");
        }
    }
}
