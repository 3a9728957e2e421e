//! `wint3r batch`: many sequences from a manifest, one output folder each, one model open.
//!
//! A sequence is a unit: it is written into `OUT_ROOT/.NAME.partial-PID` and renamed to
//! `OUT_ROOT/NAME` only when its run completed, so a sequence folder is either a complete run or
//! the one before it, never a mix. A stale partial (a killed batch) is removed when its sequence
//! starts again. `batch.json` (`batch.I-of-N.json` for a shard) is rewritten atomically as each
//! sequence changes state. A sequence that fails (a missing file, a corrupt video) fails alone.
//!
//! Per-sequence options are `reconstruct`'s long flags, parsed by the same clap definition as
//! the command line; the ones that change how the model opens (`--threads`, `--ort-lib`, the
//! cache and hash options) are refused in the manifest: one model serves the whole batch.

use std::collections::HashSet;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use clap::{ArgAction, CommandFactory, FromArgMatches};
use serde::Serialize;

use crate::cli::{Cli, ReconstructArgs};
use crate::reconstruct::{self, Progress, ReconstructOptions};
use crate::{Error, Model, Result};

/// Flags a run on an already-open model cannot take: they change how the model opens, where
/// the outputs go, would interleave runs' lines on stdout, or serve one run's live view. The batch, the server's jobs and
/// the Python binding's `Model.reconstruct` refuse them per run.
pub const OPEN_MODEL_FLAGS: [&str; 11] = [
    "models",
    "out",
    "threads",
    "ort-lib",
    "cache-dir",
    "no-cache",
    "openvino-cache",
    "skip-hash-check",
    "allow-emulated-bf16",
    "emit",
    "live-view",
];

/// A single run's state saves: a batch keeps none, it redoes an unfinished sequence from its start.
const NOT_IN_BATCH: [&str; 2] = ["resume", "state-every"];

fn not_in_batch(flag: &str) -> Option<String> {
    NOT_IN_BATCH.contains(&flag).then(|| {
        format!(
            "`{flag}` is a single run's: a batch redoes an unfinished sequence from its start, \
             and `wint3r batch --resume` skips the finished ones"
        )
    })
}

/// Which part of the manifest one process runs: sequences `index`, `index + count`, …
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Whether the sequence at `position` (0-based, in manifest order) is this shard's.
    pub fn takes(&self, position: usize) -> bool {
        position % self.count == self.index
    }

    /// `I/N`, or `auto` from the environment `env` gives (see [`Shard::from_env`]).
    pub fn parse(text: &str, env: &dyn Fn(&str) -> Option<String>) -> Result<Shard> {
        if text == "auto" {
            return Shard::from_env(env);
        }
        let bad = || {
            Error::Invalid(format!(
                "--shard {text:?}: expected I/N with 0 <= I < N (e.g. 0/4), or auto"
            ))
        };
        let (i, n) = text.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        Shard::new(index, count).ok_or_else(bad)
    }

    fn new(index: usize, count: usize) -> Option<Shard> {
        (count > 0 && index < count).then_some(Shard { index, count })
    }

    /// The shard of a Kubernetes Indexed Job (`JOB_COMPLETION_INDEX`, and the count in
    /// `WINT3R_SHARD_COUNT`, which the Job sets to its `completions`) or of a Slurm job array
    /// (`SLURM_ARRAY_TASK_ID` less `SLURM_ARRAY_TASK_MIN`, divided by `SLURM_ARRAY_TASK_STEP`,
    /// of `SLURM_ARRAY_TASK_COUNT`: `--array=1-8` and `--array=0-14:2` map to 0..N too).
    pub fn from_env(env: &dyn Fn(&str) -> Option<String>) -> Result<Shard> {
        let num = |name: &str| -> Result<Option<usize>> {
            match env(name) {
                None => Ok(None),
                Some(v) => v.trim().parse().map(Some).map_err(|_| {
                    Error::Invalid(format!("--shard auto: {name}={v:?} is not a whole number"))
                }),
            }
        };
        let (index, count, from) = if let Some(i) = num("JOB_COMPLETION_INDEX")? {
            let n = num("WINT3R_SHARD_COUNT")?.ok_or_else(|| {
                Error::Invalid(
                    "--shard auto: JOB_COMPLETION_INDEX is set but WINT3R_SHARD_COUNT is not: \
                     set it to the Job's completions"
                        .into(),
                )
            })?;
            (i, n, "JOB_COMPLETION_INDEX")
        } else if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
            let n = num("SLURM_ARRAY_TASK_COUNT")?.ok_or_else(|| {
                Error::Invalid(
                    "--shard auto: SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not"
                        .into(),
                )
            })?;
            let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let step = num("SLURM_ARRAY_TASK_STEP")?.unwrap_or(1).max(1);
            let off = id.checked_sub(min).filter(|o| o % step == 0).ok_or_else(|| {
                Error::Invalid(format!(
                    "--shard auto: SLURM_ARRAY_TASK_ID {id} is not in the array from {min} by {step}"
                ))
            })?;
            (off / step, n, "SLURM_ARRAY_TASK_ID")
        } else {
            return Err(Error::Invalid(
                "--shard auto: neither JOB_COMPLETION_INDEX (Kubernetes Indexed Job) nor \
                 SLURM_ARRAY_TASK_ID (Slurm job array) is set; give --shard I/N"
                    .into(),
            ));
        };
        Shard::new(index, count).ok_or_else(|| {
            Error::Invalid(format!(
                "--shard auto: {from} gives shard {index} of {count}, not one of 0..{count}"
            ))
        })
    }
}

