//! Shared helpers of the integration tests: paths, the ONNX Runtime library, golden sequences.

#![allow(dead_code)]

pub mod cli;
pub mod colmap;
pub mod compare;
pub mod noise;

#[allow(unused_imports)] // each test binary uses its own subset
pub use compare::{assert_rel_close, rel_err};

use std::path::{Path, PathBuf};

use ndarray::{Array3, Array4, ArrayD};
use serde::Deserialize;

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The ONNX Runtime library for tests: ORT_DYLIB_PATH, else the one `scripts/fetch-onnxruntime.sh`
/// puts in `.cache/onnxruntime/`. Missing is a failure with the command that fixes it.
/// The first `n` frames of the committed sample sequence (640×480), in a folder of their own.
pub fn scene_frames(dir: &Path, n: usize) -> PathBuf {
    let input = dir.join("in");
    std::fs::create_dir_all(&input).unwrap();
    for i in 0..n {
        let name = format!("{i:06}.jpg");
        std::fs::copy(repo().join("samples/scene").join(&name), input.join(&name)).unwrap();
    }
    input
}

/// A scratch folder of this test process under CARGO_TARGET_TMPDIR, `PREFIX-PID`, for what a
/// process makes once and shares between its tests (a static cannot remove it at exit): the
/// folders of earlier, finished processes with the same prefix are removed first.
pub fn process_scratch(prefix: &str) -> PathBuf {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR"));
    for e in std::fs::read_dir(root).into_iter().flatten().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if let Some(pid) = name.strip_prefix(&format!("{prefix}-"))
            && !Path::new("/proc").join(pid).exists()
        {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
    let dir = root.join(format!("{prefix}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Fails, saying how to install it, where Debian's chromium is not on the PATH.
pub fn chromium_installed() {
    let has = std::process::Command::new("sh")
        .args(["-c", "command -v chromium"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    assert!(
        has,
        "chromium is missing: run scripts/setup-chromium.sh (or `make test`)"
    );
}

pub fn ort_lib() -> PathBuf {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return PathBuf::from(p);
    }
    let p = repo().join(".cache/onnxruntime/libonnxruntime.so.1.31.1");
    assert!(
        p.is_file(),
        "{} is missing: run scripts/fetch-onnxruntime.sh (or `make test`)",
        p.display()
    );
    p
}

/// The ONNX Runtime library with the OpenVINO execution provider, which
/// `scripts/fetch-onnxruntime.sh openvino` puts in `.cache/onnxruntime-openvino/`.
pub fn openvino_lib() -> PathBuf {
    let p = repo().join(wint3r::runtime::OPENVINO_LIB);
    assert!(
        p.is_file(),
        "{} is missing: run scripts/fetch-onnxruntime.sh openvino (or `make test`)",
        p.display()
    );
    p
}

pub fn tiny_dir() -> PathBuf {
    let d = repo().join("onnx/tiny");
    assert!(
        d.join("manifest.json").is_file(),
        "{} is missing: regenerate with `make fixtures`",
        d.display()
    );
    d
}

/// A copy of onnx/tiny in `dir/model`, to change.
pub fn tiny_copy(dir: &Path) -> PathBuf {
    let m = dir.join("model");
    std::fs::create_dir_all(&m).unwrap();
    for e in std::fs::read_dir(tiny_dir()).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), m.join(e.file_name())).unwrap();
    }
    m
}

/// `onnx/tiny/` with a camera head that reads a float16 cache (`half-cache`).
pub fn tiny_half_cache_dir() -> PathBuf {
    let d = repo().join("onnx/tiny-half-cache");
    assert!(
        d.join("manifest.json").is_file(),
        "{} is missing: regenerate with `make fixtures`",
        d.display()
    );
    d
}

pub fn open_dir(dir: &Path) -> wint3r::Model {
    let options = wint3r::ModelOptions {
        ort_lib: Some(ort_lib()),
        ..Default::default()
    };
    wint3r::Model::open(dir, &options).unwrap_or_else(|e| panic!("open {}: {e}", dir.display()))
}

pub fn open_tiny() -> wint3r::Model {
    let options = wint3r::ModelOptions {
        ort_lib: Some(ort_lib()),
        ..Default::default()
    };
    wint3r::Model::open(&tiny_dir(), &options).expect("open onnx/tiny")
}

#[derive(Debug, Deserialize)]
pub struct GoldenMeta {
    pub sequence: String,
    pub frames: usize,
    pub height: usize,
    pub width: usize,
    pub pixel_stride: usize,
    pub point_slot: Vec<[usize; 2]>,
    pub pose_slot: Vec<[usize; 2]>,
    pub conf_sum: Vec<f64>,
}

pub struct Golden {
    pub dir: PathBuf,
    pub meta: GoldenMeta,
    /// (N, H, W, 3) uint8 preprocessed inputs, before normalisation.
    pub inputs: Vec<Array3<u8>>,
    pub points_local: Array4<f32>,
    pub conf: Array3<f32>,
    pub points_world: Array4<f32>,
    pub poses: ndarray::Array2<f32>,
}

pub const GOLDEN_SEQUENCES: [&str; 6] =
    ["scene7", "portrait3", "room8", "small1", "small2", "small5"];

fn npy(dir: &Path, name: &str) -> ArrayD<f32> {
    let p = dir.join(name);
    ndarray_npy::read_npy(&p)
        .unwrap_or_else(|e| panic!("{}: {e} (regenerate with `make fixtures`)", p.display()))
}

pub fn golden(name: &str) -> Golden {
    let dir = repo().join("tests/fixtures/golden").join(name);
    let meta_path = dir.join("meta.json");
    let text = std::fs::read_to_string(&meta_path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (regenerate with `make fixtures`)",
            meta_path.display()
        )
    });
    let meta: GoldenMeta = serde_json::from_str(&text).expect("golden meta.json");
    let inputs = (0..meta.frames)
        .map(|i| {
            let p = dir.join("input").join(format!("{i:06}.png"));
            let img = image::open(&p)
                .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
                .to_rgb8();
            let (w, h) = img.dimensions();
            Array3::from_shape_vec((h as usize, w as usize, 3), img.into_raw()).expect("rgb")
        })
        .collect();
    Golden {
        points_local: npy(&dir, "points_local.npy")
            .into_dimensionality()
            .expect("(N,h,w,3)"),
        conf: npy(&dir, "conf.npy")
            .into_dimensionality()
            .expect("(N,h,w)"),
        points_world: npy(&dir, "points_world.npy")
            .into_dimensionality()
            .expect("(N,h,w,3)"),
        poses: npy(&dir, "poses.npy").into_dimensionality().expect("(N,7)"),
        dir,
        meta,
        inputs,
    }
}

