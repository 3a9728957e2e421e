//! Bad inputs, bad models and bad environments through the real `wint3r` binary.
//!
//! Each case checks the exact behaviour: the exit code (2 for bad input or arguments, 1 for a
//! model, runtime or I/O problem; see `exit_code` in src/bin/wint3r.rs), a message on stderr
//! naming the file and the problem, never a panic, never a hang (every run has a deadline and is
//! killed past it). Odd but valid images must succeed. Every input is generated here, except the
//! CMYK JPEG (tests/fixtures/bad_inputs/cmyk.jpg, written by make_cmyk.py there: the `image`
//! crate cannot write CMYK). Model directories are copies of onnx/tiny in a temporary folder.

use crate::common;

use common::cli::{Run, full_layout, read_json, reconstruct, reconstruct_with, tree, wint3r};

use std::ffi::OsString;
use std::io::Cursor;
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use image::{DynamicImage, ImageBuffer, ImageFormat, Luma, LumaA, Rgb, RgbImage, Rgba};
use serde_json::Value;

const MODEL_W: usize = 512;
const MODEL_H: usize = 384;

// ---------------------------------------------------------------------------------------------
// Images

/// A smooth asymmetric 160×120 frame (every flip and rotation of it is different).
fn frame_image(seed: u32) -> RgbImage {
    let (w, h) = (160u32, 120u32);
    RgbImage::from_fn(w, h, |x, y| {
        if x < 24 && y < 16 {
            Rgb([255, 20, 20]) // a red marker in the top-left corner
        } else {
            Rgb([
                (x * 255 / w) as u8,
                (y * 255 / h) as u8,
                ((x / 2 + y + 17 * seed) % 256) as u8,
            ])
        }
    })
}

fn sized_image(w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        Rgb([(x * 255 / w.max(2)) as u8, (y * 255 / h.max(2)) as u8, 128])
    })
}

fn encode(img: &DynamicImage, format: ImageFormat) -> Vec<u8> {
    let mut c = Cursor::new(Vec::new());
    img.write_to(&mut c, format).unwrap();
    c.into_inner()
}

fn png(img: RgbImage) -> Vec<u8> {
    encode(&DynamicImage::ImageRgb8(img), ImageFormat::Png)
}

fn jpeg(img: RgbImage) -> Vec<u8> {
    encode(&DynamicImage::ImageRgb8(img), ImageFormat::Jpeg)
}

fn png_chunk(kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
    let mut out = (data.len() as u32).to_be_bytes().to_vec();
    out.extend_from_slice(kind);
    out.extend_from_slice(data);
    let mut crc = crc32fast::Hasher::new();
    crc.update(kind);
    crc.update(data);
    out.extend(crc.finalize().to_be_bytes());
    out
}

/// A well-formed PNG whose IHDR claims `w`×`h` 8-bit RGB, with one small IDAT (a zlib stream of
/// one stored block of zero bytes) and IEND: what a decompression bomb looks like up front.
fn bomb_png(w: u32, h: u32) -> Vec<u8> {
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]);
    let raw = vec![0u8; 1024];
    let mut zlib = vec![0x78, 0x01, 0x01];
    zlib.extend((raw.len() as u16).to_le_bytes());
    zlib.extend((!(raw.len() as u16)).to_le_bytes());
    zlib.extend(&raw);
    let (mut a, mut b) = (1u32, 0u32);
    for &x in &raw {
        a = (a + u32::from(x)) % 65521;
        b = (b + a) % 65521;
    }
    zlib.extend(((b << 16) | a).to_be_bytes());
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    out.extend(png_chunk(b"IHDR", &ihdr));
    out.extend(png_chunk(b"IDAT", &zlib));
    out.extend(png_chunk(b"IEND", &[]));
    out
}

/// Position of the first `FF marker` segment of a JPEG (walking the segment lengths).
fn jpeg_segment(b: &[u8], marker: u8) -> Option<usize> {
    let mut i = 2;
    while i + 4 <= b.len() && b[i] == 0xFF {
        if b[i + 1] == marker {
            return Some(i);
        }
        if b[i + 1] == 0xDA {
            return None;
        }
        i += 2 + usize::from(u16::from_be_bytes([b[i + 2], b[i + 3]]));
    }
    None
}

/// A JPEG with an EXIF APP1 segment (little-endian TIFF, one IFD0 entry: Orientation) right
/// after SOI.
fn with_orientation(jpeg: &[u8], orientation: u16) -> Vec<u8> {
    let mut tiff = b"II*\0".to_vec();
    tiff.extend(8u32.to_le_bytes()); // IFD0 offset
    tiff.extend(1u16.to_le_bytes()); // one entry
    tiff.extend(0x0112u16.to_le_bytes()); // Orientation
    tiff.extend(3u16.to_le_bytes()); // SHORT
    tiff.extend(1u32.to_le_bytes()); // count
    tiff.extend(orientation.to_le_bytes());
    tiff.extend([0, 0]);
    tiff.extend(0u32.to_le_bytes()); // no next IFD
    let mut payload = b"Exif\0\0".to_vec();
    payload.extend(tiff);
    let mut out = jpeg[..2].to_vec();
    out.extend([0xFF, 0xE1]);
    out.extend(((payload.len() + 2) as u16).to_be_bytes());
    out.extend(payload);
    out.extend(&jpeg[2..]);
    out
}

/// The EXIF orientation `o` applied to `img`, written out here from the TIFF definition
/// (1 normal, 2 mirror, 3 rotate 180, 4 flip, 5 transpose, 6 rotate 90 CW, 7 transverse,
/// 8 rotate 90 CCW).
fn orient(img: &RgbImage, o: u16) -> RgbImage {
    let (w, h) = img.dimensions();
    let (ow, oh) = if o >= 5 { (h, w) } else { (w, h) };
    RgbImage::from_fn(ow, oh, |x, y| {
        let (sx, sy) = match o {
            1 => (x, y),
            2 => (w - 1 - x, y),
            3 => (w - 1 - x, h - 1 - y),
            4 => (x, h - 1 - y),
            5 => (y, x),
            6 => (y, h - 1 - x),
            7 => (w - 1 - y, h - 1 - x),
            8 => (w - 1 - y, x),
            _ => unreachable!(),
        };
        *img.get_pixel(sx, sy)
    })
}

