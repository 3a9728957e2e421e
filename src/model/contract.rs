//! `manifest.json`: the contract a model directory makes with this runtime, checked at load.
//!
//! What is checked: the schema name and version, the presence and sha256 of every file, each
//! graph's input/output names, dtypes and ranks, and that the dims agree across graphs. Each
//! mismatch is an [`Error::Manifest`] naming the field, what was expected and what was found.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::engine::camera_cache::CacheDtype;
use crate::engine::graphs::GraphKind;
use crate::runtime::Provider;
use crate::{Error, Result};

pub const SCHEMA: &str = "wint3r-onnx";
/// Version 2: the camera head reads its cache in place (`past_length` and one
/// `[heads, capacity, head_dim]` key and value input per layer, see [`crate::engine::camera_cache`]).
pub const SCHEMA_VERSION: u64 = 2;

#[derive(Clone, Debug, Deserialize, serde::Serialize)]
pub struct Manifest {
    pub schema: String,
    pub schema_version: u64,
    pub config: Dims,
    pub window: Window,
    pub preprocess: Preprocess,
    pub precision: String,
    pub initial_state: FileEntry,
    pub graphs: BTreeMap<String, GraphEntry>,
    pub source: serde_json::Value,
}

#[derive(Clone, Debug, Deserialize, serde::Serialize)]
pub struct Dims {
    pub name: String,
    pub patch_size: usize,
    pub enc_dim: usize,
    pub dec_dim: usize,
    pub state_size: usize,
    pub cam_dim: usize,
    pub cam_depth: usize,
    pub cam_heads: usize,
    pub cam_iters: usize,
}

#[derive(Clone, Copy, Debug, Deserialize, serde::Serialize)]
pub struct Window {
    pub size: usize,
    pub stride: usize,
}

/// The preprocessing the graphs were exported for. The runtime implements exactly upstream's
/// ([`crate::preprocess`]): a manifest that declares anything else is refused at load, naming
/// the field, rather than fed inputs it was not made for.
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
pub struct Preprocess {
    pub long_edge: usize,
    pub patch_size: usize,
    pub mean: [f32; 3],
    pub std: [f32; 3],
    /// Landscape targets `(W, H)` in the order they are tried.
    pub buckets: Vec<[usize; 2]>,
    pub resample: Resample,
}

/// The resampling filters: one when the image shrinks, one when it grows.
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
pub struct Resample {
    pub shrink: String,
    pub enlarge: String,
}

impl Preprocess {
    /// The first field that differs from what [`crate::preprocess`] implements, as
    /// (field, what the runtime implements, what the manifest says).
    fn unsupported(&self) -> Option<(&'static str, String, String)> {
        use crate::preprocess as pp;
        let buckets: Vec<[usize; 2]> = pp::BUCKETS.iter().map(|&(w, h)| [w, h]).collect();
        let checks: [(&'static str, String, String); 7] = [
            ("long_edge", json(&pp::LONG_EDGE), json(&self.long_edge)),
            ("patch_size", json(&pp::PATCH), json(&self.patch_size)),
            ("mean", json(&pp::MEAN), json(&self.mean)),
            ("std", json(&pp::STD), json(&self.std)),
            ("buckets", json(&buckets), json(&self.buckets)),
            (
                "resample.shrink",
                json(&"lanczos"),
                json(&self.resample.shrink),
            ),
            (
                "resample.enlarge",
                json(&"bicubic"),
                json(&self.resample.enlarge),
            ),
        ];
        checks.into_iter().find(|(_, want, got)| want != got)
    }
}

/// A value as JSON text: the preprocessing is compared this way, so that floats compare exactly
/// and an error prints them as a manifest spells them.
fn json<T: serde::Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

#[derive(Clone, Debug, Deserialize, serde::Serialize)]
pub struct FileEntry {
    pub file: String,
    pub sha256: String,
    pub dtype: String,
    pub shape: Vec<usize>,
}

/// A graph's weights kept outside its file (ONNX external data), in `file` beside it.
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
pub struct DataEntry {
    pub file: String,
    pub sha256: String,
}

#[derive(Clone, Debug, Deserialize, serde::Serialize)]
pub struct GraphEntry {
    pub file: String,
    pub sha256: String,
    /// The graph's external weights; absent: they are inside the graph file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data: Option<DataEntry>,
    pub opset: u64,
    pub precision: String,
    /// The execution provider the graph was exported for; absent means the CPU provider.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provider: Option<String>,
    /// The int8 scheme `wint3r_export.quantize` gave the graph (`fp32`, `dynamic`,
    /// `nbits8-b32`, …), or `int8-weights` (`wint3r_export.int8_weights`: int8 weights in an
    /// OpenVINO graph, the products in its precision); absent in a directory neither wrote.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quantization: Option<String>,
    pub inputs: Vec<TensorEntry>,
    pub outputs: Vec<TensorEntry>,
}

impl GraphEntry {
    /// Its files in the model directory: the graph, then its weights file where it has one.
    pub fn files(&self) -> impl Iterator<Item = &str> {
        std::iter::once(self.file.as_str()).chain(self.data.as_ref().map(|d| d.file.as_str()))
    }

