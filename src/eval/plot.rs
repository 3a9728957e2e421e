//! `--plot`: the trajectory seen from above (ground truth against the Sim(3)-aligned estimate)
//! and the per-frame errors, drawn as PNG with the `image` crate and a built-in 5×7 pixel font
//! (no font files, no plotting stack).

use std::io::Cursor;
use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};

use super::report::Report;
use crate::fs::atomic;
use crate::{Error, Result};

const WHITE: Rgb<u8> = Rgb([255, 255, 255]);
const BLACK: Rgb<u8> = Rgb([0, 0, 0]);
const GREY: Rgb<u8> = Rgb([200, 200, 200]);
const TRUTH: Rgb<u8> = Rgb([30, 30, 30]);
const ESTIMATE: Rgb<u8> = Rgb([220, 40, 30]);
const SERIES: Rgb<u8> = Rgb([30, 90, 200]);
/// Glyph pixels are drawn as squares of this many image pixels.
const TEXT_SCALE: u32 = 2;

/// Rows of a 5-pixel-wide glyph, most significant of the low five bits on the left.
const FONT: &[(char, [u8; 7])] = &[
    (
        'A',
        [
            0b01110, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001,
        ],
    ),
    (
        'B',
        [
            0b11110, 0b10001, 0b10001, 0b11110, 0b10001, 0b10001, 0b11110,
        ],
    ),
    (
        'C',
        [
            0b01110, 0b10001, 0b10000, 0b10000, 0b10000, 0b10001, 0b01110,
        ],
    ),
    (
        'D',
        [
            0b11110, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b11110,
        ],
    ),
    (
        'E',
        [
            0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b11111,
        ],
    ),
    (
        'F',
        [
            0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b10000,
        ],
    ),
    (
        'G',
        [
            0b01110, 0b10001, 0b10000, 0b10111, 0b10001, 0b10001, 0b01111,
        ],
    ),
    (
        'H',
        [
            0b10001, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001,
        ],
    ),
    (
        'I',
        [
            0b01110, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110,
        ],
    ),
    (
        'J',
        [
            0b00111, 0b00010, 0b00010, 0b00010, 0b00010, 0b10010, 0b01100,
        ],
    ),
    (
        'K',
        [
            0b10001, 0b10010, 0b10100, 0b11000, 0b10100, 0b10010, 0b10001,
        ],
    ),
    (
        'L',
        [
            0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b11111,
        ],
    ),
    (
        'M',
        [
            0b10001, 0b11011, 0b10101, 0b10101, 0b10001, 0b10001, 0b10001,
        ],
    ),
    (
        'N',
        [
            0b10001, 0b10001, 0b11001, 0b10101, 0b10011, 0b10001, 0b10001,
        ],
    ),
    (
        'O',
        [
            0b01110, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110,
        ],
    ),
    (
        'P',
        [
            0b11110, 0b10001, 0b10001, 0b11110, 0b10000, 0b10000, 0b10000,
        ],
    ),
    (
        'Q',
        [
            0b01110, 0b10001, 0b10001, 0b10001, 0b10101, 0b10010, 0b01101,
        ],
    ),
    (
        'R',
        [
            0b11110, 0b10001, 0b10001, 0b11110, 0b10100, 0b10010, 0b10001,
        ],
    ),
    (
        'S',
        [
            0b01111, 0b10000, 0b10000, 0b01110, 0b00001, 0b00001, 0b11110,
        ],
    ),
    (
        'T',
        [
            0b11111, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100,
        ],
    ),
    (
        'U',
        [
            0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110,
        ],
    ),
    (
        'V',
        [
            0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100,
        ],
    ),
    (
        'W',
        [
            0b10001, 0b10001, 0b10001, 0b10101, 0b10101, 0b10101, 0b01010,
        ],
    ),
    (
        'X',
        [
            0b10001, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001, 0b10001,
        ],
    ),
    (
        'Y',
        [
            0b10001, 0b10001, 0b01010, 0b00100, 0b00100, 0b00100, 0b00100,
        ],
    ),
    (
        'Z',
        [
            0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b11111,
        ],
    ),
    (
        '0',
        [
            0b01110, 0b10001, 0b10011, 0b10101, 0b11001, 0b10001, 0b01110,
        ],
    ),
    (
        '1',
        [
            0b00100, 0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110,
        ],
    ),
    (
        '2',
        [
            0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b01000, 0b11111,
        ],
    ),
    (
        '3',
        [
            0b11111, 0b00010, 0b00100, 0b00010, 0b00001, 0b10001, 0b01110,
        ],
    ),
    (
        '4',
        [
            0b00010, 0b00110, 0b01010, 0b10010, 0b11111, 0b00010, 0b00010,
        ],
    ),
    (
        '5',
        [
            0b11111, 0b10000, 0b11110, 0b00001, 0b00001, 0b10001, 0b01110,
        ],
    ),
    (
        '6',
        [
            0b00110, 0b01000, 0b10000, 0b11110, 0b10001, 0b10001, 0b01110,
        ],
    ),
    (
        '7',
        [
            0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b01000, 0b01000,
        ],
    ),
    (
        '8',
        [
            0b01110, 0b10001, 0b10001, 0b01110, 0b10001, 0b10001, 0b01110,
        ],
    ),
    (
        '9',
        [
            0b01110, 0b10001, 0b10001, 0b01111, 0b00001, 0b00010, 0b01100,
        ],
    ),
    (
        '.',
        [
            0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b01100, 0b01100,
        ],
    ),
    (
        '-',
        [
            0b00000, 0b00000, 0b00000, 0b11111, 0b00000, 0b00000, 0b00000,
        ],
    ),
    (
        '+',
        [
            0b00000, 0b00100, 0b00100, 0b11111, 0b00100, 0b00100, 0b00000,
        ],
    ),
    (
        '(',
        [
            0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0b00100, 0b00010,
        ],
    ),
    (
        ')',
        [
            0b01000, 0b00100, 0b00010, 0b00010, 0b00010, 0b00100, 0b01000,
        ],
    ),
    (
        ',',
        [
            0b00000, 0b00000, 0b00000, 0b00000, 0b01100, 0b00100, 0b01000,
        ],
    ),
    (
        ':',
        [
            0b00000, 0b01100, 0b01100, 0b00000, 0b01100, 0b01100, 0b00000,
        ],
    ),
    (
        '=',
        [
            0b00000, 0b00000, 0b11111, 0b00000, 0b11111, 0b00000, 0b00000,
        ],
    ),
    (
        '/',
        [
            0b00000, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b00000,
        ],
    ),
];

