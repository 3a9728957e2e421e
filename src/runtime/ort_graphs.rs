//! The ONNX Runtime implementation of [`Graphs`]: the four sessions of a model directory.
//!
//! Tensors are bound by name (the names of the contract), never by position. The camera head's
//! cache is bound in place, one key and one value tensor per layer, without a copy.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use ndarray::{Array4, ArrayD, ArrayView2, ArrayView4, Dimension, Ix2, Ix3, Ix4};
use ort::session::{Session, SessionInputValue};
use ort::value::{PrimitiveTensorElementType, TensorElementType, TensorRef};
use serde::Serialize;

use super::graph_cache::{CacheDir, CachedGraph, Key, Lookup, Pending};
use super::{Build, ParallelOpen, Provider, SessionOptions, open_session};
use crate::engine::camera_cache::{CameraCache, LayerView};
use crate::engine::graphs::{CameraOut, DecoderOut, GraphKind, Graphs, PointsOut, RunTimes};
use crate::model::contract::{GraphIo, Manifest};
use crate::{Error, Result};

/// The four ONNX Runtime sessions of a model directory.
pub struct OrtGraphs {
    sessions: [Mutex<Session>; 4],
    /// Tensor names per graph, in session order.
    io: [GraphIo; 4],
    times: Mutex<RunTimes>,
}

fn ort_err(graph: &str, what: impl Into<String>) -> impl FnOnce(ort::Error) -> Error {
    move |source| Error::Ort {
        graph: graph.into(),
        what: what.into(),
        source,
    }
}

fn graph_err(graph: &str, reason: impl std::fmt::Display) -> Error {
    Error::Graph {
        graph: graph.into(),
        reason: reason.to_string(),
    }
}

/// One graph's session, how it was built and the optimised graph it saved but did not yet enter
/// in the cache; or why it could not be built.
type Opened = Result<(Session, GraphOpen, Option<Pending>)>;

/// What [`OrtGraphs::open_with`] did besides building the sessions.
pub struct OpenOutcome {
    /// How each graph was opened, by name.
    pub graphs: BTreeMap<String, GraphOpen>,
    /// Whether the sessions were built in parallel.
    pub parallel: bool,
    /// Optimised graphs saved in the cache folder but not yet its entries, by graph name.
    unsaved: Vec<(String, Pending)>,
}

impl OpenOutcome {
    /// Enters the saved optimised graphs in the cache. Call it only once the exported files
    /// are known to be what their digests (the cache keys) say: an entry made from a file
    /// that fails its check would serve the wrong graph to the next open of the right one.
    /// Dropping the outcome instead removes them.
    pub fn commit(&mut self, cache: Option<&CacheDir>) {
        let Some(cache) = cache else { return };
        for (name, pending) in self.unsaved.drain(..) {
            let Some(how) = self.graphs.get_mut(&name) else {
                continue;
            };
            match pending.commit(cache) {
                Ok(()) => how.written = true,
                Err(e) => how.note = Some(format!("not saved: {e}")),
            }
        }
    }
}

/// How one graph's session was built, for [`crate::model::OpenReport`].
#[derive(Clone, Debug, Serialize)]
pub struct GraphOpen {
    /// Wall time of this graph's build (builds overlap when they run in parallel).
    pub seconds: f64,
    /// What the cache of optimised graphs gave.
    pub cache: CacheUse,
    /// Whether this build saved its optimised graph in the cache.
    pub written: bool,
    /// Why an entry was not used, or not written.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// What the cache of optimised graphs gave one graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CacheUse {
    /// No cache: no folder, or no trusted digest to key it by.
    Off,
    /// Opened from its optimised graph.
    Hit,
    /// No entry for this graph.
    Miss,
    /// Entries of another runtime, CPU or level only.
    Stale,
    /// An entry whose files were missing, changed or refused by ONNX Runtime.
    Corrupt,
    /// An OpenVINO graph, compiled through OpenVINO's own cache ([`OPENVINO_CACHE`]; only with
    /// [`SessionOptions::openvino_cache`]).
    Openvino,
}

/// The folder of the cache where OpenVINO keeps the graphs it compiled.
pub const OPENVINO_CACHE: &str = "openvino";

/// What [`OrtGraphs::open_with`] may use to open a graph faster.
pub struct OpenWith<'a> {
    /// The cache folder, if any.
    pub cache: Option<&'a CacheDir>,
    /// The sha256 of each graph file (by graph name) where it is known: the manifest's when
    /// the files are verified, else one remembered for the file as it is. A graph without one
    /// is opened from its file, without the cache.
    pub digests: BTreeMap<String, String>,
}

