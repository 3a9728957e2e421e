//! The command line's definition: clap's types for `reconstruct`, `eval` and `info`, and how
//! their arguments become the library's options.
//!
//! It lives in the library, not in the binary, so that tests read the options through clap's own
//! introspection (`Cli::command()`) rather than from the source text, and so that the binary
//! (`src/bin/wint3r.rs`) is only main, the progress bar and the printing.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, Parser, Subcommand, ValueEnum};

use crate::calib::{KnownIntrinsics, ScaleSpec, UserInputs};
use crate::eval::EvalOptions;
use crate::masks::MaskDir;
use crate::model::ModelOptions;
use crate::preprocess::Size;
use crate::reconstruct::{BadFrame, ReconstructOptions};
use crate::runtime::SessionOptions;
use crate::runtime::graph_cache::CacheLocation;
use crate::sources::SourceOptions;
use crate::writers::filter::FilterOptions;
use crate::writers::{ColmapFormat, OutputSelection};
use crate::{Error, Result};

#[derive(Parser)]
#[command(
    name = "wint3r",
    about = "Streaming WinT3R 3D reconstruction on CPU ONNX Runtime",
    // Ours: it also loads the runtime, to say which one and from where.
    disable_version_flag = true
)]
pub struct Cli {
    /// Print the version, and the ONNX Runtime library this binary loads and where from
    #[arg(short = 'V', long)]
    pub version: bool,
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Output {
    /// points.ply: filtered world points with colour and confidence
    Ply,
    /// cameras.json: per-frame pose, intrinsics, source slots
    Cameras,
    /// trajectory.tum: timestamp tx ty tz qx qy qz qw
    Tum,
    /// depth/ and conf/: float32 .npy maps and 16-bit PNG previews
    Depth,
    /// colmap/sparse/0/: cameras, images and points3D, .bin (.txt with --colmap-format text)
    Colmap,
    /// run.json: timings, counts, model contract
    Run,
    /// scene.glb: points, camera frustums and path (glTF 2.0, y up)
    Glb,
    /// view.html: self-contained web viewer, opens offline (not a default: ~27 bytes a point)
    Html,
    /// transforms.json: nerfstudio cameras, ply_file_path = points.ply (not a default)
    Nerfstudio,
    /// preview.png: a rendered view of the points and camera path
    Preview,
    /// recording.rrd: a Rerun recording of the points, cameras and images per frame (a build
    /// with the cargo feature `rerun`; not a default)
    Rrd,
}

/// `--colmap-format`: the two formats COLMAP reads and writes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum ColmapFormatArg {
    /// cameras.bin, images.bin, points3D.bin (COLMAP's own default)
    #[default]
    Binary,
    /// cameras.txt, images.txt, points3D.txt
    Text,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Emit {
    /// one JSON object per final frame and line
    Jsonl,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum OnBadFrame {
    /// stop the run at the first unreadable frame (default: a silently shorter sequence changes every pose)
    Fail,
    /// leave the frame out, record it in run.json and go on
    Skip,
}

#[derive(Subcommand)]
pub enum Command {
    /// Reconstruct a sequence: a folder of images (natural order), a glob, a text file of
    /// paths, a video file, or a live source (camera, stream URL, named pipe, `-` for stdin).
    Reconstruct(Box<ReconstructArgs>),
    /// Score a reconstruction against ground truth: trajectory (ATE, RPE), depth, point cloud.
    Eval(EvalArgs),
    /// Print a model directory's contract and each graph's inputs, outputs and size.
    Info(InfoArgs),
    /// Reconstruct many sequences, one output folder each, with one model open: a manifest
    /// of inputs and names (CSV or JSON lines), shardable across jobs (docs/batch.md).
    Batch(BatchArgs),
    /// Serve the model over HTTP and WebSocket: live sessions streaming frames in and final
    /// frames out, reconstruction jobs on uploads, health and metrics (docs/serve.md).
    Serve(ServeArgs),
}

#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Model directory, opened once at start (`--workers` instances) and kept warm
    #[arg(long)]
    pub models: PathBuf,
    /// Address to listen on; one beyond loopback needs --token. Port 0 picks a free one (the
    /// address is printed)
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub addr: std::net::SocketAddr,
    /// Bearer token every request must carry (`Authorization: Bearer TOKEN`, or
    /// `?access_token=TOKEN` where a browser's WebSocket cannot set headers); also read from
    /// WINT3R_TOKEN
    #[arg(long, env = "WINT3R_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Model instances; a session's or job's windows all run on one [default: one per 4
    /// cores this process may use]
    #[arg(long)]
    pub workers: Option<usize>,
    /// ONNX Runtime intra-op threads per instance [default: the cores shared out among them]
    #[arg(long)]
    pub threads: Option<usize>,
    /// Folder for jobs' uploads and outputs, one folder per job
    #[arg(long, value_name = "DIR", default_value = "wint3r-jobs")]
    pub jobs_dir: PathBuf,
    /// Live sessions open at once; beyond, HTTP 503 with Retry-After
    #[arg(long, default_value_t = 4)]
    pub max_sessions: usize,
    /// Largest WebSocket message (one frame) in bytes
    #[arg(long, default_value_t = 16 << 20)]
    pub max_message_bytes: usize,
    /// Largest frame in pixels (width × height)
    #[arg(long, default_value_t = 7680 * 4320)]
    pub max_frame_pixels: u64,
    /// Largest job upload in bytes
    #[arg(long, default_value_t = 2 << 30)]
    pub max_upload_bytes: u64,
    /// Disk the jobs folder may take, in bytes; uploads beyond are refused with 507
    #[arg(long, default_value_t = 20 << 30)]
    pub max_job_bytes: u64,
    /// Jobs waiting to start; beyond, HTTP 503
    #[arg(long, default_value_t = 64)]
    pub max_queued_jobs: usize,
    /// Close a live session with no message from its client (and no result to send) for
    /// this long
    #[arg(long, value_name = "SECONDS", default_value_t = 30.0)]
    pub idle_timeout: f64,
    /// Frames a live session queues: a recording's client waits beyond (backpressure); a
    /// live camera's (`?live=1`) oldest frame is dropped, counted
    #[arg(long, default_value_t = 4)]
    pub queue_frames: usize,
    /// Largest point budget a client may ask per frame (`?points=N`)
    #[arg(long, default_value_t = 200_000)]
    pub max_points: usize,
    /// On SIGTERM, how long to wait for sessions and jobs to finish
    #[arg(long, value_name = "SECONDS", default_value_t = 120.0)]
    pub shutdown_grace: f64,
    /// The ONNX Runtime library (else ORT_DYLIB_PATH, else next to this executable)
    #[arg(long)]
    pub ort_lib: Option<PathBuf>,
    /// Do not hash the graph files against manifest.json at load
    #[arg(long)]
    pub skip_hash_check: bool,
    /// Options of `reconstruct` for every session and job (e.g. --size 384 --max-depth 2);
    /// a job's fields override them
    #[arg(
        trailing_var_arg = true,
        allow_hyphen_values = true,
        value_name = "RECONSTRUCT_OPTIONS"
    )]
    pub options: Vec<std::ffi::OsString>,
}