/// One sequence of the manifest.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    /// The manifest's line (1-based) that names it.
    pub line: usize,
    pub input: String,
    pub name: String,
    /// `reconstruct`'s arguments for it, e.g. `--max-depth=2`, `--no-edge-filter`.
    pub args: Vec<String>,
}

fn at(path: &Path, line: usize, what: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("manifest {} line {line}: {what}", path.display()))
}

/// The long flags of `reconstruct`, with whether each takes a value.
pub(crate) fn reconstruct_flags() -> Vec<(String, bool)> {
    let cmd = Cli::command();
    let sub = cmd
        .find_subcommand("reconstruct")
        .expect("reconstruct is a subcommand");
    sub.get_arguments()
        .filter_map(|a| {
            let takes = !matches!(
                a.get_action(),
                ArgAction::SetTrue | ArgAction::SetFalse | ArgAction::Count
            );
            a.get_long().map(|l| (l.to_string(), takes))
        })
        .collect()
}

/// The argument for option `key` = `value` of the sequence on `line`, or none (an empty value:
/// the batch's setting stands).
fn option_arg(
    path: &Path,
    line: usize,
    flags: &[(String, bool)],
    key: &str,
    value: &str,
) -> Result<Option<String>> {
    let key = key.strip_prefix("--").unwrap_or(key);
    if let Some(why) = not_in_batch(key) {
        return Err(at(path, line, why));
    }
    if OPEN_MODEL_FLAGS.contains(&key) || key == "quiet" {
        return Err(at(
            path,
            line,
            format!(
                "`{key}` cannot be set per sequence: it changes how the model opens, or the \
                 batch sets it, and one model serves the whole batch; give it to `wint3r batch` \
                 itself"
            ),
        ));
    }
    let Some((_, takes)) = flags.iter().find(|(f, _)| f == key) else {
        return Err(at(
            path,
            line,
            format!("unknown option `{key}`: not a long flag of `wint3r reconstruct`"),
        ));
    };
    let value = value.trim();
    if value.is_empty() {
        return Ok(None);
    }
    if *takes {
        return Ok(Some(format!("--{key}={value}")));
    }
    match value {
        "true" | "1" | "yes" => Ok(Some(format!("--{key}"))),
        "false" | "0" | "no" => Ok(None),
        _ => Err(at(
            path,
            line,
            format!("`{key}` is a switch: true or false, not {value:?}"),
        )),
    }
}

/// Checks a sequence's name: it becomes a folder under the output root.
fn check_name(path: &Path, line: usize, name: &str) -> Result<()> {
    let why = if name.is_empty() {
        Some("is empty")
    } else if name.contains('/') || name.contains('\\') {
        Some("contains a path separator")
    } else if name == "." || name == ".." {
        Some("is a relative folder")
    } else if name.starts_with('.') {
        Some("starts with a dot (reserved for partial outputs)")
    } else if name.chars().any(char::is_control) {
        Some("contains a control character")
    } else if name.starts_with("batch") && name.ends_with(".json") {
        Some("is the batch's own record")
    } else {
        None
    };
    match why {
        Some(w) => Err(at(
            path,
            line,
            format!("name {name:?} {w}: a name is one folder name"),
        )),
        None => Ok(()),
    }
}