/// A graph's way through the cache of optimised graphs: the folder, the graph's key, and what
/// the folder held for it when the open began.
type Planned<'a> = (&'a CacheDir, Key, Lookup);

/// Opens one graph's session (through the cache where `plan` says) and checks it against the
/// contract.
fn open_graph(
    dir: &Path,
    manifest: &Manifest,
    env: &ort::environment::Environment,
    opts: &SessionOptions,
    with: &OpenWith<'_>,
    g: &GraphIo,
    plan: Option<&Planned<'_>>,
) -> Opened {
    let start = Instant::now();
    let (name, inputs, outputs) = (g.graph.name(), &g.inputs, &g.outputs);
    let entry = &manifest.graphs[name];
    let file = manifest.file(dir, &entry.file);
    if !file.is_file() {
        return Err(Error::ModelDir {
            dir: dir.into(),
            reason: format!("graph `{name}`: {} is missing", file.display()),
        });
    }
    if let Some(data) = &entry.data {
        let weights = manifest.file(dir, &data.file);
        if !weights.is_file() {
            return Err(Error::ModelDir {
                dir: dir.into(),
                reason: format!(
                    "graph `{name}`: its weights, {}, are missing",
                    weights.display()
                ),
            });
        }
    }
    let provider = entry
        .provider()
        .map_err(|found| graph_err(name, format!("unknown provider {found}")))?;
    let (session, mut how, pending) = match plan {
        Some((cache, key, lookup)) => open_cached(env, &file, opts, cache, key, lookup)?,
        None => {
            // OpenVINO compiles the graph itself, and where asked keeps what it compiled in its
            // own folder of the cache.
            let openvino = match (provider, with.cache) {
                (Provider::OpenVino { .. }, Some(c)) if opts.openvino_cache => {
                    Some(c.path().join(OPENVINO_CACHE))
                }
                _ => None,
            };
            let session = open_session(
                env,
                &file,
                opts,
                provider,
                Build::Optimize,
                openvino.as_deref(),
            )?;
            let how = GraphOpen {
                seconds: 0.0,
                cache: if openvino.is_some() {
                    CacheUse::Openvino
                } else {
                    CacheUse::Off
                },
                written: false,
                note: None,
            };
            (session, how, None)
        }
    };
    let got_in: Vec<&str> = session.inputs().iter().map(|o| o.name()).collect();
    let got_out: Vec<&str> = session.outputs().iter().map(|o| o.name()).collect();
    if got_in != *inputs || got_out != *outputs {
        return Err(graph_err(
            name,
            format!(
                "{} has inputs {got_in:?} and outputs {got_out:?}; the contract says {inputs:?} and {outputs:?}",
                file.display()
            ),
        ));
    }
    for o in session.inputs().iter().chain(session.outputs()) {
        let want = match g.dtype(o.name()) {
            "int64" => ("int64", TensorElementType::Int64),
            "float16" => ("float16", TensorElementType::Float16),
            _ => ("float32", TensorElementType::Float32),
        };
        if o.dtype().tensor_type() != Some(want.1) {
            return Err(graph_err(
                name,
                format!(
                    "tensor `{}` has type {:?}; the contract says {}",
                    o.name(),
                    o.dtype(),
                    want.0
                ),
            ));
        }
    }
    how.seconds = start.elapsed().as_secs_f64();
    Ok((session, how, pending))
}

/// The cache and key a graph is opened through, if any.
fn cache_key<'a>(
    manifest: &Manifest,
    opts: &SessionOptions,
    with: &OpenWith<'a>,
    name: &str,
) -> Option<(&'a CacheDir, Key)> {
    // OpenVINO compiles the graph itself: ONNX Runtime's optimised graph is not what it runs.
    let entry = &manifest.graphs[name];
    let cpu = entry.provider() == Ok(Provider::Cpu);
    let (cache, sha) = (with.cache?, with.digests.get(name)?);
    let weights = match opts.cached_graph {
        CachedGraph::Prepacked if !entry.prepacks_safely() => CachedGraph::Mapped,
        w => w,
    };
    cpu.then(|| Key::new(sha, opts.optimization, weights))
        .flatten()
        .map(|k| (cache, k))
}

