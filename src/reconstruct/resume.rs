//! A run that survives being killed: `--state-every K` saves, every K windows, what the run
//! needs to go on into `OUT/.resume/`; `--resume OUT` goes on from the last save and ends with
//! the outputs an uninterrupted run writes (run.json's timings aside).
//!
//! The folder holds:
//!
//! ```text
//! state.json          the header, replaced atomically last at every save: format and version,
//!                     the model's digest, the input's identity, the options that change the
//!                     outputs, how far the run was (source items read, frames skipped, windows,
//!                     frames final), and the length and digest of each file below as it was
//! input.json          the input's files (path, size, modification time), written at the start
//! stream.NNNNNNNN.bin the stream's carried state after window NNNNNNNN (engine::snapshot),
//!                     written atomically before the header that names it
//! cache.log           the camera cache's slots, appended at each save (the only state that
//!                     grows with the sequence is written once)
//! frames.log          every frame's result as it became final (point map, confidence, pose,
//!                     slots, name, colours, crop), appended as it comes
//! ```
//!
//! Each log is a run of records `[u64 length][payload][sha256 of payload]`. A kill at any
//! moment leaves the header of the last save, the stream file it names, and logs at least as
//! long as it says: a resume cuts the logs back to those lengths (what came after the save is
//! computed again), checks every digest, restores the stream, feeds the saved frames through
//! fresh writers (so every output is rebuilt exactly as the killed run built it), skips the
//! input's first frames and goes on. The atomic writes of the killed run may have left their
//! `.NAME.RANDOM.tmp` files in the output folder: they are removed. When the run completes, the
//! folder is removed (the header first).

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use ndarray::{Array3, Ix2, Ix3};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::{BadFrame, Pushed, ReconstructOptions};
use crate::engine::geometry::transform_points;
use crate::engine::snapshot::{ByteReader, ByteWriter, SavedStream, Snapshot};
use crate::fs::atomic;
use crate::fs::resolve::resolve;
use crate::model::Model;
use crate::preprocess::CropGeometry;
use crate::sources::{self, InputKind};
use crate::writers::{Intrinsics, SkippedFrame};
use crate::{Error, FrameResult, Result};

/// The name of the state folder inside the output folder.
pub const STATE_DIR: &str = ".resume";
/// The version of the state folder's layout (the header, its files and their records).
pub const FORMAT_VERSION: u32 = 1;
const FORMAT: &str = "wint3r-resume";

const HEADER: &str = "state.json";
const INPUT: &str = "input.json";
const FRAMES: &str = "frames.log";
const CACHE: &str = "cache.log";

/// The state folder of output folder `out`.
pub fn state_dir(out: &Path) -> PathBuf {
    out.join(STATE_DIR)
}

/// What a run is made of, that a resumed one must share.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Identity {
    /// sha256 of the model directory's manifest.json, which holds every file's sha256.
    model_sha256: String,
    model_dir: String,
    /// The input as resolved (absolute, symlinks followed), and its kind.
    input: String,
    input_kind: String,
    /// sha256 of input.json's file list.
    input_sha256: String,
    input_files: usize,
    /// The options that change what is written, each as this build spells it.
    options: BTreeMap<String, String>,
}

/// How far the run was at a save.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct Progress {
    /// Items read from the source (frames pushed and frames skipped as unreadable).
    source_items: usize,
    skipped: Vec<Skipped>,
    /// (width, height) of the model images, from the first frame.
    model_size: (usize, usize),
    windows: usize,
    frames_pushed: usize,
    frames_final: usize,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct Skipped {
    index: usize,
    name: String,
    reason: String,
}

