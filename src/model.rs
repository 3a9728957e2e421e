//! `Model`: a checked model directory with its four sessions; immutable once opened.

use std::path::{Path, PathBuf};

use crate::contract::Manifest;
use crate::graphs::{OrtGraphs, RunTimes};
use crate::runtime::{self, SessionOptions};
use crate::stream::{Stream, StreamSpec};
use crate::{Error, Result, npy};

/// How to open a model directory.
#[derive(Clone, Debug, Default)]
pub struct ModelOptions {
    /// The ONNX Runtime library; else `ORT_DYLIB_PATH`, else next to the executable.
    pub ort_lib: Option<PathBuf>,
    pub session: SessionOptions,
    /// Skip hashing the graph files against the manifest (they are large for `full`).
    pub skip_hash_check: bool,
}

pub struct Model {
    dir: PathBuf,
    manifest: Manifest,
    graphs: OrtGraphs,
    spec: StreamSpec,
}

impl Model {
    pub fn open(dir: &Path, options: &ModelOptions) -> Result<Model> {
        let manifest = Manifest::load(dir, !options.skip_hash_check)?;
        let env = runtime::environment(options.ort_lib.as_deref())?;
        let state_path = manifest.file(dir, &manifest.initial_state.file);
        let state = npy::read_f32(&state_path)?;
        let want = [manifest.config.state_size, manifest.config.dec_dim];
        let initial_state = state
            .into_dimensionality::<ndarray::Ix2>()
            .ok()
            .filter(|s| s.shape() == want)
            .ok_or_else(|| Error::ModelDir {
                dir: dir.into(),
                reason: format!("{} is not a float32 {want:?} array", state_path.display()),
            })?;
        let graphs = OrtGraphs::open(dir, &manifest, env, &options.session)?;
        let d = &manifest.config;
        let spec = StreamSpec {
            window: manifest.window.size,
            stride: manifest.window.stride,
            patch_size: d.patch_size,
            cache_layers: d.cam_iters * d.cam_depth,
            cache_heads: d.cam_heads,
            cache_head_dim: d.cam_dim / d.cam_heads,
            initial_state,
        };
        Ok(Model {
            dir: dir.into(),
            manifest,
            graphs,
            spec,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    pub fn spec(&self) -> &StreamSpec {
        &self.spec
    }

    pub fn graphs(&self) -> &OrtGraphs {
        &self.graphs
    }

    /// A new sequence.
    pub fn stream(&self) -> Result<Stream<'_, OrtGraphs>> {
        Stream::new(&self.graphs, &self.spec)
    }

    /// Time spent inside ONNX Runtime by all streams of this model so far.
    pub fn run_times(&self) -> RunTimes {
        self.graphs.times()
    }
}
