//! The PLY vertex record and header of points.ply (binary little-endian 1.0).
//!
//! Each vertex is 19 bytes, no padding: `float x, float y, float z, uchar red, uchar green,
//! uchar blue, float confidence`. The header can be padded to a fixed length with a comment
//! line of spaces so that the body can be streamed to disk before the final vertex count is
//! known and the header written in front of it afterwards.
//!
//! Hand-written on purpose: the format is a few lines, and the fixed-length header that lets
//! the body stream to disk is not something PLY crates offer; `test_points_ply` in
//! export/tests/test_cli_outputs.py pins the file to what the `plyfile` package reads.

/// One coloured world point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Vertex {
    pub xyz: [f32; 3],
    pub rgb: [u8; 3],
    pub conf: f32,
}

pub(crate) const RECORD: usize = 19;

/// Fixed length of a streamed header: room for the longest count with a wide margin.
pub(crate) const RESERVED_HEADER: usize = 512;

impl Vertex {
    pub fn encode(&self, out: &mut Vec<u8>) {
        for v in self.xyz {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&self.rgb);
        out.extend_from_slice(&self.conf.to_le_bytes());
    }

    pub fn decode(b: &[u8; RECORD]) -> Vertex {
        let f = |i: usize| f32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        Vertex {
            xyz: [f(0), f(4), f(8)],
            rgb: [b[12], b[13], b[14]],
            conf: f(15),
        }
    }
}

/// The header for `count` vertices. With `pad_to`, a comment line of spaces makes it exactly
/// that long (it must be long enough; [`RESERVED_HEADER`] always is).
pub(crate) fn header(count: u64, pad_to: Option<usize>) -> Vec<u8> {
    let head = "ply\nformat binary_little_endian 1.0\n\
                comment wint3r point cloud: world frame = camera of frame 0, OpenCV axes \
                (x right, y down, z forward)\n";
    let tail = format!(
        "element vertex {count}\n\
         property float x\n\
         property float y\n\
         property float z\n\
         property uchar red\n\
         property uchar green\n\
         property uchar blue\n\
         property float confidence\n\
         end_header\n"
    );
    let mut out = head.as_bytes().to_vec();
    if let Some(total) = pad_to {
        let pad_line = "comment \n".len();
        let spaces = total.saturating_sub(head.len() + tail.len() + pad_line);
        out.extend_from_slice(b"comment ");
        out.resize(out.len() + spaces, b' ');
        out.push(b'\n');
    }
    out.extend_from_slice(tail.as_bytes());
    debug_assert!(
        pad_to.is_none_or(|n| n == out.len()),
        "PLY header longer than its reserved space"
    );
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// An independent minimal PLY reader for the tests: checks the header line by line and
    /// returns the vertices.
    pub(crate) fn parse(bytes: &[u8]) -> Vec<Vertex> {
        let end = b"end_header\n";
        let at = bytes
            .windows(end.len())
            .position(|w| w == end)
            .expect("no end_header")
            + end.len();
        let text = std::str::from_utf8(&bytes[..at]).unwrap();
        let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with("comment")).collect();
        assert_eq!(lines[0], "ply");
        assert_eq!(lines[1], "format binary_little_endian 1.0");
        let count: usize = lines[2]
            .strip_prefix("element vertex ")
            .unwrap()
            .parse()
            .unwrap();
        let props = [
            "property float x",
            "property float y",
            "property float z",
            "property uchar red",
            "property uchar green",
            "property uchar blue",
            "property float confidence",
        ];
        assert_eq!(&lines[3..10], &props);
        assert_eq!(lines[10], "end_header");
        assert_eq!(lines.len(), 11);
        let body = &bytes[at..];
        assert_eq!(body.len(), count * 19, "body length");
        body.chunks_exact(19)
            .map(|c| {
                let f = |i: usize| f32::from_le_bytes(c[i..i + 4].try_into().unwrap());
                Vertex {
                    xyz: [f(0), f(4), f(8)],
                    rgb: [c[12], c[13], c[14]],
                    conf: f(15),
                }
            })
            .collect()
    }

    #[test]
    fn record_layout() {
        let v = Vertex {
            xyz: [1.0, -2.0, 3.5],
            rgb: [1, 2, 255],
            conf: 7.25,
        };
        let mut b = Vec::new();
        v.encode(&mut b);
        assert_eq!(b.len(), RECORD);
        assert_eq!(&b[0..4], &1f32.to_le_bytes());
        assert_eq!(&b[12..15], &[1, 2, 255]);
        assert_eq!(&b[15..19], &7.25f32.to_le_bytes());
        assert_eq!(Vertex::decode(b.as_slice().try_into().unwrap()), v);
    }

    #[test]
    fn padded_header_has_the_reserved_length_and_parses() {
        for count in [0, 7, u64::MAX] {
            let mut h = header(count, Some(RESERVED_HEADER));
            assert_eq!(h.len(), RESERVED_HEADER);
            let v = Vertex {
                xyz: [0.0; 3],
                rgb: [0; 3],
                conf: 1.0,
            };
            if count == 7 {
                (0..7).for_each(|_| v.encode(&mut h));
                assert_eq!(parse(&h).len(), 7);
            }
        }
        let plain = header(3, None);
        assert!(plain.len() < RESERVED_HEADER);
        assert!(
            std::str::from_utf8(&plain)
                .unwrap()
                .contains("\nelement vertex 3\n")
        );
    }
}
