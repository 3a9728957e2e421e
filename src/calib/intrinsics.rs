//! Known intrinsics (`reconstruct --intrinsics`): the camera the user already has, in pixels of
//! the original images, read from `fx,fy,cx,cy`, a COLMAP `cameras.txt` or `cameras.bin`, a 3×3
//! matrix, or one line per frame; checked, then mapped through each frame's resize and crop to
//! model pixels.
//!
//! Every value is in the convention of the outputs (cameras.json, COLMAP): the image spans
//! `[0, W] × [0, H]` and the centre of pixel (0, 0) is (0.5, 0.5). An OpenCV matrix whose pixel
//! centres are the integers (cx = (W − 1) / 2 for a centred camera) is half a pixel off: add 0.5
//! to cx and cy.

use std::path::Path;

use ndarray::{Array3, ArrayView3};

use crate::engine::frame::CropGeometry;
use crate::writers::Intrinsics;
use crate::{Error, Result};

/// A pinhole camera in original-image pixels.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Pinhole {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// What `--intrinsics` gave.
#[derive(Clone, Debug, PartialEq)]
pub enum KnownIntrinsics {
    /// One camera for the whole sequence; `size` is the image size it is for, where the
    /// source says (COLMAP's WIDTH HEIGHT).
    Sequence {
        k: Pinhole,
        size: Option<(u32, u32)>,
        from: String,
    },
    /// One camera per frame: by position in the frames read, or by image name where every
    /// line starts with one.
    PerFrame {
        rows: Vec<(Option<String>, Pinhole)>,
        from: String,
    },
}

/// COLMAP camera models whose parameters start with the pinhole ones, and how many
/// parameters they have: (name, params, focal count). Distortion must be zero to be used.
const COLMAP_MODELS: [(&str, usize, usize); 6] = [
    ("SIMPLE_PINHOLE", 3, 1),
    ("PINHOLE", 4, 2),
    ("SIMPLE_RADIAL", 4, 1),
    ("RADIAL", 5, 1),
    ("OPENCV", 8, 2),
    ("FULL_OPENCV", 12, 2),
];

impl KnownIntrinsics {
    /// `--intrinsics VALUE`: four comma-separated numbers, else a file.
    pub fn parse(value: &str) -> Result<KnownIntrinsics> {
        let looks_inline = value.contains(',') && !Path::new(value).exists();
        if looks_inline {
            let what = format!("--intrinsics {value}");
            let v = numbers(value).map_err(|e| Error::Invalid(format!("{what}: {e}")))?;
            if v.len() != 4 {
                return Err(Error::Invalid(format!(
                    "{what}: {} numbers, expected fx,fy,cx,cy (or a file)",
                    v.len()
                )));
            }
            let k = pinhole(&v).map_err(|e| Error::Invalid(format!("{what}: {e}")))?;
            return Ok(KnownIntrinsics::Sequence {
                k,
                size: None,
                from: "fx,fy,cx,cy".into(),
            });
        }
        KnownIntrinsics::read(Path::new(value))
    }

