//! A model directory: its contract ([`contract`]), the check of its files ([`verify`]), what
//! `wint3r info` tells of it ([`info`]), and [`Model`], the checked directory with its four
//! sessions, immutable once opened.

pub mod contract;
pub mod info;
pub mod verify;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use self::contract::Manifest;
use self::verify::{HashReport, Verified};
use crate::engine::{RunTimes, Stream, StreamSpec};
use crate::fs::npy;
use crate::runtime::graph_cache::CacheDir;
use crate::runtime::{self, GraphOpen, OpenWith, OrtGraphs, SessionOptions};
use crate::{Error, Result};

/// How to open a model directory.
#[derive(Clone, Debug, Default)]
pub struct ModelOptions {
    /// The ONNX Runtime library; else `ORT_DYLIB_PATH`, else next to the executable.
    pub ort_lib: Option<PathBuf>,
    pub session: SessionOptions,
    /// Skip hashing the graph files against the manifest (they are large for `full`).
    pub skip_hash_check: bool,
}

/// Where the time of [`Model::open`] went: `run.json`'s `open`.
#[derive(Clone, Debug, Default, Serialize)]
pub struct OpenReport {
    /// From the call to the opened model.
    pub seconds: f64,
    /// Reading and checking manifest.json (not its files' digests).
    pub manifest_seconds: f64,
    /// Loading the ONNX Runtime library and making its environment (once per process).
    pub runtime_seconds: f64,
    /// Reading the initial state (.npy).
    pub state_seconds: f64,
    pub hash: HashReport,
    /// Wall time of building the four sessions (the hashing runs meanwhile `while_building`).
    pub sessions_seconds: f64,
    /// Whether the sessions were built in parallel.
    pub parallel: bool,
    /// Each graph's build, by name.
    pub graphs: BTreeMap<String, GraphOpen>,
    /// The cache folder used; None: none.
    pub cache_dir: Option<PathBuf>,
    /// What the user should know: a cache folder that could not be used, an entry not saved.
    pub notes: Vec<String>,
}

pub struct Model {
    dir: PathBuf,
    manifest: Manifest,
    graphs: OrtGraphs,
    spec: StreamSpec,
    report: OpenReport,
}

fn secs(t: Instant) -> f64 {
    t.elapsed().as_secs_f64()
}

impl Model {
    pub fn open(dir: &Path, options: &ModelOptions) -> Result<Model> {
        let start = Instant::now();
        let mut report = OpenReport::default();
        let t = Instant::now();
        let manifest = Manifest::load(dir)?;
        report.manifest_seconds = secs(t);
        report
            .notes
            .extend(runtime::cpu::int8_recipe_note(&manifest.source));
        let t = Instant::now();
        let env = runtime::environment(options.ort_lib.as_deref())?;
        report.runtime_seconds = secs(t);

        let (cache, note) = CacheDir::resolve(&options.session.cache);
        report.notes.extend(note);
        report.cache_dir = cache.as_ref().map(|c| c.path().to_path_buf());
        let mut verified = Verified::load(cache.as_ref());
        let verify = !options.skip_hash_check;
        let with = OpenWith {
            cache: cache.as_ref(),
            digests: verify::cache_digests(&manifest, dir, &verified, verify),
        };
        report.hash.mode = match (verify, options.session.hash_while_building) {
            (false, _) => "skipped",
            (true, false) => "before",
            (true, true) => "while_building",
        };
        let check = |verified: &Verified| verify::check(&manifest, dir, verified);
        let build = || {
            let t = Instant::now();
            let graphs = OrtGraphs::open_with(dir, &manifest, env, &options.session, &with);
            (graphs, secs(t))
        };
        let (graphs, hashed) = std::thread::scope(|s| {
            if verify && !options.session.hash_while_building {
                let hashed = check(&verified);
                if hashed.0.is_err() {
                    return (None, Some(hashed));
                }
                return (Some(build()), Some(hashed));
            }
            let hasher = verify.then(|| s.spawn(|| check(&verified)));
            let graphs = build();
            let hashed = hasher.map(|h| {
                h.join().unwrap_or_else(|_| {
                    let e = Error::Internal("the hash check panicked".into());
                    (Err(e), HashReport::default(), Vec::new())
                })
            });
            (Some(graphs), hashed)
        });
        // A file that is not what the manifest says is the first thing to tell.
        if let Some((checked, how, records)) = hashed {
            report.hash = HashReport {
                mode: report.hash.mode,
                ..how
            };
            for r in records {
                verified.record(r);
            }
            verified.save();
            checked?;
        }
        let t = Instant::now();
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
        report.state_seconds = secs(t);
        let (graphs, built) =
            graphs.ok_or_else(|| Error::Internal("no graphs and no hash error".into()))?;
        report.sessions_seconds = built;
        let (graphs, mut outcome) = graphs?;
        // Only now, with every file verified (or none asked for, and the keys the digests of
        // the files as they are), do the optimised graphs saved meanwhile become entries.
        outcome.commit(cache.as_ref());
        runtime::memory::release_freed();
        report.parallel = outcome.parallel;
        for (name, g) in &outcome.graphs {
            if let Some(n) = &g.note {
                report.notes.push(format!("graph `{name}`: {n}"));
            }
        }
        report.graphs = outcome.graphs;
        let d = &manifest.config;
        let spec = StreamSpec {
            window: manifest.window.size,
            stride: manifest.window.stride,
            patch_size: d.patch_size,
            cache_layers: d.cam_iters * d.cam_depth,
            cache_heads: d.cam_heads,
            cache_head_dim: d.cam_dim / d.cam_heads,
            cache_dtype: manifest.camera_cache_dtype().unwrap_or_default(),
            initial_state,
        };
        report.seconds = secs(start);
        Ok(Model {
            dir: dir.into(),
            manifest,
            graphs,
            spec,
            report,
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

    /// Where the time of [`Model::open`] went, and how each graph was opened.
    pub fn open_report(&self) -> &OpenReport {
        &self.report
    }

    /// A new sequence, whose frames are pushed with tags of type `T` (see [`Stream::push`]).
    pub fn stream<T>(&self) -> Result<Stream<'_, OrtGraphs, T>> {
        Stream::new(&self.graphs, &self.spec)
    }

    /// Time spent inside ONNX Runtime by all streams of this model so far.
    pub fn run_times(&self) -> RunTimes {
        self.graphs.times()
    }
}
