//! `wint3r._wint3r`: the Python module over the crate. A [`PyModel`] opens a model directory, a
//! [`PyStream`] takes frames (numpy RGB arrays or image paths) and hands back [`PyFrame`]s of
//! numpy arrays; `reconstruct` and `eval` run the command line's pipelines. Every conversion of
//! a result is the one the writers use, so the numbers equal the files `wint3r reconstruct`
//! writes, bit for bit.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use clap::Parser;
use ndarray::{Array1, Array2, ArrayView3};
use numpy::{
    IntoPyArray, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString};

use wint3r::cli::{Cli, Command};
use wint3r::engine::geometry;
use wint3r::model::info::ModelInfo;
use wint3r::preprocess::{self, CropGeometry, Size};
use wint3r::reconstruct::{Progress, RunReport};
use wint3r::runtime::graph_cache::CacheLocation;
use wint3r::runtime::{OrtGraphs, SessionOptions};
use wint3r::{Error, FrameResult, Model, ModelOptions, Stream};

create_exception!(wint3r, WintError, PyException, "Every error of wint3r.");
create_exception!(
    wint3r,
    InputError,
    WintError,
    "Bad input or arguments: a frame, an image file, an option."
);
create_exception!(
    wint3r,
    ModelError,
    WintError,
    "A model directory that fails its contract, or a graph that fails."
);
create_exception!(
    wint3r,
    NonFiniteError,
    ModelError,
    "A graph returned NaN or infinite values: the model's graphs are broken."
);
create_exception!(
    wint3r,
    OrtError,
    WintError,
    "The ONNX Runtime library could not be loaded, or failed."
);
create_exception!(
    wint3r,
    IoError,
    WintError,
    "A file could not be read or written."
);
create_exception!(
    wint3r,
    InternalError,
    WintError,
    "A bug of wint3r, not of its input."
);

/// The exception of a library error, with the message the command line prints.
fn to_py(e: Error) -> PyErr {
    let msg = e.chain();
    match e {
        Error::Image { .. } | Error::Frame { .. } | Error::Invalid(_) | Error::Npy { .. } => {
            InputError::new_err(msg)
        }
        Error::ModelDir { .. } | Error::Manifest { .. } | Error::Graph { .. } => {
            ModelError::new_err(msg)
        }
        Error::NonFinite { .. } => NonFiniteError::new_err(msg),
        Error::Runtime(_) | Error::Ort { .. } => OrtError::new_err(msg),
        Error::Io { .. } => IoError::new_err(msg),
        Error::Internal(_) => InternalError::new_err(msg),
    }
}

/// The `libonnxruntime.so.1.31.1` of the installed `onnxruntime` package (its folder found
/// without importing it).
fn default_ort_lib(py: Python<'_>) -> PyResult<PathBuf> {
    let spec = py
        .import("importlib.util")?
        .call_method1("find_spec", ("onnxruntime",))?;
    let missing = || {
        OrtError::new_err(
            "the onnxruntime package is not installed (pip install onnxruntime==1.31.1), \
             and no ort_lib= names the library",
        )
    };
    if spec.is_none() {
        return Err(missing());
    }
    let dirs = spec.getattr("submodule_search_locations")?;
    let dir: PathBuf = match dirs.try_iter()?.next() {
        Some(d) => d?.extract()?,
        None => return Err(missing()),
    };
    let lib = dir.join("capi").join("libonnxruntime.so.1.31.1");
    if !lib.is_file() {
        return Err(OrtError::new_err(format!(
            "{} not found: this wint3r needs onnxruntime==1.31.1",
            lib.display()
        )));
    }
    Ok(lib)
}

fn ort_lib_or_default(py: Python<'_>, ort_lib: Option<PathBuf>) -> PyResult<PathBuf> {
    match ort_lib {
        Some(p) => Ok(p),
        None => default_ort_lib(py),
    }
}

fn json_loads<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

fn to_json<T: serde::Serialize>(value: &T) -> PyResult<String> {
    serde_json::to_string(value).map_err(|e| InternalError::new_err(e.to_string()))
}

