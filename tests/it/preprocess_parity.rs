//! Rust preprocessing against the Python (Pillow) reference, on the committed fixtures.
//!
//! tests/fixtures/preprocess/ is written by `python -m wint3r_export.preprocess fixtures`; the
//! room frames are read from ../shared/data/room/rgb beside the repository. A missing fixture is
//! a failure that says how to regenerate it, never a skip.
//!
//! Every fixture, PNG or JPEG, must give exactly Pillow's bytes. JPEG files are decoded by
//! libjpeg-turbo's own decoder (the mozjpeg fork, built from C) with Pillow's settings, so the
//! decoded RGB is Pillow's and the exact resampler keeps it so. (The `image` crate's zune-jpeg,
//! used before, left up to 4 levels of 255, mean up to 0.19, on the JPEG fixtures.)

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};
use wint3r::preprocess::{self, CropGeometry, Size};

const REGENERATE: &str = "regenerate with `.venv/bin/python -m wint3r_export.preprocess fixtures` \
                          (from the repository root)";

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn fixtures() -> PathBuf {
    root().join("tests/fixtures/preprocess")
}

fn manifest() -> serde_json::Value {
    let path = fixtures().join("manifest.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}; {REGENERATE}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}; {REGENERATE}", path.display()))
}

/// The fixture's geometry and its target (W, H), the model image's size.
fn geometry(v: &serde_json::Value) -> (CropGeometry, (usize, usize)) {
    let u = |k: &str| v[k].as_u64().unwrap_or_else(|| panic!("geometry.{k}")) as u32;
    let i = |k: &str| v[k].as_i64().unwrap_or_else(|| panic!("geometry.{k}")) as i32;
    let g = CropGeometry {
        orig_w: u("orig_w"),
        orig_h: u("orig_h"),
        resized_w: u("resized_w"),
        resized_h: u("resized_h"),
        crop_x: i("crop_x"),
        crop_y: i("crop_y"),
    };
    (g, (u("target_w") as usize, u("target_h") as usize))
}

fn target(v: &serde_json::Value) -> Option<(usize, usize)> {
    v.as_array().map(|t| {
        (
            t[0].as_u64().unwrap() as usize,
            t[1].as_u64().unwrap() as usize,
        )
    })
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Per-channel (mean, max) absolute difference in u8 levels, and the count of differing values.
fn diff(a: &[u8], b: &[u8]) -> ([f64; 3], [u8; 3], usize) {
    assert_eq!(a.len(), b.len());
    let (mut sum, mut max, mut n) = ([0u64; 3], [0u8; 3], 0);
    for (i, (&x, &y)) in a.iter().zip(b).enumerate() {
        let d = x.abs_diff(y);
        sum[i % 3] += u64::from(d);
        max[i % 3] = max[i % 3].max(d);
        n += usize::from(d != 0);
    }
    let px = (a.len() / 3).max(1) as f64;
    (sum.map(|s| s as f64 / px), max, n)
}

fn read_expected(path: &Path) -> (usize, usize, Vec<u8>) {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}; {REGENERATE}", path.display()));
    let rgb = img.into_rgb8();
    (rgb.width() as usize, rgb.height() as usize, rgb.into_raw())
}