/// A file of the folder at a save: its length, its records, and the stream file's digest.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct Part {
    file: String,
    bytes: u64,
    #[serde(default)]
    records: usize,
    /// The cache log's slots.
    #[serde(default)]
    slots: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sha256: Option<String>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct Header {
    format: String,
    version: u32,
    /// The engine's own layout of the stream file.
    stream_version: u32,
    identity: Identity,
    /// Intra-op threads of the run that saved (another count may change the last bits).
    threads: usize,
    state_every: usize,
    progress: Progress,
    stream: Part,
    cache: Part,
    frames: Part,
}

/// Writes the state of a run as it goes (see the module docs).
pub(super) struct Saver {
    dir: PathBuf,
    every: usize,
    identity: Identity,
    threads: usize,
    frames: Log,
    cache: Log,
    /// Cache slots in the cache log.
    cache_slots: usize,
    /// The stream file of the last save, and its frames pushed.
    last: Option<(String, usize)>,
}

/// An append-only log of digested records.
struct Log {
    path: PathBuf,
    file: BufWriter<File>,
    bytes: u64,
    records: usize,
}

impl Log {
    /// Opens `path` for appending after its first `bytes` (the rest cut off).
    fn open(path: PathBuf, bytes: u64, records: usize) -> Result<Log> {
        let file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        file.set_len(bytes).map_err(|e| Error::io(&path, e))?;
        let mut file = BufWriter::with_capacity(1 << 20, file);
        file.seek(SeekFrom::Start(bytes))
            .map_err(|e| Error::io(&path, e))?;
        Ok(Log {
            path,
            file,
            bytes,
            records,
        })
    }

    fn append(&mut self, payload: &[u8]) -> Result<()> {
        let digest = Sha256::digest(payload);
        let io = |e| Error::io(&self.path, e);
        self.file
            .write_all(&(payload.len() as u64).to_le_bytes())
            .map_err(io)?;
        self.file.write_all(payload).map_err(io)?;
        self.file.write_all(&digest).map_err(io)?;
        self.bytes += 8 + payload.len() as u64 + 32;
        self.records += 1;
        Ok(())
    }

    /// Everything appended on disk, for a header to name.
    fn sync(&mut self) -> Result<Part> {
        self.file.flush().map_err(|e| Error::io(&self.path, e))?;
        self.file
            .get_ref()
            .sync_data()
            .map_err(|e| Error::io(&self.path, e))?;
        Ok(Part {
            file: file_name(&self.path),
            bytes: self.bytes,
            records: self.records,
            ..Part::default()
        })
    }
}

/// Reads a log's first `count` records of its first `bytes` bytes, checking each digest.
struct LogReader {
    path: PathBuf,
    file: std::io::BufReader<File>,
    left: u64,
    records: usize,
    read: usize,
}

impl LogReader {
    fn open(dir: &Path, part: &Part) -> Result<LogReader> {
        let path = dir.join(&part.file);
        let file = File::open(&path).map_err(|e| Error::io(&path, e))?;
        let len = file.metadata().map_err(|e| Error::io(&path, e))?.len();
        if len < part.bytes {
            return Err(corrupt(
                &path,
                &format!("{len} bytes; the state says {}", part.bytes),
            ));
        }
        Ok(LogReader {
            path,
            file: std::io::BufReader::with_capacity(1 << 20, file),
            left: part.bytes,
            records: part.records,
            read: 0,
        })
    }