    /// Reads a COLMAP cameras.txt or cameras.bin (by its extension), a 3×3 matrix, or lines
    /// `[name] fx fy cx cy` (or `[name]` and nine numbers, a row-major 3×3) per frame; `#`
    /// starts a comment.
    pub fn read(path: &Path) -> Result<KnownIntrinsics> {
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("bin"))
        {
            let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
            let words = colmap_binary(&bytes).map_err(|r| {
                Error::Invalid(format!(
                    "--intrinsics {} (COLMAP cameras.bin): {r}",
                    path.display()
                ))
            })?;
            let lines = [(1, words.iter().map(String::as_str).collect())];
            return colmap(path, ColmapFile::Binary, &lines, path.display().to_string());
        }
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let bad = |line: usize, r: String| {
            Error::Invalid(format!("--intrinsics {}: line {line}: {r}", path.display()))
        };
        let lines: Vec<(usize, Vec<&str>)> = text
            .lines()
            .enumerate()
            .map(|(n, l)| (n + 1, l.split('#').next().unwrap_or_default()))
            .map(|(n, l)| {
                let words = l
                    .split(|c: char| c.is_whitespace() || c == ',')
                    .filter(|w| !w.is_empty())
                    .collect::<Vec<_>>();
                (n, words)
            })
            .filter(|(_, w)| !w.is_empty())
            .collect();
        if lines.is_empty() {
            return Err(Error::Invalid(format!(
                "--intrinsics {}: no camera in the file",
                path.display()
            )));
        }
        let from = path.display().to_string();
        let is_colmap = lines[0].1.get(1).is_some_and(|w| {
            w.chars().next().is_some_and(|c| c.is_ascii_alphabetic())
                && w.contains(char::is_uppercase)
        }) && lines[0].1[0].parse::<u64>().is_ok();
        if is_colmap {
            return colmap(path, ColmapFile::Text, &lines, from);
        }
        // A 3×3 matrix: three lines of three numbers.
        if lines.len() == 3 && lines.iter().all(|(_, w)| w.len() == 3) {
            let mut m = Vec::with_capacity(9);
            for (n, w) in &lines {
                m.extend(numbers_of(w).map_err(|e| bad(*n, e))?);
            }
            let k = from_matrix(&m).map_err(|e| bad(1, e))?;
            return Ok(KnownIntrinsics::Sequence {
                k,
                size: None,
                from,
            });
        }
        let named = lines.iter().all(|(_, w)| w[0].parse::<f64>().is_err());
        let mut rows = Vec::with_capacity(lines.len());
        for (n, w) in &lines {
            let (name, nums) = if named {
                (Some(w[0].to_string()), &w[1..])
            } else {
                (None, &w[..])
            };
            let v = numbers_of(nums).map_err(|e| bad(*n, e))?;
            let k = match v.len() {
                4 => pinhole(&v),
                9 => from_matrix(&v),
                k => Err(format!(
                    "{k} numbers, expected fx fy cx cy (4) or a row-major 3×3 matrix (9){}",
                    if named { " after the image name" } else { "" }
                )),
            }
            .map_err(|e| bad(*n, e))?;
            if let Some(name) = &name
                && rows
                    .iter()
                    .any(|(o, _): &(Option<String>, _)| o.as_ref() == Some(name))
            {
                return Err(bad(*n, format!("image {name:?} appears twice")));
            }
            rows.push((name, k));
        }
        if rows.len() == 1 && rows[0].0.is_none() {
            return Ok(KnownIntrinsics::Sequence {
                k: rows[0].1,
                size: None,
                from,
            });
        }
        Ok(KnownIntrinsics::PerFrame { rows, from })
    }

    /// Refuses a per-frame list whose length is not `frames` (lines matched by position).
    pub fn check_count(&self, frames: usize) -> Result<()> {
        if let KnownIntrinsics::PerFrame { rows, from } = self
            && rows[0].0.is_none()
            && rows.len() != frames
        {
            return Err(Error::Invalid(format!(
                "--intrinsics {from}: {} cameras for {frames} frames (one line per frame read, \
                 after --every and --max-frames; or start each line with its image's name)",
                rows.len()
            )));
        }
        Ok(())
    }

    /// The camera of the frame at `position` among those read, named `name`, whose original
    /// image is `size` (W, H); refused when it does not fit that image.
    pub fn for_frame(&self, position: usize, name: &str, size: (u32, u32)) -> Result<Pinhole> {
        let (k, from) = match self {
            KnownIntrinsics::Sequence { k, size: at, from } => {
                if let Some((w, h)) = *at
                    && (w, h) != size
                {
                    return Err(Error::Invalid(format!(
                        "--intrinsics {from}: the camera is for {w}×{h} images, frame {position} \
                         ({name}) is {}×{}",
                        size.0, size.1
                    )));
                }
                (*k, from)
            }
            KnownIntrinsics::PerFrame { rows, from } => {
                let found = if rows[0].0.is_some() {
                    rows.iter().find(|(n, _)| n.as_deref() == Some(name))
                } else {
                    rows.get(position)
                };
                let Some((_, k)) = found else {
                    let why = if rows[0].0.is_some() {
                        format!("no line for image {name:?}")
                    } else {
                        format!(
                            "{} cameras, and frame {position} ({name}) is one more",
                            rows.len()
                        )
                    };
                    return Err(Error::Invalid(format!("--intrinsics {from}: {why}")));
                };
                (*k, from)
            }
        };
        check_principal_point(&k, size).map_err(|e| {
            Error::Invalid(format!(
                "--intrinsics {from}: frame {position} ({name}): {e}"
            ))
        })?;
        Ok(k)
    }

    /// Where the values came from, for run.json.
    pub fn describe(&self) -> String {
        match self {
            KnownIntrinsics::Sequence { from, .. } => format!("one camera ({from})"),
            KnownIntrinsics::PerFrame { rows, from } => {
                format!("{} cameras, one per frame ({from})", rows.len())
            }
        }
    }
}

