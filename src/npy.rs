//! NumPy `.npy` reading and writing (format versions 1.0 and 2.0, little-endian, C order).
//!
//! Supported dtypes: `<f4` (f32), `|u1` (u8) and `<i8` (i64). Anything else — another dtype,
//! big-endian data, Fortran order, a malformed header, too few or too many data bytes — is
//! reported as [`Error::Npy`] with the reason; bad bytes never panic.
//!
//! Files are written like `np.save` writes them: version 1.0 (2.0 only when the header would
//! not fit in 65535 bytes), keys in sorted order, header padded with spaces to a multiple of
//! 64 bytes including the trailing newline.

use std::path::{Path, PathBuf};

use ndarray::{ArrayD, ArrayViewD, IxDyn};

use crate::writers::atomic;
use crate::{Error, Result};

const MAGIC: &[u8; 6] = b"\x93NUMPY";
/// `np.save` aligns the data start to this many bytes.
const ALIGN: usize = 64;
/// `np.save` leaves this many digits' worth of spaces after the shape so that the header can
/// be rewritten in place when the array grows; kept so our bytes equal numpy's.
const GROWTH_AXIS_MAX_DIGITS: usize = 21;
/// Path used in errors for in-memory buffers.
const MEMORY: &str = "<memory>";

/// An element type with a fixed `.npy` dtype string.
trait Element: Copy {
    /// What we write.
    const DESCR: &'static str;
    /// Every spelling we accept when reading (a one-byte type has no byte order).
    const ACCEPT: &'static [&'static str];
    const SIZE: usize;
    fn put(self, out: &mut Vec<u8>);
    fn get(bytes: &[u8]) -> Self;
}

impl Element for f32 {
    const DESCR: &'static str = "<f4";
    const ACCEPT: &'static [&'static str] = &["<f4"];
    const SIZE: usize = 4;
    fn put(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn get(b: &[u8]) -> Self {
        f32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }
}

impl Element for u8 {
    const DESCR: &'static str = "|u1";
    const ACCEPT: &'static [&'static str] = &["|u1", "<u1", ">u1", "=u1"];
    const SIZE: usize = 1;
    fn put(self, out: &mut Vec<u8>) {
        out.push(self);
    }
    fn get(b: &[u8]) -> Self {
        b[0]
    }
}

impl Element for i64 {
    const DESCR: &'static str = "<i8";
    const ACCEPT: &'static [&'static str] = &["<i8"];
    const SIZE: usize = 8;
    fn put(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn get(b: &[u8]) -> Self {
        i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
    }
}

pub fn read_f32(path: &Path) -> Result<ArrayD<f32>> {
    read(path)
}

pub fn read_u8(path: &Path) -> Result<ArrayD<u8>> {
    read(path)
}

pub fn read_i64(path: &Path) -> Result<ArrayD<i64>> {
    read(path)
}

/// Writes atomically (temp file, fsync, rename), so a reader never sees half a file.
pub fn write_f32(path: &Path, view: ArrayViewD<f32>) -> Result<()> {
    atomic::write_bytes(path, &to_bytes(view))
}

pub fn write_u8(path: &Path, view: ArrayViewD<u8>) -> Result<()> {
    atomic::write_bytes(path, &to_bytes(view))
}

pub fn write_i64(path: &Path, view: ArrayViewD<i64>) -> Result<()> {
    atomic::write_bytes(path, &to_bytes(view))
}

pub fn to_bytes_f32(view: ArrayViewD<f32>) -> Vec<u8> {
    to_bytes(view)
}

pub fn to_bytes_u8(view: ArrayViewD<u8>) -> Vec<u8> {
    to_bytes(view)
}

pub fn to_bytes_i64(view: ArrayViewD<i64>) -> Vec<u8> {
    to_bytes(view)
}

/// Errors name the path `<memory>`.
pub fn from_bytes_f32(bytes: &[u8]) -> Result<ArrayD<f32>> {
    parse(bytes).map_err(|reason| npy_error(MEMORY, reason))
}