    fn next(&mut self) -> Result<Option<Vec<u8>>> {
        if self.read == self.records {
            return Ok(if self.left == 0 {
                None
            } else {
                Err(corrupt(&self.path, "bytes past its last record"))?
            });
        }
        let at = self.read;
        let bad = |why: &str| corrupt(&self.path, &format!("record {at}: {why}"));
        let mut len = [0u8; 8];
        self.file
            .read_exact(&mut len)
            .map_err(|_| bad("cut short"))?;
        let len = u64::from_le_bytes(len);
        if len.saturating_add(40) > self.left {
            return Err(bad("longer than the log"));
        }
        let mut payload = vec![0u8; len as usize];
        let mut digest = [0u8; 32];
        self.file
            .read_exact(&mut payload)
            .and_then(|()| self.file.read_exact(&mut digest))
            .map_err(|_| bad("cut short"))?;
        if Sha256::digest(&payload).as_slice() != digest {
            return Err(bad("its digest does not match"));
        }
        self.left -= len + 40;
        self.read += 1;
        Ok(Some(payload))
    }
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn corrupt(path: &Path, why: &str) -> Error {
    Error::Invalid(format!(
        "{}: the saved state is damaged ({why}); run again without --resume to start over",
        path.display()
    ))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The options of `opts` that change what a run writes, each as this build spells it: the
/// named ones, then all of them together (with what does not change the outputs set to one
/// value), so that an option added later is compared too.
fn result_options(opts: &ReconstructOptions) -> BTreeMap<String, String> {
    let mut neutral = opts.clone();
    neutral.input = PathBuf::new();
    neutral.out = PathBuf::new();
    neutral.models = PathBuf::new();
    neutral.model = Default::default();
    neutral.source.read_timeout = Default::default();
    neutral.emit_jsonl = false;
    neutral.checkpoint_interval = Default::default();
    neutral.state_every = None;
    neutral.resume = false;
    // Where the run is shown, not what it writes.
    neutral.live_view = None;
    neutral.outputs.rerun_connect = None;
    let mut m = BTreeMap::new();
    m.insert("--size".into(), opts.size.long_edge().to_string());
    m.insert("filters".into(), format!("{:?}", opts.filter));
    m.insert("frame selection".into(), format!("{:?}", neutral.source));
    m.insert("--outputs".into(), format!("{:?}", neutral.outputs));
    m.insert(
        "--on-bad-frame".into(),
        match opts.on_bad_frame {
            BadFrame::Fail => "fail".into(),
            BadFrame::Skip => "skip".into(),
        },
    );
    m.insert(
        "--intrinsics, --scale-*, --masks".into(),
        format!("{:?}", opts.user),
    );
    m.insert("~all".into(), format!("{neutral:?}"));
    m
}

/// Each input file's resolved path, size and modification time (ns since the epoch).
type Files = Vec<(String, u64, i128)>;

/// The input's files for input.json and their digest: each one's resolved path, size and
/// modification time. A live source cannot be resumed.
fn input_files(opts: &ReconstructOptions) -> Result<(InputKind, Files)> {
    let kind = sources::input_kind(&opts.input);
    let files = match kind {
        InputKind::Live => {
            return Err(Error::Invalid(format!(
                "{}: a live source cannot be resumed (its frames are gone once read); \
                 --state-every and --resume take a folder, glob or list of images, or a video file",
                opts.input.display()
            )));
        }
        InputKind::VideoFile => vec![opts.input.clone()],
        InputKind::Images => sources::inputs::list(&opts.input)?.files,
    };
    let mut out = Vec::with_capacity(files.len());
    for f in files {
        let md = std::fs::metadata(&f).map_err(|e| Error::io(&f, e))?;
        let mtime = md
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos() as i128);
        out.push((resolve(&f).display().to_string(), md.len(), mtime));
    }
    Ok((kind, out))
}

fn kind_name(kind: InputKind) -> &'static str {
    match kind {
        InputKind::Images => "images",
        InputKind::VideoFile => "video",
        InputKind::Live => "live",
    }
}

/// The identity of a run of `opts` on `model`, and input.json's bytes.
fn identity(opts: &ReconstructOptions, model: &Model) -> Result<(Identity, Vec<u8>)> {
    let manifest = model.dir().join("manifest.json");
    let model_sha256 = crate::model::verify::sha256_file(&manifest)?;
    let (kind, files) = input_files(opts)?;
    let mut list = serde_json::to_vec_pretty(&files)
        .map_err(|e| Error::Internal(format!("input.json: {e}")))?;
    list.push(b'\n');
    Ok((
        Identity {
            model_sha256,
            model_dir: model.dir().display().to_string(),
            input: resolve(&opts.input).display().to_string(),
            input_kind: kind_name(kind).into(),
            input_sha256: hex(&Sha256::digest(&list)),
            input_files: files.len(),
            options: result_options(opts),
        },
        list,
    ))
}