impl ServeArgs {
    /// The service's options; a value clap cannot check is refused here.
    pub fn options(&self) -> Result<crate::serve::ServeOptions> {
        let seconds = |flag: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(Duration::from_secs_f64(v))
            } else {
                Err(Error::Invalid(format!("--{flag} {v}: must be above 0")))
            }
        };
        let cores = crate::runtime::cpu::default_threads();
        let workers = self
            .workers
            .unwrap_or_else(|| crate::serve::default_workers(cores).0);
        let threads = self.threads.unwrap_or((cores / workers.max(1)).max(1));
        Ok(crate::serve::ServeOptions {
            models: self.models.clone(),
            addr: self.addr,
            token: self.token.clone().filter(|t| !t.is_empty()),
            workers,
            model: ModelOptions {
                ort_lib: self.ort_lib.clone(),
                session: SessionOptions {
                    intra_threads: threads.max(1),
                    ..SessionOptions::default()
                },
                skip_hash_check: self.skip_hash_check,
            },
            jobs_dir: self.jobs_dir.clone(),
            limits: crate::serve::Limits {
                max_sessions: self.max_sessions,
                max_message_bytes: self.max_message_bytes,
                max_frame_pixels: self.max_frame_pixels,
                max_upload_bytes: self.max_upload_bytes,
                idle_timeout: seconds("idle-timeout", self.idle_timeout)?,
                max_job_bytes: self.max_job_bytes,
                queue_frames: self.queue_frames.max(1),
                max_points: self.max_points,
                max_queued_jobs: self.max_queued_jobs,
            },
            reconstruct_args: self.options.clone(),
            shutdown_grace: seconds("shutdown-grace", self.shutdown_grace)?,
        })
    }
}