/// An opened model directory: its contract and four ONNX Runtime sessions.
#[pyclass(name = "Model", module = "wint3r", frozen)]
struct PyModel {
    model: Arc<Model>,
    /// How it was opened: `run.json` of [`PyModel::reconstruct`] records them.
    opts: ModelOptions,
}

#[pymethods]
impl PyModel {
    #[new]
    #[pyo3(signature = (dir, threads=None, cache_dir=None, ort_lib=None))]
    fn new(
        py: Python<'_>,
        dir: PathBuf,
        threads: Option<usize>,
        cache_dir: Option<PathBuf>,
        ort_lib: Option<PathBuf>,
    ) -> PyResult<PyModel> {
        let mut session = SessionOptions::default();
        if let Some(t) = threads {
            if t == 0 {
                return Err(InputError::new_err("threads must be at least 1"));
            }
            session.intra_threads = t;
        }
        if let Some(c) = cache_dir {
            session.cache = CacheLocation::Dir(c);
        }
        let opts = ModelOptions {
            ort_lib: Some(ort_lib_or_default(py, ort_lib)?),
            session,
            ..Default::default()
        };
        let model = py.detach(|| Model::open(&dir, &opts)).map_err(to_py)?;
        warn_all(py, &model.open_report().notes)?;
        Ok(PyModel {
            model: Arc::new(model),
            opts,
        })
    }

    /// What `wint3r info` prints, as a dict.
    #[getter]
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        json_loads(py, &to_json(&ModelInfo::of(&self.model))?)
    }

    /// A new sequence; `poses_only` skips the point head (frames come with empty maps).
    #[pyo3(signature = (poses_only=false, size=512))]
    fn stream(&self, poses_only: bool, size: usize) -> PyResult<PyStream> {
        let size = Size::new(size).map_err(to_py)?;
        // SAFETY: the stream borrows the model's graphs and spec, which live in the Arc's
        // allocation and never change; PyStream holds that Arc and drops the stream first
        // (fields drop in declaration order), so the borrow never outlives the model.
        let model: &'static Model = unsafe { &*Arc::as_ptr(&self.model) };
        let stream = model.stream::<Tag>().map_err(to_py)?;
        let stream = if poses_only {
            stream.poses_only()
        } else {
            stream
        };
        Ok(PyStream {
            stream,
            held: Vec::new(),
            size,
            first: None,
            finished: false,
            _model: self.model.clone(),
        })
    }

    /// Runs `wint3r reconstruct INPUT --out OUT` on this model, as `wint3r batch` runs each
    /// sequence: no second open. `options` are the command's flags as for
    /// `wint3r.reconstruct`, `common` more of them as command-line words (a batch's), and
    /// `args` the sequence's own words (a manifest entry's `args`), which win over both, a
    /// list such as `--outputs` included. Returns run.json.
    #[pyo3(signature = (input, out, args=None, common=None, progress=None, **options))]
    #[allow(clippy::too_many_arguments)]
    fn reconstruct<'py>(
        &self,
        py: Python<'py>,
        input: PathBuf,
        out: PathBuf,
        args: Option<Vec<String>>,
        common: Option<Vec<String>>,
        progress: Option<Bound<'py, PyAny>>,
        options: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let own = args.unwrap_or_default();
        let common = cli_args(common.unwrap_or_default(), options)?;
        for a in common.iter().chain(&own) {
            let flag = a.strip_prefix("--").unwrap_or("");
            let flag = flag.split('=').next().unwrap_or(flag);
            if wint3r::batch::OPEN_MODEL_FLAGS.contains(&flag) {
                return Err(InputError::new_err(format!(
                    "Model.reconstruct: `{}` is not a sequence's option: it is how the model \
                     opens (give it to wint3r.Model) or the call sets it",
                    flag.replace('-', "_")
                )));
            }
        }
        let common: Vec<std::ffi::OsString> = common.into_iter().map(Into::into).collect();
        let input = input.display().to_string();
        let mut opts =
            wint3r::batch::sequence_options(&input, self.model.dir(), &out, &common, &own)
                .map_err(InputError::new_err)?;
        opts.model = self.opts.clone();
        let model: &Model = &self.model;
        run_pipeline(py, progress, |stop, watcher| {
            wint3r::reconstruct::run_with(model, &opts, stop, watcher)
        })
    }

    fn __repr__(&self) -> String {
        format!("wint3r.Model({:?})", self.model.dir().display().to_string())
    }
}