fn folder_with(dir: &Path, files: &[(&str, Vec<u8>)]) -> PathBuf {
    let input = dir.join("input");
    std::fs::create_dir_all(&input).unwrap();
    for (name, bytes) in files {
        std::fs::write(input.join(name), bytes).unwrap();
    }
    input
}

// ---------------------------------------------------------------------------------------------
// Readers

/// Shape of a float32 .npy, from its header.
fn npy_shape(path: &Path) -> Vec<usize> {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[..6], b"\x93NUMPY");
    let len = usize::from(u16::from_le_bytes([b[8], b[9]]));
    let header = std::str::from_utf8(&b[10..10 + len]).unwrap();
    assert!(header.contains("'descr': '<f4'"), "{header}");
    let shape = header.split("'shape': (").nth(1).unwrap();
    let shape = shape.split(')').next().unwrap();
    let shape: Vec<usize> = shape
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap())
        .collect();
    assert_eq!(b.len() - 10 - len, shape.iter().product::<usize>() * 4);
    shape
}

/// The colours of points.ply (binary little-endian, 19-byte records; header checked loosely).
fn ply_colours(path: &Path) -> Vec<[u8; 3]> {
    let b = std::fs::read(path).unwrap();
    let marker = b"end_header\n";
    let at = b.windows(marker.len()).position(|w| w == marker).unwrap() + marker.len();
    let header = std::str::from_utf8(&b[..at]).unwrap();
    assert!(header.starts_with("ply\nformat binary_little_endian 1.0\n"));
    let count: usize = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(b.len() - at, count * 19, "PLY body length");
    b[at..]
        .chunks_exact(19)
        .map(|c| [c[12], c[13], c[14]])
        .collect()
}

