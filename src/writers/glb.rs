//! scene.glb: the point cloud (glTF POINTS with COLOR_0 and a `_CONFIDENCE` attribute), one
//! camera frustum per frame (LINES, a node at the camera's pose with a glTF camera) and the
//! trajectory (LINE_STRIP), coloured blue → red along the path. glTF axes (y up, cameras
//! looking down −z): see [`super::scene`].
//!
//! The container is written here rather than through a glTF crate: it is one JSON chunk
//! (built with serde_json) and one binary chunk, and writing the binary chunk ourselves lets
//! it stream from the finished cloud, so memory never holds the cloud. Bounds come from a
//! first read, because the JSON (with the POSITION min/max glTF requires) precedes the data.

use std::io::{self, Write};
use std::path::PathBuf;

use serde_json::{Value, json};

use super::points::{CloudHandoff, FinishedCloud};
use super::scene::{
    FRUSTUM_EDGES, SceneCameras, central_box, frustum_corners, frustum_size, gl_centre, gl_matrix,
    gl_point, path_colour,
};
use super::{FrameContext, RunSummary, SequenceInfo, Sink};
use crate::fs::atomic;
use crate::{Error, FrameResult, Result};

/// Bytes of one point in the binary chunk: position f32×3, colour u8×4, confidence f32.
const POINT_STRIDE: usize = 20;
/// Bytes of one line vertex: position f32×3, colour u8×4.
const LINE_STRIDE: usize = 16;
/// Line vertices of one frustum (two per edge).
const FRUSTUM_VERTICES: usize = 2 * FRUSTUM_EDGES.len();

const ARRAY_BUFFER: u32 = 34962;
const FLOAT: u32 = 5126;
const UNSIGNED_BYTE: u32 = 5121;
const POINTS: u32 = 0;
const LINES: u32 = 1;
const LINE_STRIP: u32 = 3;

/// Writes scene.glb at finish.
pub struct SceneGlb {
    path: PathBuf,
    cloud: CloudHandoff,
    cameras: SceneCameras,
}

impl SceneGlb {
    pub(crate) fn new(path: PathBuf, cloud: CloudHandoff) -> SceneGlb {
        SceneGlb {
            path,
            cloud,
            cameras: SceneCameras::default(),
        }
    }
}

impl Sink for SceneGlb {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        self.cameras.record(f, ctx)
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        let cloud = self.cloud.get("scene.glb")?;
        write_glb(&self.path, &cloud, &self.cameras)
    }
}

/// Line vertices in glTF axes: every frustum (camera-local) and then the trajectory (world).
fn line_vertices(cams: &SceneCameras, depth: f64) -> Vec<([f32; 3], [u8; 3])> {
    let n = cams.len();
    let mut out = Vec::with_capacity(n * (FRUSTUM_VERTICES + 1));
    for (i, c) in cams.iter().enumerate() {
        let corners = frustum_corners(&c.k, depth);
        for (a, b) in FRUSTUM_EDGES {
            for p in [corners[a], corners[b]] {
                out.push((p.map(|v| v as f32), path_colour(i, n)));
            }
        }
    }
    for (i, c) in cams.iter().enumerate() {
        out.push((gl_centre(&c.c2w), path_colour(i, n)));
    }
    out
}

fn bounds_of(points: &[([f32; 3], [u8; 3])]) -> (Vec<f32>, Vec<f32>) {
    let mut lo = vec![f32::INFINITY; 3];
    let mut hi = vec![f32::NEG_INFINITY; 3];
    for (p, _) in points {
        for i in 0..3 {
            lo[i] = lo[i].min(p[i]);
            hi[i] = hi[i].max(p[i]);
        }
    }
    (lo, hi)
}