fn warn_all(py: Python<'_>, notes: &[String]) -> PyResult<()> {
    if notes.is_empty() {
        return Ok(());
    }
    let warn = py.import("warnings")?.getattr("warn")?;
    for n in notes {
        warn.call1((n.as_str(),))?;
    }
    Ok(())
}

/// What a result needs back from its frame: its name and where its pixels came from.
struct Tag {
    name: String,
    geometry: CropGeometry,
}

/// The frames a call made final.
type Finished = Vec<FrameResult<Tag>>;

/// One sequence, fed frame by frame.
#[pyclass(name = "Stream", module = "wint3r")]
struct PyStream {
    stream: Stream<'static, OrtGraphs, Tag>,
    /// Frames that became final in a push interrupted by a signal: handed out first next time.
    held: Finished,
    size: Size,
    /// The first frame's size and model size: every later frame must have that size.
    first: Option<FirstFrame>,
    finished: bool,
    /// Keeps the model the stream borrows alive; declared last, so dropped last.
    _model: Arc<Model>,
}

/// What the first frame fixes for the rest of a stream.
#[derive(Clone, Copy)]
struct FirstFrame {
    /// Its size as given (W, H), EXIF orientation applied.
    original: (u32, u32),
    /// Its model size (W, H).
    target: (usize, usize),
}

/// Refuses a frame whose size is not the first frame's. A folder given to `wint3r reconstruct`
/// may mix sizes (each frame is resized to the first's model size), but a stream's frames are
/// one camera's: another size mid-stream is a caller's mistake, not something to crop silently.
fn check_size(index: usize, got: (u32, u32), first: Option<FirstFrame>) -> Result<(), Error> {
    match first {
        Some(f) if f.original != got => Err(Error::Frame {
            index,
            reason: format!(
                "{}×{} (W×H), but this stream's frames are {}×{} (frame 0's size): every frame                  of a stream has one size; resize it first, or start a new stream",
                got.0, got.1, f.original.0, f.original.1
            ),
        }),
        _ => Ok(()),
    }
}

/// A frame as the stream takes it: decoded pixels, or a file to decode.
enum Input {
    Rgb(image::RgbImage),
    File(PathBuf),
}

fn frame_input(frame: &Bound<'_, PyAny>) -> PyResult<Input> {
    if frame.is_instance_of::<PyString>() || frame.hasattr("__fspath__")? {
        return Ok(Input::File(frame.extract()?));
    }
    let Ok(array) = frame.cast::<PyUntypedArray>() else {
        return Err(InputError::new_err(format!(
            "a frame is an H×W×3 uint8 numpy array or an image path, not {}",
            frame.get_type().name()?
        )));
    };
    let shape = array.shape().to_vec();
    let dtype = array.dtype().str()?.to_string();
    let Ok(typed) = frame.cast::<PyArrayDyn<u8>>() else {
        return Err(InputError::new_err(format!(
            "a frame array must be uint8 RGB (H×W×3), not dtype {dtype} with shape {shape:?}"
        )));
    };
    if shape.len() != 3 || shape[2] != 3 {
        return Err(InputError::new_err(format!(
            "a frame array must be H×W×3 RGB, not shape {shape:?}"
        )));
    }
    if shape[0] == 0 || shape[1] == 0 {
        return Err(InputError::new_err(format!(
            "a frame array must not be empty (shape {shape:?})"
        )));
    }
    let (h, w) = (shape[0], shape[1]);
    let (Ok(w32), Ok(h32)) = (u32::try_from(w), u32::try_from(h)) else {
        return Err(InputError::new_err(format!(
            "frame of shape {shape:?} is too large"
        )));
    };
    let readonly = typed.readonly();
    let view = readonly
        .as_array()
        .into_dimensionality::<ndarray::Ix3>()
        .map_err(|e| InternalError::new_err(e.to_string()))?;
    // Any strides: the view is walked in logical (row, column, channel) order.
    let pixels: Vec<u8> = match view.as_slice() {
        Some(s) => s.to_vec(),
        None => view.iter().copied().collect(),
    };
    let img = image::RgbImage::from_raw(w32, h32, pixels)
        .ok_or_else(|| InternalError::new_err("pixel buffer of the wrong length"))?;
    Ok(Input::Rgb(img))
}