fn frame_names(out: &Path) -> Vec<String> {
    read_json(&out.join("cameras.json"))["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["image"].as_str().unwrap().to_string())
        .collect()
}

fn edit_manifest(model: &Path, edit: impl FnOnce(&mut Value)) {
    let p = model.join("manifest.json");
    let mut v = read_json(&p);
    edit(&mut v);
    std::fs::write(&p, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}

/// One good frame in `dir/input`, for the model and environment cases.
fn one_good_frame(dir: &Path) -> PathBuf {
    folder_with(dir, &[("0.png", png(frame_image(0)))])
}

// ---------------------------------------------------------------------------------------------
// Unreadable images: exit 2, the file and the problem named.

/// A one-frame sequence of `bytes` named `name`: exit 2 with the path and each needle.
fn bad_image(name: &str, bytes: Vec<u8>, needles: &[&str]) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let input = folder_with(dir.path(), &[(name, bytes)]);
    let run = reconstruct(&input, &dir.path().join("out"), &[]);
    let path = input.join(name).display().to_string();
    let mut all = vec![path.as_str()];
    all.extend_from_slice(needles);
    run.assert_fails(2, &all);
    assert!(
        !dir.path().join("out/run.json").exists(),
        "no run.json without a frame"
    );
    run
}

#[test]
fn zero_byte_file() {
    bad_image("0.png", Vec::new(), &["empty file (0 bytes)"]);
    bad_image("0.jpg", Vec::new(), &["empty file (0 bytes)"]);
}

#[test]
fn truncated_jpeg() {
    let full = jpeg(frame_image(0));
    bad_image(
        "0.jpg",
        full[..full.len() / 2].to_vec(),
        &["truncated JPEG"],
    );
}

#[test]
fn truncated_png() {
    let full = png(frame_image(0));
    let run = bad_image("0.png", full[..full.len() / 2].to_vec(), &["PNG"]);
    assert!(
        run.stderr.contains("truncated") || run.stderr.contains("corrupt"),
        "{}",
        run.describe()
    );
}

#[test]
fn text_file_named_jpg() {
    bad_image(
        "0.jpg",
        b"this is not an image\n".to_vec(),
        &["not a PNG or JPEG"],
    );
}

#[test]
fn bmp_and_gif_named_png_are_unsupported() {
    // A 2×2 24-bit BMP: file header, BITMAPINFOHEADER, two rows of 2 pixels padded to 8 bytes.
    let mut bmp = b"BM".to_vec();
    bmp.extend(70u32.to_le_bytes());
    bmp.extend([0; 4]);
    bmp.extend(54u32.to_le_bytes());
    for v in [40u32, 2, 2] {
        bmp.extend(v.to_le_bytes());
    }
    bmp.extend(1u16.to_le_bytes());
    bmp.extend(24u16.to_le_bytes());
    for v in [0u32, 16, 2835, 2835, 0, 0] {
        bmp.extend(v.to_le_bytes());
    }
    bmp.extend([0xFF; 16]);
    bad_image("0.png", bmp, &["unsupported image format bmp"]);
    // The classic 1×1 GIF89a.
    let gif = b"GIF89a\x01\x00\x01\x00\x80\x00\x00\x00\x00\x00\xff\xff\xff!\xf9\x04\x01\x00\x00\x00\x00,\x00\x00\x00\x00\x01\x00\x01\x00\x00\x02\x02D\x01\x00;";
    bad_image("0.png", gif.to_vec(), &["unsupported image format gif"]);
}

#[test]
fn decompression_bombs_are_refused_from_the_header() {
    // 100000×100000 RGB would be 30 GB; it must be refused before any pixel is allocated.
    let run = bad_image(
        "0.png",
        bomb_png(100_000, 100_000),
        &["100000x100000", "decompression-bomb"],
    );
    assert!(run.elapsed < Duration::from_secs(60), "{}", run.describe());
    // Just above the limit of 100 Mpx.
    bad_image(
        "0.png",
        bomb_png(12_000, 9_000),
        &["12000x9000", "exceeds the limit"],
    );
    // A JPEG whose SOF0 claims 65000×65000.
    let mut j = jpeg(frame_image(0));
    let sof = jpeg_segment(&j, 0xC0).expect("baseline JPEG has SOF0");
    j[sof + 5..sof + 7].copy_from_slice(&65000u16.to_be_bytes());
    j[sof + 7..sof + 9].copy_from_slice(&65000u16.to_be_bytes());
    bad_image("0.jpg", j, &["65000x65000", "decompression-bomb"]);
}

// ---------------------------------------------------------------------------------------------
// Odd but valid images: they must succeed.

/// Preprocessing accepts tiny images (upscaled, as upstream): 1×1 and 15×15 give 512×384 maps.
#[test]
fn tiny_images_are_upscaled() {
    let dir = tempfile::tempdir().unwrap();
    let input = folder_with(
        dir.path(),
        &[
            ("0.png", png(sized_image(1, 1))),
            ("1.png", png(sized_image(15, 15))),
        ],
    );
    let out = dir.path().join("out");
    reconstruct(&input, &out, &["--outputs", "cameras,depth"]).assert_ok();
    let cams = read_json(&out.join("cameras.json"));
    let frames = cams["frames"].as_array().unwrap();
    for (f, side) in frames.iter().zip([1, 15]) {
        assert_eq!(f["intrinsics"]["width"], side);
        assert_eq!(f["intrinsics"]["height"], side);
    }
    for i in 0..2 {
        assert_eq!(
            npy_shape(&out.join(format!("depth/{i:06}.npy"))),
            [MODEL_H, MODEL_W]
        );
    }
}

/// The RGB pattern of tests/fixtures/bad_inputs/make_cmyk.py.
fn cmyk_pattern() -> RgbImage {
    RgbImage::from_fn(32, 24, |x, y| {
        Rgb([(x * 8) as u8, (y * 10) as u8, ((x + y) * 4) as u8])
    })
}

/// 16-bit RGB, RGBA, grayscale, grayscale+alpha, 16-bit grayscale and CMYK all read; alpha is
/// dropped (not composited) and 16-bit RGB keeps its high byte, so those frames have exactly the
/// colours of the 8-bit RGB one.
#[test]
fn pixel_formats_convert_to_rgb() {
    let base = frame_image(0);
    let (w, h) = base.dimensions();
    let gray: ImageBuffer<Luma<u8>, Vec<u8>> =
        ImageBuffer::from_fn(w, h, |x, y| Luma([base.get_pixel(x, y).0[1]]));
    let alpha = |x: u32, y: u32| ((x * 7 + y * 3) % 256) as u8;
    let rgba: ImageBuffer<Rgba<u8>, Vec<u8>> = ImageBuffer::from_fn(w, h, |x, y| {
        let p = base.get_pixel(x, y).0;
        Rgba([p[0], p[1], p[2], alpha(x, y)])
    });
    let rgb16: ImageBuffer<Rgb<u16>, Vec<u16>> = ImageBuffer::from_fn(w, h, |x, y| {
        let p = base.get_pixel(x, y).0;
        Rgb(p.map(|v| (u16::from(v) << 8) | 0x5A))
    });
    let la: ImageBuffer<LumaA<u8>, Vec<u8>> =
        ImageBuffer::from_fn(w, h, |x, y| LumaA([gray.get_pixel(x, y).0[0], alpha(x, y)]));
    let l16: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_fn(w, h, |x, y| {
        Luma([u16::from(gray.get_pixel(x, y).0[0]) * 257])
    });
    let cmyk_path = common::repo().join("tests/fixtures/bad_inputs/cmyk.jpg");
    let cmyk = std::fs::read(&cmyk_path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (regenerate with tests/fixtures/bad_inputs/make_cmyk.py)",
            cmyk_path.display()
        )
    });
    let sof = jpeg_segment(&cmyk, 0xC0).expect("baseline SOF0 in cmyk.jpg");
    assert_eq!(cmyk[sof + 9], 4, "cmyk.jpg must have four components");

    let files = [
        ("0.png", png(base.clone())),
        (
            "1.png",
            encode(&DynamicImage::ImageRgba8(rgba), ImageFormat::Png),
        ),
        (
            "2.png",
            encode(&DynamicImage::ImageRgb16(rgb16), ImageFormat::Png),
        ),
        (
            "3.png",
            encode(&DynamicImage::ImageLuma8(gray), ImageFormat::Png),
        ),
        (
            "4.png",
            encode(&DynamicImage::ImageLumaA8(la), ImageFormat::Png),
        ),
        (
            "5.png",
            encode(&DynamicImage::ImageLuma16(l16), ImageFormat::Png),
        ),
        ("6.jpg", cmyk),
    ];
    let dir = tempfile::tempdir().unwrap();
    let input = folder_with(dir.path(), &files);
    let out = dir.path().join("out");
    // The per-frame cloud: every pixel of every frame, frame by frame (identical frames
    // would fuse).
    let all = ["--no-fuse", "--no-edge-filter", "--max-depth", "0"];
    reconstruct(
        &input,
        &out,
        &[&all[..], &["--outputs", "ply,cameras"]].concat(),
    )
    .assert_ok();
    assert_eq!(
        frame_names(&out),
        [
            "0.png", "1.png", "2.png", "3.png", "4.png", "5.png", "6.jpg"
        ]
    );
    let colours = ply_colours(&out.join("points.ply"));
    let n = MODEL_W * MODEL_H;
    assert_eq!(colours.len(), 7 * n, "every pixel of every frame kept");
    let frame = |i: usize| &colours[i * n..(i + 1) * n];
    assert!(frame(1) == frame(0), "RGBA: alpha dropped, colours kept");
    assert!(frame(2) == frame(0), "16-bit RGB: the high byte");
    assert!(frame(3) == frame(4), "gray and gray+alpha");
    assert!(
        frame(3).iter().all(|c| c[0] == c[1] && c[1] == c[2]),
        "gray is gray"
    );
    assert!(frame(3) != frame(0));
    // CMYK: close to the pattern it was made from (JPEG loss only; inverted or swapped channels
    // would be far off).
    let (want, _) = wint3r::preprocess::resize_crop(
        &cmyk_pattern(),
        Default::default(),
        Some((MODEL_W, MODEL_H)),
    )
    .expect("resize the pattern");
    let got = frame(6);
    let mut diff = 0u64;
    for (k, c) in got.iter().enumerate() {
        let (y, x) = (k / MODEL_W, k % MODEL_W);
        for ch in 0..3 {
            diff += u64::from(c[ch].abs_diff(want[[y, x, ch]]));
        }
    }
    let mean = diff as f64 / (3 * n) as f64;
    assert!(
        mean < 6.0,
        "CMYK frame differs from its pattern by {mean} on average"
    );
}