#[derive(Args, Debug)]
pub struct BatchArgs {
    /// CSV with the header `input,name` and further columns named like reconstruct's long
    /// flags (per-sequence options), or JSON lines {"input": …, "name": …, "options": {…}}
    pub manifest: PathBuf,
    /// Each sequence is written to DIR/NAME; DIR/batch.json records each one's state
    #[arg(long, value_name = "DIR")]
    pub out_root: PathBuf,
    /// Model directory, opened once for all the sequences
    #[arg(long)]
    pub models: PathBuf,
    /// Run every N-th sequence from the I-th (0-based): I/N, or `auto` for
    /// JOB_COMPLETION_INDEX (Kubernetes Indexed Job, with WINT3R_SHARD_COUNT) or
    /// SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT
    #[arg(long, value_name = "I/N|auto")]
    pub shard: Option<String>,
    /// Skip the sequences whose folder holds a complete run (its run.json says so)
    #[arg(long)]
    pub resume: bool,
    /// Options of `reconstruct` for every sequence, after the batch's own (e.g. --threads 2
    /// --max-depth 2); a manifest's column overrides its value for its sequence
    #[arg(
        trailing_var_arg = true,
        allow_hyphen_values = true,
        value_name = "RECONSTRUCT_OPTIONS"
    )]
    pub options: Vec<std::ffi::OsString>,
}