/// The glTF JSON for `count` points with glTF-axes bounds `bounds`, and the cameras.
fn document(
    count: u64,
    bounds: Option<([f32; 3], [f32; 3])>,
    cams: &SceneCameras,
    lines: &[([f32; 3], [u8; 3])],
    points_bytes: u64,
) -> Value {
    let (mut accessors, mut meshes, mut nodes) = (Vec::new(), Vec::new(), Vec::new());
    let mut buffer_views = Vec::new();
    let mut children = Vec::new();
    let mut gl_cameras = Vec::new();
    if let (true, Some((lo, hi))) = (count > 0, bounds) {
        buffer_views.push(json!({
            "buffer": 0, "byteOffset": 0, "byteLength": points_bytes,
            "byteStride": POINT_STRIDE, "target": ARRAY_BUFFER,
        }));
        accessors.push(json!({
            "bufferView": 0, "byteOffset": 0, "componentType": FLOAT, "count": count,
            "type": "VEC3", "min": lo, "max": hi,
        }));
        accessors.push(json!({
            "bufferView": 0, "byteOffset": 12, "componentType": UNSIGNED_BYTE,
            "normalized": true, "count": count, "type": "VEC4",
        }));
        accessors.push(json!({
            "bufferView": 0, "byteOffset": 16, "componentType": FLOAT, "count": count,
            "type": "SCALAR",
        }));
        meshes.push(json!({
            "name": "points",
            "primitives": [{
                "attributes": {"POSITION": 0, "COLOR_0": 1, "_CONFIDENCE": 2},
                "mode": POINTS,
            }],
        }));
        children.push(nodes.len());
        nodes.push(json!({"name": "points", "mesh": 0}));
    }
    let n = cams.len();
    if n > 0 {
        let view = buffer_views.len();
        buffer_views.push(json!({
            "buffer": 0, "byteOffset": points_bytes,
            "byteLength": lines.len() * LINE_STRIDE,
            "byteStride": LINE_STRIDE, "target": ARRAY_BUFFER,
        }));
        let mut add_lines = |first: usize, len: usize, mode: u32, name: String| -> usize {
            let (lo, hi) = bounds_of(&lines[first..first + len]);
            let a = accessors.len();
            let offset = first * LINE_STRIDE;
            accessors.push(json!({
                "bufferView": view, "byteOffset": offset, "componentType": FLOAT,
                "count": len, "type": "VEC3", "min": lo, "max": hi,
            }));
            accessors.push(json!({
                "bufferView": view, "byteOffset": offset + 12, "componentType": UNSIGNED_BYTE,
                "normalized": true, "count": len, "type": "VEC4",
            }));
            meshes.push(json!({
                "name": name,
                "primitives": [{"attributes": {"POSITION": a, "COLOR_0": a + 1}, "mode": mode}],
            }));
            meshes.len() - 1
        };
        for (i, c) in cams.iter().enumerate() {
            let name = format!("frame {:06}: {}", c.index, c.name);
            let mesh = add_lines(i * FRUSTUM_VERTICES, FRUSTUM_VERTICES, LINES, name.clone());
            let m = gl_matrix(&c.c2w);
            gl_cameras.push(json!({
                "type": "perspective",
                "perspective": {
                    "yfov": 2.0 * (f64::from(c.k.height) / (2.0 * c.k.fy)).atan(),
                    "aspectRatio": f64::from(c.k.width) / f64::from(c.k.height),
                    "znear": 1e-3,
                },
            }));
            children.push(nodes.len());
            nodes.push(json!({
                "name": name,
                "mesh": mesh,
                "camera": i,
                "matrix": m.as_slice(),
                "extras": {"frame": c.index, "image": c.name},
            }));
        }
        if n >= 2 {
            let mesh = add_lines(n * FRUSTUM_VERTICES, n, LINE_STRIP, "trajectory".into());
            children.push(nodes.len());
            nodes.push(json!({"name": "trajectory", "mesh": mesh}));
        }
    }
    let total = points_bytes + (lines.len() * LINE_STRIDE) as u64;
    let mut doc = json!({
        "asset": {"version": "2.0", "generator": "wint3r"},
        "scene": 0,
        "scenes": [{"name": "wint3r reconstruction", "nodes": [nodes.len()]}],
        "extras": {
            "axes": "glTF: y up, cameras look down -z; the model's OpenCV world (x right, y \
                     down, z forward, frame 0's camera) turned 180 degrees about x",
            "frames": n,
        },
    });
    let mut root = json!({"name": "wint3r", "children": children});
    if children_is_empty(&root) {
        root.as_object_mut().map(|o| o.remove("children"));
    }
    nodes.push(root);
    doc["nodes"] = Value::Array(nodes);
    if !meshes.is_empty() {
        doc["meshes"] = Value::Array(meshes);
        doc["accessors"] = Value::Array(accessors);
        doc["bufferViews"] = Value::Array(buffer_views);
        doc["buffers"] = json!([{"byteLength": total}]);
    }
    if !gl_cameras.is_empty() {
        doc["cameras"] = Value::Array(gl_cameras);
    }
    doc
}

