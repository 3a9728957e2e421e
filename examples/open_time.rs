//! Time to open a model and to its first finished frame, per way of opening it.
//!
//! ```sh
//! cargo run --release --example open_time -- --models onnx/tiny --repeats 5 \
//!     --variants baseline,parallel,default --json open_time.json
//! ```
//!
//! Each measurement is a fresh process (this program, started again with `--child`), so that
//! every open pays for loading ONNX Runtime and none profits from another's allocations; the
//! variants and models are interleaved round by round, in an order that rotates, so that a
//! machine that gets busier or quieter does not favour one. The model files are read once
//! before the first round: every open finds them in the page cache (a first open after a
//! reboot also waits for the disk).
//!
//! Variants (what [`SessionOptions`] and [`ModelOptions`] they set):
//! - `baseline`: what opening did before these options: one session after another, every file
//!   hashed before, no cache.
//! - `parallel`: the sessions built at once (on as many threads as there are cores).
//! - `hash_while`: the files hashed while the sessions build.
//! - `hash_remembered`: the digests of unchanged files remembered from an earlier open.
//! - `mapped`, `prepacked`: opened from the cache of optimised graphs (weights memory-mapped;
//!   `prepacked`: with the pre-packed weights too), filled by an earlier open; `*_cold`: the
//!   first open, which fills it.
//! - `default`: the library's defaults (all of the above that pays); `default_cold` the same
//!   with an empty cache; `default_sequential` and `default_parallel` with the sessions built
//!   one after another, or at once even from the exported graphs.
//!
//! With `--frame HxW` each process also streams noise frames of that size until the first frame
//! is final, and reports the time from its start to that frame.
//!
//! Prints one JSON object on stdout (and to `--json PATH`): every measurement, and per model
//! and variant the medians of `open.seconds`, of each part of it, of the time to the first
//! frame and of the peak resident memory, and each median's ratio to the baseline's.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use clap::Parser;
use ndarray::Array3;
use serde_json::{Value, json};
use wint3r::fs::atomic;
use wint3r::runtime::graph_cache::{CacheLocation, CachedGraph};
use wint3r::runtime::{ParallelOpen, SessionOptions};
use wint3r::{Model, ModelOptions};

#[path = "common/memory.rs"]
mod memory;
#[path = "../tests/it/common/noise.rs"]
mod synthetic;
use memory::*;
use synthetic::noise;

const VARIANTS: &[&str] = &[
    "baseline",
    "parallel",
    "hash_while",
    "hash_remembered",
    "mapped_cold",
    "mapped",
    "prepacked_cold",
    "prepacked",
    "default_cold",
    "default",
    "default_sequential_cold",
    "default_sequential",
    "default_parallel_cold",
    "default_parallel",
];

#[derive(Parser)]
struct Args {
    /// Model directories (repeat the flag for several).
    #[arg(long, required = true)]
    models: Vec<PathBuf>,
    /// Comma-separated variants (see the module's documentation).
    #[arg(long, value_delimiter = ',', default_value = "baseline,default")]
    variants: Vec<String>,
    /// Rounds; each opens every model once per variant.
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Also stream noise frames of this size (e.g. 384x512) up to the first final frame.
    #[arg(long, value_parser = frame_size)]
    frame: Option<(usize, usize)>,
    /// Where the cache folders of the variants go (one per model and variant; removed at the
    /// end). Default: a temporary folder.
    #[arg(long)]
    scratch: Option<PathBuf>,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Also write the result to this file, atomically.
    #[arg(long)]
    json: Option<PathBuf>,
    /// One measurement (internal): variant, model directory, cache folder.
    #[arg(long, num_args = 3, hide = true)]
    child: Option<Vec<String>>,
}

fn frame_size(s: &str) -> Result<(usize, usize), String> {
    let (h, w) = s.split_once('x').ok_or("HxW, e.g. 384x512")?;
    let n = |v: &str| v.parse::<usize>().map_err(|e| e.to_string());
    Ok((n(h)?, n(w)?))
}

/// The options of a variant, with its cache in `cache`.
fn options(variant: &str, cache: &Path, threads: usize) -> Option<ModelOptions> {
    let base = variant.strip_suffix("_cold").unwrap_or(variant);
    let defaults = SessionOptions {
        intra_threads: threads,
        cache: CacheLocation::Dir(cache.into()),
        ..SessionOptions::default()
    };
    let before = SessionOptions {
        parallel_open: ParallelOpen::Never,
        hash_while_building: false,
        cache: CacheLocation::Off,
        cached_graph: CachedGraph::Off,
        ..defaults.clone()
    };
    let cached = |g| SessionOptions {
        cache: CacheLocation::Dir(cache.into()),
        cached_graph: g,
        ..before.clone()
    };
    let session = match base {
        "baseline" => before,
        "parallel" => SessionOptions {
            parallel_open: ParallelOpen::Always,
            ..before
        },
        "hash_while" => SessionOptions {
            hash_while_building: true,
            ..before
        },
        "hash_remembered" => cached(CachedGraph::Off),
        "mapped" => cached(CachedGraph::Mapped),
        "prepacked" => cached(CachedGraph::Prepacked),
        "default" => defaults,
        "default_sequential" => SessionOptions {
            parallel_open: ParallelOpen::Never,
            ..defaults
        },
        "default_parallel" => SessionOptions {
            parallel_open: ParallelOpen::Always,
            ..defaults
        },
        _ => return None,
    };
    Some(ModelOptions {
        ort_lib: std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from),
        session,
        skip_hash_check: false,
    })
}