#[derive(Args, Debug)]
pub struct ReconstructArgs {
    /// Folder, glob (e.g. 'frames/*.jpg'), text file with one image path per line, video
    /// file (.mp4 .mov .mkv .webm .avi …, any codec the installed ffmpeg decodes), or a live
    /// source: /dev/video0, rtsp://…, udp://…, a named pipe, or - (stdin). Video and live
    /// sources are decoded by the `ffmpeg` program. Any other name is a local path, even one
    /// ffmpeg would read as an option or protocol (`-- -x.mp4`, pipe:1.mp4); a local file named
    /// like a URL is given with a folder in front (./rtsp://…)
    pub input: PathBuf,
    /// Model directory (manifest.json and four graphs), e.g. onnx/tiny
    #[arg(long)]
    pub models: PathBuf,
    /// Output directory (created if needed); not one the input reads (the input folder, a
    /// folder a glob reaches): the pictures written there would become frames
    #[arg(long, required_unless_present = "resume")]
    pub out: Option<PathBuf>,
    /// Save the run's state every K windows (into OUT/.resume/, removed when the run
    /// completes), so that a run that is killed can go on from there with --resume
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    pub state_every: Option<u64>,
    /// Go on with the run killed in OUT from its last saved state (see --state-every), in
    /// place of --out, with the same input, model and options; it ends with the outputs the
    /// run would have written uninterrupted
    #[arg(long, value_name = "OUT", conflicts_with = "out")]
    pub resume: Option<PathBuf>,
    /// ONNX Runtime intra-op threads [default: one per physical core this process may use, and
    /// at least 2 where 2 CPUs are usable]
    #[arg(long)]
    pub threads: Option<usize>,
    /// Keep only pixels with confidence at least this (upstream keeps all)
    #[arg(long, value_parser = non_negative)]
    pub conf_threshold: Option<f32>,
    /// Keep pixels on depth edges (upstream drops them: 3x3 depth range / depth > 0.05)
    #[arg(long)]
    pub no_edge_filter: bool,
    /// Drop points at depth >= this (upstream: 500); 0 disables the filter
    #[arg(long, default_value_t = 500.0, value_parser = non_negative)]
    pub max_depth: f32,
    /// Take every N-th frame: default 10 for video files (upstream's --interval), 1 for
    /// images and live sources (whose queue keeps the newest frame when the model is ready)
    #[arg(long, alias = "stride", value_name = "N")]
    pub every: Option<usize>,
    /// Video and live sources: keep this many frames per second of stream time, by the
    /// frames' timestamps (for variable-frame-rate phone videos); instead of --every
    #[arg(long, value_name = "F")]
    pub fps: Option<f64>,
    /// Stop after this many frames (after --every / --fps)
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// Video and live sources: stop at the first frame this many seconds (stream time)
    /// after the first one
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Video and live sources: give up when no frame arrives for this long (a stalled
    /// stream, an unreachable URL)
    #[arg(long, value_name = "SECONDS", default_value_t = 10.0)]
    pub read_timeout: f64,
    /// Also print each frame on stdout the moment it is final (one window after it
    /// arrived): `jsonl` is one JSON object per line with index, time, c2w, quaternion,
    /// focal, point count and window. The summary line then goes to stderr
    #[arg(long, value_enum)]
    pub emit: Option<Emit>,
    /// Serve the live page for this run: the points, cameras and path drawn in a browser as
    /// frames become final (read-only; a viewer that connects late gets the frames so far).
    /// ADDR defaults to 127.0.0.1:0, a free port; the address is printed on stderr ("live
    /// view on http://ADDR") and the server stops when the run ends. Loopback only
    #[arg(
        long,
        value_name = "ADDR",
        num_args = 0..=1,
        default_missing_value = "127.0.0.1:0"
    )]
    pub live_view: Option<std::net::SocketAddr>,
    /// Outputs to write (comma-separated); default all but html and nerfstudio
    #[arg(long, value_delimiter = ',', value_enum)]
    pub outputs: Option<Vec<Output>>,
    /// Stream the points, cameras and images of every frame to a running Rerun viewer at ADDR
    /// (HOST:PORT or a rerun+http:// URL) [default: rerun+http://127.0.0.1:9876/proxy, where
    /// `rerun` listens]; a build with the cargo feature `rerun`. A viewer that does not answer
    /// within 3 s is warned about and the run goes on without it
    #[arg(
        long,
        value_name = "ADDR",
        num_args = 0..=1,
        default_missing_value = DEFAULT_RERUN_URL
    )]
    pub rerun_connect: Option<String>,
    /// The COLMAP model's format (output `colmap`): binary is COLMAP's default, read by
    /// COLMAP, pycolmap, 3DGS and nerfstudio alike, and written in about half the time
    #[arg(long, value_enum, default_value_t = ColmapFormatArg::Binary)]
    pub colmap_format: ColmapFormatArg,
    /// Subsample the point cloud (PLY and COLMAP points) to at most this many points (seeded uniform random sample)
    #[arg(long)]
    pub max_points: Option<usize>,
    /// Keep one point per kept pixel of every frame, each seen once, instead of the fused
    /// cloud (each surface point once, with every frame that saw it as a COLMAP track)
    #[arg(long)]
    pub no_fuse: bool,
    /// Long edge frames are resized to: a multiple of 16 from 64 to 512. 512 is upstream's
    /// and the checkpoint's training size; lower is faster, at an accuracy not measured here
    #[arg(long, default_value_t = Size::default(), value_parser = size_arg)]
    pub size: Size,
    /// What to do with an unreadable image in the middle of the sequence (or a missing or
    /// mis-sized mask)
    #[arg(long, value_enum, default_value_t = OnBadFrame::Fail)]
    pub on_bad_frame: OnBadFrame,
    /// The camera you know, in original-image pixels (centre of the top-left pixel at 0.5,
    /// 0.5): fx,fy,cx,cy for every frame, or a file: COLMAP cameras.txt or .bin (one pinhole
    /// camera), a 3×3 matrix, or a line per frame `[image name] fx fy cx cy`. It replaces the
    /// estimate in every output
    #[arg(long, value_name = "fx,fy,cx,cy|FILE")]
    pub intrinsics: Option<String>,
    /// Point maps keep the model's depth and take their directions from --intrinsics: each
    /// point projects exactly onto its own pixel
    #[arg(long, requires = "intrinsics")]
    pub rays_from_intrinsics: bool,
    /// Outputs in metres: the camera centres of frames I and J (cameras.json's indices) are
    /// METRES apart
    #[arg(long, value_name = "I,J,METRES", conflicts_with = "scale_to")]
    pub scale_distance: Option<String>,
    /// Outputs in metres: Sim(3) fit (Umeyama) of the camera centres to this TUM trajectory
    /// (odometry, GPS), matched by timestamp (the frame's time, else its index)
    #[arg(long, value_name = "REF.tum")]
    pub scale_to: Option<PathBuf>,
    /// With --scale-to: also move the world onto the reference's (rotation and translation);
    /// else only its scale is taken and frame 0 stays at the origin
    #[arg(long, requires = "scale_to")]
    pub align_to_reference: bool,
    /// With --scale-to: the largest timestamp difference, in seconds, of a frame and the
    /// reference pose it is matched to
    #[arg(
        long,
        value_name = "SECONDS",
        default_value_t = 0.02,
        requires = "scale_to"
    )]
    pub scale_max_time_diff: f64,
    /// Folder of masks, one PNG per frame named `<frame stem>.png` at the frame's size: non-zero
    /// pixels are dropped from every point output (the model still sees the whole frame)
    #[arg(long, value_name = "DIR")]
    pub masks: Option<PathBuf>,
    /// Do not hash the graph files against manifest.json at load (faster for large models)
    #[arg(long)]
    pub skip_hash_check: bool,
    /// Keep the graphs ONNX Runtime optimised for this CPU, and the digests of verified model
    /// files, in this folder (default: $XDG_CACHE_HOME/wint3r, else ~/.cache/wint3r)
    #[arg(long, value_name = "DIR", conflicts_with = "no_cache")]
    pub cache_dir: Option<PathBuf>,
    /// Open the model without the cache: optimise every graph and hash every file again
    #[arg(long)]
    pub no_cache: bool,
    /// Let OpenVINO keep the graphs it compiles in the cache folder, to import them at a later
    /// open instead of compiling them (off: on the full model compiling was the faster)
    #[arg(long, conflicts_with = "no_cache")]
    pub openvino_cache: bool,
    /// No progress bar on stderr
    #[arg(long, short)]
    pub quiet: bool,
    /// The ONNX Runtime library (else ORT_DYLIB_PATH, else next to this executable)
    #[arg(long)]
    pub ort_lib: Option<PathBuf>,
    /// Run an OpenVINO bf16 model directory on a CPU without bf16 instructions, which
    /// OpenVINO emulates (tens of times slower); refused without this flag
    #[arg(long)]
    allow_emulated_bf16: bool,
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Directory that `reconstruct` wrote
    #[arg(long)]
    pub run: PathBuf,
    /// Ground truth: a .npz (poses, intrinsics, depths) or a folder holding condition.npz;
    /// another run directory; a TUM trajectory file; or a folder with groundtruth.txt or
    /// poses/, depth/ and intrinsics.txt
    #[arg(long)]
    pub gt: PathBuf,
    /// Write the report as JSON here (atomically)
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Timestamp tolerance in seconds when matching frames to a TUM trajectory
    #[arg(long, default_value_t = 0.02)]
    pub max_time_diff: f64,
    /// The run's frame timestamps: lines `timestamp [image name]` (TUM rgb.txt); default the
    /// frame index, as in trajectory.tum
    #[arg(long)]
    pub frame_times: Option<PathBuf>,
    /// RPE over frame pairs this many frames apart
    #[arg(long, default_value_t = 1)]
    pub rpe_delta: usize,
    /// Leave out ground-truth depth at or beyond this many metres; 0: no cap
    #[arg(long, default_value_t = 0.0, value_parser = non_negative)]
    pub max_depth: f32,
    /// 16-bit depth PNG units per metre (1000: ScanNet, 7-Scenes; 5000: TUM)
    #[arg(long, default_value_t = 1000.0)]
    pub depth_scale: f64,
    /// Also score only the pixels and points with confidence at least this
    #[arg(long, value_parser = non_negative)]
    pub conf_threshold: Option<f32>,
    /// Score what matches when frames, depth maps or the run's end are missing, and say so
    #[arg(long)]
    pub allow_partial: bool,
    /// Subsample each point cloud to at most this many points for the metrics
    #[arg(long, default_value_t = 200_000)]
    pub cloud_max_points: usize,
    /// Write trajectory_top.png (ground truth against the aligned estimate, seen from above)
    /// and per_frame_error.png into this folder
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct InfoArgs {
    #[arg(long)]
    pub models: PathBuf,
    #[arg(long)]
    pub ort_lib: Option<PathBuf>,
}