/// Removes `dir` (the state folder): the header first, so that a kill halfway leaves no
/// header naming files that are gone.
fn remove_state(dir: &Path) -> Result<()> {
    let header = dir.join(HEADER);
    match std::fs::remove_file(&header) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(Error::io(&header, e)),
    }
    match std::fs::remove_dir_all(dir) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(Error::io(dir, e)),
    }
}

/// Before a run from the start into `out`: a state left there by an earlier run describes
/// outputs this run replaces, so it goes.
pub(super) fn discard(out: &Path) -> Result<()> {
    let dir = state_dir(out);
    if dir.exists() {
        remove_state(&dir)?;
    }
    Ok(())
}

impl Saver {
    /// A saver for a run from the start: a fresh state folder with input.json.
    pub(super) fn create(opts: &ReconstructOptions, model: &Model, every: usize) -> Result<Saver> {
        let (identity, list) = identity(opts, model)?;
        let dir = state_dir(&opts.out);
        discard(&opts.out)?;
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        atomic::write_bytes(&dir.join(INPUT), &list)?;
        Ok(Saver {
            frames: Log::open(dir.join(FRAMES), 0, 0)?,
            cache: Log::open(dir.join(CACHE), 0, 0)?,
            dir,
            every: every.max(1),
            identity,
            threads: opts.model.session.intra_threads,
            cache_slots: 0,
            last: None,
        })
    }

    /// Appends a frame that became final to frames.log.
    pub(super) fn frame(&mut self, r: &FrameResult<Pushed>) -> Result<()> {
        self.frames.append(&encode_frame(r))
    }

    /// Whether a save is due after a push that left `windows` windows run.
    pub(super) fn due(&self, windows: usize, ran_window: bool) -> bool {
        ran_window && windows.is_multiple_of(self.every)
    }

    /// Whether the stream moved since the last save (a stop saves only then).
    pub(super) fn moved(&self, frames_pushed: usize) -> bool {
        self.last.as_ref().is_none_or(|(_, n)| *n != frames_pushed)
    }

    /// Saves the run's state: the cache's new slots and the frames so far on disk, then the
    /// stream file, then the header that names them all.
    pub(super) fn save(
        &mut self,
        snap: &Snapshot<'_, Pushed>,
        source_items: usize,
        skipped: &[SkippedFrame],
        model_size: (usize, usize),
    ) -> Result<()> {
        let c = snap.counters();
        let len = snap.cache_len();
        if len > self.cache_slots {
            let mut w = ByteWriter::default();
            w.usize(self.cache_slots);
            w.usize(len - self.cache_slots);
            w.bytes(&snap.cache_slots(self.cache_slots, len));
            self.cache.append(&w.into_inner())?;
            self.cache_slots = len;
        }
        let cache = self.cache.sync()?;
        let frames = self.frames.sync()?;
        let bytes = snap.encode(encode_tag);
        let name = format!("stream.{:08}.{:08}.bin", c.windows, c.frames_pushed);
        atomic::write_bytes(&self.dir.join(&name), &bytes)?;
        let header = Header {
            format: FORMAT.into(),
            version: FORMAT_VERSION,
            stream_version: crate::engine::snapshot::SNAPSHOT_VERSION,
            identity: self.identity.clone(),
            threads: self.threads,
            state_every: self.every,
            progress: Progress {
                source_items,
                skipped: skipped
                    .iter()
                    .map(|s| Skipped {
                        index: s.index,
                        name: s.name.clone(),
                        reason: s.reason.clone(),
                    })
                    .collect(),
                model_size,
                windows: c.windows,
                frames_pushed: c.frames_pushed,
                frames_final: c.frames_emitted,
            },
            stream: Part {
                file: name.clone(),
                bytes: bytes.len() as u64,
                sha256: Some(hex(&Sha256::digest(&bytes))),
                ..Part::default()
            },
            cache: Part {
                slots: self.cache_slots,
                ..cache
            },
            frames,
        };
        let mut text = serde_json::to_vec_pretty(&header)
            .map_err(|e| Error::Internal(format!("state.json: {e}")))?;
        text.push(b'\n');
        atomic::write_bytes(&self.dir.join(HEADER), &text)?;
        if let Some((old, _)) = self.last.replace((name.clone(), c.frames_pushed))
            && old != name
        {
            let _ = std::fs::remove_file(self.dir.join(old));
        }
        Ok(())
    }