/// Opens a CPU graph from its optimised copy in `cache` (`lookup`: what the cache held for
/// `key`); where there is none, or it is not usable, from the exported file, saving the optimised
/// graph for the next open (entered in the cache by [`OpenOutcome::commit`]). A failure to save
/// is a note, never a failed open.
fn open_cached(
    env: &ort::environment::Environment,
    file: &Path,
    opts: &SessionOptions,
    cache: &CacheDir,
    key: &Key,
    lookup: &Lookup,
) -> Opened {
    let mut how = GraphOpen {
        seconds: 0.0,
        cache: CacheUse::Miss,
        written: false,
        note: None,
    };
    match lookup {
        Lookup::Hit(optimized) => {
            match open_session(env, optimized, opts, Provider::Cpu, Build::Optimized, None) {
                Ok(s) => {
                    how.cache = CacheUse::Hit;
                    return Ok((s, how, None));
                }
                Err(e) => {
                    how.cache = CacheUse::Corrupt;
                    how.note = Some(format!("ONNX Runtime refused the optimised graph: {e}"));
                }
            }
        }
        Lookup::Miss => {}
        Lookup::Stale => how.cache = CacheUse::Stale,
        Lookup::Corrupt(why) => {
            how.cache = CacheUse::Corrupt;
            how.note = Some(why.clone());
        }
    }
    // The exported graph, optimised in memory: what an open falls back to when nothing is saved.
    let unsaved = |mut how: GraphOpen, note: String| -> Opened {
        let s = open_session(env, file, opts, Provider::Cpu, Build::Optimize, None)?;
        how.note = Some(note);
        Ok((s, how, None))
    };
    let pending = match cache.begin(key) {
        Ok(p) => p,
        Err(e) => return unsaved(how, format!("not saved: {e}")),
    };
    let graph = pending.graph_path();
    let build = Build::OptimizeAndSave {
        to: &graph,
        prepacked: key.weights == CachedGraph::Prepacked,
    };
    // The session that optimised and saved the graph keeps the weights it copied out of the
    // exported file (full fp32 model, Zen 4 EPYC: 6.2 GiB resident after a first open against
    // 0.2 GiB after a later one); a session mapping what it saved holds none of them, and runs
    // the very graph every later open will.
    let saved = open_session(env, file, opts, Provider::Cpu, build, None)
        .map_err(|e| format!("not saved: {e}"))
        .and_then(|saving| {
            drop(saving);
            open_session(env, &graph, opts, Provider::Cpu, Build::Optimized, None).map_err(|e| {
                format!("not saved: ONNX Runtime refused the optimised graph it saved: {e}")
            })
        });
    match saved {
        Ok(s) => Ok((s, how, Some(pending))),
        // Saving may be what failed (a full disk), or reading it back: the graph itself is
        // opened as usual, and nothing is entered in the cache.
        Err(note) => {
            drop(pending);
            unsaved(how, note)
        }
    }
}

impl OrtGraphs {
    /// Opens the graphs named in `manifest` and checks each session's I/O names and dtypes.
    pub fn open(
        dir: &Path,
        manifest: &Manifest,
        env: &ort::environment::Environment,
        opts: &SessionOptions,
    ) -> Result<OrtGraphs> {
        let with = OpenWith {
            cache: None,
            digests: BTreeMap::new(),
        };
        OrtGraphs::open_with(dir, manifest, env, opts, &with).map(|(g, _)| g)
    }

