//! Shared helpers of the integration tests: paths, the ONNX Runtime library, golden sequences.

#![allow(dead_code)]

pub mod cli;

use std::path::{Path, PathBuf};

use ndarray::{Array3, Array4, ArrayD};
use serde::Deserialize;

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The ONNX Runtime library for tests: ORT_DYLIB_PATH, else the one `scripts/fetch-onnxruntime.sh`
/// puts in `.cache/onnxruntime/`. Missing is a failure with the command that fixes it.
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

pub fn tiny_dir() -> PathBuf {
    let d = repo().join("onnx/tiny");
    assert!(
        d.join("manifest.json").is_file(),
        "{} is missing: regenerate with `make fixtures`",
        d.display()
    );
    d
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
    wint3r::npy::read_f32(&p).unwrap_or_else(|e| panic!("{e} (regenerate with `make fixtures`)"))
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

/// max |got - want| / max |want|, over all elements.
pub fn rel_err<'a>(
    got: impl IntoIterator<Item = &'a f32>,
    want: impl IntoIterator<Item = &'a f32>,
) -> (f64, f64) {
    let (mut diff, mut scale) = (0f64, 0f64);
    for (g, w) in got.into_iter().zip(want) {
        diff = diff.max((*g as f64 - *w as f64).abs());
        scale = scale.max((*w as f64).abs());
    }
    (diff, diff / scale.max(1e-30))
}
