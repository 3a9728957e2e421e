//! A COLMAP model read from either of its formats into the same numbers, so that tests can
//! check that the binary and the text model of one run say the same.

use std::path::Path;

/// A COLMAP model as numbers, from either format: cameras (id, model, width, height,
/// params), images (id, qwxyz and t, camera id, name, 2D points) and points (id, xyz,
/// rgb, error, track).
#[derive(Debug, PartialEq)]
pub struct Model {
    pub cameras: Vec<Camera>,
    pub images: Vec<Image>,
    pub points: Vec<Point>,
}

/// CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS.
pub type Camera = (u32, String, u64, u64, Vec<f64>);
/// IMAGE_ID, (QW, QX, QY, QZ, TX, TY, TZ), CAMERA_ID, NAME, POINTS2D as (X, Y, POINT3D_ID).
pub type Image = (u32, Vec<f64>, u32, String, Vec<(f64, f64, i64)>);
/// POINT3D_ID, XYZ, RGB, ERROR, TRACK as (IMAGE_ID, POINT2D_IDX).
pub type Point = (u64, Vec<f64>, Vec<u8>, f64, Vec<(u32, u32)>);

/// Little-endian fields off the front of a byte slice.
struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let (a, b) = self.0.split_at(N);
        self.0 = b;
        a.try_into().unwrap()
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
}

/// The binary model of `dir`, read as COLMAP's reader does; every byte accounted for.
pub fn read_binary(dir: &Path) -> Model {
    let read = |n: &str| std::fs::read(dir.join(n)).unwrap();
    let (cams, imgs, pts) = (
        read("cameras.bin"),
        read("images.bin"),
        read("points3D.bin"),
    );
    let mut b = Bytes(&cams);
    let cameras = (0..b.u64())
        .map(|_| {
            let id = b.u32();
            let model = i32::from_le_bytes(b.take());
            assert_eq!(model, 1, "PINHOLE");
            (
                id,
                "PINHOLE".into(),
                b.u64(),
                b.u64(),
                (0..4).map(|_| b.f64()).collect(),
            )
        })
        .collect();
    assert!(b.0.is_empty());
    let mut b = Bytes(&imgs);
    let images = (0..b.u64())
        .map(|_| {
            let id = b.u32();
            let pose = (0..7).map(|_| b.f64()).collect();
            let camera = b.u32();
            let end = b.0.iter().position(|&c| c == 0).unwrap();
            let name = String::from_utf8(b.0[..end].to_vec()).unwrap();
            b.0 = &b.0[end + 1..];
            let n = b.u64();
            let points = (0..n).map(|_| (b.f64(), b.f64(), b.u64() as i64)).collect();
            (id, pose, camera, name, points)
        })
        .collect();
    assert!(b.0.is_empty());
    let mut b = Bytes(&pts);
    let points = (0..b.u64())
        .map(|_| {
            let id = b.u64();
            let xyz = (0..3).map(|_| b.f64()).collect();
            let rgb = b.take::<3>().to_vec();
            let error = b.f64();
            let track = (0..b.u64()).map(|_| (b.u32(), b.u32())).collect();
            (id, xyz, rgb, error, track)
        })
        .collect();
    assert!(b.0.is_empty());
    Model {
        cameras,
        images,
        points,
    }
}

/// The text model of `dir` as the same numbers.
pub fn read_text(dir: &Path) -> Model {
    let read = |n: &str| std::fs::read_to_string(dir.join(n)).unwrap();
    let data = |text: &str| -> Vec<String> {
        text.split('\n')
            .filter(|l| !l.starts_with('#'))
            .map(String::from)
            .collect()
    };
    let f = |s: &str| s.parse::<f64>().unwrap();
    // Coordinates are f32 in the cloud: their text holds an f32's shortest digits.
    let g = |s: &str| f64::from(s.parse::<f32>().unwrap());
    let cameras = data(&read("cameras.txt"))
        .iter()
        .filter(|l| !l.is_empty())
        .map(|l| {
            let t: Vec<&str> = l.split(' ').collect();
            let n = |i: usize| t[i].parse::<u64>().unwrap();
            (
                n(0) as u32,
                t[1].into(),
                n(2),
                n(3),
                t[4..].iter().map(|s| f(s)).collect(),
            )
        })
        .collect();
    let lines = data(&read("images.txt"));
    // Two lines an image, then the file's final newline.
    assert_eq!(lines.len() % 2, 1);
    let images = lines
        .chunks_exact(2)
        .map(|pair| {
            let t: Vec<&str> = pair[0].split(' ').collect();
            let p: Vec<&str> = pair[1].split(' ').filter(|s| !s.is_empty()).collect();
            let points = p
                .chunks(3)
                .map(|c| (g(c[0]), g(c[1]), c[2].parse().unwrap()))
                .collect();
            let id = t[0].parse().unwrap();
            let pose = t[1..8].iter().map(|s| f(s)).collect();
            (id, pose, t[8].parse().unwrap(), t[9].into(), points)
        })
        .collect();
    let points = data(&read("points3D.txt"))
        .iter()
        .filter(|l| !l.is_empty())
        .map(|l| {
            let t: Vec<&str> = l.split(' ').collect();
            let track = t[8..]
                .chunks(2)
                .map(|c| (c[0].parse().unwrap(), c[1].parse().unwrap()))
                .collect();
            let rgb = t[4..7].iter().map(|s| s.parse().unwrap()).collect();
            let xyz = t[1..4].iter().map(|s| g(s)).collect();
            (t[0].parse().unwrap(), xyz, rgb, f(t[7]), track)
        })
        .collect();
    Model {
        cameras,
        images,
        points,
    }
}