/// All eight EXIF orientations: each frame is its stored image turned as the tag says (checked
/// pixel for pixel through the point cloud's colours), and portrait ones have the swapped size.
#[test]
fn exif_orientations_are_applied() {
    let plain = jpeg(frame_image(0));
    let decoded = wint3r::preprocess::decode_rgb(&plain, Path::new("plain.jpg")).unwrap();
    let files: Vec<(String, Vec<u8>)> = (1..=8)
        .map(|o| (format!("{o}.jpg"), with_orientation(&plain, o)))
        .collect();
    let files: Vec<(&str, Vec<u8>)> = files.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    let dir = tempfile::tempdir().unwrap();
    let input = folder_with(dir.path(), &files);
    let out = dir.path().join("out");
    let args = [
        "--no-fuse",
        "--no-edge-filter",
        "--max-depth",
        "0",
        "--outputs",
        "ply,cameras",
    ];
    reconstruct(&input, &out, &args).assert_ok();
    let cams = read_json(&out.join("cameras.json"));
    let frames = cams["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 8);
    let colours = ply_colours(&out.join("points.ply"));
    let n = MODEL_W * MODEL_H;
    assert_eq!(colours.len(), 8 * n, "every pixel of every frame kept");
    for (i, f) in frames.iter().enumerate() {
        let o = i as u16 + 1;
        assert_eq!(f["image"], format!("{o}.jpg"));
        let size = (
            f["intrinsics"]["width"].as_u64(),
            f["intrinsics"]["height"].as_u64(),
        );
        let want_size = if o >= 5 {
            (Some(120), Some(160))
        } else {
            (Some(160), Some(120))
        };
        assert_eq!(
            size, want_size,
            "orientation {o}: original size after orientation"
        );
        // The sequence is landscape (frame 0); portrait frames are cropped/padded into it.
        let (want, _) = wint3r::preprocess::resize_crop(
            &orient(&decoded, o),
            Default::default(),
            Some((MODEL_W, MODEL_H)),
        )
        .unwrap();
        let got = &colours[i * n..(i + 1) * n];
        let mismatched = got
            .iter()
            .enumerate()
            .filter(|(k, c)| {
                let (y, x) = (k / MODEL_W, k % MODEL_W);
                (0..3).any(|ch| c[ch] != want[[y, x, ch]])
            })
            .count();
        assert_eq!(
            mismatched, 0,
            "orientation {o}: pixels differ from the turned image"
        );
    }
}

/// Different sizes and orientations in one sequence: every frame goes to the first frame's
/// bucket (512×288 for 200×120), and each frame's intrinsics map back to its own original size
/// through its own resize and crop.
#[test]
fn mixed_resolutions_use_the_first_frames_bucket() {
    let sizes = [
        (200u32, 120u32),
        (120, 160),
        (300, 100),
        (64, 64),
        (160, 120),
    ];
    let files: Vec<(String, Vec<u8>)> = sizes
        .iter()
        .enumerate()
        .map(|(i, &(w, h))| {
            let img = sized_image(w, h);
            if i % 2 == 1 {
                (format!("{i}.jpg"), jpeg(img))
            } else {
                (format!("{i}.png"), png(img))
            }
        })
        .collect();
    let files: Vec<(&str, Vec<u8>)> = files.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    let dir = tempfile::tempdir().unwrap();
    let input = folder_with(dir.path(), &files);
    let out = dir.path().join("out");
    reconstruct(&input, &out, &["--outputs", "cameras,depth"]).assert_ok();
    let (tw, th) = (512i64, 288i64);
    let cams = read_json(&out.join("cameras.json"));
    let frames = cams["frames"].as_array().unwrap();
    assert_eq!(frames.len(), sizes.len());
    for (i, (f, &(w, h))) in frames.iter().zip(&sizes).enumerate() {
        assert_eq!(
            npy_shape(&out.join(format!("depth/{i:06}.npy"))),
            [th as usize, tw as usize]
        );
        let m = &f["model_intrinsics"];
        assert_eq!(
            (m["width"].as_i64(), m["height"].as_i64()),
            (Some(tw), Some(th))
        );
        // Long edge to 512 (Python's round), then the centre crop of the target size.
        let s = f64::from(w.max(h));
        let rw = (f64::from(w) * 512.0 / s).round_ties_even() as i64;
        let rh = (f64::from(h) * 512.0 / s).round_ties_even() as i64;
        let (x0, y0) = (rw / 2 - tw / 2, rh / 2 - th / 2);
        let k = &f["intrinsics"];
        assert_eq!(
            (k["width"].as_u64(), k["height"].as_u64()),
            (Some(u64::from(w)), Some(u64::from(h)))
        );
        let fm = m["fx"].as_f64().unwrap();
        let close = |key: &str, want: f64| {
            let got = k[key].as_f64().unwrap();
            assert!(
                (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                "frame {i} ({w}x{h}) {key}: {got} vs {want}"
            );
        };
        close("fx", fm * f64::from(w) / rw as f64);
        close("fy", fm * f64::from(h) / rh as f64);
        close("cx", (tw / 2 + x0) as f64 * f64::from(w) / rw as f64);
        close("cy", (th / 2 + y0) as f64 * f64::from(h) / rh as f64);
    }
}

// ---------------------------------------------------------------------------------------------
// Inputs that are not sequences

#[test]
fn empty_folder() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("input");
    std::fs::create_dir(&input).unwrap();
    let run = reconstruct(&input, &dir.path().join("out"), &[]);
    run.assert_fails(2, &[&input.display().to_string(), "is empty"]);
    assert!(!dir.path().join("out").exists(), "nothing written");
}

#[test]
fn folder_without_images() {
    let dir = tempfile::tempdir().unwrap();
    let input = folder_with(
        dir.path(),
        &[("notes.txt", b"x".to_vec()), ("frame.bmp", b"BM".to_vec())],
    );
    let run = reconstruct(&input, &dir.path().join("out"), &[]);
    run.assert_fails(
        2,
        &[&input.display().to_string(), "no .jpg, .jpeg or .png files"],
    );
}

#[test]
fn missing_input_path() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("absent");
    let run = reconstruct(&input, &dir.path().join("out"), &[]);
    run.assert_fails(2, &[&input.display().to_string(), "no such file or folder"]);
}