/// Splits one CSV line (RFC 4180 quoting within the line: `"a,b"`, `""` for a quote).
fn csv_fields(path: &Path, line: usize, text: &str) -> Result<Vec<String>> {
    let mut fields = vec![String::new()];
    let mut chars = text.chars().peekable();
    let mut quoted = false;
    let mut field_start = true;
    while let Some(c) = chars.next() {
        let cur = fields.last_mut().expect("one field");
        if quoted {
            match c {
                '"' if chars.peek() == Some(&'"') => {
                    chars.next();
                    cur.push('"');
                }
                '"' => quoted = false,
                _ => cur.push(c),
            }
        } else {
            match c {
                ',' => {
                    fields.push(String::new());
                    field_start = true;
                    continue;
                }
                '"' if field_start => quoted = true,
                '"' => return Err(at(path, line, "a quote inside an unquoted field")),
                _ => cur.push(c),
            }
        }
        field_start = false;
    }
    if quoted {
        return Err(at(path, line, "an unclosed quote"));
    }
    Ok(fields)
}

/// Reads a manifest: CSV (`input,name[,option…]`) or JSON lines, by its extension (`.csv`,
/// `.jsonl`/`.ndjson`) or else its first character. Blank lines and CSV lines starting with `#`
/// are skipped. Every name and option is checked here, before anything runs.
pub fn read_manifest(path: &Path) -> Result<Vec<Entry>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    let jsonl = match ext {
        "jsonl" | "ndjson" => true,
        "csv" => false,
        _ => text.trim_start().starts_with('{'),
    };
    let flags = reconstruct_flags();
    let entries = if jsonl {
        read_jsonl(path, &text, &flags)?
    } else {
        read_csv(path, &text, &flags)?
    };
    let mut seen = HashSet::new();
    for e in &entries {
        check_name(path, e.line, &e.name)?;
        if !seen.insert(e.name.clone()) {
            return Err(at(
                path,
                e.line,
                format!("name {:?} is given twice", e.name),
            ));
        }
        if e.input.trim().is_empty() {
            return Err(at(path, e.line, "the input is empty"));
        }
    }
    if entries.is_empty() {
        return Err(Error::Invalid(format!(
            "manifest {}: no sequence",
            path.display()
        )));
    }
    Ok(entries)
}

fn read_csv(path: &Path, text: &str, flags: &[(String, bool)]) -> Result<Vec<Entry>> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
    let (hline, header) = lines
        .next()
        .ok_or_else(|| Error::Invalid(format!("manifest {}: empty", path.display())))?;
    let header: Vec<String> = csv_fields(path, hline, header)?
        .into_iter()
        .map(|h| h.trim().to_string())
        .collect();
    let col = |n: &str| header.iter().position(|h| h == n);
    let (Some(ci), Some(cn)) = (col("input"), col("name")) else {
        return Err(at(
            path,
            hline,
            "the header must name the columns input and name",
        ));
    };
    let mut seen = HashSet::new();
    for (i, h) in header.iter().enumerate() {
        if !seen.insert(h) {
            return Err(at(path, hline, format!("column `{h}` is given twice")));
        }
        if i != ci && i != cn {
            // Checks the column's name (an empty value is always accepted).
            option_arg(path, hline, flags, h, "")?;
        }
    }
    let mut out = Vec::new();
    for (line, l) in lines {
        let fields = csv_fields(path, line, l)?;
        if fields.len() != header.len() {
            return Err(at(
                path,
                line,
                format!("{} fields, the header has {}", fields.len(), header.len()),
            ));
        }
        let mut args = Vec::new();
        for (i, (h, v)) in header.iter().zip(&fields).enumerate() {
            if i != ci && i != cn {
                args.extend(option_arg(path, line, flags, h, v)?);
            }
        }
        out.push(Entry {
            line,
            input: fields[ci].trim().to_string(),
            name: fields[cn].trim().to_string(),
            args,
        });
    }
    Ok(out)
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonEntry {
    input: String,
    name: String,
    #[serde(default)]
    options: serde_json::Map<String, serde_json::Value>,
}