    /// Whether its build leaves the weights where they are rather than copying them out of the
    /// graph's protobuf: an OpenVINO graph with its weights in a data file beside it.
    pub fn maps_its_weights(&self) -> bool {
        self.data.is_some() && matches!(self.provider(), Ok(Provider::OpenVino { .. }))
    }

    /// Whether ONNX Runtime can save this graph with its weights pre-packed and read it back.
    /// It cannot for `MatMulNBits` (the `nbits*` schemes): ONNX Runtime 1.31.1 saves their
    /// packed blocks, and the graph read back from them computes NaN (seen on the tiny and the
    /// full camera head, from Rust and from Python alike).
    pub fn prepacks_safely(&self) -> bool {
        !self
            .quantization
            .as_deref()
            .is_some_and(|q| q.starts_with("nbits"))
    }

    /// The provider this entry asks for, or the reason it names none this runtime has.
    pub fn provider(&self) -> std::result::Result<Provider, String> {
        match (self.provider.as_deref(), self.precision.as_str()) {
            (None | Some("cpu"), _) => Ok(Provider::Cpu),
            (Some("openvino"), "bf16") => Ok(Provider::OpenVino { bf16: true }),
            (Some("openvino"), "fp32") => Ok(Provider::OpenVino { bf16: false }),
            (Some("openvino"), other) => Err(format!("openvino with precision {other:?}")),
            (Some(other), _) => Err(format!("{other:?}")),
        }
    }
}

#[derive(Clone, Debug, Deserialize, serde::Serialize, PartialEq)]
pub struct TensorEntry {
    pub name: String,
    pub dtype: String,
    /// Integers for fixed dims, names for symbolic ones.
    pub shape: Vec<serde_json::Value>,
}

/// Most camera-head layers (iterations × blocks) a manifest may declare (two inputs each).
pub const MAX_CAMERA_LAYERS: usize = 1024;

/// One graph's tensor names as this runtime binds them, in the manifest's order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GraphIo {
    pub graph: GraphKind,
    pub inputs: Vec<String>,
    pub outputs: Vec<String>,
    /// The dtype of the camera head's `past_keys.*` / `past_values.*`.
    pub cache_dtype: CacheDtype,
}

/// Whether `tensor` is one of the camera head's cache inputs.
fn is_cache_input(tensor: &str) -> bool {
    tensor.starts_with("past_keys.") || tensor.starts_with("past_values.")
}

impl GraphIo {
    fn new(graph: GraphKind, inputs: &[&str], outputs: &[&str]) -> GraphIo {
        let owned = |v: &[&str]| v.iter().map(|s| s.to_string()).collect();
        GraphIo {
            graph,
            inputs: owned(inputs),
            outputs: owned(outputs),
            cache_dtype: CacheDtype::Float32,
        }
    }

    /// The dtype the contract gives this graph's tensor `tensor`: `int64` for the camera
    /// head's `past_length`, the cache's dtype for its cache inputs, else `float32`.
    pub fn dtype(&self, tensor: &str) -> &'static str {
        match (self.graph, tensor) {
            (GraphKind::CameraHead, "past_length") => "int64",
            (GraphKind::CameraHead, t) if is_cache_input(t) => self.cache_dtype.name(),
            _ => "float32",
        }
    }
}

