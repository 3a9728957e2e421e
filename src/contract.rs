//! `manifest.json`: the contract a model directory makes with this runtime, checked at load.
//!
//! What is checked: the schema name and version, the presence and sha256 of every file, each
//! graph's input/output names, dtypes and ranks, and that the dims agree across graphs. Each
//! mismatch is an [`Error::Manifest`] naming the field, what was expected and what was found.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use sha2::{Digest, Sha256};

use crate::{Error, Result};

pub const SCHEMA: &str = "wint3r-onnx";
pub const SCHEMA_VERSION: u64 = 1;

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

#[derive(Clone, Debug, Deserialize, serde::Serialize)]
pub struct Preprocess {
    pub long_edge: usize,
    pub patch_size: usize,
    pub mean: [f32; 3],
    pub std: [f32; 3],
    pub buckets: Vec<[usize; 2]>,
}

#[derive(Clone, Debug, Deserialize, serde::Serialize)]
pub struct FileEntry {
    pub file: String,
    pub sha256: String,
    pub dtype: String,
    pub shape: Vec<usize>,
}

#[derive(Clone, Debug, Deserialize, serde::Serialize)]
pub struct GraphEntry {
    pub file: String,
    pub sha256: String,
    pub opset: u64,
    pub precision: String,
    pub inputs: Vec<TensorEntry>,
    pub outputs: Vec<TensorEntry>,
}

#[derive(Clone, Debug, Deserialize, serde::Serialize, PartialEq)]
pub struct TensorEntry {
    pub name: String,
    pub dtype: String,
    /// Integers for fixed dims, names for symbolic ones.
    pub shape: Vec<serde_json::Value>,
}

/// The four graphs and the names of their tensors, as this runtime calls them.
pub const GRAPHS: [(&str, &[&str], &[&str]); 4] = [
    ("encoder", &["images"], &["tokens"]),
    (
        "decoder_step",
        &["tokens", "state"],
        &["state_out", "feat_final", "feat_global", "camera"],
    ),
    (
        "point_head",
        &["feat_global", "feat_final"],
        &["points", "conf"],
    ),
    (
        "camera_head",
        &["camera", "past_keys", "past_values"],
        &["poses", "present_keys", "present_values"],
    ),
];

impl Manifest {
    /// Reads and checks `dir/manifest.json`; `verify_hashes` also hashes every file.
    pub fn load(dir: &Path, verify_hashes: bool) -> Result<Manifest> {
        let path = dir.join("manifest.json");
        if !dir.is_dir() {
            return Err(Error::ModelDir {
                dir: dir.into(),
                reason: "not a directory".into(),
            });
        }
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let m = Manifest::parse(&text, &path)?;
        if verify_hashes {
            m.check_files(dir, &path)?;
        }
        Ok(m)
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
                format!("{SCHEMA_VERSION} (the only version this runtime reads)"),
                version.map_or("(missing)".into(), |v| v.to_string()),
            ));
        }
        let m: Manifest = serde_json::from_value(value).map_err(|e| {
            bad(
                "(structure)",
                "the schema version 1 layout".into(),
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
        for (name, inputs, outputs) in GRAPHS {
            let g = self
                .graphs
                .get(name)
                .ok_or_else(|| bad(format!("graphs.{name}"), "an entry".into(), "none".into()))?;
            for (kind, want, got) in [
                ("inputs", inputs, &g.inputs),
                ("outputs", outputs, &g.outputs),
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
                    if t.dtype != "float32" {
                        return Err(bad(
                            format!("graphs.{name}.{kind}.{}.dtype", t.name),
                            "float32".into(),
                            t.dtype.clone(),
                        ));
                    }
                }
            }
        }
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
        let w = self.window.size;
        if d.cam_heads == 0 || !d.cam_dim.is_multiple_of(d.cam_heads) {
            return Err(bad(
                "config.cam_heads".into(),
                format!("a positive divisor of cam_dim = {}", d.cam_dim),
                d.cam_heads.to_string(),
            ));
        }
        let cam_hd = d.cam_dim / d.cam_heads;
        let layers = d.cam_iters * d.cam_depth;
        let n = |x: usize| serde_json::Value::from(x);
        let s = |x: &str| serde_json::Value::from(x);
        // The fixed dims each tensor must have, derived from `config` and `window`.
        let expect: [(&str, &str, Vec<serde_json::Value>); 11] = [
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
            (
                "camera_head",
                "past_keys",
                vec![s("past"), n(layers), n(d.cam_heads), n(cam_hd)],
            ),
            ("camera_head", "poses", vec![n(w), n(7)]),
            (
                "camera_head",
                "present_values",
                vec![n(w), n(layers), n(d.cam_heads), n(cam_hd)],
            ),
        ];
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
        Ok(())
    }

    fn check_files(&self, dir: &Path, path: &Path) -> Result<()> {
        let files = std::iter::once((
            "initial_state".to_string(),
            &self.initial_state.file,
            &self.initial_state.sha256,
        ))
        .chain(
            self.graphs
                .iter()
                .map(|(n, g)| (format!("graphs.{n}"), &g.file, &g.sha256)),
        );
        for (field, file, sha) in files {
            let p = self.file(dir, file);
            if !p.is_file() {
                return Err(Error::ModelDir {
                    dir: dir.into(),
                    reason: format!("{field}: {} is missing", p.display()),
                });
            }
            let got = sha256_file(&p)?;
            if &got != sha {
                return Err(Error::Manifest {
                    path: path.into(),
                    field: format!("{field}.sha256"),
                    expected: sha.clone(),
                    found: format!("{got} (of {})", p.display()),
                });
            }
        }
        Ok(())
    }

    /// Path of a file named in the manifest (names are relative to the model directory).
    pub fn file(&self, dir: &Path, name: &str) -> PathBuf {
        dir.join(name)
    }

    /// A short summary for reports (`run.json`, `info`).
    pub fn summary(&self) -> serde_json::Value {
        serde_json::json!({
            "schema": self.schema,
            "schema_version": self.schema_version,
            "config": self.config.name,
            "precision": self.precision,
            "source": self.source,
            "graphs": self.graphs.iter().map(|(k, g)| (k.clone(), g.sha256.clone())).collect::<BTreeMap<_, _>>(),
        })
    }
}

pub fn sha256_file(path: &Path) -> Result<String> {
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(|e| Error::io(path, e))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}