/// One measurement, in this process.
fn child(
    variant: &str,
    dir: &Path,
    cache: &Path,
    frame: Option<(usize, usize)>,
    threads: usize,
) -> Result<Value, Box<dyn std::error::Error>> {
    let start = Instant::now();
    let opts = options(variant, cache, threads).ok_or(format!("unknown variant {variant}"))?;
    let model = Model::open(dir, &opts)?;
    let opened = start.elapsed().as_secs_f64();
    let (hwm_open, rss_open) = memory_kib();
    let mut out = json!({
        "variant": variant,
        "models": dir.display().to_string(),
        "open": serde_json::to_value(model.open_report())?,
        "process_to_open_seconds": opened,
        "peak_rss_open_kib": hwm_open,
        "rss_open_kib": rss_open,
    });
    if let Some((h, w)) = frame {
        let mut stream = model.stream()?;
        let mut first = None;
        for i in 0..64u64 {
            let f = Array3::from_shape_vec((3, h, w), noise(3 * h * w, i))?;
            if !stream.push(f.view(), ())?.is_empty() {
                first = Some(start.elapsed().as_secs_f64());
                break;
            }
        }
        if first.is_none() && !stream.finish()?.is_empty() {
            first = Some(start.elapsed().as_secs_f64());
        }
        let (hwm, rss) = memory_kib();
        out["first_frame_seconds"] = json!(first);
        out["peak_rss_kib"] = json!(hwm);
        out["rss_kib"] = json!(rss);
    }
    Ok(out)
}

/// The CPU's model name and the flags that tell this project's CPU classes apart.
fn cpu_class() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        info.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_once(':'))
            .map_or("", |(_, v)| v.trim())
    };
    let flags: Vec<&str> = field("flags").split_whitespace().collect();
    let class: Vec<&str> = ["avx2", "avx512f", "avx512_vnni", "avx512_bf16", "amx_int8"]
        .into_iter()
        .filter(|f| flags.contains(f))
        .collect();
    format!(
        "{} ({}), {} cores",
        field("model name"),
        class.join(" "),
        std::thread::available_parallelism().map_or(0, |n| n.get())
    )
}

