//! The OpenVINO execution provider at bf16 (`onnx/tiny-openvino`, exported by `--openvino`)
//! against the fp32 PyTorch reference's golden outputs, through the Rust stream.
//!
//! bf16 keeps 8 bits of mantissa (relative rounding 2^-9 ≈ 2e-3 per product), so the outputs
//! sit a few 1e-2 from fp32 on random weights; the tolerance below judges that (a wrong graph,
//! provider setting or cache binding is off by O(1)), and each run prints the figures.
//! A process loads one ONNX Runtime library, so this file is its own test binary.

use crate::common;

use std::ffi::OsString;
use std::path::PathBuf;

use common::cli::{read_json, reconstruct_with, wint3r};
use common::*;
use wint3r::engine::graphs::Graphs;

/// Per frame, max |Δ| / max |reference|. Measured on the six goldens: at most 8.5e-2 (room8
/// world points, where the pose's error adds to the local points'), local points at most
/// 5.9e-2, confidence 1.1e-2, on AMX; every chosen slot the same as fp32's there. Where
/// OpenVINO emulates bf16 (no AVX512-BF16), portrait3's last frame took the point map of its
/// padded copy, whose confidence sum ties with it but for rounding (`check_golden` allows just
/// that swap). bf16 rounding moves with the kernels' summation order, hence the margin.
const TOL_BF16: f64 = 1.5e-1;

fn openvino_dir() -> PathBuf {
    fixture_dir("onnx/tiny-openvino")
}

/// `onnx/tiny-openvino` with int8 weights in its linear layers (`wint3r-export int8-weights`).
fn int8_weights_dir() -> PathBuf {
    fixture_dir("onnx/tiny-openvino-int8-weights")
}

fn fixture_dir(rel: &str) -> PathBuf {
    let d = repo().join(rel);
    assert!(
        d.join("manifest.json").is_file(),
        "{} is missing: regenerate with `make fixtures`",
        d.display()
    );
    d
}

/// The tests run on any CPU: where bf16 is not native, OpenVINO's emulation gives the same
/// bf16 rounding, only slower.
fn open_openvino() -> wint3r::Model {
    wint3r::Model::open(&openvino_dir(), &openvino_options(true)).expect("open onnx/tiny-openvino")
}

fn openvino_options(allow_emulated_bf16: bool) -> wint3r::ModelOptions {
    wint3r::ModelOptions {
        ort_lib: Some(openvino_lib()),
        session: wint3r::runtime::SessionOptions {
            allow_emulated_bf16,
            ..Default::default()
        },
        ..Default::default()
    }
}

/// Where this CPU lacks bf16 instructions a bf16 directory is refused, naming the graph, the
/// missing feature and the way out; where it has them, the same directory opens.
#[test]
fn bf16_without_native_support_is_refused_unless_allowed() {
    // The OpenVINO build of ONNX Runtime, loaded in this process: a process of its own.
    if !common::in_own_process("openvino::bf16_without_native_support_is_refused_unless_allowed") {
        return;
    }
    let opened = wint3r::Model::open(&openvino_dir(), &openvino_options(false));
    if wint3r::runtime::cpu::native_bf16() {
        assert!(opened.is_ok(), "{:?}", opened.err());
        return;
    }
    let msg = opened.err().expect("refused").to_string();
    println!("{msg}");
    for part in [
        "encoder.onnx",
        "AVX512-BF16",
        "emulate",
        "--allow-emulated-bf16",
    ] {
        assert!(msg.contains(part), "{part:?} missing from: {msg}");
    }
}

#[test]
fn goldens_at_bf16() {
    // The OpenVINO build of ONNX Runtime, loaded in this process: a process of its own.
    if !common::in_own_process("openvino::goldens_at_bf16") {
        return;
    }
    let model = open_openvino();
    for name in GOLDEN_SEQUENCES {
        check_golden(&model, name, TOL_BF16, Slots::PaddedTwinMaySwap);
    }
}