/// How strictly [`check_golden`] holds the point slots to fp32's.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Slots {
    /// Every slot fp32's (the fp32 graphs).
    Exact,
    /// Reduced precision: the last frame may take the point map of its padded copy, whose
    /// confidence sum ties with it but for rounding; every other slot fp32's.
    PaddedTwinMaySwap,
}

/// Runs golden sequence `name` through `model` and checks the chosen slots and, per frame, the
/// max relative difference of every output against `tol`; prints the worst of each.
pub fn check_golden(model: &wint3r::Model, name: &str, tol: f64, slots: Slots) {
    let g = golden(name);
    let mut stream = model.stream().expect("stream");
    let mut results = Vec::new();
    for rgb in &g.inputs {
        let tensor = wint3r::preprocess::normalise(rgb.view());
        results.extend(stream.push(tensor.view(), ()).expect("push"));
    }
    results.extend(stream.finish().expect("finish"));
    assert_eq!(results.len(), g.meta.frames, "{name}: frames out");
    assert_eq!(
        stream.stats().frames_encoded,
        g.meta.frames,
        "{name}: each frame encoded once"
    );

    let st = g.meta.pixel_stride;
    let window = &model.manifest().window;
    let schedule =
        wint3r::engine::schedule::Schedule::new(window.size, window.stride).expect("schedule");
    let frame_slots = schedule.slots_of(g.meta.frames);
    let mut worst = [(0f64, 0f64); 4];
    for (i, r) in results.iter().enumerate() {
        assert_eq!(r.index, i, "{name}: emission order");
        let got = [r.point_slot.window, r.point_slot.position];
        let want = g.meta.point_slot[i];
        // Two slots of frame `i` in one window: the end padding's copy of the last frame. The
        // values are checked either way.
        let holds_i = |[w, p]: [usize; 2]| {
            frame_slots[i].contains(&wint3r::Slot {
                window: w,
                position: p,
            })
        };
        let padded_twin =
            slots == Slots::PaddedTwinMaySwap && got[0] == want[0] && holds_i(got) && holds_i(want);
        if got != want && padded_twin {
            println!("{name} frame {i}: point slot {got:?}, fp32's {want:?} (a padded copy)");
        } else {
            assert_eq!(got, want, "{name} frame {i}: point slot");
        }
        assert_eq!(
            [r.pose_slot.window, r.pose_slot.position],
            g.meta.pose_slot[i],
            "{name} frame {i}: pose slot"
        );
        assert_eq!(
            r.conf.dim(),
            (g.meta.height, g.meta.width),
            "{name} frame {i}: size"
        );
        let local = r.points_local.slice(ndarray::s![..;st, ..;st, ..]);
        let conf = r.conf.slice(ndarray::s![..;st, ..;st]);
        let world = r.points_world.slice(ndarray::s![..;st, ..;st, ..]);
        let pose: Vec<f32> = r.pose.t.iter().chain(&r.pose.q).copied().collect();
        let errs = [
            rel_err(
                &format!("{name} frame {i} points_local"),
                local.iter(),
                g.points_local.slice(ndarray::s![i, .., .., ..]).iter(),
            ),
            rel_err(
                &format!("{name} frame {i} conf"),
                conf.iter(),
                g.conf.slice(ndarray::s![i, .., ..]).iter(),
            ),
            rel_err(
                &format!("{name} frame {i} pose"),
                pose.iter(),
                g.poses.row(i).iter(),
            ),
            rel_err(
                &format!("{name} frame {i} points_world"),
                world.iter(),
                g.points_world.slice(ndarray::s![i, .., .., ..]).iter(),
            ),
        ];
        for (w, e) in worst.iter_mut().zip(errs) {
            if e.1 > w.1 {
                *w = e;
            }
        }
    }
    // Relative to each output's largest value over the whole sequence would be looser; per frame
    // is the stricter reading and is what is printed and judged.
    let names = ["points_local", "conf", "poses", "points_world"];
    for (n, (abs, rel)) in names.iter().zip(worst) {
        println!("{name:<10} {n:<13} max_abs {abs:9.2e}  rel {rel:9.2e}  (tol {tol:.0e})");
    }
    for (n, (_, rel)) in names.iter().zip(worst) {
        assert!(
            rel <= tol,
            "{name}: {n} relative error {rel:.2e} > {tol:.0e}"
        );
    }
}

/// Whether to run the calling test's body here: true in a process of this test binary started
/// to run only the test `path` (its path in the binary, e.g. `video::some_test`); false in the
/// test harness's process, after that process ran it and passed (a failure fails here, with its
/// output). For tests that measure the process itself (resident memory), which the other tests of
/// the binary, running beside them, would disturb.
pub fn in_own_process(path: &str) -> bool {
    const ALONE: &str = "WINT3R_TEST_ALONE";
    if std::env::var(ALONE).as_deref() == Ok(path) {
        return true;
    }
    let exe = std::env::current_exe().expect("the test binary");
    let out = std::process::Command::new(exe)
        .args([path, "--exact", "--test-threads", "1", "--nocapture"])
        .env(ALONE, path)
        .output()
        .expect("run the test binary");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // "1 passed": the test ran there, not a filter that matched nothing.
    assert!(
        out.status.success() && text.contains("1 passed"),
        "{path} in its own process:\n{text}"
    );
    false
}