fn load1() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(f64::NAN)
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// The figures summarised per model and variant: a name and where it is in a measurement.
fn figures(m: &Value) -> Vec<(String, Option<f64>)> {
    let open = &m["open"];
    let mut f = vec![
        ("open_seconds".to_string(), open["seconds"].as_f64()),
        ("hash_seconds".into(), open["hash"]["seconds"].as_f64()),
        ("sessions_seconds".into(), open["sessions_seconds"].as_f64()),
        ("runtime_seconds".into(), open["runtime_seconds"].as_f64()),
        ("manifest_seconds".into(), open["manifest_seconds"].as_f64()),
        ("state_seconds".into(), open["state_seconds"].as_f64()),
        (
            "first_frame_seconds".into(),
            m["first_frame_seconds"].as_f64(),
        ),
        (
            "peak_rss_open_mib".into(),
            m["peak_rss_open_kib"].as_f64().map(|k| k / 1024.0),
        ),
        (
            "peak_rss_mib".into(),
            m["peak_rss_kib"].as_f64().map(|k| k / 1024.0),
        ),
    ];
    if let Some(graphs) = open["graphs"].as_object() {
        for (name, g) in graphs {
            f.push((format!("{name}_seconds"), g["seconds"].as_f64()));
        }
    }
    f
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = Args::parse();
    if let Some(c) = &a.child {
        let out = child(
            &c[0],
            Path::new(&c[1]),
            Path::new(&c[2]),
            a.frame,
            a.threads,
        )?;
        println!("{out}");
        return Ok(());
    }
    for v in &a.variants {
        if !VARIANTS.contains(&v.as_str()) {
            return Err(format!("unknown variant {v}; known: {}", VARIANTS.join(", ")).into());
        }
    }
    let temp;
    let scratch = match &a.scratch {
        Some(s) => s.clone(),
        None => {
            temp = tempfile::tempdir()?;
            temp.path().to_path_buf()
        }
    };
    // Into the page cache, so that the first measurement does not wait for the disk.
    for dir in &a.models {
        for e in std::fs::read_dir(dir)? {
            let p = e?.path();
            if p.is_file() {
                std::io::copy(&mut std::fs::File::open(&p)?, &mut std::io::sink())?;
            }
        }
    }
    let exe = std::env::current_exe()?;
    let run = |variant: &str, dir: &Path, cache: &Path| -> Result<Value, String> {
        let mut cmd = Command::new(&exe);
        cmd.arg("--models")
            .arg(dir)
            .arg("--threads")
            .arg(a.threads.to_string())
            .arg("--child")
            .arg(variant)
            .arg(dir)
            .arg(cache);
        if let Some((h, w)) = a.frame {
            cmd.arg("--frame").arg(format!("{h}x{w}"));
        }
        let load = load1();
        let out = cmd.output().map_err(|e| e.to_string())?;
        if !out.status.success() {
            return Err(format!(
                "{variant} on {}: {}",
                dir.display(),
                String::from_utf8_lossy(&out.stderr)
            ));
        }
        let mut v: Value = serde_json::from_slice(&out.stdout).map_err(|e| e.to_string())?;
        v["load1_before"] = json!(load);
        Ok(v)
    };
    // Variants that keep the same in their caches share one (the cold ones each have theirs).
    let cache_of = |m: usize, variant: &str| {
        let shared = match variant {
            "default" | "default_sequential" | "default_parallel" => "prepacked",
            v => v,
        };
        scratch.join(format!("model{m}-{shared}"))
    };
    // The warm variants' caches are filled (and their digests remembered) before the rounds.
    for (m, dir) in a.models.iter().enumerate() {
        for v in &a.variants {
            if !v.ends_with("_cold")
                && !matches!(v.as_str(), "baseline" | "parallel" | "hash_while")
            {
                run(v, dir, &cache_of(m, v))?;
            }
        }
    }
    let mut all = Vec::new();
    let n = a.variants.len();
    for r in 0..a.repeats {
        for (m, dir) in a.models.iter().enumerate() {
            for k in 0..n {
                let v = &a.variants[(k + r) % n];
                let cache = cache_of(m, v);
                if v.ends_with("_cold") {
                    let _ = std::fs::remove_dir_all(&cache);
                }
                let mut got = run(v, dir, &cache)?;
                if v.ends_with("_cold") {
                    let _ = std::fs::remove_dir_all(&cache);
                }
                got["round"] = json!(r);
                eprintln!(
                    "round {r} {} {v}: open {:.3} s{}",
                    dir.display(),
                    got["open"]["seconds"].as_f64().unwrap_or(f64::NAN),
                    got["first_frame_seconds"]
                        .as_f64()
                        .map_or(String::new(), |f| format!(", first frame {f:.3} s"))
                );
                all.push(got);
            }
        }
    }
    for m in 0..a.models.len() {
        for v in &a.variants {
            let _ = std::fs::remove_dir_all(cache_of(m, v));
        }
    }
    let mut summary = BTreeMap::new();
    for dir in &a.models {
        let name = dir.display().to_string();
        let of = |v: &str| -> Vec<&Value> {
            all.iter()
                .filter(|m| m["variant"] == v && m["models"] == name.as_str())
                .collect()
        };
        let medians = |ms: &[&Value]| -> BTreeMap<String, f64> {
            let mut cols: BTreeMap<String, Vec<f64>> = BTreeMap::new();
            for m in ms {
                for (k, v) in figures(m) {
                    cols.entry(k).or_default().extend(v);
                }
                cols.entry("load1".into())
                    .or_default()
                    .extend(m["load1_before"].as_f64());
            }
            cols.into_iter()
                .filter_map(|(k, v)| median(v).map(|m| (k, m)))
                .collect()
        };
        let base = medians(&of("baseline"));
        let mut per = BTreeMap::new();
        for v in &a.variants {
            let med = medians(&of(v));
            let ratio: BTreeMap<&String, f64> = med
                .iter()
                .filter(|(k, _)| k.ends_with("_seconds"))
                .filter_map(|(k, x)| base.get(k).filter(|b| **b > 0.0).map(|b| (k, x / b)))
                .collect();
            per.insert(
                v.clone(),
                json!({"median": med, "ratio_to_baseline": ratio}),
            );
        }
        summary.insert(name, per);
    }
    let out = json!({
        "schema": "wint3r.open_time",
        "version": 1,
        "threads": a.threads,
        "repeats": a.repeats,
        "frame": a.frame.map(|(h, w)| json!([h, w])),
        "cpu": cpu_class(),
        "cpu_signature": wint3r::runtime::graph_cache::cpu_signature(),
        "summary": summary,
        "measurements": all,
    });
    let text = serde_json::to_string_pretty(&out)?;
    println!("{text}");
    if let Some(p) = &a.json {
        atomic::write_bytes(p, format!("{text}\n").as_bytes())?;
    }
    Ok(())
}