fn read_jsonl(path: &Path, text: &str, flags: &[(String, bool)]) -> Result<Vec<Entry>> {
    use serde_json::Value;
    let mut out = Vec::new();
    for (i, l) in text.lines().enumerate() {
        let line = i + 1;
        if l.trim().is_empty() {
            continue;
        }
        let e: JsonEntry = serde_json::from_str(l).map_err(|e| at(path, line, e))?;
        let mut args = Vec::new();
        for (k, v) in &e.options {
            let value = match v {
                Value::Null => String::new(),
                Value::Bool(b) => b.to_string(),
                Value::Number(n) => n.to_string(),
                Value::String(s) => s.clone(),
                Value::Array(items) => {
                    let parts: Option<Vec<&str>> = items.iter().map(Value::as_str).collect();
                    parts
                        .ok_or_else(|| at(path, line, format!("`{k}`: a list of strings")))?
                        .join(",")
                }
                Value::Object(_) => {
                    return Err(at(
                        path,
                        line,
                        format!("`{k}`: an object is no option value"),
                    ));
                }
            };
            args.extend(option_arg(path, line, flags, k, &value)?);
        }
        out.push(Entry {
            line,
            input: e.input,
            name: e.name,
            args,
        });
    }
    Ok(out)
}

/// A clap error's first line, without its `error: ` prefix.
fn clap_message(e: &clap::Error) -> String {
    let text = e.render().to_string();
    let first = text.lines().next().unwrap_or("").trim();
    first.strip_prefix("error: ").unwrap_or(first).to_string()
}

/// `common` less every flag (and its value) that one of `own` (`--flag` or `--flag=value`)
/// sets: a list flag such as `--outputs` would otherwise add to the batch's list, not replace it.
fn without_flags(common: &[OsString], own: &[String], flags: &[(String, bool)]) -> Vec<OsString> {
    let key = |a: &str| -> Option<String> {
        let k = a.strip_prefix("--")?;
        Some(k.split('=').next().unwrap_or(k).to_string())
    };
    let own: Vec<String> = own.iter().filter_map(|a| key(a)).collect();
    let mut out = Vec::new();
    let mut it = common.iter();
    while let Some(a) = it.next() {
        let text = a.to_string_lossy();
        let Some(k) = key(&text) else {
            out.push(a.clone());
            continue;
        };
        let takes = flags.iter().any(|(f, t)| *f == k && *t);
        let value = (takes && !text.contains('=')).then(|| it.next()).flatten();
        if !own.contains(&k) {
            out.push(a.clone());
            out.extend(value.cloned());
        }
    }
    out
}

/// `reconstruct`'s options for `input` into `out`, from the batch-wide arguments and then the
/// sequence's own (which win: each flag is taken at its last occurrence).
pub fn sequence_options(
    input: &str,
    models: &Path,
    out: &Path,
    common: &[OsString],
    own: &[String],
) -> std::result::Result<ReconstructOptions, String> {
    let mut argv: Vec<OsString> = vec![
        "wint3r".into(),
        "reconstruct".into(),
        "--models".into(),
        models.into(),
        "--out".into(),
        out.into(),
    ];
    argv.extend(without_flags(common, own, &reconstruct_flags()));
    argv.extend(own.iter().map(OsString::from));
    // The input last, after `--`: an input named like a flag stays an input.
    argv.extend(["--".into(), input.into()]);
    let cmd = Cli::command().mut_subcommand("reconstruct", |c| c.args_override_self(true));
    let matches = cmd
        .try_get_matches_from(argv)
        .map_err(|e| clap_message(&e))?;
    let sub = matches
        .subcommand_matches("reconstruct")
        .ok_or("not a reconstruct command")?;
    let args = ReconstructArgs::from_arg_matches(sub).map_err(|e| clap_message(&e))?;
    args.options().map_err(|e| e.to_string())
}

/// What became of one sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum State {
    /// Not started yet.
    Pending,
    Running,
    /// Written by this batch.
    Done,
    /// Complete from before (`--resume`).
    Skipped,
    Failed,
    /// Stopped by SIGINT/SIGTERM: its partial folder is redone by the next batch.
    Stopped,
}

