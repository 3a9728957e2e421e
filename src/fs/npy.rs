//! NumPy `.npy` files of float32: read with `ndarray-npy`, written byte for byte as `np.save`.
//!
//! Reading accepts any valid header spelling for `<f4` (versions 1.0 and 2.0, C or Fortran
//! order, returned in C order); a wrong dtype, big-endian data, a malformed header, or too few
//! or too many data bytes is [`Error::Npy`] with the reason, never a panic, and a header's
//! shape is checked against the bytes that are there before anything is allocated for it.
//!
//! Writing keeps its own header: `ndarray-npy` leaves out the trailing `, ` and the spaces
//! `np.save` reserves for growing the first axis, so its files would differ from numpy's (and
//! from this project's earlier outputs) in those bytes. Writes are atomic (temp file, fsync,
//! rename).

use std::path::{Path, PathBuf};

use ndarray::{ArrayD, ArrayViewD};
use ndarray_npy::{ReadNpyExt, ViewNpyError, ViewNpyExt};

use crate::fs::atomic;
use crate::{Error, Result};

/// The dtype this module reads and writes.
const DESCR: &str = "<f4";
/// `np.save` aligns the data start to this many bytes.
const ALIGN: usize = 64;
/// `np.save` leaves this many digits' worth of spaces after the shape so that the header can
/// be rewritten in place when the array grows; kept so our bytes equal numpy's.
const GROWTH_AXIS_MAX_DIGITS: usize = 21;
/// Path used in errors for in-memory buffers.
const MEMORY: &str = "<memory>";

pub fn read_f32(path: &Path) -> Result<ArrayD<f32>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse(&bytes).map_err(|reason| npy_error(path, reason))
}

/// Errors name the path `<memory>`.
pub fn from_bytes_f32(bytes: &[u8]) -> Result<ArrayD<f32>> {
    parse(bytes).map_err(|reason| npy_error(MEMORY, reason))
}

/// Writes atomically (temp file, fsync, rename), so a reader never sees half a file.
pub fn write_f32(path: &Path, view: ArrayViewD<f32>) -> Result<()> {
    atomic::write_bytes(path, &to_bytes_f32(view))
}