#[test]
fn fixtures_match_pillow() {
    let m = manifest();
    let images = m["images"].as_array().expect("manifest.images");
    assert!(
        images.len() >= 40,
        "only {} fixtures; {REGENERATE}",
        images.len()
    );
    let sized = images
        .iter()
        .filter(|e| e["long_edge"].as_u64().is_some_and(|px| px != 512))
        .count();
    assert!(
        sized >= 10,
        "only {sized} fixtures at a lower --size; {REGENERATE}"
    );
    let mut failures = Vec::new();
    let mut exact = 0;
    println!(
        "{:<28} {:>9}  {:>20}  {:>11}  differing",
        "fixture", "size", "mean |d| (R G B)/255", "max (R G B)"
    );
    for entry in images {
        let name = entry["source"].as_str().unwrap();
        let source = fixtures().join(name);
        assert!(
            source.is_file(),
            "{}: missing; {REGENERATE}",
            source.display()
        );
        // Entries at a lower `--size` name their long edge; the others are upstream's 512.
        let size = match entry["long_edge"].as_u64() {
            Some(px) => Size::new(px as usize).unwrap_or_else(|e| panic!("{name}: {e}")),
            None => Size::default(),
        };
        let got = preprocess::load(&source, size, target(&entry["target"]))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let (want_geometry, want_target) = geometry(&entry["geometry"]);
        if got.geometry != want_geometry || got.target() != want_target {
            failures.push(format!(
                "{name}: geometry {:?} (target {:?}) != {:?} (target {want_target:?})",
                got.geometry,
                got.target(),
                want_geometry
            ));
            continue;
        }
        let (w, h, want) = read_expected(&fixtures().join(entry["expected"].as_str().unwrap()));
        assert_eq!((w, h), want_target, "{name}: expected size");
        assert_eq!(got.tensor.dim(), (3, h, w), "{name}: tensor shape");
        let rgb = got.rgb.as_slice().expect("contiguous");
        let (mean, max, n) = diff(rgb, &want);
        exact += usize::from(n == 0);
        println!(
            "{:<28} {:>4}x{:<4}  {:>6.3} {:>6.3} {:>6.3}  {:>3} {:>3} {:>3}  {n}",
            name.trim_start_matches("sources/"),
            w,
            h,
            mean[0],
            mean[1],
            mean[2],
            max[0],
            max[1],
            max[2]
        );
        match entry["format"].as_str() {
            Some(format @ ("PNG" | "JPEG")) if n != 0 => failures.push(format!(
                "{name}: {format} source not bit-exact ({n} values differ, mean {mean:?} max \
                 {max:?} levels of 255)"
            )),
            Some("PNG" | "JPEG") => {}
            other => panic!("{name}: format {other:?}; {REGENERATE}"),
        }
    }
    println!("{exact} of {} fixtures bit-exact", images.len());
    assert!(
        failures.is_empty(),
        "parity failures:\n{}",
        failures.join("\n")
    );
}

#[test]
fn normalise_is_bit_exact_with_torch() {
    let m = manifest();
    let table = &m["normalise_f32_bits"];
    let rgb = ndarray::Array3::from_shape_fn((1, 256, 3), |(_, x, _)| x as u8);
    let t = preprocess::normalise(rgb.view());
    for (c, key) in ["r", "g", "b"].iter().enumerate() {
        let bits = table[key]
            .as_array()
            .unwrap_or_else(|| panic!("normalise_f32_bits.{key}; {REGENERATE}"));
        assert_eq!(bits.len(), 256);
        for (v, hex) in bits.iter().enumerate() {
            let want = u32::from_str_radix(hex.as_str().unwrap(), 16).unwrap();
            let got = t[[c, 0, v]].to_bits();
            assert_eq!(
                got,
                want,
                "channel {key}, value {v}: {} vs {}",
                t[[c, 0, v]],
                f32::from_bits(want)
            );
        }
    }
}

/// The 8 room frames as one sequence: PNG sources, so the Pillow-exact resampler must give the
/// very bytes of the Python reference (sha256 of the cropped RGB, from the manifest).
#[test]
fn room_sequence_matches_pillow() {
    let m = manifest();
    let room = m["room"]
        .as_array()
        .unwrap_or_else(|| panic!("manifest has no `room`; {REGENERATE}"));
    let dir = root().join("../shared/data/room/rgb");
    let paths: Vec<PathBuf> = room
        .iter()
        .map(|r| dir.join(r["file"].as_str().unwrap()))
        .collect();
    for p in &paths {
        assert!(
            p.is_file(),
            "{}: missing (the room frames live in shared/data/room/rgb)",
            p.display()
        );
    }
    let frames = preprocess::load_sequence(&paths, Default::default()).expect("room sequence");
    assert_eq!(frames.len(), room.len());
    for ((frame, want), path) in frames.iter().zip(room).zip(&paths) {
        let name = path.file_name().unwrap().to_string_lossy();
        assert_eq!(
            (frame.geometry, frame.target()),
            geometry(&want["geometry"]),
            "{name}: geometry"
        );
        let rgb = frame.rgb.as_slice().expect("contiguous");
        let mut sums = [0i64; 3];
        for (i, &v) in rgb.iter().enumerate() {
            sums[i % 3] += i64::from(v);
        }
        let px = (rgb.len() / 3) as f64;
        let mean_signed: Vec<f64> = (0..3)
            .map(|c| (sums[c] - want["channel_sums"][c].as_i64().unwrap()) as f64 / px)
            .collect();
        let same = sha256_hex(rgb) == want["sha256"].as_str().unwrap();
        println!(
            "room {name}: bit-exact {same}, mean signed difference per channel {mean_signed:?}"
        );
        assert!(
            same,
            "{name}: Rust output differs from Pillow's (mean signed diff {mean_signed:?})"
        );
    }
}