/// A principal point more than half the image outside it is refused: no lens puts it there,
/// a swapped value or another resolution's camera does.
fn check_principal_point(k: &Pinhole, (w, h): (u32, u32)) -> std::result::Result<(), String> {
    let (w, h) = (f64::from(w), f64::from(h));
    let inside = |c: f64, n: f64| c >= -0.5 * n && c <= 1.5 * n;
    if !(inside(k.cx, w) && inside(k.cy, h)) {
        return Err(format!(
            "principal point ({}, {}) is far outside the {w}×{h} image",
            k.cx, k.cy
        ));
    }
    Ok(())
}

fn numbers(s: &str) -> std::result::Result<Vec<f64>, String> {
    let words: Vec<&str> = s
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|w| !w.is_empty())
        .collect();
    numbers_of(&words)
}

fn numbers_of(words: &[&str]) -> std::result::Result<Vec<f64>, String> {
    words
        .iter()
        .map(|w| {
            w.parse::<f64>()
                .map_err(|_| format!("{w:?} is not a number"))
        })
        .collect()
}

/// fx, fy, cx, cy, checked.
fn pinhole(v: &[f64]) -> std::result::Result<Pinhole, String> {
    let names = ["fx", "fy", "cx", "cy"];
    for (n, x) in names.iter().zip(v) {
        if !x.is_finite() {
            return Err(format!("{n} = {x} is not finite"));
        }
    }
    for (n, x) in names.iter().zip(v).take(2) {
        if *x <= 0.0 {
            return Err(format!("focal {n} = {x} must be above 0"));
        }
    }
    Ok(Pinhole {
        fx: v[0],
        fy: v[1],
        cx: v[2],
        cy: v[3],
    })
}

/// A row-major `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
fn from_matrix(m: &[f64]) -> std::result::Result<Pinhole, String> {
    if let Some(x) = m.iter().find(|x| !x.is_finite()) {
        return Err(format!("matrix entry {x} is not finite"));
    }
    let zero_at = [1, 3, 6, 7];
    if zero_at.iter().any(|&i| m[i] != 0.0) || m[8] != 1.0 {
        return Err(format!(
            "not a pinhole matrix [[fx 0 cx] [0 fy cy] [0 0 1]] (no skew): {m:?}"
        ));
    }
    pinhole(&[m[0], m[4], m[2], m[5]])
}

/// Which of COLMAP's camera files [`colmap`] reads: its errors name the file and the line,
/// or the camera in a binary one.
#[derive(Clone, Copy)]
enum ColmapFile {
    Text,
    Binary,
}

/// COLMAP's camera model ids (its `CameraModelId`) up to FULL_OPENCV, by name; the later ones
/// are fisheye and other models the outputs cannot hold.
const COLMAP_MODEL_IDS: [&str; 7] = [
    "SIMPLE_PINHOLE",
    "PINHOLE",
    "SIMPLE_RADIAL",
    "RADIAL",
    "OPENCV",
    "OPENCV_FISHEYE",
    "FULL_OPENCV",
];