/// Where a Rerun viewer listens unless told otherwise (what `rerun` prints at start).
pub const DEFAULT_RERUN_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

impl ReconstructArgs {
    /// The library's options for these arguments; a value clap cannot check is refused here.
    pub fn options(&self) -> Result<ReconstructOptions> {
        let rerun = self.rerun_connect.is_some()
            || self
                .outputs
                .as_ref()
                .is_some_and(|o| o.contains(&Output::Rrd));
        if rerun && !cfg!(feature = "rerun") {
            return Err(Error::Invalid(crate::writers::RERUN_UNAVAILABLE.into()));
        }
        if !(self.read_timeout.is_finite() && self.read_timeout > 0.0) {
            return Err(Error::Invalid(format!(
                "--read-timeout {}: must be above 0",
                self.read_timeout
            )));
        }
        let out = self
            .out
            .as_ref()
            .or(self.resume.as_ref())
            .ok_or_else(|| Error::Invalid("--out or --resume is required".into()))?;
        let mut opts = ReconstructOptions::new(&self.input, &self.models, out);
        opts.resume = self.resume.is_some();
        opts.state_every = self.state_every.map(|k| k as usize);
        opts.model = ModelOptions {
            ort_lib: self.ort_lib.clone(),
            session: SessionOptions {
                intra_threads: self
                    .threads
                    .unwrap_or_else(crate::runtime::cpu::default_threads)
                    .max(1),
                allow_emulated_bf16: self.allow_emulated_bf16,
                openvino_cache: self.openvino_cache,
                cache: match (&self.cache_dir, self.no_cache) {
                    (_, true) => CacheLocation::Off,
                    (Some(d), false) => CacheLocation::Dir(d.clone()),
                    (None, false) => CacheLocation::Auto,
                },
                ..SessionOptions::default()
            },
            skip_hash_check: self.skip_hash_check,
        };
        opts.filter = FilterOptions {
            max_depth: (self.max_depth > 0.0).then_some(self.max_depth),
            edge_rtol: (!self.no_edge_filter).then_some(0.05),
            min_conf: self.conf_threshold,
        };
        opts.size = self.size;
        opts.source = SourceOptions {
            every: self.every,
            fps: self.fps,
            max_frames: self.max_frames,
            duration: self.duration,
            read_timeout: Duration::from_secs_f64(self.read_timeout),
        };
        opts.emit_jsonl = self.emit == Some(Emit::Jsonl);
        opts.live_view = self.live_view;
        opts.outputs = selection(self.outputs.clone(), self.max_points);
        opts.outputs.colmap_format = match self.colmap_format {
            ColmapFormatArg::Binary => ColmapFormat::Binary,
            ColmapFormatArg::Text => ColmapFormat::Text,
        };
        #[cfg(feature = "rerun")]
        if let Some(addr) = &self.rerun_connect {
            opts.outputs.rerun_connect = Some(crate::writers::rrd::connect_url(addr)?);
        }
        if self.no_fuse {
            opts.outputs.fuse = None;
        }
        // transforms.json names the images inside an input folder.
        opts.outputs.images_dir = opts.input.is_dir().then(|| opts.input.clone());
        opts.on_bad_frame = match self.on_bad_frame {
            OnBadFrame::Skip => BadFrame::Skip,
            OnBadFrame::Fail => BadFrame::Fail,
        };
        opts.user = self.user_inputs()?;
        Ok(opts)
    }