/// Writes `trajectory_top.png` and `per_frame_error.png` into `dir`; returns their paths.
pub fn write(report: &Report, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let top = dir.join("trajectory_top.png");
    save(&trajectory_top(report), &top)?;
    let errors = dir.join("per_frame_error.png");
    save(&per_frame_error(report), &errors)?;
    Ok(vec![top, errors])
}

fn save(img: &RgbImage, path: &Path) -> Result<()> {
    let mut bytes = Vec::new();
    img.write_to(&mut Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(|e| Error::io(path, std::io::Error::other(e.to_string())))?;
    atomic::write_bytes(path, &bytes)
}

/// A data rectangle mapped onto a pixel rectangle.
struct Axes {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    left: i64,
    top: i64,
    width: i64,
    height: i64,
}

impl Axes {
    fn px(&self, x: f64, y: f64) -> (i64, i64) {
        let u = self.left as f64 + (x - self.x0) / (self.x1 - self.x0) * self.width as f64;
        let v = self.top as f64 + (self.y1 - y) / (self.y1 - self.y0) * self.height as f64;
        (u.round() as i64, v.round() as i64)
    }

    /// Frame, grid lines and tick labels at "nice" steps.
    fn draw(&self, img: &mut RgbImage, x_label: &str, y_label: &str) {
        for t in ticks(self.x0, self.x1) {
            let (u, _) = self.px(t, self.y0);
            line(img, (u, self.top), (u, self.top + self.height), GREY, 1);
            let s = label(t, self.x1 - self.x0);
            text(
                img,
                u - text_width(&s) / 2,
                self.top + self.height + 8,
                &s,
                BLACK,
            );
        }
        for t in ticks(self.y0, self.y1) {
            let (_, v) = self.px(self.x0, t);
            line(img, (self.left, v), (self.left + self.width, v), GREY, 1);
            let s = label(t, self.y1 - self.y0);
            text(img, self.left - 8 - text_width(&s), v - 7, &s, BLACK);
        }
        let (l, t, r, b) = (
            self.left,
            self.top,
            self.left + self.width,
            self.top + self.height,
        );
        for (a, z) in [
            ((l, t), (r, t)),
            ((r, t), (r, b)),
            ((r, b), (l, b)),
            ((l, b), (l, t)),
        ] {
            line(img, a, z, BLACK, 1);
        }
        text(
            img,
            l + self.width / 2 - text_width(x_label) / 2,
            b + 30,
            x_label,
            BLACK,
        );
        text(img, l, t - 22, y_label, BLACK);
    }
}

/// Range of values with a margin; a flat range gets a unit width.
fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 * hi.abs().max(1.0) {
        return (lo - 0.5, hi + 0.5);
    }
    let m = 0.05 * (hi - lo);
    (lo - m, hi + m)
}