/// The bytes `np.save` writes for `view`.
pub fn to_bytes_f32(view: ArrayViewD<f32>) -> Vec<u8> {
    let mut out = header_bytes(DESCR, view.shape());
    out.reserve(view.len() * 4);
    // `iter` walks in logical (C) order whatever the memory layout of the view.
    for &x in view.iter() {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out
}

fn npy_error(path: impl Into<PathBuf>, reason: String) -> Error {
    Error::Npy {
        path: path.into(),
        reason,
    }
}

/// Viewing checks the shape against the bytes present without allocating; only data that is
/// not aligned for f32 in memory (a header of a length numpy never writes) is read by copying,
/// once its length is known to be right.
fn parse(bytes: &[u8]) -> std::result::Result<ArrayD<f32>, String> {
    let owned = match ndarray::ArrayViewD::<f32>::view_npy(bytes) {
        Ok(view) => view.as_standard_layout().into_owned(),
        Err(ViewNpyError::MisalignedData) => {
            let a = ArrayD::<f32>::read_npy(bytes).map_err(|e| e.to_string())?;
            a.as_standard_layout().into_owned()
        }
        Err(ViewNpyError::WrongDescriptor(found)) => {
            return Err(format!("dtype {found} found, expected '{DESCR}' (float32)"));
        }
        Err(ViewNpyError::NonNativeEndian) => {
            return Err(format!(
                "big-endian data is not supported, expected '{DESCR}' (float32)"
            ));
        }
        Err(e) => return Err(e.to_string()),
    };
    Ok(owned)
}

/// The exact header `np.save` writes, magic to newline.
fn header_bytes(descr: &str, shape: &[usize]) -> Vec<u8> {
    let shape_repr = match shape {
        [] => "()".to_string(),
        [n] => format!("({n},)"),
        _ => {
            let parts: Vec<String> = shape.iter().map(|n| n.to_string()).collect();
            format!("({})", parts.join(", "))
        }
    };
    let mut dict =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_repr}, }}");
    if let Some(first) = shape.first() {
        let digits = first.to_string().len();
        dict.push_str(&" ".repeat(GROWTH_AXIS_MAX_DIGITS.saturating_sub(digits)));
    }
    // Version 1.0 stores the header length in a u16; 2.0 (a u32) past that, as numpy does.
    let header_len = |prefix: usize| (prefix + dict.len() + 1).next_multiple_of(ALIGN) - prefix;
    let mut out = b"\x93NUMPY".to_vec();
    match u16::try_from(header_len(10)) {
        Ok(len) => {
            out.extend_from_slice(&[1, 0]);
            out.extend_from_slice(&len.to_le_bytes());
        }
        Err(_) => {
            out.extend_from_slice(&[2, 0]);
            // A dict of a few hundred bytes per axis: ndarray's dimensions are far from 4 GiB.
            let len = u32::try_from(header_len(12)).unwrap_or(u32::MAX);
            out.extend_from_slice(&len.to_le_bytes());
        }
    }
    out.extend_from_slice(dict.as_bytes());
    out.resize(out.len().next_multiple_of(ALIGN) - 1, b' ');
    out.push(b'\n');
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array, Array2, ShapeBuilder, arr2};

    /// The bytes `np.save` writes for `np.arange(6, dtype=np.float32).reshape(2, 3)`.
    fn numpy_bytes_2x3() -> Vec<u8> {
        let dict = "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }";
        let total_header = 128; // 10 + dict + padding + '\n', rounded up to 64
        let header_len = total_header - 10;
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(header_len as u16).to_le_bytes());
        b.extend_from_slice(dict.as_bytes());
        b.resize(total_header - 1, b' ');
        b.push(b'\n');
        for i in 0..6 {
            b.extend_from_slice(&(i as f32).to_le_bytes());
        }
        b
    }

    #[test]
    fn writes_exactly_what_numpy_writes() {
        let a = Array::from_shape_vec((2, 3), (0..6).map(|i| i as f32).collect()).unwrap();
        assert_eq!(to_bytes_f32(a.view().into_dyn()), numpy_bytes_2x3());
    }

    /// Files that numpy itself wrote (the goldens, `np.save` of float32 arrays of several
    /// ranks) come back byte for byte when read and written again.
    #[test]
    fn rewrites_numpy_files_byte_for_byte() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/golden/small2");
        let mut seen = 0;
        for name in ["poses.npy", "conf.npy", "points_world.npy"] {
            let bytes = std::fs::read(dir.join(name)).unwrap();
            let a = from_bytes_f32(&bytes).unwrap();
            assert!(a.ndim() >= 2, "{name}: {:?}", a.shape());
            assert_eq!(to_bytes_f32(a.view()), bytes, "{name}");
            seen += 1;
        }
        assert_eq!(seen, 3);
    }

    #[test]
    fn reads_numpy_header() {
        let a = from_bytes_f32(&numpy_bytes_2x3()).unwrap();
        assert_eq!(a.shape(), &[2, 3]);
        assert_eq!(
            a.into_dimensionality::<ndarray::Ix2>().unwrap(),
            arr2(&[[0., 1., 2.], [3., 4., 5.]])
        );
    }

    #[test]
    fn round_trips_shapes() {
        let f = Array::from_shape_fn((3, 4, 2), |(i, j, k)| (i * 100 + j * 10 + k) as f32 - 0.5)
            .into_dyn();
        assert_eq!(from_bytes_f32(&to_bytes_f32(f.view())).unwrap(), f);
        let scalar = ndarray::arr0(2.5f32).into_dyn();
        assert_eq!(
            from_bytes_f32(&to_bytes_f32(scalar.view())).unwrap(),
            scalar
        );
        let empty = Array2::<f32>::zeros((0, 5)).into_dyn();
        assert_eq!(from_bytes_f32(&to_bytes_f32(empty.view())).unwrap(), empty);
    }

    #[test]
    fn headers_are_aligned_and_fall_back_to_version_2() {
        for shape in [
            vec![],
            vec![1],
            vec![12345678, 2],
            vec![1, 2, 3, 4, 5, 6, 7],
        ] {
            let b = header_bytes("<f4", &shape);
            assert_eq!(b.len() % ALIGN, 0, "{shape:?}");
            assert_eq!(b.last(), Some(&b'\n'));
            assert_eq!(b[6], 1, "{shape:?}");
        }
        // 25,000 axes of one digit: a header past u16::MAX, which numpy writes as version 2.0.
        let long = header_bytes("<f4", &[1; 25000]);
        assert_eq!((long[6], long.len() % ALIGN), (2, 0));
        let len = u32::from_le_bytes(long[8..12].try_into().unwrap()) as usize;
        assert_eq!(len + 12, long.len());
    }

    #[test]
    fn fortran_ordered_data_is_c_order_in_and_out() {
        let f = Array2::from_shape_vec((2, 3).f(), vec![0., 3., 1., 4., 2., 5.]).unwrap();
        assert_eq!(to_bytes_f32(f.view().into_dyn()), numpy_bytes_2x3());
        // What `np.save(np.asfortranarray(a))` writes: the same values, column by column.
        let dict = "{'descr': '<f4', 'fortran_order': True, 'shape': (2, 3), }";
        let mut b = with_dict(dict);
        for v in [0f32, 3., 1., 4., 2., 5.] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        let read = from_bytes_f32(&b).unwrap();
        assert!(read.is_standard_layout());
        assert_eq!(read, arr2(&[[0f32, 1., 2.], [3., 4., 5.]]).into_dyn());
    }

    #[test]
    fn file_round_trip_and_errors_name_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        let a = Array::from_shape_fn((2, 2), |(i, j)| (i + j) as f32).into_dyn();
        write_f32(&p, a.view()).unwrap();
        assert_eq!(read_f32(&p).unwrap(), a);
        let mut wrong = numpy_bytes_2x3();
        wrong[23] = b'8'; // '<f4' -> '<f8'
        std::fs::write(&p, &wrong).unwrap();
        let err = read_f32(&p).unwrap_err();
        assert!(
            matches!(&err, Error::Npy { path, .. } if path == &p),
            "{err}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains("a.npy") && msg.contains("'<f8'") && msg.contains("expected '<f4'"),
            "{msg}"
        );
        let missing = dir.path().join("missing.npy");
        assert!(matches!(read_f32(&missing), Err(Error::Io { path, .. }) if path == missing));
    }

    fn reason(bytes: &[u8]) -> String {
        match from_bytes_f32(bytes) {
            Err(Error::Npy { reason, .. }) => reason,
            other => panic!("expected an npy error, got {other:?}"),
        }
    }

    #[test]
    fn truncated_data_and_trailing_bytes() {
        let good = numpy_bytes_2x3();
        assert!(reason(&good[..good.len() - 1]).contains("missing 1 bytes"));
        let mut long = good.clone();
        long.push(0);
        assert!(reason(&long).contains("1 extra bytes"));
        // Every prefix fails cleanly, none panics.
        for n in 0..good.len() {
            assert!(from_bytes_f32(&good[..n]).is_err(), "prefix {n}");
        }
    }

    #[test]
    fn huge_shape_in_a_small_file_is_refused_without_allocating_it() {
        let b = with_dict(
            "{'descr': '<f4', 'fortran_order': False, 'shape': (100000000000, 100000), }",
        );
        let r = reason(&b);
        assert!(r.contains("missing") || r.contains("overflow"), "{r}");
    }

    #[test]
    fn wrong_dtype_and_byte_order() {
        let mut b = numpy_bytes_2x3();
        b[21] = b'>';
        let r = reason(&b);
        assert!(r.contains("big-endian") || r.contains("'>f4'"), "{r}");
        let mut i = numpy_bytes_2x3();
        i[22..24].copy_from_slice(b"i4");
        assert!(reason(&i).contains("'<i4'"));
    }

    /// A version 1.0 file with the header `dict` (unpadded, so misaligned unless lucky).
    fn with_dict(dict: &str) -> Vec<u8> {
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&((dict.len() + 1) as u16).to_le_bytes());
        b.extend_from_slice(dict.as_bytes());
        b.push(b'\n');
        b
    }

    #[test]
    fn bad_headers() {
        let mut b = numpy_bytes_2x3();
        b[1] = b'X';
        assert!(reason(&b).contains("magic"));
        let mut v = numpy_bytes_2x3();
        v[6] = 4;
        assert!(reason(&v).contains("version number: 4.0"));
        let mut nl = numpy_bytes_2x3();
        nl[127] = b' ';
        assert!(reason(&nl).contains("newline"));
        let cases = [
            ("{'descr': '<f4', 'shape': (0,), }", "fortran_order"),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': (0,), 'x': 'y'}",
                "unknown key",
            ),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': (-1,), }",
                "shape",
            ),
            (
                "{'descr': '<f4', 'fortran_order': 0, 'shape': (0,), }",
                "fortran_order",
            ),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': (0,) } x",
                "parsing",
            ),
        ];
        for (dict, want) in cases {
            let r = reason(&with_dict(dict));
            assert!(r.contains(want), "{dict}: {r}");
        }
    }

    #[test]
    fn accepts_other_valid_spellings_at_any_alignment() {
        // Double quotes, another key order, no trailing comma, version 2.0, and a header
        // length that leaves the data misaligned in memory.
        let dict = "{\"shape\": (1, 2), \"fortran_order\": False, \"descr\": \"<f4\"}";
        let mut b = b"\x93NUMPY\x02\x00".to_vec();
        b.extend_from_slice(&((dict.len() + 1) as u32).to_le_bytes());
        b.extend_from_slice(dict.as_bytes());
        b.push(b'\n');
        assert_ne!(b.len() % 4, 0);
        b.extend_from_slice(&1f32.to_le_bytes());
        b.extend_from_slice(&2f32.to_le_bytes());
        assert_eq!(from_bytes_f32(&b).unwrap(), arr2(&[[1f32, 2.]]).into_dyn());
    }
}