#[derive(Clone, Debug, Serialize)]
pub struct SequenceRecord {
    pub line: usize,
    pub name: String,
    pub input: String,
    pub state: State,
    pub seconds: Option<f64>,
    pub frames: Option<usize>,
    pub error: Option<String>,
    /// The exit code `wint3r reconstruct` would have given its failure.
    pub exit_code: Option<u8>,
}

/// `batch.json`.
#[derive(Clone, Debug, Serialize)]
pub struct BatchRecord {
    pub manifest: PathBuf,
    pub shard: Shard,
    /// False while sequences are still to run.
    pub finished: bool,
    pub wall_seconds: f64,
    /// Seconds spent opening the model, once for all the sequences.
    pub model_open_seconds: f64,
    pub sequences: Vec<SequenceRecord>,
}

impl BatchRecord {
    fn count(&self, s: State) -> usize {
        self.sequences.iter().filter(|r| r.state == s).count()
    }

    /// 0 all done or skipped; 130 stopped; else 1 if a sequence failed as a run (model,
    /// runtime, I/O), 2 if every failure was a bad input.
    pub fn exit_code(&self) -> u8 {
        if self.count(State::Stopped) > 0 {
            return 130;
        }
        let codes: Vec<u8> = self
            .sequences
            .iter()
            .filter(|r| r.state == State::Failed)
            .map(|r| r.exit_code.unwrap_or(1))
            .collect();
        if codes.is_empty() {
            0
        } else if codes.iter().all(|&c| c == 2) {
            2
        } else {
            1
        }
    }

    /// One line: how many sequences ended how.
    pub fn summary(&self) -> String {
        format!(
            "{} sequences: {} done, {} skipped, {} failed, {} stopped, {} not run; {:.1} s",
            self.sequences.len(),
            self.count(State::Done),
            self.count(State::Skipped),
            self.count(State::Failed),
            self.count(State::Stopped),
            self.count(State::Pending),
            self.wall_seconds
        )
    }
}

pub struct BatchOptions {
    pub manifest: PathBuf,
    pub out_root: PathBuf,
    pub models: PathBuf,
    pub shard: Shard,
    pub resume: bool,
    /// `reconstruct`'s arguments for every sequence.
    pub common: Vec<OsString>,
}

/// The record's file name: `batch.json`, or `batch.I-of-N.json` for one of several shards
/// (shards may run at once, each writes its own).
pub fn record_path(out_root: &Path, shard: Shard) -> PathBuf {
    if shard.count == 1 {
        out_root.join("batch.json")
    } else {
        out_root.join(format!("batch.{}-of-{}.json", shard.index, shard.count))
    }
}

/// Whether `dir/run.json` records a complete run.
fn is_complete(dir: &Path) -> bool {
    std::fs::read(dir.join("run.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .and_then(|v| v.get("complete").and_then(serde_json::Value::as_bool))
        .unwrap_or(false)
}

/// Removes what a killed batch left for `name`: partial folders and a half-swapped old one.
fn remove_stale(out_root: &Path, name: &str) -> Result<()> {
    let prefixes = [format!(".{name}.partial-"), format!(".{name}.old-")];
    let entries = std::fs::read_dir(out_root).map_err(|e| Error::io(out_root, e))?;
    for e in entries {
        let e = e.map_err(|e| Error::io(out_root, e))?;
        let file = e.file_name();
        let f = file.to_string_lossy();
        if prefixes.iter().any(|p| f.starts_with(p.as_str())) {
            let p = e.path();
            std::fs::remove_dir_all(&p).map_err(|e| Error::io(&p, e))?;
        }
    }
    Ok(())
}

/// Puts the complete `partial` at `dest`, moving a previous folder there aside first and
/// removing it after: `dest` is the old run or the new one, never a mix.
fn swap_in(partial: &Path, dest: &Path, old: &Path) -> Result<()> {
    if dest.exists() {
        std::fs::rename(dest, old).map_err(|e| Error::io(dest, e))?;
    }
    std::fs::rename(partial, dest).map_err(|e| Error::io(partial, e))?;
    if old.exists() {
        std::fs::remove_dir_all(old).map_err(|e| Error::io(old, e))?;
    }
    Ok(())
}

/// A sequence's progress: its warnings name it.
struct Named<'a> {
    name: &'a str,
    inner: &'a mut dyn Progress,
}

impl Progress for Named<'_> {
    fn start(&mut self, total: usize) {
        self.inner.start(total);
    }
    fn frame_done(&mut self, done: usize, total: usize, elapsed: std::time::Duration) {
        self.inner.frame_done(done, total, elapsed);
    }
    fn finish(&mut self) {
        self.inner.finish();
    }
    fn warning(&mut self, message: &str) {
        self.inner.warning(&format!("{}: {message}", self.name));
    }
}