/// The tensors of the four graphs (in [`crate::engine::GRAPH_NAMES`] order) for a camera head of
/// `camera_layers` layers: its inputs are `camera`, `past_length`, `past_keys.0` …
/// `past_keys.{L-1}`, `past_values.0` … `past_values.{L-1}`, the last 2L of `cache_dtype`.
pub fn graph_io(camera_layers: usize, cache_dtype: CacheDtype) -> [GraphIo; 4] {
    let mut camera: Vec<String> = vec!["camera".into(), "past_length".into()];
    for kind in ["past_keys", "past_values"] {
        camera.extend((0..camera_layers).map(|l| format!("{kind}.{l}")));
    }
    [
        GraphIo::new(GraphKind::Encoder, &["images"], &["tokens"]),
        GraphIo::new(
            GraphKind::DecoderStep,
            &["tokens", "state"],
            &["state_out", "feat_final", "feat_global", "camera"],
        ),
        GraphIo::new(
            GraphKind::PointHead,
            &["feat_global", "feat_final"],
            &["points", "conf"],
        ),
        GraphIo {
            graph: GraphKind::CameraHead,
            inputs: camera,
            outputs: ["poses", "present_keys", "present_values"]
                .map(String::from)
                .into(),
            cache_dtype,
        },
    ]
}

impl Manifest {
    /// Reads and checks `dir/manifest.json` (its files are checked by
    /// [`super::verify::verify_files`]).
    pub fn load(dir: &Path) -> Result<Manifest> {
        let path = dir.join("manifest.json");
        if !dir.is_dir() {
            return Err(Error::ModelDir {
                dir: dir.into(),
                reason: "not a directory".into(),
            });
        }
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        Manifest::parse(&text, &path)
    }