fn children_is_empty(node: &Value) -> bool {
    node["children"].as_array().is_none_or(|c| c.is_empty())
}

fn write_glb(path: &std::path::Path, cloud: &FinishedCloud, cams: &SceneCameras) -> Result<()> {
    let raw_bounds = cloud.extent()?.bounds;
    // F = diag(1, −1, −1) swaps the negated axes' extremes.
    let bounds = raw_bounds.map(|(lo, hi)| ([lo[0], -hi[1], -hi[2]], [hi[0], -lo[1], -lo[2]]));
    let depth = frustum_size(central_box(cloud, cams)?, cams);
    let lines = line_vertices(cams, depth);
    let points_bytes = cloud.count * POINT_STRIDE as u64;
    let doc = document(cloud.count, bounds, cams, &lines, points_bytes);
    let mut json_bytes = serde_json::to_vec(&doc).map_err(|e| Error::Invalid(e.to_string()))?;
    while json_bytes.len() % 4 != 0 {
        json_bytes.push(b' ');
    }
    let bin_len = points_bytes + (lines.len() * LINE_STRIDE) as u64;
    let has_bin = doc.get("buffers").is_some();
    let bin_chunk = if has_bin { 8 + bin_len } else { 0 };
    let total = 12 + 8 + json_bytes.len() as u64 + bin_chunk;
    let too_big = |what: &str| {
        Error::Invalid(format!(
            "scene.glb: {what} exceeds glTF's 4 GiB limit; cap the cloud with --max-points"
        ))
    };
    let total = u32::try_from(total).map_err(|_| too_big("the file"))?;
    let mut points = cloud.vertices()?;
    let mut failure = None;
    let res = atomic::write_with(path, |w| {
        w.write_all(b"glTF")?;
        w.write_all(&2u32.to_le_bytes())?;
        w.write_all(&total.to_le_bytes())?;
        w.write_all(&(json_bytes.len() as u32).to_le_bytes())?;
        w.write_all(b"JSON")?;
        w.write_all(&json_bytes)?;
        if !has_bin {
            return Ok(());
        }
        // bin_len < total, so it fits; it is a multiple of 4 (both strides are).
        w.write_all(&(bin_len as u32).to_le_bytes())?;
        w.write_all(b"BIN\0")?;
        let mut rec = [0u8; POINT_STRIDE];
        for _ in 0..cloud.count {
            let v = match points.next() {
                Some(Ok(p)) => p,
                Some(Err(e)) => {
                    failure = Some(e);
                    return Err(io::Error::other("point cloud unreadable"));
                }
                None => return Err(io::Error::other("point cloud ended early")),
            };
            let p = gl_point(v.xyz);
            for (i, c) in p.iter().enumerate() {
                rec[4 * i..4 * i + 4].copy_from_slice(&c.to_le_bytes());
            }
            rec[12..15].copy_from_slice(&v.rgb);
            rec[15] = 255;
            rec[16..20].copy_from_slice(&v.conf.to_le_bytes());
            w.write_all(&rec)?;
        }
        for (p, c) in &lines {
            for v in p {
                w.write_all(&v.to_le_bytes())?;
            }
            w.write_all(&[c[0], c[1], c[2], 255])?;
        }
        Ok(())
    });
    match failure {
        Some(e) => Err(e),
        None => res,
    }
}
