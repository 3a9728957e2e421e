//! Reading the vertices of a binary little-endian PLY file (what `reconstruct` writes, and what
//! most tools write): positions, and confidence and normals when the file has them.

use std::path::Path;

use crate::{Error, Result};

/// Points of one cloud, with optional per-point confidence and unit normals.
#[derive(Clone, Debug, Default)]
pub struct Cloud {
    pub points: Vec<[f64; 3]>,
    pub conf: Option<Vec<f32>>,
    pub normals: Option<Vec<[f64; 3]>>,
}

#[derive(Clone, Copy)]
enum Kind {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Kind {
    fn parse(s: &str) -> Option<Kind> {
        Some(match s {
            "char" | "int8" => Kind::I8,
            "uchar" | "uint8" => Kind::U8,
            "short" | "int16" => Kind::I16,
            "ushort" | "uint16" => Kind::U16,
            "int" | "int32" => Kind::I32,
            "uint" | "uint32" => Kind::U32,
            "float" | "float32" => Kind::F32,
            "double" | "float64" => Kind::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Kind::I8 | Kind::U8 => 1,
            Kind::I16 | Kind::U16 => 2,
            Kind::I32 | Kind::U32 | Kind::F32 => 4,
            Kind::F64 => 8,
        }
    }

    fn get(self, b: &[u8]) -> f64 {
        match self {
            Kind::I8 => f64::from(b[0] as i8),
            Kind::U8 => f64::from(b[0]),
            Kind::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Kind::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Kind::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Kind::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Kind::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Kind::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }
}

pub fn read(path: &Path) -> Result<Cloud> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse(&bytes).map_err(|reason| Error::Invalid(format!("{}: {reason}", path.display())))
}

fn parse(bytes: &[u8]) -> std::result::Result<Cloud, String> {
    let end = find(bytes, b"end_header\n").ok_or("no `end_header` line: not a PLY file")?;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| "header is not text")?;
    let mut lines = header.lines();
    if lines.next() != Some("ply") {
        return Err("does not start with `ply`".into());
    }
    let mut count = None;
    let mut props: Vec<(String, Kind)> = Vec::new();
    let mut in_vertex = false;
    let mut vertex_seen = false;
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", "binary_little_endian", _] => {}
            ["format", other, _] => {
                return Err(format!(
                    "format {other} is not read (binary_little_endian only)"
                ));
            }
            ["element", "vertex", n] => {
                if vertex_seen {
                    return Err("two vertex elements".into());
                }
                count = Some(
                    n.parse::<usize>()
                        .map_err(|_| format!("vertex count {n:?}"))?,
                );
                in_vertex = true;
                vertex_seen = true;
            }
            ["element", name, _] => {
                if !vertex_seen {
                    return Err(format!("element `{name}` before the vertices is not read"));
                }
                in_vertex = false;
            }
            ["property", "list", ..] if in_vertex => return Err("list property in vertices".into()),
            ["property", ty, name] if in_vertex => {
                let kind = Kind::parse(ty).ok_or_else(|| format!("property type {ty:?}"))?;
                props.push((name.to_string(), kind));
            }
            _ => {}
        }
    }
    let count = count.ok_or("no vertex element")?;
    let stride: usize = props.iter().map(|p| p.1.size()).sum();
    let body = &bytes[end + b"end_header\n".len()..];
    if body.len() < count * stride {
        return Err(format!(
            "{count} vertices of {stride} bytes need {} bytes, the file has {}",
            count * stride,
            body.len()
        ));
    }
    let offset = |name: &str| {
        let mut o = 0;
        for (n, k) in &props {
            if n == name {
                return Some((o, *k));
            }
            o += k.size();
        }
        None
    };
    let xyz = ["x", "y", "z"].map(offset);
    let [Some(x), Some(y), Some(z)] = xyz else {
        return Err("vertices lack x, y or z".into());
    };
    let conf = offset("confidence");
    let normal = match ["nx", "ny", "nz"].map(offset) {
        [Some(a), Some(b), Some(c)] => Some([a, b, c]),
        _ => None,
    };
    let mut cloud = Cloud {
        points: Vec::with_capacity(count),
        conf: conf.map(|_| Vec::with_capacity(count)),
        normals: normal.map(|_| Vec::with_capacity(count)),
    };
    for i in 0..count {
        let rec = &body[i * stride..(i + 1) * stride];
        let get = |(o, k): (usize, Kind)| k.get(&rec[o..]);
        let p = [get(x), get(y), get(z)];
        if !p.iter().all(|v| v.is_finite()) {
            return Err(format!("vertex {i} is not finite: {p:?}"));
        }
        cloud.points.push(p);
        if let (Some(c), Some(out)) = (conf, cloud.conf.as_mut()) {
            out.push(get(c) as f32);
        }
        if let (Some(n), Some(out)) = (normal, cloud.normals.as_mut()) {
            out.push(n.map(get));
        }
    }
    Ok(cloud)
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_positions_confidence_and_normals() {
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n\
property float y\nproperty float z\nproperty uchar red\nproperty float confidence\n\
property double nx\nproperty double ny\nproperty double nz\nend_header\n"
            .to_vec();
        for i in 0..2u8 {
            for v in [1.0f32, 2.0, f32::from(i)] {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.push(7);
            b.extend_from_slice(&(0.5f32 * f32::from(i)).to_le_bytes());
            for v in [0.0f64, 0.0, 1.0] {
                b.extend_from_slice(&v.to_le_bytes());
            }
        }
        let c = parse(&b).unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 0.0], [1.0, 2.0, 1.0]]);
        assert_eq!(c.conf.unwrap(), vec![0.0, 0.5]);
        assert_eq!(c.normals.unwrap()[1], [0.0, 0.0, 1.0]);
        let short = &b[..b.len() - 1];
        assert!(parse(short).unwrap_err().contains("bytes"));
        assert!(
            parse(b"ply\nformat ascii 1.0\nend_header\n")
                .unwrap_err()
                .contains("ascii")
        );
    }
}