/// Preprocesses a frame as `wint3r reconstruct` does and pushes it; a frame of another size
/// than the first is refused before it reaches the stream.
fn push_one(
    stream: &mut Stream<'static, OrtGraphs, Tag>,
    input: Input,
    size: Size,
    first: Option<FirstFrame>,
) -> Result<(Finished, FirstFrame), Error> {
    let index = stream.stats().frames_pushed;
    let target = first.map(|f| f.target);
    let (p, name) = match input {
        Input::File(path) => {
            let p = preprocess::load(&path, size, target)?;
            let g = p.geometry;
            check_size(index, (g.orig_w, g.orig_h), first)?;
            (p, path.display().to_string())
        }
        Input::Rgb(img) => {
            check_size(index, img.dimensions(), first)?;
            let name = format!("frame {index}");
            (
                preprocess::from_rgb(&img, name.as_ref(), size, target)?,
                name,
            )
        }
    };
    let g = p.geometry;
    let fixed = FirstFrame {
        original: (g.orig_w, g.orig_h),
        target: p.target(),
    };
    let tag = Tag { name, geometry: g };
    Ok((stream.push(p.tensor.view(), tag)?, fixed))
}

#[pymethods]
impl PyStream {
    /// Adds the next frame; returns the frames that became final.
    fn push(&mut self, py: Python<'_>, frame: &Bound<'_, PyAny>) -> PyResult<Vec<PyFrame>> {
        // Ctrl-C between frames: KeyboardInterrupt, the stream as it was.
        py.check_signals()?;
        if self.finished {
            return Err(to_py(Error::Invalid("push after finish".into())));
        }
        let input = frame_input(frame)?;
        let (stream, size, first) = (&mut self.stream, self.size, self.first);
        let (done, fixed) = py
            .detach(move || push_one(stream, input, size, first))
            .map_err(to_py)?;
        self.first.get_or_insert(fixed);
        self.hand_out(py, done)
    }

    /// Ends the sequence; returns every frame not final yet.
    fn finish(&mut self, py: Python<'_>) -> PyResult<Vec<PyFrame>> {
        self.finished = true;
        let stream = &mut self.stream;
        let done = py.detach(move || stream.finish()).map_err(to_py)?;
        self.hand_out(py, done)
    }

    /// Frames pushed so far.
    #[getter]
    fn frames_pushed(&self) -> usize {
        self.stream.stats().frames_pushed
    }

    /// Bytes held by the camera cache (it grows by the model's bytes per slot, two slots a
    /// frame, allocated ahead by at most a quarter).
    #[getter]
    fn cache_bytes(&self) -> usize {
        self.stream.cache_bytes()
    }
}

impl PyStream {
    /// Converts finished frames; a signal that arrived meanwhile keeps them for the next call
    /// and raises.
    fn hand_out(&mut self, py: Python<'_>, done: Finished) -> PyResult<Vec<PyFrame>> {
        self.held.extend(done);
        py.check_signals()?;
        std::mem::take(&mut self.held)
            .into_iter()
            .map(|r| PyFrame::new(py, r))
            .collect()
    }
}