/// A list file naming a file that does not exist: bad input, named.
#[test]
fn list_naming_a_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    let input = one_good_frame(dir.path());
    let list = dir.path().join("frames.txt");
    std::fs::write(&list, "input/0.png\ninput/missing.png\n").unwrap();
    let run = reconstruct(&list, &dir.path().join("out"), &[]);
    run.assert_fails(
        2,
        &[
            &input.join("missing.png").display().to_string(),
            "No such file",
        ],
    );
}

/// A list naming a FIFO: reading it would block forever; it must be refused, not hang.
#[test]
fn list_naming_a_fifo_does_not_hang() {
    let dir = tempfile::tempdir().unwrap();
    one_good_frame(dir.path());
    let fifo = dir.path().join("input/pipe.png");
    let made = Command::new("mkfifo").arg(&fifo).status().expect("mkfifo");
    assert!(made.success());
    let list = dir.path().join("frames.txt");
    std::fs::write(&list, "input/0.png\ninput/pipe.png\n").unwrap();
    let run = reconstruct(&list, &dir.path().join("out"), &[]);
    run.assert_fails(2, &[&fifo.display().to_string(), "not a regular file"]);
    // In a folder it is a bad frame too: listed, refused unopened, skipped on request.
    let input = dir.path().join("input");
    reconstruct(&input, &dir.path().join("out2"), &[])
        .assert_fails(2, &[&fifo.display().to_string(), "not a regular file"]);
    let out = dir.path().join("out3");
    let run = reconstruct(
        &input,
        &out,
        &["--outputs", "cameras,run", "--on-bad-frame", "skip"],
    );
    run.assert_ok();
    assert_eq!(frame_names(&out), ["0.png"]);
    assert_eq!(
        read_json(&out.join("run.json"))["skipped_frames"][0]["index"],
        1
    );
}

/// `wint3r` alone (no subcommand, no --version) is a usage error, as before --version became ours.
#[test]
fn no_subcommand_is_a_usage_error() {
    let run = wint3r(Vec::<OsString>::new());
    run.assert_fails(2, &["a subcommand is required", "Usage: wint3r"]);
}

/// A dangling symlink named like an image in a folder is a bad frame, not a silently shorter
/// sequence: the default stops there naming it; `skip` records it at its place.
#[test]
fn dangling_symlink_in_a_folder_is_a_bad_frame() {
    let dir = tempfile::tempdir().unwrap();
    let input = folder_with(
        dir.path(),
        &[
            ("001.png", png(frame_image(1))),
            ("003.png", png(frame_image(3))),
        ],
    );
    let link = input.join("002.png");
    std::os::unix::fs::symlink(dir.path().join("nowhere.png"), &link).unwrap();
    let out = dir.path().join("out");
    let run = reconstruct(&input, &out, &["--outputs", "cameras,run"]);
    run.assert_fails(2, &[&link.display().to_string(), "No such file"]);
    assert_eq!(
        frame_names(&out),
        ["001.png"],
        "the frame before it is kept"
    );
    assert_eq!(read_json(&out.join("run.json"))["complete"], false);

    let out = dir.path().join("out2");
    let run = reconstruct(
        &input,
        &out,
        &["--outputs", "cameras,run", "--on-bad-frame", "skip"],
    );
    run.assert_ok();
    assert!(run.stdout.contains("(1 skipped)"), "{}", run.stdout);
    assert_eq!(frame_names(&out), ["001.png", "003.png"]);
    let skipped = &read_json(&out.join("run.json"))["skipped_frames"];
    assert_eq!(skipped[0]["index"], 1, "{skipped}");
    assert_eq!(skipped[0]["name"], link.display().to_string());
}

/// A folder named like an image is left out, and stderr says so even with --quiet.
#[test]
fn folder_named_like_an_image_is_left_out_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let input = one_good_frame(dir.path());
    let odd = input.join("x.jpg");
    std::fs::create_dir(&odd).unwrap();
    let out = dir.path().join("out");
    let run = reconstruct(&input, &out, &["--outputs", "cameras"]);
    run.assert_ok();
    assert_eq!(frame_names(&out), ["0.png"]);
    assert!(
        run.stderr.contains(&format!(
            "warning: {}: a folder, not an image",
            odd.display()
        )),
        "{}",
        run.stderr
    );
}