pub fn from_bytes_u8(bytes: &[u8]) -> Result<ArrayD<u8>> {
    parse(bytes).map_err(|reason| npy_error(MEMORY, reason))
}

pub fn from_bytes_i64(bytes: &[u8]) -> Result<ArrayD<i64>> {
    parse(bytes).map_err(|reason| npy_error(MEMORY, reason))
}

fn npy_error(path: impl Into<PathBuf>, reason: String) -> Error {
    Error::Npy {
        path: path.into(),
        reason,
    }
}

fn read<T: Element>(path: &Path) -> Result<ArrayD<T>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse(&bytes).map_err(|reason| npy_error(path, reason))
}

fn to_bytes<T: Element>(view: ArrayViewD<T>) -> Vec<u8> {
    let mut out = header_bytes(T::DESCR, view.shape());
    out.reserve(view.len() * T::SIZE);
    // `iter` walks in logical (C) order whatever the memory layout of the view.
    for &x in view.iter() {
        x.put(&mut out);
    }
    out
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
    // Version 1.0 stores the header length in a u16; fall back to 2.0 (u32) past that.
    let padded_len = |prefix: usize| {
        let unpadded = prefix + dict.len() + 1;
        let pad = (ALIGN - unpadded % ALIGN) % ALIGN;
        (pad, dict.len() + pad + 1)
    };
    let (mut version, mut prefix) = (1u8, MAGIC.len() + 2 + 2);
    let (mut pad, mut header_len) = padded_len(prefix);
    if header_len > usize::from(u16::MAX) {
        (version, prefix) = (2, MAGIC.len() + 2 + 4);
        (pad, header_len) = padded_len(prefix);
    }
    let unpadded = prefix + dict.len() + 1;

    let mut out = Vec::with_capacity(unpadded + pad);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[version, 0]);
    if version == 1 {
        // Fits: checked above.
        out.extend_from_slice(&(header_len as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&(header_len as u32).to_le_bytes());
    }
    out.extend_from_slice(dict.as_bytes());
    out.resize(out.len() + pad, b' ');
    out.push(b'\n');
    out
}

/// What a header says.
#[derive(Debug, PartialEq)]
struct Header {
    descr: String,
    fortran_order: bool,
    shape: Vec<usize>,
}

fn parse<T: Element>(bytes: &[u8]) -> std::result::Result<ArrayD<T>, String> {
    let (header, data) = split_header(bytes)?;
    if !T::ACCEPT.contains(&header.descr.as_str()) {
        let hint = if header.descr.starts_with('>') {
            " (big-endian data is not supported)"
        } else {
            ""
        };
        return Err(format!(
            "dtype '{}' found, expected '{}'{hint}",
            header.descr,
            T::DESCR
        ));
    }
    if header.fortran_order {
        return Err("fortran_order is True; only C-order arrays are supported".into());
    }
    let count = header
        .shape
        .iter()
        .try_fold(1usize, |acc, &n| acc.checked_mul(n))
        .ok_or_else(|| format!("shape {:?} has too many elements", header.shape))?;
    let expected = count
        .checked_mul(T::SIZE)
        .ok_or_else(|| format!("shape {:?} has too many bytes", header.shape))?;
    if data.len() != expected {
        let what = if data.len() < expected {
            "truncated"
        } else {
            "trailing bytes"
        };
        return Err(format!(
            "{what}: shape {:?} of '{}' needs {expected} data bytes, file has {}",
            header.shape,
            header.descr,
            data.len()
        ));
    }
    let values: Vec<T> = data.chunks_exact(T::SIZE).map(T::get).collect();
    ArrayD::from_shape_vec(IxDyn(&header.shape), values)
        .map_err(|e| format!("shape {:?}: {e}", header.shape))
}