    /// --intrinsics, --scale-distance / --scale-to and --masks, read and checked.
    fn user_inputs(&self) -> Result<UserInputs> {
        let scale = match (&self.scale_distance, &self.scale_to) {
            (Some(d), _) => Some(ScaleSpec::distance(d)?),
            (None, Some(p)) => Some(ScaleSpec::reference(
                p,
                self.align_to_reference,
                self.scale_max_time_diff,
            )?),
            (None, None) => None,
        };
        let user = UserInputs {
            intrinsics: self
                .intrinsics
                .as_deref()
                .map(KnownIntrinsics::parse)
                .transpose()?,
            rays_from_intrinsics: self.rays_from_intrinsics,
            scale,
            masks: self.masks.as_deref().map(MaskDir::new).transpose()?,
        };
        user.check(None)?;
        Ok(user)
    }
}

impl From<&EvalArgs> for EvalOptions {
    fn from(a: &EvalArgs) -> EvalOptions {
        let mut opts = EvalOptions::new(a.run.clone(), a.gt.clone());
        opts.max_time_diff = a.max_time_diff;
        opts.frame_times = a.frame_times.clone();
        opts.rpe_delta = a.rpe_delta;
        opts.max_depth = (a.max_depth > 0.0).then_some(f64::from(a.max_depth));
        opts.png_depth_scale = a.depth_scale;
        opts.conf_threshold = a.conf_threshold;
        opts.allow_partial = a.allow_partial;
        opts.cloud_max_points = a.cloud_max_points;
        opts
    }
}