    /// After a complete run: the state folder goes.
    pub(super) fn remove(self) -> Result<()> {
        let Saver {
            dir, frames, cache, ..
        } = self;
        drop((frames, cache));
        remove_state(&dir)
    }
}

/// How a run begins.
pub(super) enum Start {
    /// From its first frame, saving its state or not.
    Fresh(Option<Box<Saver>>),
    /// From a saved state.
    Resumed(Box<Resumed>),
}

/// How the run of `opts` begins: from the state in `opts.out` (`resume`), or from the start,
/// with a fresh state folder (`state_every`) or none (a stale one is removed either way).
pub(super) fn start(opts: &ReconstructOptions, model: &Model) -> Result<Start> {
    if opts.resume {
        return Ok(Start::Resumed(Box::new(open(opts, model)?)));
    }
    match opts.state_every {
        Some(k) => Ok(Start::Fresh(Some(Box::new(Saver::create(opts, model, k)?)))),
        None => {
            discard(&opts.out)?;
            Ok(Start::Fresh(None))
        }
    }
}

/// A run picked up from its state: the stream to restore, the frames to feed the writers
/// again, and how far the source was read.
pub(super) struct Resumed {
    pub saved: SavedStream<Pushed>,
    pub replay: Replay,
    pub source_items: usize,
    pub skipped: Vec<SkippedFrame>,
    pub model_size: (usize, usize),
    pub saver: Saver,
    /// Something the user should know that does not stop the run.
    pub warnings: Vec<String>,
}

/// The frames that were final at the save, read back one at a time.
pub(super) struct Replay {
    log: LogReader,
}

impl Replay {
    pub(super) fn next_frame(&mut self) -> Result<Option<FrameResult<Pushed>>> {
        let Some(payload) = self.log.next()? else {
            return Ok(None);
        };
        decode_frame(&payload)
            .map(Some)
            .map_err(|e| corrupt(&self.log.path, &e.to_string()))
    }
}