/// Runs the shard's sequences of the manifest. An error here (the manifest, the options, the
/// model, the output root) stops the batch before any sequence runs; a sequence's own failure
/// is recorded and the batch goes on. `log` gets a line as each sequence starts and ends.
pub fn run(
    opts: &BatchOptions,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
    log: &mut dyn FnMut(&str),
) -> Result<BatchRecord> {
    let start = Instant::now();
    let entries = read_manifest(&opts.manifest)?;
    let refused = opts.common.iter().find_map(|a| {
        let a = a.to_string_lossy();
        let flag = a.split('=').next().unwrap_or("").trim_start_matches('-');
        (a.starts_with("--") && ["out", "emit", "models"].contains(&flag)).then(|| a.to_string())
    });
    if let Some(a) = refused {
        return Err(Error::Invalid(format!(
            "batch: {a}: the batch sets each sequence's --out, --models is the batch's own, and \
             --emit would interleave the sequences' lines"
        )));
    }
    if let Some(why) = opts.common.iter().find_map(|a| {
        let a = a.to_string_lossy();
        let flag = a.split('=').next().unwrap_or("").trim_start_matches('-');
        a.starts_with("--").then(|| not_in_batch(flag)).flatten()
    }) {
        return Err(Error::Invalid(format!("batch: {why}")));
    }
    // Every sequence's options are checked before the model opens.
    let mut planned = Vec::new();
    for (pos, e) in entries.iter().enumerate() {
        let dest = opts.out_root.join(&e.name);
        let mut o = sequence_options(&e.input, &opts.models, &dest, &opts.common, &e.args)
            .map_err(|why| at(&opts.manifest, e.line, why))?;
        // Completeness is read from run.json, which every sequence therefore writes.
        o.outputs.run_json = true;
        if opts.shard.takes(pos) {
            planned.push((e, o));
        }
    }
    std::fs::create_dir_all(&opts.out_root).map_err(|e| Error::io(&opts.out_root, e))?;
    let record_file = record_path(&opts.out_root, opts.shard);
    let mut record = BatchRecord {
        manifest: opts.manifest.clone(),
        shard: opts.shard,
        finished: false,
        wall_seconds: 0.0,
        model_open_seconds: 0.0,
        sequences: planned
            .iter()
            .map(|(e, _)| SequenceRecord {
                line: e.line,
                name: e.name.clone(),
                input: e.input.clone(),
                state: State::Pending,
                seconds: None,
                frames: None,
                error: None,
                exit_code: None,
            })
            .collect(),
    };
    let save = |r: &mut BatchRecord| -> Result<()> {
        r.wall_seconds = start.elapsed().as_secs_f64();
        let bytes = serde_json::to_vec_pretty(r)
            .map_err(|e| Error::Internal(format!("batch.json: {e}")))?;
        crate::fs::atomic::write_bytes(&record_file, &bytes)
    };
    if opts.resume {
        for (i, (e, _)) in planned.iter().enumerate() {
            if is_complete(&opts.out_root.join(&e.name)) {
                record.sequences[i].state = State::Skipped;
            }
        }
    }
    save(&mut record)?;
    let todo = record.count(State::Pending);
    let mut model = None;
    let pid = std::process::id();
    let mut k = 0;
    for (i, (e, o)) in planned.iter().enumerate() {
        if record.sequences[i].state == State::Skipped {
            log(&format!("{}: complete from before, skipped", e.name));
            continue;
        }
        if stop.load(Ordering::SeqCst) {
            break;
        }
        let model = match &model {
            Some(m) => m,
            None => {
                let t = Instant::now();
                let m = Model::open(&opts.models, &o.model)?;
                for note in &m.open_report().notes {
                    progress.warning(note);
                }
                record.model_open_seconds = t.elapsed().as_secs_f64();
                model.insert(m)
            }
        };
        k += 1;
        log(&format!("[{k}/{todo}] {}: {}", e.name, e.input));
        record.sequences[i].state = State::Running;
        save(&mut record)?;
        let dest = opts.out_root.join(&e.name);
        let partial = opts.out_root.join(format!(".{}.partial-{pid}", e.name));
        let old = opts.out_root.join(format!(".{}.old-{pid}", e.name));
        let t = Instant::now();
        let result = remove_stale(&opts.out_root, &e.name).and_then(|()| {
            let mut o = o.clone();
            o.out = partial.clone();
            let mut named = Named {
                name: &e.name,
                inner: &mut *progress,
            };
            reconstruct::run_with(model, &o, stop, &mut named)
        });
        let r = &mut record.sequences[i];
        r.seconds = Some(t.elapsed().as_secs_f64());
        match result {
            Ok(report) if report.complete => match swap_in(&partial, &dest, &old) {
                Ok(()) => {
                    r.state = State::Done;
                    r.frames = Some(report.frames_written);
                    log(&format!(
                        "{}: {} frames, {:.1} s -> {}",
                        e.name,
                        report.frames_written,
                        report.wall_seconds,
                        dest.display()
                    ));
                }
                Err(err) => {
                    r.state = State::Failed;
                    r.exit_code = Some(err.exit_code());
                    r.error = Some(err.chain());
                }
            },
            Ok(report) => {
                r.state = State::Stopped;
                r.frames = Some(report.frames_written);
                log(&format!("{}: stopped", e.name));
            }
            Err(err) => {
                // The failed run's files are left out of the root; the next start removes
                // them too, if this does not.
                let _ = std::fs::remove_dir_all(&partial);
                log(&format!("{}: failed: {}", e.name, err.chain()));
                r.state = State::Failed;
                r.exit_code = Some(err.exit_code());
                r.error = Some(err.chain());
            }
        }
        save(&mut record)?;
        if record.sequences[i].state == State::Stopped {
            break;
        }
    }
    record.finished = record.count(State::Pending) == 0;
    save(&mut record)?;
    Ok(record)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env_of(vars: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> + use<> {
        let vars: Vec<(String, String)> = vars
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        move |name: &str| vars.iter().find(|(k, _)| k == name).map(|(_, v)| v.clone())
    }

    #[test]
    fn explicit_shards_cover_every_position_once() {
        let none = env_of(&[]);
        for n in 1..6 {
            let shards: Vec<Shard> = (0..n)
                .map(|i| Shard::parse(&format!("{i}/{n}"), &none).unwrap())
                .collect();
            for pos in 0..23 {
                let takers = shards.iter().filter(|s| s.takes(pos)).count();
                assert_eq!(takers, 1, "position {pos} of {n} shards");
            }
        }
        for bad in ["4/4", "1/0", "x/2", "3", "-1/2", ""] {
            assert!(Shard::parse(bad, &none).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn kubernetes_index_with_its_count() {
        let env = env_of(&[("JOB_COMPLETION_INDEX", "2"), ("WINT3R_SHARD_COUNT", "3")]);
        assert_eq!(
            Shard::parse("auto", &env).unwrap(),
            Shard { index: 2, count: 3 }
        );
        let no_count = env_of(&[("JOB_COMPLETION_INDEX", "2")]);
        let e = Shard::parse("auto", &no_count).unwrap_err().to_string();
        assert!(e.contains("WINT3R_SHARD_COUNT"), "{e}");
        let past = env_of(&[("JOB_COMPLETION_INDEX", "3"), ("WINT3R_SHARD_COUNT", "3")]);
        assert!(Shard::parse("auto", &past).is_err());
    }

    #[test]
    fn slurm_arrays_from_any_start_and_step_map_to_0_to_n() {
        // --array=0-3
        let plain = env_of(&[
            ("SLURM_ARRAY_TASK_ID", "3"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ]);
        assert_eq!(
            Shard::from_env(&plain).unwrap(),
            Shard { index: 3, count: 4 }
        );
        // --array=1-4
        let from_one: Vec<Shard> = (1..=4)
            .map(|id| {
                let id = id.to_string();
                let env = env_of(&[
                    ("SLURM_ARRAY_TASK_ID", &id),
                    ("SLURM_ARRAY_TASK_MIN", "1"),
                    ("SLURM_ARRAY_TASK_COUNT", "4"),
                ]);
                Shard::from_env(&env).unwrap()
            })
            .collect();
        let idx: Vec<usize> = from_one.iter().map(|s| s.index).collect();
        assert_eq!(idx, [0, 1, 2, 3]);
        // --array=10-16:3 is 10, 13, 16
        let stepped = env_of(&[
            ("SLURM_ARRAY_TASK_ID", "16"),
            ("SLURM_ARRAY_TASK_MIN", "10"),
            ("SLURM_ARRAY_TASK_STEP", "3"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ]);
        assert_eq!(
            Shard::from_env(&stepped).unwrap(),
            Shard { index: 2, count: 3 }
        );
        let e = Shard::from_env(&env_of(&[])).unwrap_err().to_string();
        assert!(
            e.contains("JOB_COMPLETION_INDEX") && e.contains("SLURM"),
            "{e}"
        );
        let bad = env_of(&[
            ("SLURM_ARRAY_TASK_ID", "x"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ]);
        assert!(Shard::from_env(&bad).is_err());
    }

    #[test]
    fn csv_quoting() {
        let p = Path::new("m.csv");
        assert_eq!(
            csv_fields(p, 1, r#"a,"b,c","say ""hi""",,"#).unwrap(),
            ["a", "b,c", "say \"hi\"", "", ""]
        );
        assert!(csv_fields(p, 1, r#"a,"b"#).is_err());
    }

    #[test]
    fn names_that_are_not_one_folder_are_refused() {
        let p = Path::new("m.csv");
        for bad in [
            "",
            "a/b",
            "..",
            ".",
            ".hidden",
            "a\\b",
            "batch.json",
            "x\ty",
        ] {
            let e = check_name(p, 7, bad).unwrap_err().to_string();
            assert!(e.contains("line 7"), "{bad:?}: {e}");
        }
        for good in ["seq 1", "kitchen-2", "é"] {
            check_name(p, 1, good).unwrap();
        }
    }

    #[test]
    fn options_become_reconstruct_flags() {
        let flags = reconstruct_flags();
        let p = Path::new("m.csv");
        let arg = |k: &str, v: &str| option_arg(p, 3, &flags, k, v);
        assert_eq!(
            arg("max-depth", "2").unwrap().as_deref(),
            Some("--max-depth=2")
        );
        assert_eq!(arg("--every", "2").unwrap().as_deref(), Some("--every=2"));
        assert_eq!(
            arg("no-edge-filter", "true").unwrap().as_deref(),
            Some("--no-edge-filter")
        );
        assert_eq!(arg("no-edge-filter", "false").unwrap(), None);
        assert_eq!(arg("max-depth", "").unwrap(), None);
        for (k, v, needle) in [
            ("colour", "1", "unknown option `colour`"),
            ("threads", "4", "changes how the model opens"),
            ("no-edge-filter", "maybe", "switch"),
        ] {
            let e = arg(k, v).unwrap_err().to_string();
            assert!(e.contains(needle) && e.contains("line 3"), "{e}");
        }
    }

    #[test]
    fn later_options_override_the_batch_wide_ones() {
        let common: Vec<OsString> = ["--max-depth", "5", "--every", "2"]
            .map(OsString::from)
            .into();
        let o = sequence_options(
            "frames",
            Path::new("m"),
            Path::new("out"),
            &common,
            &["--max-depth=3".into()],
        )
        .unwrap();
        assert_eq!(o.filter.max_depth, Some(3.0));
        assert_eq!(o.source.every, Some(2));
        // A list replaces the batch's list.
        let common: Vec<OsString> = ["--outputs", "cameras,tum", "--every=3"]
            .map(OsString::from)
            .into();
        let own = ["--outputs=run".to_string()];
        let o = sequence_options("f", Path::new("m"), Path::new("o"), &common, &own).unwrap();
        assert!(o.outputs.run_json && !o.outputs.cameras_json && !o.outputs.trajectory_tum);
        assert_eq!(o.source.every, Some(3));
        let e = sequence_options(
            "f",
            Path::new("m"),
            Path::new("o"),
            &[],
            &["--every=x".into()],
        )
        .unwrap_err();
        assert!(e.contains("--every"), "{e}");
    }
}