/// Checks magic and version, and returns the parsed header and the data bytes after it.
fn split_header(bytes: &[u8]) -> std::result::Result<(Header, &[u8]), String> {
    if bytes.len() < MAGIC.len() + 2 {
        return Err(format!(
            "file is {} bytes, too short for the magic and version",
            bytes.len()
        ));
    }
    if &bytes[..MAGIC.len()] != MAGIC {
        return Err("bad magic: does not start with \\x93NUMPY".into());
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (len_bytes, rest) = match (major, minor) {
        (1, 0) => (2, &bytes[8..]),
        (2, 0) => (4, &bytes[8..]),
        _ => {
            return Err(format!(
                "format version {major}.{minor} is not supported (only 1.0 and 2.0)"
            ));
        }
    };
    if rest.len() < len_bytes {
        return Err("truncated inside the header length".into());
    }
    let header_len = if len_bytes == 2 {
        usize::from(u16::from_le_bytes([rest[0], rest[1]]))
    } else {
        u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize
    };
    let rest = &rest[len_bytes..];
    if rest.len() < header_len {
        return Err(format!(
            "header says {header_len} bytes, only {} follow",
            rest.len()
        ));
    }
    let (text, data) = rest.split_at(header_len);
    // Versions 1.0 and 2.0 headers are latin-1; anything non-ASCII cannot be a valid dict here.
    let text = std::str::from_utf8(text)
        .ok()
        .filter(|t| t.is_ascii())
        .ok_or_else(|| "header is not ASCII".to_string())?;
    if !text.ends_with('\n') {
        return Err("header does not end with a newline".into());
    }
    let header = parse_dict(text).map_err(|e| format!("header {:?}: {e}", text.trim_end()))?;
    Ok((header, data))
}

/// One value of the header dict: the Python literals a `.npy` header may hold.
#[derive(Debug)]
enum Value {
    Str(String),
    Bool(bool),
    Tuple(Vec<usize>),
}

/// Parses the Python dict literal with exactly the keys `descr`, `fortran_order`, `shape`.
fn parse_dict(text: &str) -> std::result::Result<Header, String> {
    let mut p = Parser {
        s: text.as_bytes(),
        i: 0,
    };
    p.expect(b'{')?;
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    loop {
        p.ws();
        if p.eat(b'}') {
            break;
        }
        let key = p.string()?;
        p.ws();
        p.expect(b':')?;
        let value = p.value()?;
        let slot_taken = match (key.as_str(), value) {
            ("descr", Value::Str(s)) => descr.replace(s).is_some(),
            ("fortran_order", Value::Bool(b)) => fortran.replace(b).is_some(),
            ("shape", Value::Tuple(t)) => shape.replace(t).is_some(),
            ("descr" | "fortran_order" | "shape", v) => {
                return Err(format!("key '{key}' has a wrong value {v:?}"));
            }
            _ => return Err(format!("unexpected key '{key}'")),
        };
        if slot_taken {
            return Err(format!("key '{key}' appears twice"));
        }
        p.ws();
        if p.eat(b',') {
            continue;
        }
        p.ws();
        p.expect(b'}')?;
        break;
    }
    p.ws();
    if p.i != p.s.len() {
        return Err(format!("unexpected text after the dict at byte {}", p.i));
    }
    Ok(Header {
        descr: descr.ok_or("missing key 'descr'")?,
        fortran_order: fortran.ok_or("missing key 'fortran_order'")?,
        shape: shape.ok_or("missing key 'shape'")?,
    })
}

struct Parser<'a> {
    s: &'a [u8],
    i: usize,
}

