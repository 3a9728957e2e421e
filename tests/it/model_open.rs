//! Opening a model, on onnx/tiny with the real ONNX Runtime: sessions built in parallel or one
//! after another, the cache of optimised graphs (miss, hit, stale, corrupt, refused) and the
//! remembered digests give the same results bit for bit, and a changed graph file is refused
//! however much is cached.

use crate::common;

use std::path::{Path, PathBuf};
use std::time::Duration;

use ndarray::Array3;
use serde_json::Value;
use wint3r::runtime::CacheUse;
use wint3r::runtime::graph_cache::{CacheLocation, CachedGraph};
use wint3r::runtime::{ParallelOpen, SessionOptions};
use wint3r::{Model, ModelOptions};

use common::cli::{read_json, wint3r};
use common::noise::noise;

const GRAPHS: [&str; 4] = ["camera_head", "decoder_step", "encoder", "point_head"];

fn options(session: SessionOptions) -> ModelOptions {
    ModelOptions {
        ort_lib: Some(common::ort_lib()),
        session,
        skip_hash_check: false,
    }
}

fn cached(dir: &Path, graph: CachedGraph) -> ModelOptions {
    options(SessionOptions {
        cache: CacheLocation::Dir(dir.into()),
        cached_graph: graph,
        ..SessionOptions::default()
    })
}

fn uncached() -> ModelOptions {
    options(SessionOptions {
        cache: CacheLocation::Off,
        ..SessionOptions::default()
    })
}

/// Every float a stream of noise frames gives, as bits, with the frame indices: what "the same
/// results" means here.
fn results(model: &Model) -> Vec<u32> {
    let (h, w) = (64, 96);
    let mut stream = model.stream().unwrap();
    let mut out = Vec::new();
    let mut take = |frames: Vec<wint3r::FrameResult>| {
        for f in frames {
            out.push(f.index as u32);
            let pose = f.pose.t.iter().chain(&f.pose.q);
            let maps = f.points_local.iter().chain(&f.conf).chain(&f.points_world);
            out.extend(pose.chain(maps).map(|v| v.to_bits()));
        }
    };
    for i in 0..6u64 {
        let frame = Array3::from_shape_vec((3, h, w), noise(3 * h * w, i)).unwrap();
        take(stream.push(frame.view(), ()).unwrap());
    }
    take(stream.finish().unwrap());
    assert!(out.len() > 6 * 3 * h * w, "six frames with their maps");
    out
}

fn open(dir: &Path, opts: &ModelOptions) -> Model {
    Model::open(dir, opts).unwrap_or_else(|e| panic!("open {}: {e}", dir.display()))
}

/// What the cache gave each graph, in [`GRAPHS`] order.
fn uses(model: &Model) -> Vec<(CacheUse, bool)> {
    let r = model.open_report();
    GRAPHS
        .iter()
        .map(|g| (r.graphs[*g].cache, r.graphs[*g].written))
        .collect()
}

fn all(u: CacheUse, written: bool) -> Vec<(CacheUse, bool)> {
    vec![(u, written); 4]
}

/// The reference: sessions one after another, no cache, as opening was before.
fn reference() -> Vec<u32> {
    let model = open(
        &common::tiny_dir(),
        &options(SessionOptions {
            parallel_open: ParallelOpen::Never,
            hash_while_building: false,
            cache: CacheLocation::Off,
            ..SessionOptions::default()
        }),
    );
    assert_eq!(uses(&model), all(CacheUse::Off, false));
    assert!(!model.open_report().parallel);
    assert_eq!(model.open_report().hash.mode, "before");
    results(&model)
}

/// A copy of onnx/tiny whose files are older than the digest memory's margin, so that their
/// digests are kept once hashed.
fn settled_tiny_copy(dir: &Path) -> PathBuf {
    let m = dir.join("model");
    std::fs::create_dir_all(&m).unwrap();
    for e in std::fs::read_dir(common::tiny_dir()).unwrap() {
        let e = e.unwrap();
        if e.path().is_file() {
            std::fs::copy(e.path(), m.join(e.file_name())).unwrap();
        }
    }
    std::thread::sleep(Duration::from_millis(2100));
    m
}