/// A cameras.bin (COLMAP's binary cameras: the count u64, then per camera its id u32, model
/// id i32, width and height u64 and its parameters f64, little-endian) as the words of
/// a cameras.txt line, so that both are checked alike by [`colmap`]; a file of other than one
/// camera is refused here.
fn colmap_binary(bytes: &[u8]) -> std::result::Result<Vec<String>, String> {
    let mut at = 0;
    match u64::from_le_bytes(take(bytes, &mut at, "the camera count")?) {
        1 => {}
        0 => return Err("no camera in the file".into()),
        n => {
            return Err(format!(
                "{n} cameras; give one for the sequence (the images' cameras in images.bin are \
                 not read) or a text file of one line per frame"
            ));
        }
    }
    let id = u32::from_le_bytes(take(bytes, &mut at, "camera 1")?);
    let model = i32::from_le_bytes(take(bytes, &mut at, "camera 1")?);
    let (width, height) = (
        u64::from_le_bytes(take(bytes, &mut at, "camera 1")?),
        u64::from_le_bytes(take(bytes, &mut at, "camera 1")?),
    );
    let name = usize::try_from(model)
        .ok()
        .and_then(|m| COLMAP_MODEL_IDS.get(m))
        .copied()
        .unwrap_or("(a fisheye or other model)");
    let mut words = vec![
        id.to_string(),
        name.to_string(),
        width.to_string(),
        height.to_string(),
    ];
    // An unknown model's parameters cannot be counted: `colmap` names it and refuses it.
    if let Some(&(_, params, _)) = COLMAP_MODELS.iter().find(|m| m.0 == name) {
        for _ in 0..params {
            // Display's digits read back as the same f64.
            let v = f64::from_le_bytes(take(bytes, &mut at, "camera 1's parameters")?);
            words.push(v.to_string());
        }
        if at != bytes.len() {
            return Err(format!("{} bytes after its one camera", bytes.len() - at));
        }
    }
    Ok(words)
}

/// The `N` bytes of `bytes` at `*at`, which moves past them; else what the file ends inside.
fn take<const N: usize>(
    bytes: &[u8],
    at: &mut usize,
    what: &str,
) -> std::result::Result<[u8; N], String> {
    let got = bytes.get(*at..*at + N).ok_or_else(|| {
        format!(
            "the file ends inside {what} (at byte {at} of {})",
            bytes.len()
        )
    })?;
    *at += N;
    Ok(got.try_into().expect("N bytes"))
}

fn colmap(
    path: &Path,
    file: ColmapFile,
    lines: &[(usize, Vec<&str>)],
    from: String,
) -> Result<KnownIntrinsics> {
    let (name, place) = match file {
        ColmapFile::Text => ("cameras.txt", "line"),
        ColmapFile::Binary => ("cameras.bin", "camera"),
    };
    let bad = |line: usize, r: String| {
        Error::Invalid(format!(
            "--intrinsics {} (COLMAP {name}): {place} {line}: {r}",
            path.display()
        ))
    };
    if lines.len() != 1 {
        return Err(Error::Invalid(format!(
            "--intrinsics {} (COLMAP {name}): {} cameras; give one for the sequence (the \
             images' cameras in images.txt are not read) or one line per frame",
            path.display(),
            lines.len()
        )));
    }
    let (n, w) = (&lines[0].0, &lines[0].1);
    let model = w[1];
    let Some(&(_, params, focals)) = COLMAP_MODELS.iter().find(|m| m.0 == model) else {
        let known: Vec<&str> = COLMAP_MODELS.iter().map(|m| m.0).collect();
        return Err(bad(
            *n,
            format!("camera model {model} is not one of {}", known.join(", ")),
        ));
    };
    if w.len() != 4 + params {
        return Err(bad(
            *n,
            format!(
                "{model} has {params} parameters after WIDTH HEIGHT, found {}",
                w.len().saturating_sub(4)
            ),
        ));
    }
    let size: Vec<u32> = w[2..4]
        .iter()
        .map(|s| s.parse::<u32>().ok().filter(|&x| x > 0))
        .collect::<Option<_>>()
        .ok_or_else(|| bad(*n, format!("WIDTH HEIGHT {} {} are not sizes", w[2], w[3])))?;
    let v = numbers_of(&w[4..]).map_err(|e| bad(*n, e))?;
    let (fx, fy, rest) = if focals == 1 {
        (v[0], v[0], &v[1..])
    } else {
        (v[0], v[1], &v[2..])
    };
    let (cx, cy) = (rest[0], rest[1]);
    if let Some(d) = rest[2..].iter().find(|d| **d != 0.0) {
        return Err(bad(
            *n,
            format!(
                "{model} has distortion {d}: the outputs are pinhole cameras; undistort the \
                 frames first, or give the PINHOLE camera of the undistorted images"
            ),
        ));
    }
    let k = pinhole(&[fx, fy, cx, cy]).map_err(|e| bad(*n, e))?;
    Ok(KnownIntrinsics::Sequence {
        k,
        size: Some((size[0], size[1])),
        from,
    })
}

