//! The OpenVINO execution provider at bf16 (`onnx/tiny-openvino`, exported by `--openvino`)
//! against the fp32 PyTorch reference's golden outputs, through the Rust stream.
//!
//! bf16 keeps 8 bits of mantissa (relative rounding 2^-9 ≈ 2e-3 per product), so the outputs
//! sit a few 1e-2 from fp32 on random weights; the tolerance below judges that (a wrong graph,
//! provider setting or cache binding is off by O(1)), and each run prints the figures.
//! A process loads one ONNX Runtime library, so this file is its own test binary.

mod common;

use std::ffi::OsString;
use std::path::PathBuf;

use common::cli::{read_json, reconstruct_with, wint3r};
use common::*;

/// Per frame, max |Δ| / max |reference|. Measured on the six goldens: at most 8.5e-2 (room8
/// world points, where the pose's error adds to the local points'), local points at most
/// 5.9e-2, confidence 1.1e-2; every chosen slot the same as fp32's. bf16 rounding moves with
/// the kernels' summation order, hence the margin.
const TOL_BF16: f64 = 1.5e-1;

fn openvino_dir() -> PathBuf {
    let d = repo().join("onnx/tiny-openvino");
    assert!(
        d.join("manifest.json").is_file(),
        "{} is missing: regenerate with `make fixtures`",
        d.display()
    );
    d
}

fn open_openvino() -> wint3r::Model {
    let dir = openvino_dir();
    let options = wint3r::ModelOptions {
        ort_lib: Some(openvino_lib()),
        ..Default::default()
    };
    wint3r::Model::open(&dir, &options).expect("open onnx/tiny-openvino")
}

#[test]
fn goldens_at_bf16() {
    let model = open_openvino();
    for name in GOLDEN_SEQUENCES {
        check_golden(&model, name, TOL_BF16);
    }
}

/// The binary on the OpenVINO library: a complete run, and `run.json` and `info` say what ran.
#[test]
fn reconstruct_and_info_name_the_provider_and_precision() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let lib = openvino_lib().display().to_string();
    let input = repo().join("samples/portrait");
    reconstruct_with(&input, &openvino_dir(), &out, &["--ort-lib", &lib]).assert_ok();
    let run = read_json(&out.join("run.json"));
    assert_eq!(run["complete"], true);
    assert_eq!(run["contract"]["precision"], "bf16");
    assert!(
        run["ort_version"].as_str().unwrap().starts_with("1.24."),
        "{}",
        run["ort_version"]
    );
    let info = wint3r([
        OsString::from("info"),
        "--models".into(),
        openvino_dir().into(),
        "--ort-lib".into(),
        openvino_lib().into(),
    ]);
    assert_eq!(info.code, Some(0), "{}", info.describe());
    let graphs: Vec<&str> = info
        .stdout
        .lines()
        .filter(|l| l.starts_with("graph "))
        .collect();
    assert_eq!(graphs.len(), 4, "{}", info.stdout);
    for l in graphs {
        assert!(l.contains("opset 18, bf16 on openvino"), "{l}");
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