/// Int8 weights add their rounding (up to half of a column's largest magnitude ÷ 127) to
/// bf16's, and the stream carries it on through the state and the camera cache. Measured on the
/// six goldens (Zen 4, AVX512-BF16): at most 1.67e-1 (small5 world points; poses up to 1.20e-1),
/// local points 4.6e-2, confidence 1.4e-2; in the same run bf16 alone: world points 8.0e-2,
/// poses 5.0e-2, local points 3.8e-2.
const TOL_INT8_WEIGHTS: f64 = 3e-1;

#[test]
fn goldens_with_int8_weights() {
    // The OpenVINO build of ONNX Runtime, loaded in this process: a process of its own.
    if !common::in_own_process("openvino::goldens_with_int8_weights") {
        return;
    }
    let model = wint3r::Model::open(&int8_weights_dir(), &openvino_options(true))
        .expect("open onnx/tiny-openvino-int8-weights");
    for name in GOLDEN_SEQUENCES {
        check_golden(&model, name, TOL_INT8_WEIGHTS, Slots::PaddedTwinMaySwap);
    }
}

/// The binary on the OpenVINO library: a complete run, and `run.json` and `info` say what ran.
#[test]
fn reconstruct_and_info_name_the_provider_and_precision() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let lib = openvino_lib().display().to_string();
    let input = repo().join("samples/portrait");
    let args = ["--ort-lib", &lib, "--allow-emulated-bf16"];
    reconstruct_with(&input, &openvino_dir(), &out, &args).assert_ok();
    let run = read_json(&out.join("run.json"));
    assert_eq!(run["complete"], true);
    assert_eq!(run["contract"]["precision"], "bf16");
    assert!(
        run["ort_version"].as_str().unwrap().starts_with("1.24."),
        "{}",
        run["ort_version"]
    );
    let graphs = info_graph_lines(&openvino_dir());
    assert_eq!(graphs.len(), 4, "{graphs:?}");
    for l in graphs {
        assert!(l.contains("opset 18, bf16 on openvino"), "{l}");
        assert!(l.contains(".onnx + ") && l.contains(".onnx.data ("), "{l}");
    }
}

/// `wint3r info` of a model directory on the OpenVINO library: its `graph …` lines.
fn info_graph_lines(models: &std::path::Path) -> Vec<String> {
    let info = wint3r([
        OsString::from("info"),
        "--models".into(),
        models.into(),
        "--ort-lib".into(),
        openvino_lib().into(),
    ]);
    assert_eq!(info.code, Some(0), "{}", info.describe());
    info.stdout
        .lines()
        .filter(|l| l.starts_with("graph "))
        .map(str::to_owned)
        .collect()
}

/// `info` names each graph's quantization where the manifest records one.
#[test]
fn info_names_the_int8_weights() {
    let graphs = info_graph_lines(&int8_weights_dir());
    assert_eq!(graphs.len(), 4, "{graphs:?}");
    for l in graphs {
        let want = if l.starts_with("graph point_head") {
            "bf16 on openvino, quantization fp32,"
        } else {
            "bf16 on openvino, quantization int8-weights,"
        };
        assert!(l.contains(want), "{want:?} missing from: {l}");
    }
}

/// A model directory for OpenVINO on the default library (no OpenVINO provider) is refused
/// before any output, naming the graph and the library that has it; never run on another
/// provider in silence.
#[test]
fn openvino_directory_on_the_default_library_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let input = repo().join("samples/portrait");
    let graph = openvino_dir().join("encoder.onnx").display().to_string();
    reconstruct_with(&input, &openvino_dir(), &out, &[]).assert_fails(
        1,
        &[
            &graph,
            "OpenVINO execution provider",
            "does not have",
            wint3r::runtime::OPENVINO_LIB,
        ],
    );
    assert!(!out.exists(), "a model failure must come before any output");
}