/// Globs with wildcards in folders and `[...]`, through the CLI.
#[test]
fn glob_with_wildcard_folders_and_classes() {
    let dir = tempfile::tempdir().unwrap();
    for (sub, name, seed) in [("a", "1.png", 1), ("a", "2.png", 2), ("b", "1.png", 3)] {
        let d = dir.path().join("takes").join(sub);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join(name), png(frame_image(seed))).unwrap();
    }
    let out = dir.path().join("out");
    let pattern = dir.path().join("takes/[ab]/*.png");
    let run = reconstruct(&pattern, &out, &["--outputs", "cameras"]);
    run.assert_ok();
    assert!(run.stdout.starts_with("3 frames, "), "{}", run.stdout);
    let bad = dir.path().join("takes/[a/*.png");
    reconstruct(&bad, &dir.path().join("out2"), &[]).assert_fails(2, &["not a valid glob"]);
}

/// Non-UTF-8 file names are read; outputs name them lossily (U+FFFD), and errors name them too.
#[test]
fn non_utf8_file_names() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("input");
    std::fs::create_dir(&input).unwrap();
    let name = std::ffi::OsStr::from_bytes(b"fr\xffme.png");
    std::fs::write(input.join(name), png(frame_image(0))).unwrap();
    let out = dir.path().join("out");
    reconstruct(&input, &out, &["--outputs", "cameras,colmap"]).assert_ok();
    assert_eq!(frame_names(&out), ["fr\u{FFFD}me.png"]);
    // images.bin: the name after the image's camera id (u32 1), ending in a NUL.
    let images = std::fs::read(out.join("colmap/sparse/0/images.bin")).unwrap();
    let want = [&1u32.to_le_bytes()[..], "fr\u{FFFD}me.png\0".as_bytes()].concat();
    assert!(images.windows(want.len()).any(|w| w == want), "{images:?}");

    let bad = dir.path().join("bad");
    std::fs::create_dir(&bad).unwrap();
    std::fs::write(bad.join(name), b"").unwrap();
    let run = reconstruct(&bad, &dir.path().join("out2"), &[]);
    run.assert_fails(2, &["fr\u{FFFD}me.png", "empty file"]);
}

// ---------------------------------------------------------------------------------------------
// Bad frames in the middle

/// `--on-bad-frame skip`: exit 0, the frame listed in run.json, the others written.
#[test]
fn skip_leaves_out_a_bad_frame_and_records_it() {
    let dir = tempfile::tempdir().unwrap();
    let files: Vec<(&str, Vec<u8>)> = vec![
        ("0.png", png(frame_image(0))),
        ("1.png", png(frame_image(1))),
        ("2.png", Vec::new()),
        ("3.png", png(frame_image(3))),
        ("4.png", png(frame_image(4))),
    ];
    let input = folder_with(dir.path(), &files);
    let out = dir.path().join("out");
    let run = reconstruct(
        &input,
        &out,
        &["--on-bad-frame", "skip", "--outputs", "cameras,depth,run"],
    );
    run.assert_ok();
    assert!(run.stdout.starts_with("4 frames, "), "{}", run.stdout);
    assert!(run.stdout.contains("(1 skipped)"), "{}", run.stdout);
    let r = read_json(&out.join("run.json"));
    assert_eq!(r["complete"], true);
    assert_eq!(r["frames"], 4);
    let skipped = r["skipped_frames"].as_array().unwrap();
    assert_eq!(skipped.len(), 1, "{skipped:?}");
    assert_eq!(skipped[0]["index"], 2);
    assert_eq!(
        skipped[0]["name"],
        input.join("2.png").display().to_string()
    );
    assert!(
        skipped[0]["reason"]
            .as_str()
            .unwrap()
            .contains("empty file"),
        "{skipped:?}"
    );
    assert_eq!(frame_names(&out), ["0.png", "1.png", "3.png", "4.png"]);
    for i in 0..4 {
        assert_eq!(
            npy_shape(&out.join(format!("depth/{i:06}.npy"))),
            [MODEL_H, MODEL_W]
        );
    }
    assert!(!out.join("depth/000004.npy").exists());
}

/// `--on-bad-frame skip` with no readable frame at all: exit 2, saying why.
#[test]
fn skip_with_every_frame_bad() {
    let dir = tempfile::tempdir().unwrap();
    let input = folder_with(
        dir.path(),
        &[("0.png", Vec::new()), ("1.jpg", b"text".to_vec())],
    );
    let run = reconstruct(&input, &dir.path().join("out"), &["--on-bad-frame", "skip"]);
    run.assert_fails(
        2,
        &["no frame could be read", "2 skipped", "0.png", "empty file"],
    );
}