/// Reads the state in `opts.out` for a run of `opts` on `model`, refusing one written for
/// another model, input, options or format, naming what differs.
pub(super) fn open(opts: &ReconstructOptions, model: &Model) -> Result<Resumed> {
    let out = &opts.out;
    let dir = state_dir(out);
    let header_path = dir.join(HEADER);
    let text = match std::fs::read(&header_path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let done = std::fs::read(out.join("run.json"))
                .ok()
                .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
                .is_some_and(|v| v["complete"] == true);
            let why = if done {
                "it holds a complete run".to_string()
            } else {
                format!(
                    "there is no saved state ({} is missing): only a run started with \
                     --state-every can be resumed",
                    header_path.display()
                )
            };
            return Err(Error::Invalid(format!(
                "--resume {}: nothing to resume: {why}",
                out.display()
            )));
        }
        Err(e) => return Err(Error::io(&header_path, e)),
    };
    let value: serde_json::Value = serde_json::from_slice(&text)
        .map_err(|e| corrupt(&header_path, &format!("not JSON: {e}")))?;
    if value["format"] != FORMAT {
        return Err(corrupt(&header_path, "not a wint3r state"));
    }
    if value["version"] != FORMAT_VERSION {
        return Err(Error::Invalid(format!(
            "{}: the state is format version {}; this wint3r reads version {FORMAT_VERSION}: \
             finish it with the wint3r that wrote it, or run again without --resume",
            header_path.display(),
            value["version"]
        )));
    }
    let header: Header =
        serde_json::from_value(value).map_err(|e| corrupt(&header_path, &e.to_string()))?;
    if header.stream_version != crate::engine::snapshot::SNAPSHOT_VERSION {
        return Err(Error::Invalid(format!(
            "{}: the saved stream is layout version {}; this wint3r reads version {}: run \
             again without --resume",
            header_path.display(),
            header.stream_version,
            crate::engine::snapshot::SNAPSHOT_VERSION
        )));
    }
    // The header names files of the folder only.
    let plain = |f: &str| !f.is_empty() && !f.starts_with('.') && !f.contains(['/', '\\']);
    if !(plain(&header.stream.file) && header.frames.file == FRAMES && header.cache.file == CACHE) {
        return Err(corrupt(
            &header_path,
            "it names files that are not the state's",
        ));
    }
    let (now, list) = identity(opts, model)?;
    compare(&header.identity, &now, &dir, &list)?;
    let mut warnings = Vec::new();
    if header.threads != opts.model.session.intra_threads {
        warnings.push(format!(
            "the saved run used {} threads, this one {}: ONNX Runtime may then round some \
             values differently from an uninterrupted run",
            header.threads, opts.model.session.intra_threads
        ));
    }

    // The stream, checked against its digest before it is read.
    let stream_path = dir.join(&header.stream.file);
    let bytes = std::fs::read(&stream_path).map_err(|e| Error::io(&stream_path, e))?;
    let sha = hex(&Sha256::digest(&bytes));
    if bytes.len() as u64 != header.stream.bytes || Some(&sha) != header.stream.sha256.as_ref() {
        return Err(corrupt(
            &stream_path,
            "its length or digest is not the one state.json names",
        ));
    }
    let mut saved = SavedStream::decode(&bytes, decode_tag)
        .map_err(|e| corrupt(&stream_path, &e.to_string()))?;
    let mut cache = LogReader::open(&dir, &header.cache)?;
    while let Some(record) = cache.next()? {
        let mut r = ByteReader::new(&record, "camera cache record");
        let from = r.usize()?;
        let slots = r.usize()?;
        if from != saved.cache_restored() {
            return Err(corrupt(&cache.path, "its records are out of order"));
        }
        saved
            .append_cache(slots, r.take(record.len() - 16)?)
            .map_err(|e| corrupt(&cache.path, &e.to_string()))?;
    }
    if saved.cache_restored() != header.cache.slots || saved.cache_restored() != saved.cache_len() {
        return Err(corrupt(
            &cache.path,
            &format!(
                "{} slots; the state says {}",
                saved.cache_restored(),
                saved.cache_len()
            ),
        ));
    }
    let c = saved.counters();
    if header.frames.records != c.frames_emitted || header.progress.frames_pushed != c.frames_pushed
    {
        return Err(corrupt(
            &header_path,
            "its counts do not match the saved stream's",
        ));
    }
    let replay = Replay {
        log: LogReader::open(&dir, &header.frames)?,
    };
    // What the killed run wrote after the save is cut off, and its temp files go.
    let saver = Saver {
        frames: Log::open(
            dir.join(&header.frames.file),
            header.frames.bytes,
            header.frames.records,
        )?,
        cache: Log::open(
            dir.join(&header.cache.file),
            header.cache.bytes,
            header.cache.records,
        )?,
        dir: dir.clone(),
        every: opts.state_every.unwrap_or(header.state_every).max(1),
        identity: now,
        threads: opts.model.session.intra_threads,
        cache_slots: header.cache.slots,
        last: Some((header.stream.file.clone(), c.frames_pushed)),
    };
    remove_orphans(out, &dir, &header)?;
    Ok(Resumed {
        saved,
        replay,
        source_items: header.progress.source_items,
        skipped: header
            .progress
            .skipped
            .into_iter()
            .map(|s| SkippedFrame {
                index: s.index,
                name: s.name,
                reason: s.reason,
            })
            .collect(),
        model_size: header.progress.model_size,
        saver,
        warnings,
    })
}