/// One final frame: its pose and maps as numpy arrays.
#[pyclass(name = "Frame", module = "wint3r", frozen)]
struct PyFrame {
    /// Position in the sequence (0-based).
    #[pyo3(get)]
    index: usize,
    /// The image path, or "frame N" for an array.
    #[pyo3(get)]
    name: String,
    /// 4×4 float64 camera-to-world (world = the first frame's camera), as cameras.json.
    #[pyo3(get)]
    pose: Py<PyAny>,
    /// Unit quaternion x, y, z, w (w ≥ 0) of the pose's rotation, float64.
    #[pyo3(get)]
    quaternion: Py<PyAny>,
    /// The focal length, once read (see [`PyFrame::focal`]).
    focal: OnceLock<Option<f64>>,
    /// World points (H×W×3 float32).
    #[pyo3(get)]
    points: Py<PyAny>,
    /// Camera points (H×W×3 float32).
    #[pyo3(get)]
    local_points: Py<PyAny>,
    /// Local z of the point map (H×W float32), as depth/NNNNNN.npy.
    #[pyo3(get)]
    depth: Py<PyAny>,
    /// Confidence (H×W float32), as conf/NNNNNN.npy.
    #[pyo3(get)]
    conf: Py<PyAny>,
    /// {"pose": (window, position), "points": (window, position)}: the slots that gave them.
    #[pyo3(get)]
    slots: Py<PyAny>,
    /// Crop of the original image: resized size, crop offset, original size.
    #[pyo3(get)]
    crop: Py<PyAny>,
}

impl PyFrame {
    fn new(py: Python<'_>, r: FrameResult<Tag>) -> PyResult<PyFrame> {
        let (matrix, quaternion) =
            wint3r::writers::camera_to_world(&r.pose, r.index).map_err(to_py)?;
        let depth = wint3r::writers::depth_map(&r);
        let pose = Array2::from_shape_fn((4, 4), |(i, j)| matrix[i][j]);
        let slots = PyDict::new(py);
        slots.set_item("pose", (r.pose_slot.window, r.pose_slot.position))?;
        slots.set_item("points", (r.point_slot.window, r.point_slot.position))?;
        let g = r.tag.geometry;
        let crop = PyDict::new(py);
        crop.set_item("resized", (g.resized_w, g.resized_h))?;
        crop.set_item("offset", (g.crop_x, g.crop_y))?;
        crop.set_item("original", (g.orig_w, g.orig_h))?;
        Ok(PyFrame {
            index: r.index,
            name: r.tag.name,
            pose: pose.into_pyarray(py).into_any().unbind(),
            quaternion: Array1::from(quaternion.to_vec())
                .into_pyarray(py)
                .into_any()
                .unbind(),
            focal: OnceLock::new(),
            points: r.points_world.into_pyarray(py).into_any().unbind(),
            local_points: r.points_local.into_pyarray(py).into_any().unbind(),
            depth: depth.into_pyarray(py).into_any().unbind(),
            conf: r.conf.into_pyarray(py).into_any().unbind(),
            slots: slots.into_any().unbind(),
            crop: crop.into_any().unbind(),
        })
    }
}

#[pymethods]
impl PyFrame {
    /// Focal length in model pixels estimated from the point map, as cameras.json's
    /// `model_intrinsics.fx`; None without one. Computed when first read (its robust fit
    /// costs about what the tiny model's graphs cost a frame: a push does not pay it), from
    /// `local_points` and `conf` as they are then.
    #[getter]
    fn focal(&self, py: Python<'_>) -> PyResult<Option<f64>> {
        if let Some(f) = self.focal.get() {
            return Ok(*f);
        }
        let points = self
            .local_points
            .bind(py)
            .cast::<PyArray3<f32>>()?
            .readonly();
        let conf = self.conf.bind(py).cast::<PyArray2<f32>>()?.readonly();
        let f = geometry::estimate_focal(points.as_array(), Some(conf.as_array()));
        Ok(*self.focal.get_or_init(|| f))
    }

    fn __repr__(&self) -> String {
        format!("wint3r.Frame(index={}, name={:?})", self.index, self.name)
    }
}

/// The command line's arguments for `options`: `name=value` → `--name value` (underscores
/// become dashes), `True` → `--name`, `False`/`None` → left out, a list → comma-separated.
fn cli_args(head: Vec<String>, options: Option<&Bound<'_, PyDict>>) -> PyResult<Vec<String>> {
    let mut argv = head;
    let Some(options) = options else {
        return Ok(argv);
    };
    for (k, v) in options.iter() {
        let flag = format!("--{}", k.extract::<String>()?.replace('_', "-"));
        if v.is_none() {
            continue;
        }
        if let Ok(b) = v.cast::<pyo3::types::PyBool>() {
            if b.is_true() {
                argv.push(flag);
            }
            continue;
        }
        let value = if v.is_instance_of::<PyList>() || v.is_instance_of::<pyo3::types::PyTuple>() {
            let parts: Vec<String> = v
                .try_iter()?
                .map(|x| x.and_then(|x| x.str().map(|s| s.to_string())))
                .collect::<PyResult<_>>()?;
            parts.join(",")
        } else {
            v.str()?.to_string()
        };
        argv.push(flag);
        argv.push(value);
    }
    Ok(argv)
}