#[test]
fn parallel_and_sequential_opens_give_the_same_results() {
    let want = reference();
    // By default the builds from the exported graphs run one after another…
    let model = open(&common::tiny_dir(), &uncached());
    let r = model.open_report();
    assert!(!r.parallel);
    assert_eq!(r.hash.mode, "while_building");
    assert_eq!(r.hash.hashed, 5, "four graphs and the initial state");
    assert!(r.sessions_seconds > 0.0 && r.seconds >= r.sessions_seconds);
    assert!(
        results(&model) == want,
        "hashed while building: results differ"
    );
    // …and at once when asked.
    let mut opts = uncached();
    opts.session.parallel_open = ParallelOpen::Always;
    let model = open(&common::tiny_dir(), &opts);
    assert!(model.open_report().parallel);
    assert!(results(&model) == want, "parallel open: results differ");
}

#[test]
fn cached_graphs_give_bit_identical_results() {
    let want = reference();
    for graph in [CachedGraph::Prepacked, CachedGraph::Mapped] {
        let cache = tempfile::tempdir().unwrap();
        let opts = cached(cache.path(), graph);
        let first = open(&common::tiny_dir(), &opts);
        assert_eq!(uses(&first), all(CacheUse::Miss, true), "{graph:?}");
        assert!(
            first.open_report().notes.is_empty(),
            "{:?}",
            first.open_report().notes
        );
        assert!(
            results(&first) == want,
            "{graph:?}, the open that fills the cache"
        );
        assert!(
            first.open_report().parallel,
            "builds that save to the cache run at once"
        );
        // The open that fills the cache runs what it saved, as every later open will: each
        // graph's session maps the weights of its entry, not a copy of the exported ones.
        let mapped = std::fs::read_to_string("/proc/self/maps").unwrap();
        for (g, entry) in entries(cache.path()) {
            let data = entry_graph(&entry).with_file_name("graph.onnx.data");
            assert!(
                mapped.contains(data.to_str().unwrap()),
                "{graph:?}: {g}'s session does not map {}",
                data.display()
            );
        }
        drop(first);
        let second = open(&common::tiny_dir(), &opts);
        assert_eq!(uses(&second), all(CacheUse::Hit, false), "{graph:?}");
        assert!(second.open_report().parallel, "hits build at once");
        assert_eq!(
            second.open_report().cache_dir.as_deref(),
            Some(cache.path())
        );
        assert!(results(&second) == want, "{graph:?}, from the cache");
    }
}

/// The entry files of the cache, by graph name (the manifest's sha256 prefixes them).
fn entries(cache: &Path) -> Vec<(String, PathBuf)> {
    entries_of(cache, &common::tiny_dir())
}