/// By default OpenVINO compiles every graph at each open (on the full model that was faster than
/// its cache): a cache folder gets no `openvino` subfolder, and no graph is reported as opened
/// through it.
#[test]
fn openvino_compiles_without_its_cache_by_default() {
    // The OpenVINO build of ONNX Runtime, loaded in this process: a process of its own.
    if !common::in_own_process("openvino::openvino_compiles_without_its_cache_by_default") {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let mut options = openvino_options(true);
    options.session.cache =
        wint3r::runtime::graph_cache::CacheLocation::Dir(tmp.path().to_path_buf());
    let model = wint3r::Model::open(&openvino_dir(), &options).expect("open");
    let blobs = tmp.path().join(wint3r::runtime::OPENVINO_CACHE);
    assert!(!blobs.exists(), "{} was written", blobs.display());
    let report = model.open_report();
    assert!(
        report.parallel,
        "graphs with their weights beside them build at once"
    );
    assert_eq!(report.graphs.len(), 4);
    for (name, g) in &report.graphs {
        assert_eq!(g.cache, wint3r::runtime::CacheUse::Off, "{name}");
    }
}

/// With `openvino_cache`, OpenVINO keeps the graphs it compiled in the cache folder's `openvino`
/// subfolder, and a later open imports them: the same outputs, and every graph reported as
/// opened through it.
#[test]
fn openvino_compiles_through_its_cache_folder_when_asked() {
    // The OpenVINO build of ONNX Runtime, loaded in this process: a process of its own.
    if !common::in_own_process("openvino::openvino_compiles_through_its_cache_folder_when_asked") {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let mut options = openvino_options(true);
    options.session.cache =
        wint3r::runtime::graph_cache::CacheLocation::Dir(tmp.path().to_path_buf());
    options.session.openvino_cache = true;
    let blobs = tmp.path().join(wint3r::runtime::OPENVINO_CACHE);
    let count = || std::fs::read_dir(&blobs).map_or(0, |d| d.count());
    let first = wint3r::Model::open(&openvino_dir(), &options).expect("first open");
    let written = count();
    assert!(written >= 4, "{written} files in {}", blobs.display());
    let later = wint3r::Model::open(&openvino_dir(), &options).expect("later open");
    assert_eq!(count(), written, "a later open compiles nothing new");
    for model in [&first, &later] {
        let report = model.open_report();
        for (name, g) in &report.graphs {
            assert_eq!(g.cache, wint3r::runtime::CacheUse::Openvino, "{name}");
        }
    }
    println!(
        "OpenVINO open: {:.2} s, then {:.2} s from its cache",
        first.open_report().seconds,
        later.open_report().seconds
    );
    let frames =
        ndarray::Array4::from_shape_vec((2, 3, 64, 96), noise::noise(2 * 3 * 64 * 96, 9)).unwrap();
    let a = first.graphs().encode(frames.view()).unwrap();
    let b = later.graphs().encode(frames.view()).unwrap();
    assert_eq!(
        a, b,
        "the imported graph computes what the compiled one did"
    );
}

/// The OpenVINO graphs keep their weights in a data file beside each graph (`*.onnx.data`,
/// named in the manifest): a missing or changed one is refused before any output, naming the
/// field and the file, with the hash check and without it.
#[test]
fn a_missing_or_changed_weights_file_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model");
    std::fs::create_dir(&model).unwrap();
    for e in std::fs::read_dir(openvino_dir()).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), model.join(e.file_name())).unwrap();
    }
    let manifest = read_json(&model.join("manifest.json"));
    for (name, g) in manifest["graphs"].as_object().unwrap() {
        let file = g["file"].as_str().unwrap();
        assert_eq!(g["data"]["file"], format!("{file}.data"), "{name}");
    }
    let lib = openvino_lib().display().to_string();
    let input = repo().join("samples/portrait");
    let out = dir.path().join("out");
    let run = |extra: &[&str], needles: &[&str]| {
        let mut args = vec!["--ort-lib", &lib, "--allow-emulated-bf16", "--no-cache"];
        args.extend_from_slice(extra);
        reconstruct_with(&input, &model, &out, &args).assert_fails(1, needles);
        assert!(!out.exists(), "a model failure must come before any output");
    };
    let weights = model.join("encoder.onnx.data");
    let kept = std::fs::read(&weights).unwrap();
    std::fs::remove_file(&weights).unwrap();
    let path = weights.display().to_string();
    run(&[], &["graphs.encoder.data", &path, "is missing"]);
    run(
        &["--skip-hash-check"],
        &["graph `encoder`", "its weights", &path, "missing"],
    );
    let mut changed = kept.clone();
    let mid = changed.len() / 2;
    changed[mid] ^= 0x40;
    std::fs::write(&weights, changed).unwrap();
    run(&[], &["graphs.encoder.data.sha256", &path]);
}