fn parse(argv: Vec<String>) -> PyResult<Command> {
    let cli = Cli::try_parse_from(argv).map_err(|e| InputError::new_err(e.render().to_string()))?;
    cli.command
        .ok_or_else(|| InternalError::new_err("no subcommand parsed"))
}

/// Reports progress to a Python callback (or a line on stderr) and turns Ctrl-C into a stop at
/// the next frame.
struct PyProgress<'a> {
    callback: Option<Py<PyAny>>,
    bar: bool,
    stop: &'a AtomicBool,
    /// The first exception raised meanwhile (KeyboardInterrupt, or the callback's own).
    error: Option<PyErr>,
}

impl PyProgress<'_> {
    fn fail(&mut self, e: PyErr) {
        self.stop.store(true, Ordering::SeqCst);
        self.error.get_or_insert(e);
    }
}

impl Progress for PyProgress<'_> {
    fn frame_done(&mut self, done: usize, total: usize, elapsed: Duration) {
        let result = Python::attach(|py| {
            py.check_signals()?;
            if let Some(cb) = &self.callback {
                cb.call1(py, (done, total, elapsed.as_secs_f64()))?;
            }
            Ok::<(), PyErr>(())
        });
        if let Err(e) = result {
            self.fail(e);
        }
        if self.bar {
            let fps = done as f64 / elapsed.as_secs_f64().max(1e-9);
            eprint!("\r{done}/{total} frames  {fps:.2} fps ");
        }
    }

    fn finish(&mut self) {
        if self.bar {
            eprintln!();
        }
    }

    fn warning(&mut self, message: &str) {
        let result = Python::attach(|py| warn_all(py, &[message.to_string()]));
        if let Err(e) = result {
            self.fail(e);
        }
    }
}

/// Runs `wint3r reconstruct INPUT --out OUT --models MODELS [options]`; returns run.json.
#[pyfunction]
#[pyo3(signature = (input, out, models, progress=None, ort_lib=None, **options))]
fn reconstruct<'py>(
    py: Python<'py>,
    input: PathBuf,
    out: PathBuf,
    models: PathBuf,
    progress: Option<Bound<'py, PyAny>>,
    ort_lib: Option<PathBuf>,
    options: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let head = vec![
        "wint3r".to_string(),
        "reconstruct".into(),
        input.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--models".into(),
        models.display().to_string(),
    ];
    let Command::Reconstruct(args) = parse(cli_args(head, options)?)? else {
        return Err(InternalError::new_err("not a reconstruct command"));
    };
    let mut opts = args.options().map_err(to_py)?;
    if opts.model.ort_lib.is_none() {
        opts.model.ort_lib = Some(ort_lib_or_default(py, ort_lib)?);
    }
    run_pipeline(py, progress, |stop, watcher| {
        wint3r::reconstruct::run(&opts, stop, watcher)
    })
}