/// Refuses a state whose identity is not `now`'s, naming the first difference.
fn compare(saved: &Identity, now: &Identity, dir: &Path, list: &[u8]) -> Result<()> {
    let refuse = |what: String| {
        Err(Error::Invalid(format!(
            "--resume {}: the saved state is of another run: {what}; resume with the killed \
             run's model, input and options, or run again without --resume",
            dir.parent().unwrap_or(dir).display()
        )))
    };
    if saved.model_sha256 != now.model_sha256 {
        return refuse(format!(
            "its model was {} (manifest.json sha256 {}), this one is {} (sha256 {})",
            saved.model_dir,
            short(&saved.model_sha256),
            now.model_dir,
            short(&now.model_sha256)
        ));
    }
    if saved.input != now.input || saved.input_kind != now.input_kind {
        return refuse(format!(
            "its input was {} ({}), this one is {} ({})",
            saved.input, saved.input_kind, now.input, now.input_kind
        ));
    }
    if saved.input_sha256 != now.input_sha256 {
        return refuse(format!(
            "the input {} changed since: {}",
            now.input,
            input_change(&dir.join(INPUT), list)
        ));
    }
    for (k, v) in &saved.options {
        let new = now.options.get(k);
        if new != Some(v) {
            let name = if k == "~all" { "another option" } else { k };
            return refuse(format!(
                "{name} was {v}, it is {}",
                new.map_or("not known to this build", String::as_str)
            ));
        }
    }
    if let Some(k) = now.options.keys().find(|k| !saved.options.contains_key(*k)) {
        return refuse(format!("{k} was not known to the build that saved it"));
    }
    Ok(())
}

fn short(sha: &str) -> &str {
    &sha[..sha.len().min(12)]
}

/// What differs between the saved input.json and the input's files now.
fn input_change(saved_path: &Path, now: &[u8]) -> String {
    let saved: Option<Files> = std::fs::read(saved_path)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    let now: Files = serde_json::from_slice(now).unwrap_or_default();
    let Some(saved) = saved else {
        return format!("{} cannot be read to say how", saved_path.display());
    };
    for (i, (a, b)) in saved.iter().zip(&now).enumerate() {
        if a.0 != b.0 {
            return format!("file {i} was {}, it is {}", a.0, b.0);
        }
        if a.1 != b.1 {
            return format!("{} was {} bytes, it is {}", a.0, a.1, b.1);
        }
        if a.2 != b.2 {
            return format!("{} was modified since", a.0);
        }
    }
    format!("it had {} files, it has {}", saved.len(), now.len())
}

