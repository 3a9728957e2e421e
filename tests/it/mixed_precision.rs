//! A model directory with a precision per graph (`wint3r-export mix`), in one process on the
//! OpenVINO build of ONNX Runtime: an int8 encoder on the CPU provider, the decoder step and the
//! point head at bf16 on OpenVINO, the fp32 camera head on the CPU provider.
//!
//! The directory is made at test time from the committed `onnx/tiny` and `onnx/tiny-openvino`
//! and an int8 tiny the export pipeline quantizes here (`quantize --recipe int8`), so it follows
//! the exporter. A process loads one ONNX Runtime library, so the tests that open it in-process
//! each run in a process of their own.

use crate::common;

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use common::cli::{read_json, reconstruct_with, wint3r};
use common::compare::rel_err;
use common::*;
use ndarray::{Array2, Array4};
use wint3r::engine::camera_cache::CameraCache;
use wint3r::engine::graphs::Graphs;

/// Per frame, max |Δ| / max |reference| against the fp32 PyTorch goldens: int8's rounding in
/// the encoder carried on through bf16's in the decoder and the point head, as the OpenVINO
/// directory with int8 weights is held to (`openvino::TOL_INT8_WEIGHTS`); bf16 alone is held to
/// 1.5e-1. Measured on the six goldens (Zen 5, AVX512-BF16): at most 1.07e-1 (room8 world
/// points, where the pose's error adds to the local points'), local points 6.8e-2 (small5),
/// poses 6.9e-2, confidence 2.2e-2.
const TOL_MIXED: f64 = 3e-1;

/// Where each graph of the mix comes from: (graph, directory under the test's folder or the
/// repository, precision, provider).
const PLAN: [(&str, &str, &str, &str); 4] = [
    ("encoder", "int8", "int8", "cpu"),
    ("decoder_step", "openvino", "bf16", "openvino"),
    ("point_head", "openvino", "bf16", "openvino"),
    ("camera_head", "fp32", "fp32", "cpu"),
];

/// The directories of one export the mix is made from, and the mix.
struct Dirs {
    fp32: PathBuf,
    int8: PathBuf,
    openvino: PathBuf,
    mixed: PathBuf,
}

impl Dirs {
    fn source(&self, key: &str) -> &Path {
        match key {
            "int8" => &self.int8,
            "openvino" => &self.openvino,
            _ => &self.fp32,
        }
    }
}