    /// [`OrtGraphs::open`], through the cache of optimised graphs, with the sessions built in
    /// parallel where `opts` says so; also how each graph was opened, with the optimised graphs
    /// it saved, for the caller to [`OpenOutcome::commit`] once the files are verified.
    pub fn open_with(
        dir: &Path,
        manifest: &Manifest,
        env: &ort::environment::Environment,
        opts: &SessionOptions,
        with: &OpenWith<'_>,
    ) -> Result<(OrtGraphs, OpenOutcome)> {
        let io = manifest.graph_io();
        // One look into the cache per graph: it decides whether the builds run at once, and
        // each build opens what it found.
        let plans: Vec<Option<Planned<'_>>> = io
            .iter()
            .map(|g| {
                cache_key(manifest, opts, with, g.graph.name()).map(|(cache, key)| {
                    let lookup = cache.lookup(&key);
                    (cache, key, lookup)
                })
            })
            .collect();
        let open = |i: usize| open_graph(dir, manifest, env, opts, with, &io[i], plans[i].as_ref());
        let parallel = match opts.parallel_open {
            ParallelOpen::Never => false,
            ParallelOpen::Always => true,
            // Every graph with a plan is either opened from the cache or saved to it.
            ParallelOpen::FromCache => io
                .iter()
                .zip(&plans)
                .all(|(g, p)| p.is_some() || manifest.graphs[g.graph.name()].maps_its_weights()),
        };
        let opened: Vec<Opened> = if parallel {
            // Largest file first, as many at once as there are cores: the longest build starts
            // at once, and the peak memory of four builds at a time is not paid on two cores.
            let size = |g: &GraphIo| {
                manifest.graphs[g.graph.name()]
                    .files()
                    .map(|f| std::fs::metadata(manifest.file(dir, f)).map_or(0, |m| m.len()))
                    .sum::<u64>()
            };
            let mut order: Vec<usize> = (0..io.len()).collect();
            order.sort_by_key(|&i| std::cmp::Reverse(size(&io[i])));
            let workers = std::thread::available_parallelism()
                .map_or(1, |n| n.get())
                .clamp(1, io.len());
            let next = AtomicUsize::new(0);
            let slots: Vec<Mutex<Option<Opened>>> = io.iter().map(|_| Mutex::new(None)).collect();
            std::thread::scope(|s| {
                for _ in 0..workers {
                    s.spawn(|| {
                        while let Some(&i) = order.get(next.fetch_add(1, Ordering::Relaxed)) {
                            let got = open(i);
                            if let Ok(mut slot) = slots[i].lock() {
                                *slot = Some(got);
                            }
                        }
                    });
                }
            });
            slots
                .into_iter()
                .zip(&io)
                .map(|(slot, g)| {
                    slot.into_inner().ok().flatten().unwrap_or_else(|| {
                        Err(graph_err(g.graph.name(), "its session build panicked"))
                    })
                })
                .collect()
        } else {
            (0..io.len()).map(open).collect()
        };
        let mut sessions = Vec::with_capacity(4);
        let mut outcome = OpenOutcome {
            graphs: BTreeMap::new(),
            parallel,
            unsaved: Vec::new(),
        };
        for (got, g) in opened.into_iter().zip(&io) {
            let (session, how, pending) = got?;
            sessions.push(Mutex::new(session));
            let name = g.graph.name().to_string();
            if let Some(p) = pending {
                outcome.unsaved.push((name.clone(), p));
            }
            outcome.graphs.insert(name, how);
        }
        let sessions: [Mutex<Session>; 4] = sessions
            .try_into()
            .map_err(|_| graph_err("(all)", "four graphs expected"))?;
        Ok((
            OrtGraphs {
                sessions,
                io,
                times: Mutex::new(RunTimes::default()),
            },
            outcome,
        ))
    }

    /// Time spent inside ONNX Runtime so far.
    pub fn times(&self) -> RunTimes {
        self.times.lock().map(|t| *t).unwrap_or_default()
    }

    fn run(
        &self,
        kind: GraphKind,
        inputs: Vec<(Cow<'_, str>, SessionInputValue<'_>)>,
    ) -> Result<Vec<ArrayD<f32>>> {
        let (name, outputs) = (kind.name(), &self.io[kind.index()].outputs);
        let mut session = self.sessions[kind.index()]
            .lock()
            .map_err(|_| graph_err(name, "a previous call panicked"))?;
        let start = Instant::now();
        let mut out = session.run(inputs).map_err(ort_err(name, "run failed"))?;
        let elapsed = start.elapsed();
        let mut arrays = Vec::with_capacity(outputs.len());
        for o in outputs {
            let value = out
                .remove(o.as_str())
                .ok_or_else(|| graph_err(name, format!("output `{o}` missing")))?;
            let view = value
                .try_extract_array::<f32>()
                .map_err(ort_err(name, format!("output `{o}`")))?;
            arrays.push(view.to_owned());
        }
        drop(out);
        if let Ok(mut t) = self.times.lock() {
            *t.of_mut(kind) += elapsed;
        }
        Ok(arrays)
    }
}

/// A named input bound to `a`'s memory (no copy; `a` must be in standard layout).
fn view<'a, T, D>(
    graph: GraphKind,
    name: &'a str,
    a: ndarray::ArrayView<'a, T, D>,
) -> Result<(Cow<'a, str>, SessionInputValue<'a>)>
where
    T: PrimitiveTensorElementType + std::fmt::Debug + Clone + 'static,
    D: Dimension + 'static,
{
    let tensor =
        TensorRef::from_array_view(a).map_err(ort_err(graph.name(), format!("input `{name}`")))?;
    Ok((Cow::Borrowed(name), tensor.into()))
}