impl Parser<'_> {
    fn peek(&self) -> Option<u8> {
        self.s.get(self.i).copied()
    }

    fn ws(&mut self) {
        while matches!(self.peek(), Some(b' ' | b'\t' | b'\n' | b'\r')) {
            self.i += 1;
        }
    }

    fn eat(&mut self, c: u8) -> bool {
        if self.peek() == Some(c) {
            self.i += 1;
            true
        } else {
            false
        }
    }

    fn expect(&mut self, c: u8) -> std::result::Result<(), String> {
        self.ws();
        if self.eat(c) {
            Ok(())
        } else {
            Err(format!("expected '{}' at byte {}", c as char, self.i))
        }
    }

    fn string(&mut self) -> std::result::Result<String, String> {
        let quote = match self.peek() {
            Some(q @ (b'\'' | b'"')) => q,
            _ => return Err(format!("expected a quoted string at byte {}", self.i)),
        };
        self.i += 1;
        let start = self.i;
        while let Some(c) = self.peek() {
            if c == quote {
                let s = String::from_utf8_lossy(&self.s[start..self.i]).into_owned();
                self.i += 1;
                return Ok(s);
            }
            if c == b'\\' {
                return Err(format!(
                    "escape sequences are not supported (byte {})",
                    self.i
                ));
            }
            self.i += 1;
        }
        Err("unterminated string".into())
    }

    fn value(&mut self) -> std::result::Result<Value, String> {
        self.ws();
        match self.peek() {
            Some(b'\'' | b'"') => Ok(Value::Str(self.string()?)),
            Some(b'(') => Ok(Value::Tuple(self.tuple()?)),
            Some(_) => {
                let rest = &self.s[self.i..];
                if rest.starts_with(b"True") {
                    self.i += 4;
                    Ok(Value::Bool(true))
                } else if rest.starts_with(b"False") {
                    self.i += 5;
                    Ok(Value::Bool(false))
                } else {
                    Err(format!("unexpected value at byte {}", self.i))
                }
            }
            None => Err("header ends inside the dict".into()),
        }
    }

    /// A Python tuple of non-negative ints; a one-element tuple needs its trailing comma.
    fn tuple(&mut self) -> std::result::Result<Vec<usize>, String> {
        self.expect(b'(')?;
        let mut items = Vec::new();
        let mut trailing_comma = false;
        loop {
            self.ws();
            if self.eat(b')') {
                break;
            }
            items.push(self.int()?);
            self.ws();
            trailing_comma = self.eat(b',');
            if !trailing_comma {
                self.expect(b')')?;
                break;
            }
        }
        if items.len() == 1 && !trailing_comma {
            return Err("shape '(n)' is an int, not a tuple; expected '(n,)'".into());
        }
        Ok(items)
    }

    fn int(&mut self) -> std::result::Result<usize, String> {
        let start = self.i;
        while matches!(self.peek(), Some(b'0'..=b'9')) {
            self.i += 1;
        }
        if start == self.i {
            return Err(format!("expected a non-negative integer at byte {start}"));
        }
        // Safe: only ASCII digits.
        let digits = std::str::from_utf8(&self.s[start..self.i]).unwrap_or_default();
        // Python 2 numpy wrote longs as `3L`.
        self.eat(b'L');
        digits
            .parse()
            .map_err(|_| format!("dimension {digits} is too large"))
    }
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
    fn round_trips_all_dtypes_and_shapes() {
        let f = Array::from_shape_fn((3, 4, 2), |(i, j, k)| (i * 100 + j * 10 + k) as f32 - 0.5)
            .into_dyn();
        assert_eq!(from_bytes_f32(&to_bytes_f32(f.view())).unwrap(), f);
        let u = Array::from_shape_fn(7, |i| (i * 40) as u8).into_dyn();
        let ub = to_bytes_u8(u.view());
        assert_eq!(ub.iter().position(|&c| c == b'\n').unwrap() + 1, 128);
        assert_eq!(from_bytes_u8(&ub).unwrap(), u);
        let i = arr2(&[[i64::MIN, -1], [0, i64::MAX]]).into_dyn();
        assert_eq!(from_bytes_i64(&to_bytes_i64(i.view())).unwrap(), i);
        let scalar = ndarray::arr0(2.5f32).into_dyn();
        assert_eq!(
            from_bytes_f32(&to_bytes_f32(scalar.view())).unwrap(),
            scalar
        );
        let empty = Array2::<f32>::zeros((0, 5)).into_dyn();
        assert_eq!(from_bytes_f32(&to_bytes_f32(empty.view())).unwrap(), empty);
    }

    #[test]
    fn headers_are_aligned() {
        for shape in [
            vec![],
            vec![1],
            vec![12345678, 2],
            vec![1, 2, 3, 4, 5, 6, 7],
        ] {
            let b = header_bytes("<f4", &shape);
            assert_eq!(b.len() % ALIGN, 0, "{shape:?}");
            assert_eq!(b.last(), Some(&b'\n'));
        }
    }

    #[test]
    fn fortran_ordered_view_is_written_in_c_order() {
        let f = Array2::from_shape_vec((2, 3).f(), vec![0., 3., 1., 4., 2., 5.]).unwrap();
        assert_eq!(to_bytes_f32(f.view().into_dyn()), numpy_bytes_2x3());
    }

    #[test]
    fn file_round_trip_and_errors_name_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        let a = Array::from_shape_fn((2, 2), |(i, j)| (i + j) as f32).into_dyn();
        write_f32(&p, a.view()).unwrap();
        assert_eq!(read_f32(&p).unwrap(), a);
        let err = read_u8(&p).unwrap_err();
        assert!(
            matches!(&err, Error::Npy { path, .. } if path == &p),
            "{err}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains("a.npy") && msg.contains("'<f4'") && msg.contains("'|u1'"),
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
        assert!(reason(&good[..good.len() - 1]).contains("truncated"));
        let mut long = good.clone();
        long.push(0);
        assert!(reason(&long).contains("trailing"));
        // Every prefix fails cleanly, none panics.
        for n in 0..good.len() {
            assert!(from_bytes_f32(&good[..n]).is_err(), "prefix {n}");
        }
    }

    #[test]
    fn wrong_dtype() {
        let mut b = numpy_bytes_2x3();
        b[23] = b'8'; // '<f4' -> '<f8'
        let r = reason(&b);
        assert!(r.contains("'<f8'") && r.contains("expected '<f4'"), "{r}");
        let mut be = numpy_bytes_2x3();
        be[21] = b'>';
        assert!(reason(&be).contains("big-endian"));
        let i = to_bytes_i64(arr2(&[[1i64]]).view().into_dyn());
        assert!(reason(&i).contains("'<i8'"));
    }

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
        v[6] = 3;
        assert!(reason(&v).contains("version 3.0"));
        let mut nl = numpy_bytes_2x3();
        nl[127] = b' ';
        assert!(reason(&nl).contains("newline"));
        let cases = [
            (
                "{'descr': '<f4', 'fortran_order': True, 'shape': (0,), }",
                "fortran_order",
            ),
            (
                "{'descr': '<f4', 'shape': (0,), }",
                "missing key 'fortran_order'",
            ),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': (0,), 'x': 'y'}",
                "unexpected key 'x'",
            ),
            (
                "{'descr': '<f4', 'descr': '<f4', 'fortran_order': False, 'shape': (0,)}",
                "twice",
            ),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': (3), }",
                "not a tuple",
            ),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': (-1,), }",
                "non-negative",
            ),
            (
                "{'descr': '<f4', 'fortran_order': 0, 'shape': (0,), }",
                "unexpected value",
            ),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': [0], }",
                "unexpected value",
            ),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': (0,) } x",
                "after the dict",
            ),
            (
                "{'descr': '<f4', 'fortran_order': False, 'shape': (99999999999999, 99999999999999), }",
                "too many",
            ),
        ];
        for (dict, want) in cases {
            let r = reason(&with_dict(dict));
            assert!(r.contains(want), "{dict}: {r}");
        }
    }

    #[test]
    fn accepts_other_valid_spellings() {
        // Double quotes, another key order, no trailing comma, Python 2 longs, version 2.0.
        let dict = "{\"shape\": (1L, 2L), \"fortran_order\": False, \"descr\": \"<f4\"}";
        let mut b = b"\x93NUMPY\x02\x00".to_vec();
        b.extend_from_slice(&((dict.len() + 1) as u32).to_le_bytes());
        b.extend_from_slice(dict.as_bytes());
        b.push(b'\n');
        b.extend_from_slice(&1f32.to_le_bytes());
        b.extend_from_slice(&2f32.to_le_bytes());
        assert_eq!(from_bytes_f32(&b).unwrap(), arr2(&[[1f32, 2.]]).into_dyn());
    }
}
