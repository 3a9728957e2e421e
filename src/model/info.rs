//! What `wint3r info` tells about an opened model directory, as data ([`ModelInfo`], which
//! serialises to the dict the Python package returns) and as the command's text
//! ([`ModelInfo::lines`]).

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use super::Model;

/// An opened model directory: its contract, the runtime and CPU it runs on, its camera cache
/// and its graphs.
#[derive(Clone, Debug, Serialize)]
pub struct ModelInfo {
    pub dir: PathBuf,
    pub schema: String,
    pub schema_version: u64,
    pub config: String,
    pub precision: String,
    pub source: serde_json::Value,
    pub window: usize,
    pub stride: usize,
    pub onnx_runtime: String,
    pub cpu: String,
    pub camera_cache: CacheInfo,
    pub graphs: BTreeMap<String, GraphInfo>,
}

/// The camera cache's growth: what the stream adds per frame.
#[derive(Clone, Debug, Serialize)]
pub struct CacheInfo {
    pub dtype: &'static str,
    pub bytes_per_slot: usize,
    pub slots_per_frame: usize,
    pub bytes_per_frame: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct GraphInfo {
    /// The graph file, and its weights file when they are apart.
    pub files: Vec<String>,
    /// Size of those files together (0 for a file that cannot be read).
    pub bytes: u64,
    pub opset: u64,
    pub precision: String,
    /// Execution provider the graph was exported for; "cpu" when the manifest names none.
    pub provider: String,
    pub quantization: Option<String>,
    pub sha256: String,
    pub inputs: Vec<TensorInfo>,
    pub outputs: Vec<TensorInfo>,
}

#[derive(Clone, Debug, Serialize)]
pub struct TensorInfo {
    pub name: String,
    pub dtype: String,
    /// Dimensions: numbers, or names for the dynamic ones.
    pub shape: Vec<serde_json::Value>,
}

impl ModelInfo {
    pub fn of(model: &Model) -> ModelInfo {
        let m = model.manifest();
        let spec = model.spec();
        let slots_per_frame = spec.window / spec.stride.max(1);
        let tensors = |ts: &[super::contract::TensorEntry]| {
            ts.iter()
                .map(|t| TensorInfo {
                    name: t.name.clone(),
                    dtype: t.dtype.clone(),
                    shape: t.shape.clone(),
                })
                .collect()
        };
        let graphs = m
            .graphs
            .iter()
            .map(|(name, g)| {
                let files: Vec<String> = g.files().map(str::to_string).collect();
                let bytes = files
                    .iter()
                    .map(|f| std::fs::metadata(model.dir().join(f)).map_or(0, |md| md.len()))
                    .sum();
                let info = GraphInfo {
                    files,
                    bytes,
                    opset: g.opset,
                    precision: g.precision.clone(),
                    provider: g.provider.clone().unwrap_or_else(|| "cpu".into()),
                    quantization: g.quantization.clone(),
                    sha256: g.sha256.clone(),
                    inputs: tensors(&g.inputs),
                    outputs: tensors(&g.outputs),
                };
                (name.clone(), info)
            })
            .collect();
        ModelInfo {
            dir: model.dir().to_path_buf(),
            schema: m.schema.clone(),
            schema_version: m.schema_version,
            config: m.config.name.clone(),
            precision: m.precision.clone(),
            source: m.source.clone(),
            window: m.window.size,
            stride: m.window.stride,
            onnx_runtime: crate::runtime::version(),
            cpu: crate::runtime::cpu::describe(),
            camera_cache: CacheInfo {
                dtype: spec.cache_dtype.name(),
                bytes_per_slot: spec.cache_bytes_per_slot(),
                slots_per_frame,
                bytes_per_frame: slots_per_frame * spec.cache_bytes_per_slot(),
            },
            graphs,
        }
    }

    /// The text of `wint3r info`, a line each.
    pub fn lines(&self) -> Vec<String> {
        let c = &self.camera_cache;
        let mut out = vec![
            format!("model directory  {}", self.dir.display()),
            format!("schema           {} v{}", self.schema, self.schema_version),
            format!(
                "config           {} (precision {})",
                self.config, self.precision
            ),
            format!("source           {}", self.source),
            format!(
                "window           {} frames, stride {}",
                self.window, self.stride
            ),
            format!("onnx runtime     {}", self.onnx_runtime),
            format!("cpu              {}", self.cpu),
            format!(
                "camera cache     {}, {} bytes per slot, {} slots per frame ({:.1} KiB per frame), \
                 allocated ahead by at most a quarter",
                c.dtype,
                c.bytes_per_slot,
                c.slots_per_frame,
                c.bytes_per_frame as f64 / 1024.0
            ),
        ];
        let tensor = |dir: &str, t: &TensorInfo| {
            format!(
                "  {dir} {:<15} {} {}",
                t.name,
                t.dtype,
                serde_json::to_string(&t.shape).unwrap_or_default()
            )
        };
        for (name, g) in &self.graphs {
            out.push(format!(
                "graph {name:<13} {} ({:.1} MB, opset {}, {} on {}{}, sha256 {})",
                g.files.join(" + "),
                g.bytes as f64 / 1e6,
                g.opset,
                g.precision,
                g.provider,
                g.quantization
                    .as_deref()
                    .map(|q| format!(", quantization {q}"))
                    .unwrap_or_default(),
                g.sha256.get(..12).unwrap_or(&g.sha256)
            ));
            out.extend(g.inputs.iter().map(|t| tensor("in  ", t)));
            out.extend(g.outputs.iter().map(|t| tensor("out ", t)));
        }
        out
    }
}