pub fn selection(outputs: Option<Vec<Output>>, max_points: Option<usize>) -> OutputSelection {
    let mut s = match outputs {
        None => OutputSelection::defaults(),
        Some(list) => {
            let mut s = OutputSelection::none();
            for o in list {
                match o {
                    Output::Ply => s.points_ply = true,
                    Output::Cameras => s.cameras_json = true,
                    Output::Tum => s.trajectory_tum = true,
                    Output::Depth => s.depth = true,
                    Output::Colmap => s.colmap = true,
                    Output::Run => s.run_json = true,
                    Output::Glb => s.glb = true,
                    Output::Html => s.html = true,
                    Output::Nerfstudio => s.nerfstudio = true,
                    Output::Preview => s.preview = true,
                    Output::Rrd => s.rrd = true,
                }
            }
            s
        }
    };
    s.max_points = max_points;
    s
}

/// A finite number >= 0: NaN would make every comparison of a filter false and keep or drop
/// everything without a word.
pub fn non_negative(s: &str) -> Result<f32, String> {
    let v: f32 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("{s} must be a finite number >= 0"))
    }
}

pub fn size_arg(s: &str) -> Result<Size, String> {
    let px = s
        .parse()
        .map_err(|_| format!("{s:?} is not a whole number of pixels"))?;
    Size::new(px).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reconstruct_args(extra: &[&str]) -> Box<ReconstructArgs> {
        let mut argv = vec!["wint3r", "reconstruct", "in", "--models", "m", "--out", "o"];
        argv.extend(extra);
        match Cli::try_parse_from(argv).unwrap().command {
            Some(Command::Reconstruct(a)) => a,
            _ => panic!("not reconstruct"),
        }
    }

    #[test]
    fn rerun_connect_takes_an_optional_address() {
        let a = reconstruct_args(&["--rerun-connect"]);
        assert_eq!(a.rerun_connect.as_deref(), Some(DEFAULT_RERUN_URL));
        let a = reconstruct_args(&["--rerun-connect", "10.0.0.2:9876"]);
        assert_eq!(a.rerun_connect.as_deref(), Some("10.0.0.2:9876"));
        assert_eq!(reconstruct_args(&[]).rerun_connect, None);
    }

    /// A build without the feature names it and how to build with it.
    #[cfg(not(feature = "rerun"))]
    #[test]
    fn rerun_outputs_without_the_feature_are_refused_naming_it() {
        for extra in [
            &["--outputs", "ply,rrd"][..],
            &["--rerun-connect"],
            &["--rerun-connect", "127.0.0.1:9876"],
        ] {
            let err = reconstruct_args(extra).options().err().unwrap();
            assert!(matches!(err, Error::Invalid(_)), "{err}");
            let msg = err.to_string();
            assert!(
                msg.contains("feature `rerun`")
                    && msg.contains("cargo build --release --features rerun"),
                "{msg}"
            );
        }
        assert!(reconstruct_args(&["--outputs", "ply"]).options().is_ok());
        let mut sel = OutputSelection::none();
        sel.rrd = true;
        let dir = std::env::temp_dir().join("wint3r-no-rerun-feature");
        let err = crate::writers::Writers::new(&dir, &sel).err().unwrap();
        assert!(err.to_string().contains("feature `rerun`"), "{err}");
        assert!(!dir.exists());
    }

    #[cfg(feature = "rerun")]
    #[test]
    fn rerun_outputs_with_the_feature_are_taken() {
        let o = reconstruct_args(&["--outputs", "ply,rrd", "--rerun-connect", "h:1"])
            .options()
            .unwrap();
        assert!(o.outputs.rrd && o.outputs.points_ply);
        assert_eq!(
            o.outputs.rerun_connect.as_deref(),
            Some("rerun+http://h:1/proxy")
        );
    }
}