/// [`entries`] of the graphs of the model directory `model`.
fn entries_of(cache: &Path, model: &Path) -> Vec<(String, PathBuf)> {
    let manifest = read_json(&model.join("manifest.json"));
    let mut out = Vec::new();
    for g in GRAPHS {
        let sha = manifest["graphs"][g]["sha256"].as_str().unwrap();
        let found: Vec<PathBuf> = std::fs::read_dir(cache.join("graphs"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| {
                let name = p.file_name().unwrap().to_string_lossy();
                name.starts_with(&sha[..16]) && name.ends_with(".json")
            })
            .collect();
        assert_eq!(found.len(), 1, "{g}: {found:?}");
        out.push((g.to_string(), found[0].clone()));
    }
    out
}

fn entry_graph(entry: &Path) -> PathBuf {
    let e = read_json(entry);
    entry
        .parent()
        .unwrap()
        .join(e["dir"].as_str().unwrap())
        .join("graph.onnx")
}

#[test]
fn stale_corrupt_and_refused_entries_fall_back_to_the_exported_graph() {
    let want = reference();
    let cache = tempfile::tempdir().unwrap();
    let opts = cached(cache.path(), CachedGraph::Prepacked);
    drop(open(&common::tiny_dir(), &opts));
    let e = entries(cache.path());

    // Stale: the encoder's entry made by another runtime (an entry of another key), the
    // decoder's recording another runtime than its name says.
    let (enc, dec, pts, cam) = (&e[2].1, &e[1].1, &e[3].1, &e[0].1);
    let other = enc.with_file_name(format!(
        "{}-0000000000000000.json",
        &enc.file_name().unwrap().to_string_lossy()[..16]
    ));
    std::fs::rename(enc, &other).unwrap();
    let text = std::fs::read_to_string(dec).unwrap();
    let mut v: Value = serde_json::from_str(&text).unwrap();
    v["key"]["onnxruntime"] = Value::from("0.0.0 (commit none)");
    std::fs::write(dec, serde_json::to_vec(&v).unwrap()).unwrap();
    // Corrupt: the point head's weights overwritten.
    let data = entry_graph(pts).with_file_name("graph.onnx.data");
    let len = std::fs::metadata(&data).unwrap().len() as usize;
    std::fs::write(&data, vec![0x7fu8; len]).unwrap();
    // Refused: the camera head's graph garbage, with the entry brought up to date with it, as
    // if it had been written that way: only ONNX Runtime can tell.
    let graph = entry_graph(cam);
    std::fs::write(&graph, b"not a graph").unwrap();
    restamp(cam, &graph);

    let model = open(&common::tiny_dir(), &opts);
    assert_eq!(
        uses(&model),
        vec![
            (CacheUse::Corrupt, true),
            (CacheUse::Stale, true),
            (CacheUse::Stale, true),
            (CacheUse::Corrupt, true),
        ]
    );
    let notes = &model.open_report().notes;
    assert!(
        notes
            .iter()
            .any(|n| n.contains("camera_head") && n.contains("refused")),
        "{notes:?}"
    );
    assert!(
        notes
            .iter()
            .any(|n| n.contains("point_head") && n.contains("changed")),
        "{notes:?}"
    );
    assert!(!other.exists(), "the other runtime's entry is replaced");
    assert!(results(&model) == want, "after the fall-backs");
    drop(model);
    let model = open(&common::tiny_dir(), &opts);
    assert_eq!(uses(&model), all(CacheUse::Hit, false));
    assert!(results(&model) == want, "from the rewritten entries");
}

/// An open that fails its check saves nothing: an entry keyed by the manifest's digest but made
/// from another file would be served to the next open of the right one.
#[test]
fn a_file_that_fails_its_check_leaves_no_entry() {
    let dir = tempfile::tempdir().unwrap();
    let model_dir = settled_tiny_copy(dir.path());
    let cache = dir.path().join("cache");
    let opts = cached(&cache, CachedGraph::Prepacked);
    let file = model_dir.join("decoder_step.onnx");
    let good = std::fs::read(&file).unwrap();
    // Still a valid graph (a doc string appended), so its session builds; only its digest is wrong.
    let mut changed = good.clone();
    changed.extend_from_slice(&[0x32, 0x03, b'a', b'b', b'c']);
    std::fs::write(&file, &changed).unwrap();
    let msg = Model::open(&model_dir, &opts)
        .err()
        .expect("a changed graph")
        .to_string();
    assert!(msg.contains("graphs.decoder_step.sha256"), "{msg}");
    let saved: Vec<_> = std::fs::read_dir(cache.join("graphs"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(saved.is_empty(), "a failed open left {saved:?}");

    std::fs::write(&file, &good).unwrap();
    let model = open(&model_dir, &opts);
    assert_eq!(uses(&model), all(CacheUse::Miss, true));
    assert!(results(&model) == reference());
}

/// Sets the `graph` stamp of `entry` to what `file` is now.
#[cfg(unix)]
fn restamp(entry: &Path, file: &Path) {
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::metadata(file).unwrap();
    let mut v = read_json(entry);
    v["graph"] = serde_json::json!({
        "len": m.len(),
        "dev": m.dev(),
        "ino": m.ino(),
        "mtime": [m.mtime(), m.mtime_nsec()],
        "ctime": [m.ctime(), m.ctime_nsec()],
    });
    std::fs::write(entry, serde_json::to_vec(&v).unwrap()).unwrap();
}

#[test]
fn a_changed_graph_file_is_refused_whatever_is_cached() {
    let dir = tempfile::tempdir().unwrap();
    let model_dir = settled_tiny_copy(dir.path());
    let cache = dir.path().join("cache");
    let opts = cached(&cache, CachedGraph::Prepacked);
    drop(open(&model_dir, &opts));
    let second = open(&model_dir, &opts);
    let r = second.open_report();
    assert_eq!((r.hash.hashed, r.hash.remembered), (0, 5), "{:?}", r.hash);
    assert_eq!(uses(&second), all(CacheUse::Hit, false));
    let want = results(&second);
    drop(second);

    // A change that keeps the graph valid (a doc string appended: protobuf merges it) and the
    // file's mtime: only its ctime shows it.
    let file = model_dir.join("decoder_step.onnx");
    let mtime = std::fs::metadata(&file).unwrap().modified().unwrap();
    let mut bytes = std::fs::read(&file).unwrap();
    bytes.extend_from_slice(&[0x32, 0x03, b'a', b'b', b'c']);
    std::fs::write(&file, &bytes).unwrap();
    std::fs::File::options()
        .write(true)
        .open(&file)
        .unwrap()
        .set_modified(mtime)
        .unwrap();
    let err = Model::open(&model_dir, &opts)
        .err()
        .expect("a changed graph");
    let msg = err.to_string();
    assert!(msg.contains("graphs.decoder_step.sha256"), "{msg}");
    assert!(msg.contains("decoder_step.onnx"), "{msg}");

    // Unchecked, it is opened from its file (its digest is unknown), the others from the cache.
    let unchecked = ModelOptions {
        skip_hash_check: true,
        ..opts.clone()
    };
    let model = open(&model_dir, &unchecked);
    let got = uses(&model);
    assert_eq!(got[1], (CacheUse::Off, false), "{got:?}");
    for i in [0, 2, 3] {
        assert_eq!(got[i], (CacheUse::Hit, false), "{got:?}");
    }
    assert_eq!(model.open_report().hash.mode, "skipped");
    assert!(results(&model) == want, "a doc string changes no result");
    drop(model);

    // Without the cache and without the parallel hash the change is caught the same way.
    for session in [
        SessionOptions {
            cache: CacheLocation::Off,
            ..SessionOptions::default()
        },
        SessionOptions {
            hash_while_building: false,
            parallel_open: ParallelOpen::Never,
            ..opts.session.clone()
        },
    ] {
        let err = Model::open(&model_dir, &options(session)).err().unwrap();
        assert!(
            err.to_string().contains("graphs.decoder_step.sha256"),
            "{err}"
        );
    }
}

/// The command line: run.json records the open and the time to the first frame; `--no-cache`
/// and `--cache-dir` choose the cache.
#[test]
fn run_json_records_the_open_and_the_first_frame() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let input = common::repo().join("samples/scene");
    let run = |out: &Path, flags: &[&str]| {
        let mut args: Vec<std::ffi::OsString> = vec![
            "reconstruct".into(),
            input.clone().into(),
            "--models".into(),
            common::tiny_dir().into(),
            "--out".into(),
            out.into(),
            "--ort-lib".into(),
            common::ort_lib().into(),
            "--outputs".into(),
            "run,tum".into(),
            "--quiet".into(),
        ];
        args.extend(flags.iter().map(Into::into));
        wint3r(args).assert_ok();
        read_json(&out.join("run.json"))
    };
    let cache_flag = ["--cache-dir", cache.to_str().unwrap()];
    for (i, (flags, want, parallel)) in [
        (&cache_flag[..], "miss", true),
        (&cache_flag[..], "hit", true),
        (&["--no-cache"][..], "off", false),
    ]
    .into_iter()
    .enumerate()
    {
        let r = run(&dir.path().join(format!("out{i}")), flags);
        let open = &r["open"];
        let secs = |v: &Value| v.as_f64().unwrap();
        let (opened, first, wall) = (
            secs(&open["seconds"]),
            secs(&r["first_frame_seconds"]),
            secs(&r["wall_seconds"]),
        );
        assert!(0.0 < opened && opened < first && first <= wall, "{r}");
        for g in GRAPHS {
            assert_eq!(open["graphs"][g]["cache"], want, "{flags:?}: {open}");
            assert!(secs(&open["graphs"][g]["seconds"]) > 0.0, "{open}");
        }
        for part in [
            "manifest_seconds",
            "runtime_seconds",
            "state_seconds",
            "sessions_seconds",
        ] {
            assert!(secs(&open[part]) >= 0.0, "{part}: {open}");
        }
        assert_eq!(open["hash"]["mode"], "while_building");
        assert_eq!(open["parallel"], parallel, "{open}");
        let dir_used = open["cache_dir"].as_str().map(PathBuf::from);
        let want_dir = (want != "off").then(|| cache.clone());
        assert_eq!(dir_used, want_dir, "{open}");
    }
    let flags = ["--no-cache", "--cache-dir", "x"];
    let args = [
        "reconstruct",
        input.to_str().unwrap(),
        "--models",
        "m",
        "--out",
        "o",
    ];
    wint3r(args.iter().chain(&flags).copied()).assert_fails(2, &["--no-cache", "--cache-dir"]);
}

/// A copy of onnx/tiny whose camera head is `tests/fixtures/nbits/camera_head.onnx` (the same
/// head with `MatMulNBits` products), its manifest entry saying so.
fn tiny_with_nbits_camera_head(dir: &Path) -> PathBuf {
    let m = settled_tiny_copy(dir);
    let head = common::repo().join("tests/fixtures/nbits/camera_head.onnx");
    std::fs::copy(&head, m.join("camera_head.onnx")).unwrap();
    let sha = wint3r::model::verify::sha256_file(&head).unwrap();
    let mut manifest = read_json(&m.join("manifest.json"));
    let entry = &mut manifest["graphs"]["camera_head"];
    entry["sha256"] = Value::String(sha);
    entry["precision"] = Value::String("int8".into());
    entry["quantization"] = Value::String("nbits8-b32".into());
    std::fs::write(
        m.join("manifest.json"),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
    m
}

#[test]
fn a_matmul_nbits_graph_is_cached_without_its_packed_weights() {
    // ONNX Runtime reads a MatMulNBits graph saved with pre-packed weights back as one that
    // computes NaN: that graph is cached with its plain weights, the others pre-packed.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tiny_with_nbits_camera_head(tmp.path());
    let want = results(&open(&dir, &uncached()));
    let cache = tempfile::tempdir().unwrap();
    let opts = cached(cache.path(), CachedGraph::Prepacked);
    let first = open(&dir, &opts);
    assert_eq!(uses(&first), all(CacheUse::Miss, true));
    assert!(results(&first) == want, "the open that fills the cache");
    drop(first);
    let second = open(&dir, &opts);
    assert_eq!(uses(&second), all(CacheUse::Hit, false));
    assert!(results(&second) == want, "from the cache");
    for (g, entry) in entries_of(cache.path(), &dir) {
        let weights = read_json(&entry)["key"]["weights"].clone();
        let expect = if g == "camera_head" {
            "mapped"
        } else {
            "prepacked"
        };
        assert_eq!(weights, expect, "{g}");
    }
}

/// ONNX Runtime is loaded once per process: a later open that names another library file is
/// refused, naming both, rather than run on the library already loaded.
#[test]
fn a_second_library_in_one_process_is_refused() {
    open(&common::tiny_dir(), &options(SessionOptions::default()));
    let dir = tempfile::tempdir().unwrap();
    let other = dir.path().join(common::ort_lib().file_name().unwrap());
    std::fs::copy(common::ort_lib(), &other).unwrap();
    let opts = ModelOptions {
        ort_lib: Some(other.clone()),
        ..options(SessionOptions::default())
    };
    let msg = Model::open(&common::tiny_dir(), &opts)
        .err()
        .expect("another library")
        .to_string();
    assert!(
        msg.contains("already loaded") && msg.contains(&other.display().to_string()),
        "{msg}"
    );
}

/// With no `--cache-dir`, the cache is `$XDG_CACHE_HOME/wint3r`, else `$HOME/.cache/wint3r`; a
/// relative `$XDG_CACHE_HOME` is not used (it would depend on the working directory).
#[test]
fn the_default_cache_follows_xdg_cache_home_else_home() {
    let dir = tempfile::tempdir().unwrap();
    let (xdg, home) = (dir.path().join("xdg"), dir.path().join("home"));
    let info = |xdg_cache_home: &std::ffi::OsStr| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_wint3r"))
            .arg("info")
            .arg("--models")
            .arg(common::tiny_dir())
            .arg("--ort-lib")
            .arg(common::ort_lib())
            .env("XDG_CACHE_HOME", xdg_cache_home)
            .env("HOME", &home)
            .current_dir(dir.path())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success() && !stderr.contains("cache"),
            "{stderr}"
        );
    };
    info(xdg.as_os_str());
    assert!(xdg.join("wint3r/CACHEDIR.TAG").is_file());
    assert!(!home.join(".cache/wint3r").exists());
    info("relative".as_ref());
    assert!(home.join(".cache/wint3r/CACHEDIR.TAG").is_file());
    assert!(!dir.path().join("relative").exists());
}