/// The camera of the model image cut from the original by `crop`: focal lengths scale with the
/// resize, the principal point scales and moves by the crop offset. `(w, h)` is the model
/// image's size. The inverse of [`CropGeometry::intrinsics_to_original`].
pub fn to_model(k: &Pinhole, crop: &CropGeometry, (w, h): (usize, usize)) -> Intrinsics {
    let (sx, sy) = crop.scale();
    let (cx, cy) = crop.original_to_model(k.cx, k.cy);
    Intrinsics {
        width: w as u32,
        height: h as u32,
        fx: k.fx * sx,
        fy: k.fy * sy,
        cx,
        cy,
    }
}

/// A local point map whose depth (z) is the model's and whose directions are the rays of `k`
/// (model pixels) through the pixel centres: pixel (u, v) becomes
/// `z · ((u + 0.5 − cx) / fx, (v + 0.5 − cy) / fy, 1)`, so it projects exactly onto its pixel.
pub fn rays_from(local: ArrayView3<f32>, k: &Intrinsics) -> Array3<f32> {
    let (h, w, _) = local.dim();
    Array3::from_shape_fn((h, w, 3), |(v, u, c)| {
        let z = f64::from(local[(v, u, 2)]);
        let r = match c {
            0 => (u as f64 + 0.5 - k.cx) / k.fx,
            1 => (v as f64 + 0.5 - k.cy) / k.fy,
            _ => 1.0,
        };
        (r * z) as f32
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn write(text: &str) -> (tempfile::TempDir, PathBuf) {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("k.txt");
        std::fs::write(&p, text).unwrap();
        (d, p)
    }

    fn err(r: Result<KnownIntrinsics>) -> String {
        r.unwrap_err().to_string()
    }

    const K: Pinhole = Pinhole {
        fx: 500.0,
        fy: 510.0,
        cx: 320.0,
        cy: 240.0,
    };

    #[test]
    fn four_numbers_are_one_camera() {
        let k = KnownIntrinsics::parse("500,510,320,240").unwrap();
        assert!(matches!(k, KnownIntrinsics::Sequence { k, size: None, .. } if k == K));
        assert_eq!(k.for_frame(7, "a.png", (640, 480)).unwrap(), K);
    }

    #[test]
    fn every_file_form_reads_the_same_camera() {
        for text in [
            "# COLMAP\n1 PINHOLE 640 480 500 510 320 240\n",
            "1 OPENCV 640 480 500 510 320 240 0 0 0 0\n",
            "500 0 320\n0 510 240\n0 0 1\n",
            "500 510 320 240\n",
        ] {
            let (_d, p) = write(text);
            let k = KnownIntrinsics::read(&p).unwrap();
            let KnownIntrinsics::Sequence { k, .. } = k else {
                panic!("{text}: {k:?}")
            };
            assert_eq!(k, K, "{text}");
        }
        let (_d, p) = write("1 SIMPLE_PINHOLE 640 480 500 320 240\n");
        let KnownIntrinsics::Sequence { k, size, .. } = KnownIntrinsics::read(&p).unwrap() else {
            panic!()
        };
        assert_eq!((k.fx, k.fy, size), (500.0, 500.0, Some((640, 480))));
    }

    /// cameras.bin as COLMAP writes it: the count, then id, model id, width, height, params.
    fn cameras_bin(cameras: &[(i32, &[f64])]) -> (tempfile::TempDir, PathBuf) {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("cameras.bin");
        let mut b = (cameras.len() as u64).to_le_bytes().to_vec();
        for (id, (model, params)) in (1u32..).zip(cameras) {
            b.extend(id.to_le_bytes());
            b.extend(model.to_le_bytes());
            b.extend(640u64.to_le_bytes());
            b.extend(480u64.to_le_bytes());
            params.iter().for_each(|v| b.extend(v.to_le_bytes()));
        }
        std::fs::write(&p, b).unwrap();
        (d, p)
    }

    #[test]
    fn a_binary_cameras_file_reads_as_its_text() {
        for (model, params) in [
            (1, &[500.0, 510.0, 320.0, 240.0][..]),
            (4, &[500.0, 510.0, 320.0, 240.0, 0.0, 0.0, 0.0, 0.0][..]),
        ] {
            let (_d, p) = cameras_bin(&[(model, params)]);
            let k = KnownIntrinsics::read(&p).unwrap();
            let KnownIntrinsics::Sequence { k, size, .. } = k else {
                panic!("{k:?}")
            };
            assert_eq!((k, size), (K, Some((640, 480))));
        }
        let (_d, p) = cameras_bin(&[(0, &[500.0, 320.0, 240.0])]);
        let KnownIntrinsics::Sequence { k, .. } = KnownIntrinsics::read(&p).unwrap() else {
            panic!()
        };
        assert_eq!((k.fx, k.fy), (500.0, 500.0));
    }

    #[test]
    fn a_bad_binary_cameras_file_is_refused_naming_what_is_wrong() {
        let one = [500.0, 510.0, 320.0, 240.0];
        let two: [(i32, &[f64]); 2] = [(1, &one), (1, &one)];
        let (_d, several) = cameras_bin(&two);
        let (_d2, none) = cameras_bin(&[]);
        let (_d3, fisheye) = cameras_bin(&[(5, &[500.0, 510.0, 320.0, 240.0, 0.1, 0.0, 0.0, 0.0])]);
        let (_d4, distorted) = cameras_bin(&[(2, &[500.0, 320.0, 240.0, 0.1])]);
        let (_d5, short) = cameras_bin(&[(1, &one[..3])]);
        let (_d6, long) = cameras_bin(&[(1, &[500.0, 510.0, 320.0, 240.0, 1.0])]);
        for (p, needle) in [
            (&several, "(COLMAP cameras.bin): 2 cameras; give one"),
            (&none, "(COLMAP cameras.bin): no camera in the file"),
            (
                &fisheye,
                "camera 1: camera model OPENCV_FISHEYE is not one of",
            ),
            (&distorted, "camera 1: SIMPLE_RADIAL has distortion 0.1"),
            (
                &short,
                "the file ends inside camera 1's parameters (at byte 56 of 56)",
            ),
            (&long, "8 bytes after its one camera"),
        ] {
            let e = KnownIntrinsics::read(p).unwrap_err().to_string();
            assert!(
                e.contains("cameras.bin") && e.contains(needle),
                "{needle}: {e}"
            );
        }
    }

    #[test]
    fn per_frame_lines_by_position_or_by_name() {
        let (_d, p) = write("500 510 320 240\n600 600 321 241\n");
        let k = KnownIntrinsics::read(&p).unwrap();
        assert_eq!(k.for_frame(1, "x", (640, 480)).unwrap().fx, 600.0);
        k.check_count(2).unwrap();
        let e = k.check_count(3).unwrap_err().to_string();
        assert!(e.contains("2 cameras for 3 frames"), "{e}");
        let e = k.for_frame(2, "c.png", (640, 480)).unwrap_err().to_string();
        assert!(e.contains("frame 2 (c.png) is one more"), "{e}");

        let (_d, p) = write("b.png 600 600 321 241\na.png 500 0 320 0 510 240 0 0 1\n");
        let k = KnownIntrinsics::read(&p).unwrap();
        k.check_count(5).unwrap();
        assert_eq!(k.for_frame(0, "a.png", (640, 480)).unwrap(), K);
        let e = k.for_frame(0, "z.png", (640, 480)).unwrap_err().to_string();
        assert!(e.contains("no line for image \"z.png\""), "{e}");
    }

    #[test]
    fn bad_values_are_refused_by_name() {
        for (value, needle) in [
            ("500,510,320", "3 numbers, expected fx,fy,cx,cy"),
            ("0,510,320,240", "focal fx = 0 must be above 0"),
            ("500,-1,320,240", "focal fy = -1 must be above 0"),
            ("500,NaN,320,240", "fy = NaN is not finite"),
            ("500,510,inf,240", "cx = inf is not finite"),
            ("500,510,x,240", "\"x\" is not a number"),
        ] {
            let e = err(KnownIntrinsics::parse(value));
            assert!(e.contains(needle), "{value}: {e}");
            assert!(e.contains("--intrinsics"), "{value}: {e}");
        }
        let k = KnownIntrinsics::parse("500,510,2000,240").unwrap();
        let e = k.for_frame(3, "d.png", (640, 480)).unwrap_err().to_string();
        assert!(
            e.contains("frame 3 (d.png): principal point (2000, 240) is far outside the 640×480"),
            "{e}"
        );
        for (text, needle) in [
            ("", "no camera"),
            (
                "1 PINHOLE 640 480 500 510 320\n",
                "PINHOLE has 4 parameters",
            ),
            (
                "1 FISHEYE 640 480 1 2 3 4\n",
                "camera model FISHEYE is not one of",
            ),
            (
                "1 OPENCV 640 480 500 510 320 240 0.1 0 0 0\n",
                "OPENCV has distortion 0.1",
            ),
            (
                "1 PINHOLE 640 480 1 1 1 1\n2 PINHOLE 640 480 1 1 1 1\n",
                "2 cameras",
            ),
            ("500 1 320\n0 510 240\n0 0 1\n", "no skew"),
            ("500 510 320 240\n1 2 3\n", "line 2: 3 numbers"),
            (
                "a.png 1 1 1 1\na.png 1 1 1 1\n",
                "line 2: image \"a.png\" appears twice",
            ),
        ] {
            let (_d, p) = write(text);
            let e = err(KnownIntrinsics::read(&p));
            assert!(e.contains(needle), "{text:?}: {e}");
        }
        let (_d, p) = write("1 PINHOLE 640 480 500 510 320 240\n");
        let k = KnownIntrinsics::read(&p).unwrap();
        let e = k
            .for_frame(0, "a.png", (1280, 960))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("for 640×480 images, frame 0 (a.png) is 1280×960"),
            "{e}"
        );
        let e = err(KnownIntrinsics::parse("/no/such/file"));
        assert!(e.contains("/no/such/file"), "{e}");
    }

    #[test]
    fn the_crop_maps_the_camera_both_ways() {
        // 640×480 → 512×384 (s = 0.8), then 512×336 from 24 rows down.
        let crop = CropGeometry {
            resized_w: 512,
            resized_h: 384,
            crop_x: 0,
            crop_y: 24,
            orig_w: 640,
            orig_h: 480,
        };
        let m = to_model(&K, &crop, (512, 336));
        assert!((m.fx - 400.0).abs() < 1e-12 && (m.fy - 408.0).abs() < 1e-12);
        assert!((m.cx - 256.0).abs() < 1e-12 && (m.cy - 168.0).abs() < 1e-12);
        let back = crop.intrinsics_to_original(&m);
        for (a, b) in [
            (back.fx, K.fx),
            (back.fy, K.fy),
            (back.cx, K.cx),
            (back.cy, K.cy),
        ] {
            assert!((a - b).abs() < 1e-9, "{back:?}");
        }
    }

    #[test]
    fn rays_keep_the_depth_and_reproject_to_their_pixel() {
        let local = Array3::from_shape_fn((3, 4, 3), |(v, u, c)| {
            [0.3 * u as f32, -0.1 * v as f32, 1.0 + (u + v) as f32][c]
        });
        let k = Intrinsics {
            width: 4,
            height: 3,
            fx: 2.5,
            fy: 3.0,
            cx: 1.7,
            cy: 1.4,
        };
        let r = rays_from(local.view(), &k);
        for v in 0..3 {
            for u in 0..4 {
                let (x, y, z) = (r[(v, u, 0)], r[(v, u, 1)], r[(v, u, 2)]);
                assert_eq!(z, local[(v, u, 2)]);
                let pu = k.fx * f64::from(x) / f64::from(z) + k.cx;
                let pv = k.fy * f64::from(y) / f64::from(z) + k.cy;
                assert!((pu - (u as f64 + 0.5)).abs() < 1e-5, "{pu}");
                assert!((pv - (v as f64 + 0.5)).abs() < 1e-5, "{pv}");
            }
        }
    }
}