/// Runs a reconstruction with `progress` (a callback, or `True` for a line on stderr) and
/// Ctrl-C watched; returns run.json (or the report's counts when `run` was not an output).
fn run_pipeline<'py>(
    py: Python<'py>,
    progress: Option<Bound<'py, PyAny>>,
    run: impl FnOnce(&AtomicBool, &mut dyn Progress) -> Result<RunReport, Error> + Send,
) -> PyResult<Bound<'py, PyAny>> {
    let (callback, bar) = match progress {
        None => (None, false),
        Some(p) => match p.cast::<pyo3::types::PyBool>() {
            Ok(b) => (None, b.is_true()),
            Err(_) => (Some(p.unbind()), false),
        },
    };
    let stop = AtomicBool::new(false);
    let mut watcher = PyProgress {
        callback,
        bar,
        stop: &stop,
        error: None,
    };
    let result = py.detach(|| run(&stop, &mut watcher));
    // An exception raised during the run (Ctrl-C, the callback's) comes first: the frames
    // finished before it were written.
    if let Some(e) = watcher.error {
        return Err(e);
    }
    let report = result.map_err(to_py)?;
    let run_json = report.out.join("run.json");
    match std::fs::read_to_string(&run_json) {
        Ok(text) => json_loads(py, &text),
        Err(_) => {
            let d = PyDict::new(py);
            d.set_item("frames", report.frames_written)?;
            d.set_item("windows", report.windows)?;
            d.set_item("complete", report.complete)?;
            d.set_item("wall_seconds", report.wall_seconds)?;
            Ok(d.into_any())
        }
    }
}

/// The sequences of a `wint3r batch` manifest (CSV or JSON lines), checked as the batch checks
/// them: each a dict of `line`, `input`, `name` and `args` (its options as command-line words,
/// for `Model.reconstruct(..., args=)`).
#[pyfunction]
fn read_manifest<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyList>> {
    let entries = wint3r::batch::read_manifest(&path).map_err(to_py)?;
    let list = PyList::empty(py);
    for e in entries {
        let d = PyDict::new(py);
        d.set_item("line", e.line)?;
        d.set_item("input", e.input)?;
        d.set_item("name", e.name)?;
        d.set_item("args", e.args)?;
        list.append(d)?;
    }
    Ok(list)
}

/// Runs `wint3r eval --run RUN --gt GT [options]`; returns the report.
#[pyfunction]
#[pyo3(signature = (run, gt, **options))]
fn eval<'py>(
    py: Python<'py>,
    run: PathBuf,
    gt: PathBuf,
    options: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let head = vec![
        "wint3r".to_string(),
        "eval".into(),
        "--run".into(),
        run.display().to_string(),
        "--gt".into(),
        gt.display().to_string(),
    ];
    let Command::Eval(args) = parse(cli_args(head, options)?)? else {
        return Err(InternalError::new_err("not an eval command"));
    };
    let opts = wint3r::eval::EvalOptions::from(&args);
    let report = py.detach(|| wint3r::eval::evaluate(&opts)).map_err(to_py)?;
    if let Some(path) = &args.out {
        report.write_json(path).map_err(to_py)?;
    }
    if let Some(dir) = &args.plot {
        wint3r::eval::plot::write(&report, dir).map_err(to_py)?;
    }
    json_loads(py, &to_json(&report)?)
}

/// The pixels a path is decoded to, as the stream decodes it (H×W×3 uint8, EXIF applied).
#[pyfunction]
fn decode<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let bytes = std::fs::read(&path).map_err(|e| to_py(Error::io(&path, e)))?;
    let img = preprocess::decode_rgb(&bytes, Path::new(&path)).map_err(to_py)?;
    let (w, h) = img.dimensions();
    let arr = ArrayView3::from_shape((h as usize, w as usize, 3), img.as_raw())
        .map_err(|e| InternalError::new_err(e.to_string()))?
        .to_owned();
    Ok(arr.into_pyarray(py).into_any())
}

#[pymodule]
fn _wint3r(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<PyModel>()?;
    m.add_class::<PyStream>()?;
    m.add_class::<PyFrame>()?;
    m.add_function(wrap_pyfunction!(reconstruct, m)?)?;
    m.add_function(wrap_pyfunction!(eval, m)?)?;
    m.add_function(wrap_pyfunction!(decode, m)?)?;
    m.add_function(wrap_pyfunction!(read_manifest, m)?)?;
    m.add("Error", py.get_type::<WintError>())?;
    m.add("InputError", py.get_type::<InputError>())?;
    m.add("ModelError", py.get_type::<ModelError>())?;
    m.add("NonFiniteError", py.get_type::<NonFiniteError>())?;
    m.add("OrtError", py.get_type::<OrtError>())?;
    m.add("IoError", py.get_type::<IoError>())?;
    m.add("InternalError", py.get_type::<InternalError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