fn step(span: f64) -> f64 {
    let raw = span / 6.0;
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * p)
}

fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let s = step(hi - lo);
    let mut t = (lo / s).ceil() * s;
    let mut out = Vec::new();
    while t <= hi && out.len() < 20 {
        out.push(if t.abs() < s * 1e-9 { 0.0 } else { t });
        t += s;
    }
    out
}

fn label(v: f64, span: f64) -> String {
    let decimals = (-step(span).log10().floor()).max(0.0) as usize;
    format!("{v:.decimals$}")
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

fn dot(img: &mut RgbImage, (x, y): (i64, i64), r: i64, c: Rgb<u8>) {
    for dy in -r..=r {
        for dx in -r..=r {
            if dx * dx + dy * dy <= r * r {
                put(img, x + dx, y + dy, c);
            }
        }
    }
}

/// Bresenham's line, about `width` pixels thick.
fn line(img: &mut RgbImage, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: Rgb<u8>, width: i64) {
    let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
    let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
    let (mut x, mut y, mut err) = (x0, y0, dx + dy);
    for _ in 0..=(dx - dy).min(100_000) {
        dot(img, (x, y), width / 2, c);
        if x == x1 && y == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

fn text_width(s: &str) -> i64 {
    (s.chars().count() as i64) * 6 * TEXT_SCALE as i64
}

/// Upper-case text in the built-in font; characters it lacks are left blank.
fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, c: Rgb<u8>) {
    let k = TEXT_SCALE as i64;
    for (n, ch) in s.chars().flat_map(char::to_uppercase).enumerate() {
        let Some((_, rows)) = FONT.iter().find(|g| g.0 == ch) else {
            continue;
        };
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..5 {
                if bits & (0b10000 >> col) != 0 {
                    for dy in 0..k {
                        for dx in 0..k {
                            put(
                                img,
                                x + (n as i64 * 6 + col) * k + dx,
                                y + r as i64 * k + dy,
                                c,
                            );
                        }
                    }
                }
            }
        }
    }
}

fn legend(img: &mut RgbImage, x: i64, y: i64, items: &[(&str, Rgb<u8>)]) {
    for (i, (name, c)) in items.iter().enumerate() {
        let y = y + 22 * i as i64;
        line(img, (x, y + 7), (x + 24, y + 7), *c, 3);
        text(img, x + 32, y, name, BLACK);
    }
}

/// x against z (OpenCV: x right, z forward, so this is the view from above), equal scales.
fn trajectory_top(report: &Report) -> RgbImage {
    let (w, h) = (900u32, 800u32);
    let mut img = RgbImage::from_pixel(w, h, WHITE);
    let gt: Vec<(f64, f64)> = report.gt_positions.iter().map(|p| (p[0], p[2])).collect();
    let est: Vec<(f64, f64)> = report
        .trajectory
        .sim3
        .aligned_positions
        .iter()
        .map(|p| (p.x, p.z))
        .collect();
    let (mut x0, mut x1) = range(gt.iter().chain(&est).map(|p| p.0));
    let (mut y0, mut y1) = range(gt.iter().chain(&est).map(|p| p.1));
    let (left, top, pw, ph) = (110i64, 60i64, 760i64, 640i64);
    // Equal scale on both axes: widen the narrower range.
    let per_px = ((x1 - x0) / pw as f64).max((y1 - y0) / ph as f64);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    (x0, x1) = (cx - per_px * pw as f64 / 2.0, cx + per_px * pw as f64 / 2.0);
    (y0, y1) = (cy - per_px * ph as f64 / 2.0, cy + per_px * ph as f64 / 2.0);
    let axes = Axes {
        x0,
        x1,
        y0,
        y1,
        left,
        top,
        width: pw,
        height: ph,
    };
    axes.draw(&mut img, "x", "z");
    for (series, c) in [(&gt, TRUTH), (&est, ESTIMATE)] {
        for pair in series.windows(2) {
            line(
                &mut img,
                axes.px(pair[0].0, pair[0].1),
                axes.px(pair[1].0, pair[1].1),
                c,
                2,
            );
        }
        for p in series.iter() {
            dot(&mut img, axes.px(p.0, p.1), 3, c);
        }
    }
    let t = &report.trajectory.sim3;
    let title = format!(
        "top view, sim3 aligned: ATE rmse {:.4}, scale {:.4}",
        t.ate.rmse, t.scale
    );
    text(&mut img, left, 12, &title, BLACK);
    legend(
        &mut img,
        left + 10,
        top + 10,
        &[("ground truth", TRUTH), ("estimate", ESTIMATE)],
    );
    img
}

/// ATE per frame (sim3) and, when depth was scored, Abs Rel per frame, one panel each.
fn per_frame_error(report: &Report) -> RgbImage {
    let panels: Vec<(&str, Vec<(f64, f64)>)> = {
        let ate = report
            .per_frame
            .iter()
            .map(|f| (f.index as f64, f.ate_sim3))
            .collect();
        let abs_rel: Vec<(f64, f64)> = report
            .per_frame
            .iter()
            .filter_map(|f| f.abs_rel_per_frame_median.map(|a| (f.index as f64, a)))
            .collect();
        let mut p = vec![("ATE (sim3) per frame", ate)];
        if !abs_rel.is_empty() {
            p.push(("depth Abs Rel per frame (median scaled)", abs_rel));
        }
        p
    };
    let (w, panel_h) = (900u32, 380u32);
    let mut img = RgbImage::from_pixel(w, panel_h * panels.len() as u32, WHITE);
    for (k, (name, pts)) in panels.iter().enumerate() {
        let (x0, x1) = range(pts.iter().map(|p| p.0));
        let (_, y1) = range(pts.iter().map(|p| p.1));
        let top = k as i64 * panel_h as i64 + 50;
        let axes = Axes {
            x0,
            x1,
            y0: 0.0,
            y1: y1.max(1e-12),
            left: 110,
            top,
            width: 760,
            height: 270,
        };
        axes.draw(&mut img, "frame", name);
        for pair in pts.windows(2) {
            line(
                &mut img,
                axes.px(pair[0].0, pair[0].1),
                axes.px(pair[1].0, pair[1].1),
                SERIES,
                2,
            );
        }
        for p in pts {
            dot(&mut img, axes.px(p.0, p.1), 3, SERIES);
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_inside_the_range() {
        let t = ticks(0.0, 1.0);
        assert_eq!(t.len(), 6, "{t:?}");
        assert!(t[0] == 0.0 && (t[5] - 1.0).abs() < 1e-12, "{t:?}");
        assert_eq!(label(0.4, 1.0), "0.4");
        assert_eq!(label(20.0, 100.0), "20");
        for t in ticks(-3.7, 12.1) {
            assert!((-3.7..=12.1).contains(&t));
        }
    }

    #[test]
    fn text_draws_only_known_glyphs() {
        let mut img = RgbImage::from_pixel(40, 20, WHITE);
        text(&mut img, 0, 0, "~", BLACK);
        assert!(img.pixels().all(|p| *p == WHITE));
        text(&mut img, 0, 0, "1", BLACK);
        assert!(img.pixels().any(|p| *p == BLACK));
    }
}