fn dim<D: Dimension>(
    graph: GraphKind,
    name: &str,
    a: ArrayD<f32>,
) -> Result<ndarray::Array<f32, D>> {
    let shape = a.shape().to_vec();
    a.into_dimensionality::<D>()
        .map_err(|_| graph_err(graph.name(), format!("output `{name}` has shape {shape:?}")))
}

impl Graphs for OrtGraphs {
    fn encode(&self, images: ArrayView4<'_, f32>) -> Result<Array4<f32>> {
        let images = images.as_standard_layout();
        const G: GraphKind = GraphKind::Encoder;
        let mut out = self.run(G, vec![view(G, "images", images.view())?])?;
        dim::<Ix4>(G, "tokens", out.remove(0))
    }

    fn decode(
        &self,
        tokens: ArrayView4<'_, f32>,
        state: ArrayView2<'_, f32>,
    ) -> Result<DecoderOut> {
        const G: GraphKind = GraphKind::DecoderStep;
        let (tokens, state) = (tokens.as_standard_layout(), state.as_standard_layout());
        let out = self.run(
            G,
            vec![
                view(G, "tokens", tokens.view())?,
                view(G, "state", state.view())?,
            ],
        )?;
        let [s, ff, fg, c]: [ArrayD<f32>; 4] = out
            .try_into()
            .map_err(|_| graph_err(G.name(), "four outputs expected"))?;
        Ok(DecoderOut {
            state: dim::<Ix2>(G, "state_out", s)?,
            feat_final: dim::<Ix4>(G, "feat_final", ff)?,
            feat_global: dim::<Ix4>(G, "feat_global", fg)?,
            camera: dim::<Ix2>(G, "camera", c)?,
        })
    }

    fn point_head(
        &self,
        feat_global: ArrayView4<'_, f32>,
        feat_final: ArrayView4<'_, f32>,
    ) -> Result<PointsOut> {
        const G: GraphKind = GraphKind::PointHead;
        let (fg, ff) = (
            feat_global.as_standard_layout(),
            feat_final.as_standard_layout(),
        );
        let out = self.run(
            G,
            vec![
                view(G, "feat_global", fg.view())?,
                view(G, "feat_final", ff.view())?,
            ],
        )?;
        let [p, c]: [ArrayD<f32>; 2] = out
            .try_into()
            .map_err(|_| graph_err(G.name(), "two outputs expected"))?;
        Ok(PointsOut {
            points: dim::<Ix4>(G, "points", p)?,
            conf: dim::<Ix3>(G, "conf", c)?,
        })
    }

    fn camera_head(&self, camera: ArrayView2<'_, f32>, cache: &CameraCache) -> Result<CameraOut> {
        const G: GraphKind = GraphKind::CameraHead;
        let camera = camera.as_standard_layout();
        let names = &self.io[G.index()].inputs;
        let layers = cache.layers();
        if names.len() != 2 + 2 * layers {
            return Err(graph_err(
                G.name(),
                format!(
                    "the cache has {layers} layers; the graph takes {}",
                    names.len().saturating_sub(2) / 2
                ),
            ));
        }
        let want = self.io[G.index()].cache_dtype;
        if cache.dtype() != want {
            return Err(graph_err(
                G.name(),
                format!(
                    "the graph reads a {} cache; this one is {}",
                    want.name(),
                    cache.dtype().name()
                ),
            ));
        }
        let past_length = [i64::try_from(cache.len())
            .map_err(|_| graph_err(G.name(), "the cache has more slots than int64 holds"))?];
        let mut inputs = Vec::with_capacity(names.len());
        inputs.push(view(G, &names[0], camera.view())?);
        inputs.push(view(
            G,
            &names[1],
            ndarray::ArrayView1::from(&past_length[..]),
        )?);
        // The cache's own buffers, [heads, capacity, head_dim] each: bound in place.
        for (l, name) in names[2..].iter().enumerate() {
            let layer = if l < layers {
                cache.keys(l)
            } else {
                cache.values(l - layers)
            };
            inputs.push(match layer {
                LayerView::Float32(a) => view(G, name, a)?,
                LayerView::Float16(a) => view(G, name, a)?,
            });
        }
        let out = self.run(G, inputs)?;
        let [p, k, v]: [ArrayD<f32>; 3] = out
            .try_into()
            .map_err(|_| graph_err(G.name(), "three outputs expected"))?;
        Ok(CameraOut {
            poses: dim::<Ix2>(G, "poses", p)?,
            keys: dim::<Ix4>(G, "present_keys", k)?,
            values: dim::<Ix4>(G, "present_values", v)?,
        })
    }
}