    /// Parses and checks a manifest's text (everything but the files it names); `path` is only
    /// used in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Manifest> {
        let path = path.to_path_buf();
        let value: serde_json::Value = serde_json::from_str(text).map_err(|e| Error::Manifest {
            path: path.clone(),
            field: "(file)".into(),
            expected: "JSON".into(),
            found: e.to_string(),
        })?;
        let bad = |field: &str, expected: String, found: String| Error::Manifest {
            path: path.clone(),
            field: field.into(),
            expected,
            found,
        };
        let schema = value
            .get("schema")
            .and_then(|v| v.as_str())
            .unwrap_or("(missing)");
        if schema != SCHEMA {
            return Err(bad("schema", format!("{SCHEMA:?}"), format!("{schema:?}")));
        }
        let version = value.get("schema_version").and_then(|v| v.as_u64());
        if version != Some(SCHEMA_VERSION) {
            return Err(bad(
                "schema_version",
                format!(
                    "{SCHEMA_VERSION} (the only version this runtime reads; re-export the model \
                     directory with the current exporter: `python -m wint3r_export.cli export`)"
                ),
                version.map_or("(missing)".into(), |v| v.to_string()),
            ));
        }
        let m: Manifest = serde_json::from_value(value).map_err(|e| {
            bad(
                "(structure)",
                format!("the schema version {SCHEMA_VERSION} layout"),
                e.to_string(),
            )
        })?;
        m.check(&path)?;
        Ok(m)
    }

    fn check(&self, path: &Path) -> Result<()> {
        let bad = |field: String, expected: String, found: String| Error::Manifest {
            path: path.into(),
            field,
            expected,
            found,
        };
        let d = &self.config;
        // Bounds first, so that no product below can overflow.
        for (field, v) in [
            ("patch_size", d.patch_size),
            ("enc_dim", d.enc_dim),
            ("dec_dim", d.dec_dim),
            ("state_size", d.state_size),
            ("cam_dim", d.cam_dim),
            ("cam_depth", d.cam_depth),
            ("cam_heads", d.cam_heads),
            ("cam_iters", d.cam_iters),
            ("window.size", self.window.size),
            ("window.stride", self.window.stride),
        ] {
            if v == 0 || v > 1 << 16 {
                return Err(bad(
                    format!("config.{field}"),
                    "1..=65536".into(),
                    v.to_string(),
                ));
            }
        }
        let layers = d.cam_iters * d.cam_depth;
        if layers > MAX_CAMERA_LAYERS {
            return Err(bad(
                "config.cam_iters * config.cam_depth".into(),
                format!("1..={MAX_CAMERA_LAYERS}"),
                layers.to_string(),
            ));
        }
        let cache_dtype = self.camera_cache_dtype().map_err(|found| {
            bad(
                "graphs.camera_head.inputs.past_keys.0.dtype".into(),
                "\"float32\", or \"float16\" (a half-cache camera head)".into(),
                found,
            )
        })?;
        for io in graph_io(layers, cache_dtype) {
            let name = io.graph.name();
            let g = self
                .graphs
                .get(name)
                .ok_or_else(|| bad(format!("graphs.{name}"), "an entry".into(), "none".into()))?;
            g.provider().map_err(|found| {
                bad(
                    format!("graphs.{name}.provider"),
                    "\"cpu\", or \"openvino\" with precision \"bf16\" or \"fp32\"".into(),
                    found,
                )
            })?;
            for (kind, want, got) in [
                ("inputs", &io.inputs, &g.inputs),
                ("outputs", &io.outputs, &g.outputs),
            ] {
                let names: Vec<&str> = got.iter().map(|t| t.name.as_str()).collect();
                if names != *want {
                    return Err(bad(
                        format!("graphs.{name}.{kind}"),
                        format!("{want:?}"),
                        format!("{names:?}"),
                    ));
                }
                for t in got {
                    let dtype = io.dtype(&t.name);
                    if t.dtype != dtype {
                        return Err(bad(
                            format!("graphs.{name}.{kind}.{}.dtype", t.name),
                            dtype.into(),
                            t.dtype.clone(),
                        ));
                    }
                }
            }
        }
        let w = self.window.size;
        if d.cam_heads == 0 || !d.cam_dim.is_multiple_of(d.cam_heads) {
            return Err(bad(
                "config.cam_heads".into(),
                format!("a positive divisor of cam_dim = {}", d.cam_dim),
                d.cam_heads.to_string(),
            ));
        }
        let cam_hd = d.cam_dim / d.cam_heads;
        let n = |x: usize| serde_json::Value::from(x);
        let s = |x: &str| serde_json::Value::from(x);
        // The fixed dims each tensor must have, derived from `config` and `window`.
        let mut expect: Vec<(&str, String, Vec<serde_json::Value>)> = [
            (
                "encoder",
                "tokens",
                vec![s("frames"), s("rows"), s("cols"), n(d.enc_dim)],
            ),
            (
                "decoder_step",
                "tokens",
                vec![n(w), s("rows"), s("cols"), n(d.enc_dim)],
            ),
            ("decoder_step", "state", vec![n(d.state_size), n(d.dec_dim)]),
            (
                "decoder_step",
                "state_out",
                vec![n(d.state_size), n(d.dec_dim)],
            ),
            ("decoder_step", "camera", vec![n(w), n(d.cam_dim)]),
            (
                "point_head",
                "feat_final",
                vec![s("frames"), s("rows"), s("cols"), n(d.dec_dim)],
            ),
            (
                "point_head",
                "points",
                vec![s("frames"), s("height"), s("width"), n(3)],
            ),
            ("camera_head", "camera", vec![n(w), n(d.cam_dim)]),
            ("camera_head", "past_length", vec![n(1)]),
            ("camera_head", "poses", vec![n(w), n(7)]),
            (
                "camera_head",
                "present_keys",
                vec![n(layers), n(d.cam_heads), n(w), n(cam_hd)],
            ),
            (
                "camera_head",
                "present_values",
                vec![n(layers), n(d.cam_heads), n(w), n(cam_hd)],
            ),
        ]
        .into_iter()
        .map(|(g, t, shape)| (g, t.to_string(), shape))
        .collect();
        // One key and one value buffer per layer: [heads, capacity, head_dim].
        for kind in ["past_keys", "past_values"] {
            for l in 0..layers {
                expect.push((
                    "camera_head",
                    format!("{kind}.{l}"),
                    vec![n(d.cam_heads), s("capacity"), n(cam_hd)],
                ));
            }
        }
        for (graph, tensor, shape) in expect {
            let g = &self.graphs[graph];
            let t = g.inputs.iter().chain(&g.outputs).find(|t| t.name == tensor);
            let found = t.map(|t| t.shape.clone()).unwrap_or_default();
            if found != shape {
                return Err(bad(
                    format!("graphs.{graph}.{tensor}.shape"),
                    serde_json::to_string(&shape).unwrap_or_default(),
                    serde_json::to_string(&found).unwrap_or_default(),
                ));
            }
        }
        if d.cam_dim != 2 * d.dec_dim {
            return Err(bad(
                "config.cam_dim".into(),
                format!("2 * dec_dim = {}", 2 * d.dec_dim),
                d.cam_dim.to_string(),
            ));
        }
        if self.initial_state.shape != [d.state_size, d.dec_dim]
            || self.initial_state.dtype != "float32"
        {
            return Err(bad(
                "initial_state".into(),
                format!("float32 [{}, {}]", d.state_size, d.dec_dim),
                format!(
                    "{} {:?}",
                    self.initial_state.dtype, self.initial_state.shape
                ),
            ));
        }
        if w == 0 || self.window.stride == 0 || self.window.stride > w {
            return Err(bad(
                "window".into(),
                "0 < stride <= size".into(),
                format!("{:?}", self.window),
            ));
        }
        if self.preprocess.patch_size != d.patch_size || d.patch_size == 0 {
            return Err(bad(
                "preprocess.patch_size".into(),
                d.patch_size.to_string(),
                self.preprocess.patch_size.to_string(),
            ));
        }
        if let Some((field, want, got)) = self.preprocess.unsupported() {
            return Err(bad(
                format!("preprocess.{field}"),
                format!("{want} (the only preprocessing this runtime implements: upstream's)"),
                got,
            ));
        }
        Ok(())
    }

    /// Layers of the camera head's cache: iterations × blocks.
    pub fn camera_layers(&self) -> usize {
        self.config.cam_iters * self.config.cam_depth
    }

    /// The dtype of the camera cache, from the camera head's `past_keys.0` (the contract then
    /// holds every cache input to it); float32 where the manifest has no such input (the name
    /// check reports that). Err: the dtype found, if it is neither float32 nor float16.
    pub fn camera_cache_dtype(&self) -> std::result::Result<CacheDtype, String> {
        let declared = self
            .graphs
            .get(GraphKind::CameraHead.name())
            .and_then(|g| g.inputs.iter().find(|t| t.name == "past_keys.0"));
        match declared {
            None => Ok(CacheDtype::Float32),
            Some(t) => CacheDtype::from_manifest(&t.dtype).ok_or_else(|| format!("{:?}", t.dtype)),
        }
    }

    /// The tensors of the four graphs of this model, in [`crate::engine::GRAPH_NAMES`] order.
    pub fn graph_io(&self) -> [GraphIo; 4] {
        let dtype = self.camera_cache_dtype().unwrap_or_default();
        graph_io(self.camera_layers(), dtype)
    }

    /// Path of a file named in the manifest (names are relative to the model directory).
    pub fn file(&self, dir: &Path, name: &str) -> PathBuf {
        dir.join(name)
    }

    /// A short summary for reports (`run.json`, `info`). `precisions` says per graph what ran it:
    /// a directory may mix them (`precision` is then `mixed`; `wint3r-export mix`).
    pub fn summary(&self) -> serde_json::Value {
        let precisions: BTreeMap<&str, serde_json::Value> = self
            .graphs
            .iter()
            .map(|(k, g)| {
                let provider = g.provider.as_deref().unwrap_or("cpu");
                let v = serde_json::json!({"precision": g.precision, "provider": provider});
                (k.as_str(), v)
            })
            .collect();
        serde_json::json!({
            "schema": self.schema,
            "schema_version": self.schema_version,
            "config": self.config.name,
            "precision": self.precision,
            "precisions": precisions,
            "camera_cache": self.camera_cache_dtype().unwrap_or_default().name(),
            "source": self.source,
            "graphs": self.graphs.iter().map(|(k, g)| (k.clone(), g.sha256.clone())).collect::<BTreeMap<_, _>>(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::{Value, json};

    fn t(name: &str, dtype: &str, shape: Value) -> Value {
        json!({"name": name, "dtype": dtype, "shape": shape})
    }

    fn graph(inputs: Vec<Value>, outputs: Vec<Value>) -> Value {
        json!({"file": "g.onnx", "sha256": "0", "opset": 18, "precision": "fp32",
               "inputs": inputs, "outputs": outputs})
    }

    /// A valid schema-2 manifest with tiny's dims: 8 camera layers of 4 heads × 32.
    fn manifest() -> Value {
        let (l, h, hd) = (8, 4, 32);
        let mut cam_in = vec![
            t("camera", "float32", json!([4, 128])),
            t("past_length", "int64", json!([1])),
        ];
        for kind in ["past_keys", "past_values"] {
            for i in 0..l {
                cam_in.push(t(
                    &format!("{kind}.{i}"),
                    "float32",
                    json!([h, "capacity", hd]),
                ));
            }
        }
        json!({
            "schema": SCHEMA, "schema_version": 2,
            "config": {"name": "tiny", "patch_size": 16, "enc_dim": 64, "dec_dim": 64,
                       "state_size": 64, "cam_dim": 128, "cam_depth": 2, "cam_heads": h,
                       "cam_iters": 4},
            "window": {"size": 4, "stride": 2},
            "preprocess": {"long_edge": 512, "patch_size": 16, "mean": [0.485, 0.456, 0.406],
                           "std": [0.229, 0.224, 0.225],
                           "buckets": [[512, 384], [512, 336], [512, 288], [512, 256], [512, 224]],
                           "resample": {"shrink": "lanczos", "enlarge": "bicubic"}},
            "precision": "fp32",
            "initial_state": {"file": "s.npy", "sha256": "0", "dtype": "float32",
                              "shape": [64, 64]},
            "graphs": {
                "encoder": graph(
                    vec![t("images", "float32", json!(["frames", 3, "height", "width"]))],
                    vec![t("tokens", "float32", json!(["frames", "rows", "cols", 64]))]),
                "decoder_step": graph(
                    vec![t("tokens", "float32", json!([4, "rows", "cols", 64])),
                         t("state", "float32", json!([64, 64]))],
                    vec![t("state_out", "float32", json!([64, 64])),
                         t("feat_final", "float32", json!([4, "rows", "cols", 64])),
                         t("feat_global", "float32", json!([4, "rows", "cols", 64])),
                         t("camera", "float32", json!([4, 128]))]),
                "point_head": graph(
                    vec![t("feat_global", "float32", json!(["frames", "rows", "cols", 64])),
                         t("feat_final", "float32", json!(["frames", "rows", "cols", 64]))],
                    vec![t("points", "float32", json!(["frames", "height", "width", 3])),
                         t("conf", "float32", json!(["frames", "height", "width"]))]),
                "camera_head": graph(cam_in, vec![
                    t("poses", "float32", json!([4, 7])),
                    t("present_keys", "float32", json!([l, h, 4, hd])),
                    t("present_values", "float32", json!([l, h, 4, hd]))]),
            },
            "source": {},
        })
    }

    fn parse(m: &Value) -> Result<Manifest> {
        Manifest::parse(&m.to_string(), "m.json".as_ref())
    }

    fn err(m: &Value) -> String {
        parse(m).unwrap_err().to_string()
    }

    fn camera_input<'a>(m: &'a mut Value, name: &str) -> &'a mut Value {
        m["graphs"]["camera_head"]["inputs"]
            .as_array_mut()
            .unwrap()
            .iter_mut()
            .find(|t| t["name"] == name)
            .unwrap()
    }

    #[test]
    fn camera_head_names_follow_the_layer_count() {
        let io = graph_io(2, CacheDtype::Float32);
        assert_eq!(io.each_ref().map(|g| g.graph), GraphKind::ALL);
        assert_eq!(
            GraphKind::ALL.map(GraphKind::name),
            crate::engine::GRAPH_NAMES
        );
        assert!(
            GraphKind::ALL
                .iter()
                .enumerate()
                .all(|(i, k)| k.index() == i)
        );
        let cam = &io[3];
        assert_eq!(
            cam.inputs,
            [
                "camera",
                "past_length",
                "past_keys.0",
                "past_keys.1",
                "past_values.0",
                "past_values.1"
            ]
        );
        assert_eq!(cam.outputs, ["poses", "present_keys", "present_values"]);
        assert_eq!(cam.dtype("past_length"), "int64");
        assert_eq!(cam.dtype("past_keys.0"), "float32");
        assert_eq!(io[0].dtype("past_length"), "float32");
    }

    #[test]
    fn preprocessing_other_than_upstreams_is_refused_naming_the_field() {
        let cases: [(&str, Value); 8] = [
            ("long_edge", json!(640)),
            ("patch_size", json!(14)),
            ("mean", json!([0.5, 0.5, 0.5])),
            ("std", json!([0.229, 0.224, 0.2251])),
            ("buckets", json!([[512, 384]])),
            (
                "buckets",
                json!([[512, 336], [512, 384], [512, 288], [512, 256], [512, 224]]),
            ),
            ("resample.shrink", json!("bilinear")),
            ("resample.enlarge", json!("lanczos")),
        ];
        for (field, value) in cases {
            let mut m = manifest();
            let mut at = &mut m["preprocess"];
            for key in field.split('.') {
                at = &mut at[key];
            }
            *at = value.clone();
            if field == "patch_size" {
                m["config"]["patch_size"] = json!(14);
            }
            let e = err(&m);
            assert!(e.contains(&format!("preprocess.{field}")), "{field}: {e}");
            assert!(e.contains("upstream"), "{field}: {e}");
        }
        let mut m = manifest();
        m["preprocess"].as_object_mut().unwrap().remove("resample");
        assert!(err(&m).contains("resample"), "{}", err(&m));
    }

    #[test]
    fn schema_2_manifest_is_accepted() {
        let m = parse(&manifest()).unwrap();
        assert_eq!(m.camera_layers(), 8);
        assert_eq!(m.graph_io()[3].inputs.len(), 18);
    }

    #[test]
    fn other_versions_are_refused_with_the_re_export_hint() {
        for v in [json!(1), json!(3), Value::Null] {
            let mut m = manifest();
            m["schema_version"] = v;
            let e = err(&m);
            assert!(
                e.contains("schema_version") && e.contains("re-export"),
                "{e}"
            );
        }
        let mut m = manifest();
        m["schema_version"] = json!(1);
        assert!(err(&m).contains("found 1"));
    }

    #[test]
    fn providers_are_read_and_unknown_ones_refused() {
        let m = parse(&manifest()).unwrap();
        assert_eq!(m.graphs["encoder"].provider(), Ok(Provider::Cpu));
        let mut v = manifest();
        v["graphs"]["decoder_step"]["provider"] = json!("openvino");
        v["graphs"]["decoder_step"]["precision"] = json!("bf16");
        let m = parse(&v).unwrap();
        assert_eq!(
            m.graphs["decoder_step"].provider(),
            Ok(Provider::OpenVino { bf16: true })
        );
        v["graphs"]["decoder_step"]["precision"] = json!("int8");
        let e = err(&v);
        assert!(
            e.contains("graphs.decoder_step.provider") && e.contains("precision \"int8\""),
            "{e}"
        );
        v["graphs"]["decoder_step"]["provider"] = json!("cuda");
        let e = err(&v);
        assert!(e.contains("found \"cuda\""), "{e}");
    }

    #[test]
    fn a_camera_cache_is_float32_or_float16_in_every_layer() {
        let mut m = manifest();
        assert_eq!(
            parse(&m).unwrap().camera_cache_dtype(),
            Ok(CacheDtype::Float32)
        );
        let names: Vec<String> = m["graphs"]["camera_head"]["inputs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t["name"].as_str().unwrap().to_string())
            .filter(|n| n.starts_with("past_keys.") || n.starts_with("past_values."))
            .collect();
        for n in &names {
            camera_input(&mut m, n)["dtype"] = json!("float16");
        }
        let parsed = parse(&m).unwrap();
        assert_eq!(parsed.camera_cache_dtype(), Ok(CacheDtype::Float16));
        assert_eq!(parsed.graph_io()[3].dtype("past_values.0"), "float16");
        assert_eq!(parsed.graph_io()[3].dtype("past_length"), "int64");
        assert_eq!(parsed.graph_io()[3].dtype("camera"), "float32");
        // One layer left float32: named.
        let last = names.last().unwrap();
        camera_input(&mut m, last)["dtype"] = json!("float32");
        let e = err(&m);
        assert!(
            e.contains(&format!("camera_head.inputs.{last}.dtype")) && e.contains("float16"),
            "{e}"
        );
        // Another type: named, with what is accepted.
        camera_input(&mut m, "past_keys.0")["dtype"] = json!("bfloat16");
        let e = err(&m);
        assert!(
            e.contains("past_keys.0.dtype") && e.contains("bfloat16") && e.contains("float16"),
            "{e}"
        );
    }

    #[test]
    fn camera_head_inputs_are_checked() {
        // past_length must be int64 [1].
        let mut m = manifest();
        camera_input(&mut m, "past_length")["dtype"] = json!("float32");
        let e = err(&m);
        assert!(
            e.contains("camera_head.inputs.past_length.dtype") && e.contains("int64"),
            "{e}"
        );
        let mut m = manifest();
        camera_input(&mut m, "past_length")["shape"] = json!([2]);
        assert!(err(&m).contains("camera_head.past_length.shape"));
        // Per-layer buffers: [heads, "capacity", head_dim].
        let mut m = manifest();
        camera_input(&mut m, "past_values.7")["shape"] = json!([4, "past", 32]);
        let e = err(&m);
        assert!(
            e.contains("camera_head.past_values.7.shape") && e.contains("capacity"),
            "{e}"
        );
        // Layer-major present tensors.
        let mut m = manifest();
        m["graphs"]["camera_head"]["outputs"][1]["shape"] = json!([4, 8, 4, 32]);
        assert!(err(&m).contains("camera_head.present_keys.shape"));
        // A missing layer, or schema-1 names.
        let mut m = manifest();
        m["config"]["cam_iters"] = json!(5);
        assert!(err(&m).contains("graphs.camera_head.inputs"));
        let mut m = manifest();
        let cam = &mut m["graphs"]["camera_head"]["inputs"];
        *cam = json!([
            cam[0].clone(),
            t("past_keys", "float32", json!(["past", 8, 4, 32])),
            t("past_values", "float32", json!(["past", 8, 4, 32]))
        ]);
        assert!(err(&m).contains("past_keys.0"));
    }

    #[test]
    fn absurd_layer_counts_are_refused_before_any_name_is_made() {
        let mut m = manifest();
        m["config"]["cam_iters"] = json!(65536);
        m["config"]["cam_depth"] = json!(65536);
        let e = err(&m);
        assert!(e.contains("cam_iters * config.cam_depth"), "{e}");
    }

    /// A graph's external weights are checked like its file: missing, or with another sha256,
    /// is an error naming the field and the file.
    #[test]
    fn a_graphs_data_file_is_verified_with_it() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = manifest();
        m["graphs"]["decoder_step"]["data"] = json!({"file": "d.onnx.data", "sha256": "1"});
        let m = parse(&m).unwrap();
        assert_eq!(
            m.graphs["decoder_step"].data.as_ref().unwrap().file,
            "d.onnx.data"
        );
        for f in ["g.onnx", "s.npy"] {
            std::fs::write(dir.path().join(f), b"x").unwrap();
        }
        // Every file hashes to "0" but the data file, whose digest is its contents.
        let mut digest = |p: &Path| -> Result<String> {
            Ok(if p.ends_with("d.onnx.data") {
                std::fs::read_to_string(p).unwrap()
            } else {
                "0".into()
            })
        };
        let mut check = || {
            crate::model::verify::verify_files(&m, dir.path(), &mut digest)
                .map_err(|e| e.to_string())
        };
        let missing = check().unwrap_err();
        assert!(
            missing.contains("graphs.decoder_step.data") && missing.contains("d.onnx.data"),
            "{missing}"
        );
        std::fs::write(dir.path().join("d.onnx.data"), "2").unwrap();
        let changed = check().unwrap_err();
        assert!(
            changed.contains("graphs.decoder_step.data.sha256") && changed.contains("d.onnx.data"),
            "{changed}"
        );
        std::fs::write(dir.path().join("d.onnx.data"), "1").unwrap();
        check().unwrap();
    }
}