/// The default (`fail`): a bad frame stops the run with exit 2 naming it; every frame before it
/// is flushed as the end of the sequence and written (the same files as a run on just those
/// frames), and run.json says `"complete": false`.
#[test]
fn fail_stops_at_a_bad_frame_and_keeps_finished_ones() {
    let dir = tempfile::tempdir().unwrap();
    let truncated = {
        let j = jpeg(frame_image(4));
        j[..j.len() / 2].to_vec()
    };
    let files: Vec<(&str, Vec<u8>)> = vec![
        ("0.png", png(frame_image(0))),
        ("1.png", png(frame_image(1))),
        ("2.png", png(frame_image(2))),
        ("3.png", png(frame_image(3))),
        ("4.jpg", truncated),
        ("5.png", png(frame_image(5))),
    ];
    let input = folder_with(dir.path(), &files);
    let out = dir.path().join("out");
    let run = reconstruct(&input, &out, &["--no-edge-filter", "--max-depth", "0"]);
    run.assert_fails(
        2,
        &[&input.join("4.jpg").display().to_string(), "truncated JPEG"],
    );
    let r = read_json(&out.join("run.json"));
    assert_eq!(r["complete"], false);
    assert_eq!(r["frames"], 4);
    assert_eq!(frame_names(&out), ["0.png", "1.png", "2.png", "3.png"]);
    let tum = std::fs::read_to_string(out.join("trajectory.tum")).unwrap();
    assert_eq!(tum.lines().count(), 5, "{tum}");
    // Exactly what a run on the frames before the bad one gives.
    let prefix = folder_with(&dir.path().join("prefix"), &files[..4]);
    let prefix_out = dir.path().join("prefix_out");
    reconstruct(
        &prefix,
        &prefix_out,
        &["--no-edge-filter", "--max-depth", "0"],
    )
    .assert_ok();
    for f in [
        "trajectory.tum",
        "cameras.json",
        "depth/000003.npy",
        "points.ply",
    ] {
        assert_eq!(
            std::fs::read(out.join(f)).unwrap(),
            std::fs::read(prefix_out.join(f)).unwrap(),
            "{f} differs from the run on frames 0-3"
        );
    }
    let want = full_layout(4);
    for i in 0..4 {
        assert_eq!(
            npy_shape(&out.join(format!("conf/{i:06}.npy"))),
            [MODEL_H, MODEL_W]
        );
    }
    assert_eq!(
        tree(&out),
        want,
        "the finished frames' files, no temp files"
    );
    assert_eq!(
        ply_colours(&out.join("points.ply")).len(),
        4 * MODEL_W * MODEL_H
    );
    // points3D.bin starts with its count of points (u64).
    let points3d = std::fs::read(out.join("colmap/sparse/0/points3D.bin")).unwrap();
    let count = u64::from_le_bytes(points3d[..8].try_into().unwrap());
    assert_eq!(count, (4 * MODEL_W * MODEL_H) as u64);
}

// ---------------------------------------------------------------------------------------------
// Bad arguments

#[test]
fn bad_arguments_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let input = one_good_frame(dir.path());
    let out = dir.path().join("out");
    reconstruct(&input, &out, &["--stride", "0"]).assert_fails(2, &["--stride must be at least 1"]);
    reconstruct(&input, &out, &["--max-frames", "0"])
        .assert_fails(2, &["--max-frames must be at least 1"]);
    reconstruct(&input, &out, &["--outputs", "ply,nope"]).assert_fails(2, &["nope", "--outputs"]);
    reconstruct(&input, &out, &["--threads", "many"]).assert_fails(2, &["many", "--threads"]);
    reconstruct(&input, &out, &["--on-bad-frame", "ignore"]).assert_fails(2, &["ignore"]);
    for (flag, value) in [
        ("--conf-threshold", "nan"),
        ("--conf-threshold", "-1"),
        ("--conf-threshold", "inf"),
        ("--max-depth", "NaN"),
        ("--max-depth", "-5"),
    ] {
        let needle = format!("{value} must be a finite number >= 0");
        let arg = format!("{flag}={value}"); // `-1` alone would read as a flag
        reconstruct(&input, &out, &[&arg]).assert_fails(2, &[flag, &needle]);
    }
    reconstruct(&input, &out, &["--conf-threshold", "high"]).assert_fails(2, &["not a number"]);
    let run = wint3r([OsString::from("reconstruct"), input.clone().into()]);
    run.assert_fails(2, &["--models"]);
    assert!(!out.exists(), "nothing written for bad arguments");
}

// ---------------------------------------------------------------------------------------------
// Bad models: exit 1, naming the file or graph; nothing written.

fn bad_model(model: &Path, dir: &Path, extra: &[&str], needles: &[&str]) {
    let input = one_good_frame(dir);
    let out = dir.join("out");
    reconstruct_with(&input, model, &out, extra).assert_fails(1, needles);
    assert!(!out.exists(), "a model failure must come before any output");
}

#[test]
fn missing_graph_file() {
    let dir = tempfile::tempdir().unwrap();
    let model = common::tiny_copy(dir.path());
    std::fs::remove_file(model.join("encoder.onnx")).unwrap();
    let path = model.join("encoder.onnx").display().to_string();
    bad_model(
        &model,
        dir.path(),
        &[],
        &["graphs.encoder", &path, "is missing"],
    );
    bad_model(
        &model,
        dir.path(),
        &["--skip-hash-check"],
        &["graph `encoder`", &path, "missing"],
    );
}

#[test]
fn corrupt_graph_file() {
    let dir = tempfile::tempdir().unwrap();
    let model = common::tiny_copy(dir.path());
    let garbage: Vec<u8> = (0..5000u32)
        .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
        .collect();
    std::fs::write(model.join("point_head.onnx"), garbage).unwrap();
    // The hash check fires first…
    bad_model(
        &model,
        dir.path(),
        &[],
        &["graphs.point_head.sha256", "point_head.onnx"],
    );
    // …and without it, ONNX Runtime's refusal names the graph.
    bad_model(
        &model,
        dir.path(),
        &["--skip-hash-check"],
        &["point_head", "ONNX Runtime refused"],
    );
}

#[test]
fn graph_hash_does_not_match_the_manifest() {
    let dir = tempfile::tempdir().unwrap();
    let model = common::tiny_copy(dir.path());
    edit_manifest(&model, |m| {
        m["graphs"]["decoder_step"]["sha256"] = Value::from("0".repeat(64));
    });
    bad_model(
        &model,
        dir.path(),
        &[],
        &["graphs.decoder_step.sha256", &"0".repeat(64)],
    );
}

/// A graph swapped for another one: the hash check catches it, and without it the contract
/// check of the session's inputs and outputs does.
#[test]
fn swapped_graph() {
    let dir = tempfile::tempdir().unwrap();
    let model = common::tiny_copy(dir.path());
    std::fs::copy(model.join("encoder.onnx"), model.join("camera_head.onnx")).unwrap();
    bad_model(&model, dir.path(), &[], &["graphs.camera_head.sha256"]);
    bad_model(
        &model,
        dir.path(),
        &["--skip-hash-check"],
        &["graph `camera_head`", "contract"],
    );
}