/// Removes what the killed run's atomic writes left: `.NAME.RANDOM.tmp` files in the output
/// folder and its sub-folders, and stream files the header does not name. Before the writers
/// of this run make their own.
fn remove_orphans(out: &Path, dir: &Path, header: &Header) -> Result<()> {
    fn walk(d: &Path, depth: usize) {
        let Ok(entries) = std::fs::read_dir(d) else {
            return;
        };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let Ok(ft) = e.file_type() else { continue };
            if ft.is_dir() && depth < 4 {
                walk(&e.path(), depth + 1);
            } else if ft.is_file() && name.starts_with('.') && name.ends_with(".tmp") {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    walk(out, 0);
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with("stream.") && name != header.stream.file {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    Ok(())
}

/// The tag of a frame (what the writers need of it beside the model's outputs).
fn encode_tag(t: &Pushed, w: &mut ByteWriter) {
    w.str(&t.name);
    w.u8_array(&t.rgb.view());
    let g = &t.geometry;
    for v in [g.resized_w, g.resized_h] {
        w.u32(v);
    }
    for v in [g.crop_x, g.crop_y] {
        w.u32(v as u32);
    }
    for v in [g.orig_w, g.orig_h] {
        w.u32(v);
    }
    w.opt_u64(t.frame_number);
    w.opt_f64(t.timestamp);
    w.bool(t.original.is_some());
    if let Some(img) = &t.original {
        w.u32(img.width());
        w.u32(img.height());
        w.blob(img.as_raw());
    }
    let user = &t.user;
    w.bool(user.intrinsics.is_some());
    if let Some(k) = &user.intrinsics {
        w.u32(k.width);
        w.u32(k.height);
        for v in [k.fx, k.fy, k.cx, k.cy] {
            w.f64(v);
        }
    }
    w.bool(user.masked.is_some());
    if let Some(m) = &user.masked {
        w.u8_array(&m.mapv(u8::from).view());
    }
}

fn decode_tag(r: &mut ByteReader<'_>) -> Result<Pushed> {
    let name = r.string()?;
    let rgb: Array3<u8> = r.u8_array::<Ix3>()?;
    let geometry = CropGeometry {
        resized_w: r.u32()?,
        resized_h: r.u32()?,
        crop_x: r.u32()? as i32,
        crop_y: r.u32()? as i32,
        orig_w: r.u32()?,
        orig_h: r.u32()?,
    };
    let frame_number = r.opt_u64()?;
    let timestamp = r.opt_f64()?;
    let original = if r.bool()? {
        let (w, h) = (r.u32()?, r.u32()?);
        let raw = r.blob()?.to_vec();
        Some(
            image::RgbImage::from_raw(w, h, raw)
                .ok_or_else(|| r.bad("an image of another size"))?,
        )
    } else {
        None
    };
    let intrinsics = if r.bool()? {
        Some(Intrinsics {
            width: r.u32()?,
            height: r.u32()?,
            fx: r.f64()?,
            fy: r.f64()?,
            cx: r.f64()?,
            cy: r.f64()?,
        })
    } else {
        None
    };
    let masked = if r.bool()? {
        Some(r.u8_array::<Ix2>()?.mapv(|v| v != 0))
    } else {
        None
    };
    Ok(Pushed {
        name,
        rgb,
        geometry,
        frame_number,
        timestamp,
        original,
        user: crate::calib::FrameInputs { intrinsics, masked },
    })
}

/// A final frame for frames.log: all but its world points, which are its local points under
/// its pose (computed again, by the same function, on the way back).
fn encode_frame(f: &FrameResult<Pushed>) -> Vec<u8> {
    let mut w = ByteWriter::default();
    w.usize(f.index);
    w.slot(&f.point_slot);
    w.slot(&f.pose_slot);
    w.pose(&f.pose);
    w.f32_array(&f.points_local.view());
    w.f32_array(&f.conf.view());
    encode_tag(&f.tag, &mut w);
    w.into_inner()
}

fn decode_frame(bytes: &[u8]) -> Result<FrameResult<Pushed>> {
    let mut r = ByteReader::new(bytes, "frame record");
    let index = r.usize()?;
    let point_slot = r.slot()?;
    let pose_slot = r.slot()?;
    let pose = r.pose()?;
    let points_local = r.f32_array::<Ix3>()?;
    let conf = r.f32_array::<Ix2>()?;
    let tag = decode_tag(&mut r)?;
    if !r.is_empty() {
        return Err(r.bad("bytes after the end"));
    }
    let points_world = transform_points(&pose, points_local.view())?;
    Ok(FrameResult {
        index,
        points_local,
        conf,
        points_world,
        pose,
        point_slot,
        pose_slot,
        tag,
    })
}