/// `wint3r_export.cli ARGS` with this repository's exporter.
fn export_cli(args: &[&std::ffi::OsStr]) {
    let python = repo().join(".venv/bin/python");
    assert!(
        python.is_file(),
        "{} is missing: run scripts/setup-python.sh (or `make test`)",
        python.display()
    );
    let out = Command::new(&python)
        .args(["-m", "wint3r_export.cli"])
        .args(args)
        .env("PYTHONPATH", repo().join("export"))
        .output()
        .expect("run the exporter");
    assert!(
        out.status.success(),
        "wint3r_export.cli {args:?} failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The mixed directory, made once per process (in the process's scratch folder).
fn dirs() -> &'static Dirs {
    static DIRS: OnceLock<Dirs> = OnceLock::new();
    DIRS.get_or_init(|| {
        let tmp = common::process_scratch("mixed-precision");
        // A copy to quantize: ONNX Runtime's quantizer writes beside the graph it reads, and the
        // tests of other processes quantize at the same time.
        let d = Dirs {
            fp32: tiny_copy(&tmp),
            int8: tmp.join("tiny-int8"),
            openvino: repo().join("onnx/tiny-openvino"),
            mixed: tmp.join("tiny-mixed"),
        };
        export_cli(&[
            "quantize".as_ref(),
            d.fp32.as_os_str(),
            "--out".as_ref(),
            d.int8.as_os_str(),
            "--recipe".as_ref(),
            "int8".as_ref(),
        ]);
        let mut args: Vec<OsString> = vec!["mix".into(), "--out".into(), d.mixed.clone().into()];
        for (graph, from, _, _) in PLAN {
            args.push(format!("--{}", graph.replace('_', "-")).into());
            args.push(d.source(from).into());
        }
        export_cli(&args.iter().map(OsString::as_os_str).collect::<Vec<_>>());
        d
    })
}

fn openvino_options() -> wint3r::ModelOptions {
    wint3r::ModelOptions {
        ort_lib: Some(openvino_lib()),
        session: wint3r::runtime::SessionOptions {
            // bf16 rounding is the same where OpenVINO emulates it, only slower.
            allow_emulated_bf16: true,
            ..Default::default()
        },
        ..Default::default()
    }
}

fn open(dir: &Path) -> wint3r::Model {
    wint3r::Model::open(dir, &openvino_options())
        .unwrap_or_else(|e| panic!("open {}: {e}", dir.display()))
}

#[test]
fn goldens_with_a_precision_per_graph() {
    // The OpenVINO build of ONNX Runtime, loaded in this process: a process of its own.
    if !common::in_own_process("mixed_precision::goldens_with_a_precision_per_graph") {
        return;
    }
    let model = open(&dirs().mixed);
    assert_eq!(model.manifest().precision, "mixed");
    for name in GOLDEN_SEQUENCES {
        check_golden(&model, name, TOL_MIXED, Slots::PaddedTwinMaySwap);
    }
}

/// Each graph of the mix ran on its own provider at its own precision: on the same inputs it
/// computes, bit for bit, what the same graph computes in the directory it came from (opened
/// on that directory's provider in this process), and the bf16 graphs differ from the fp32
/// graphs on ONNX Runtime's CPU kernels by bf16's rounding, which no CPU kernel makes: had the
/// OpenVINO graphs fallen back to the CPU provider they would match fp32 to float rounding.
#[test]
fn each_graph_runs_on_its_provider() {
    // The OpenVINO build of ONNX Runtime, loaded in this process: a process of its own.
    if !common::in_own_process("mixed_precision::each_graph_runs_on_its_provider") {
        return;
    }
    let d = dirs();
    let mixed = open(&d.mixed);
    let sources = [
        ("fp32", open(&d.fp32)),
        ("int8", open(&d.int8)),
        ("openvino", open(&d.openvino)),
    ];
    let of = |key: &str| &sources.iter().find(|(k, _)| *k == key).unwrap().1;
    let m = mixed.manifest();
    for (graph, from, precision, provider) in PLAN {
        let g = &m.graphs[graph];
        assert_eq!(g.precision, precision, "{graph}");
        assert_eq!(g.provider.as_deref().unwrap_or("cpu"), provider, "{graph}");
        let run = |model: &wint3r::Model| run_graph(model, graph);
        let got = run(&mixed);
        assert_eq!(
            got,
            run(of(from)),
            "{graph}: not what its directory computes"
        );
        let (_, vs_fp32) = rel_err(graph, &got, &run(of("fp32")));
        println!("{graph}: {precision} on {provider}, {vs_fp32:.2e} from fp32 on the CPU provider");
        if from == "fp32" {
            assert_eq!(vs_fp32, 0.0, "{graph}");
        } else {
            // bf16 rounds at 2^-9 relative per product, dynamic int8 coarser: both far above
            // float32's 1e-7 and far below a wrong graph's O(1).
            assert!((1e-4..1e-1).contains(&vs_fp32), "{graph}: {vs_fp32:.2e}");
        }
    }
}

/// One graph of `model` on fixed inputs (noise of the contract's shapes for tiny at 64×96), its
/// outputs flattened in the contract's order.
fn run_graph(model: &wint3r::Model, graph: &str) -> Vec<f32> {
    let c = &model.manifest().config;
    let (win, rows, cols) = (model.manifest().window.size, 4, 6);
    let g = model.graphs();
    let arr4 = |shape: (usize, usize, usize, usize), seed: u64| {
        Array4::from_shape_vec(
            shape,
            noise::noise(shape.0 * shape.1 * shape.2 * shape.3, seed),
        )
        .unwrap()
    };
    let flat = |arrays: &[&[f32]]| arrays.concat();
    match graph {
        "encoder" => {
            g.encode(arr4((2, 3, rows * 16, cols * 16), 1).view())
                .unwrap()
                .into_raw_vec_and_offset()
                .0
        }
        "decoder_step" => {
            let tokens = arr4((win, rows, cols, c.enc_dim), 2);
            let state = Array2::from_shape_vec(
                (c.state_size, c.dec_dim),
                noise::noise(c.state_size * c.dec_dim, 3),
            )
            .unwrap();
            let o = g.decode(tokens.view(), state.view()).unwrap();
            flat(&[
                o.state.as_slice().unwrap(),
                o.feat_final.as_slice().unwrap(),
                o.feat_global.as_slice().unwrap(),
                o.camera.as_slice().unwrap(),
            ])
        }
        "point_head" => {
            let (fg, ff) = (
                arr4((win, rows, cols, c.dec_dim), 4),
                arr4((win, rows, cols, c.dec_dim), 5),
            );
            let o = g.point_head(fg.view(), ff.view()).unwrap();
            flat(&[o.points.as_slice().unwrap(), o.conf.as_slice().unwrap()])
        }
        "camera_head" => {
            let camera =
                Array2::from_shape_vec((win, c.cam_dim), noise::noise(win * c.cam_dim, 6)).unwrap();
            let spec = model.spec();
            let (l, h, hd) = (spec.cache_layers, spec.cache_heads, spec.cache_head_dim);
            let mut cache = CameraCache::with_dtype(l, h, hd, spec.cache_dtype);
            // Two earlier windows' keys and values, so that the attention reads a past.
            let kv = |seed| arr4((l, h, 2 * win, hd), seed);
            cache.append(kv(7).view(), kv(8).view()).unwrap();
            let o = g.camera_head(camera.view(), &cache).unwrap();
            flat(&[
                o.poses.as_slice().unwrap(),
                o.keys.as_slice().unwrap(),
                o.values.as_slice().unwrap(),
            ])
        }
        other => panic!("no graph {other}"),
    }
}

/// The binary on the OpenVINO library: a complete run, and `run.json` and `info` say per graph
/// what ran it.
#[test]
fn reconstruct_and_info_name_each_graphs_precision_and_provider() {
    let d = dirs();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let lib = openvino_lib().display().to_string();
    let input = repo().join("samples/portrait");
    let args = ["--ort-lib", &lib, "--allow-emulated-bf16"];
    reconstruct_with(&input, &d.mixed, &out, &args).assert_ok();
    let run = read_json(&out.join("run.json"));
    assert_eq!(run["complete"], true);
    assert_eq!(run["contract"]["precision"], "mixed");
    let info = wint3r([
        OsString::from("info"),
        "--models".into(),
        d.mixed.clone().into(),
        "--ort-lib".into(),
        openvino_lib().into(),
    ]);
    assert_eq!(info.code, Some(0), "{}", info.describe());
    assert!(info.stdout.contains("(precision mixed)"), "{}", info.stdout);
    for (graph, _, precision, provider) in PLAN {
        let ran = &run["contract"]["precisions"][graph];
        assert_eq!(ran["precision"], precision, "{graph}: {ran}");
        assert_eq!(ran["provider"], provider, "{graph}: {ran}");
        let line = info
            .stdout
            .lines()
            .find(|l| l.starts_with(&format!("graph {graph} ")))
            .unwrap_or_else(|| panic!("no line of {graph} in:\n{}", info.stdout));
        assert!(
            line.contains(&format!("{precision} on {provider}")),
            "{line}"
        );
    }
}

/// On the default library (no OpenVINO provider) the mix is refused before any output, naming
/// its first OpenVINO graph and the library that has the provider.
#[test]
fn a_mix_with_openvino_graphs_on_the_default_library_is_refused() {
    let d = dirs();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let input = repo().join("samples/portrait");
    let graph = d.mixed.join("decoder_step.onnx").display().to_string();
    reconstruct_with(&input, &d.mixed, &out, &[]).assert_fails(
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