/// Any version but 2 is refused; version 1 (the camera head's old slot-major cache) and unknown
/// ones say to re-export the model directory.
#[test]
fn unknown_schema_version() {
    for version in [1u64, 7] {
        let dir = tempfile::tempdir().unwrap();
        let model = common::tiny_copy(dir.path());
        edit_manifest(&model, |m| m["schema_version"] = Value::from(version));
        let path = model.join("manifest.json").display().to_string();
        bad_model(
            &model,
            dir.path(),
            &[],
            &[
                &path,
                "schema_version",
                "expected 2",
                "re-export the model directory",
                &format!("found {version}"),
            ],
        );
    }
}

#[test]
fn inconsistent_manifest_dims() {
    let dir = tempfile::tempdir().unwrap();
    let model = common::tiny_copy(dir.path());
    edit_manifest(&model, |m| m["config"]["dec_dim"] = Value::from(32));
    let path = model.join("manifest.json").display().to_string();
    bad_model(
        &model,
        dir.path(),
        &[],
        &[&path, "decoder_step.state.shape", "[64,32]"],
    );
}

#[test]
fn manifest_not_json_and_missing() {
    let dir = tempfile::tempdir().unwrap();
    let model = common::tiny_copy(dir.path());
    std::fs::write(model.join("manifest.json"), "{ not json").unwrap();
    let path = model.join("manifest.json").display().to_string();
    bad_model(&model, dir.path(), &[], &[&path, "JSON"]);
    let run = common::cli::info(&model);
    run.assert_fails(1, &[&path, "JSON"]);
    std::fs::remove_file(model.join("manifest.json")).unwrap();
    bad_model(&model, dir.path(), &[], &[&path, "No such file"]);
    let absent = dir.path().join("no-model");
    bad_model(
        &absent,
        dir.path(),
        &[],
        &[&absent.display().to_string(), "not a directory"],
    );
}

/// A model whose graphs return NaN (here: a NaN in the carried initial state, which the real
/// decoder step spreads through its outputs) fails the run, exit 1, naming the graph, the
/// output, the window and its frames; it does not exit 0 with an empty point cloud.
#[test]
fn graphs_returning_nan_fail_the_run_naming_the_graph() {
    let dir = tempfile::tempdir().unwrap();
    let model = common::tiny_copy(dir.path());
    let state = model.join("initial_state.npy");
    let mut bytes = std::fs::read(&state).unwrap();
    assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00", "a version-1 .npy");
    let data = 10 + usize::from(u16::from_le_bytes([bytes[8], bytes[9]]));
    bytes[data..data + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&state, bytes).unwrap();
    let input = folder_with(
        dir.path(),
        &[
            ("0.png", png(frame_image(0))),
            ("1.png", png(frame_image(1))),
        ],
    );
    let out = dir.path().join("out");
    let run = reconstruct_with(&input, &model, &out, &["--skip-hash-check"]);
    run.assert_fails(
        1,
        &[
            "graph `decoder_step`",
            "window 0 (frames 0, 1)",
            "NaN or infinite",
        ],
    );
    let report = read_json(&out.join("run.json"));
    assert_eq!(report["complete"], false);
    assert_eq!(report["frames"], 0);
}

// ---------------------------------------------------------------------------------------------
// Bad environments

#[test]
fn missing_onnx_runtime_library() {
    let dir = tempfile::tempdir().unwrap();
    bad_model(
        &common::tiny_dir(),
        dir.path(),
        &["--ort-lib", "/nonexistent/libonnxruntime.so"],
        &["/nonexistent/libonnxruntime.so", "does not exist"],
    );
}

#[test]
fn wrong_file_as_onnx_runtime_library() {
    let dir = tempfile::tempdir().unwrap();
    let text = dir.path().join("libonnxruntime.so");
    std::fs::write(&text, "not a shared library\n").unwrap();
    let text = text.display().to_string();
    bad_model(
        &common::tiny_dir(),
        dir.path(),
        &["--ort-lib", &text],
        &[&text, "cannot load"],
    );
    // A real shared library that is not ONNX Runtime.
    let libc = [
        "/lib/x86_64-linux-gnu/libc.so.6",
        "/usr/lib/x86_64-linux-gnu/libc.so.6",
        "/lib/aarch64-linux-gnu/libc.so.6",
        "/usr/lib/aarch64-linux-gnu/libc.so.6",
        "/lib64/libc.so.6",
        "/usr/lib64/libc.so.6",
        "/usr/lib/libc.so.6",
    ]
    .into_iter()
    .find(|p| Path::new(p).is_file())
    .expect("no libc.so.6 found to use as a wrong library");
    bad_model(
        &common::tiny_dir(),
        dir.path(),
        &["--ort-lib", libc],
        &[libc, "OrtGetApiBase"],
    );
}

/// An output directory that cannot be made (its parent is a regular file; tests run as root,
/// so permissions would not stop the write): a bad argument (exit 2) naming the file, nothing
/// left behind.
#[test]
fn unwritable_output_directory() {
    let dir = tempfile::tempdir().unwrap();
    let input = one_good_frame(dir.path());
    let file = dir.path().join("plain-file");
    std::fs::write(&file, "x").unwrap();
    let out = file.join("out");
    let is_a_file = format!("{} is a file, not a folder", file.display());
    reconstruct(&input, &out, &[]).assert_fails(2, &[&out.display().to_string(), &is_a_file]);
    // --out naming the regular file itself.
    let run = reconstruct(&input, &file, &[]);
    run.assert_fails(2, &[&format!("{}: a file, not a folder", file.display())]);
    assert_eq!(
        std::fs::read_to_string(&file).unwrap(),
        "x",
        "the file is untouched"
    );
}
