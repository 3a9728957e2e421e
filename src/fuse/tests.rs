//! A scene of fronto-parallel rectangles seen by cameras that slide along x: with focal 8 and
//! steps of 0.5, a plane at depth 2 moves 2 pixels a frame and one at depth 4 moves 1, so every
//! pixel centre lands on a pixel centre of the other frames and the expected tracks are exact.

use std::collections::BTreeMap;

use ndarray::{Array2, Array3};

use super::*;
use crate::engine::frame::CropGeometry;

const F: f64 = 8.0;
const H: usize = 6;
const W: usize = 16;

/// (depth, x range): the far wall and a near board in front of part of it.
const PLANES: [(f64, f64, f64); 2] = [(4.0, -100.0, 100.0), (2.0, -0.4, 0.6)];

struct Rendered {
    world: Array3<f32>,
    conf: Array2<f32>,
    colors: Array3<u8>,
    /// Which plane and which world x (in 1/64 units, exact) each pixel sees.
    seen: Array2<(usize, i64)>,
}

fn camera_x(i: usize) -> f64 {
    0.5 * i as f64
}

fn camera(i: usize) -> Camera {
    Camera {
        r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        t: [-camera_x(i), 0.0, 0.0],
        fx: F,
        fy: F,
        cx: W as f64 / 2.0,
        cy: H as f64 / 2.0,
    }
}

fn render(i: usize) -> Rendered {
    let mut r = Rendered {
        world: Array3::zeros((H, W, 3)),
        conf: Array2::zeros((H, W)),
        colors: Array3::zeros((H, W, 3)),
        seen: Array2::from_elem((H, W), (0, 0)),
    };
    for v in 0..H {
        for u in 0..W {
            let (rx, ry) = (
                (u as f64 + 0.5 - W as f64 / 2.0) / F,
                (v as f64 + 0.5 - H as f64 / 2.0) / F,
            );
            let hit = PLANES
                .iter()
                .enumerate()
                .filter_map(|(k, &(z, x0, x1))| {
                    let x = camera_x(i) + z * rx;
                    (x >= x0 && x < x1).then_some((z, k, x))
                })
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let (z, k, x) = hit.expect("the wall fills the view");
            let p = [x, z * ry, z];
            for (c, x) in p.iter().enumerate() {
                r.world[(v, u, c)] = *x as f32;
            }
            r.conf[(v, u)] = 1.0 + (u % 3) as f32 + i as f32;
            r.colors[(v, u, 0)] = (k * 100) as u8;
            r.seen[(v, u)] = (k, (x * 64.0).round() as i64 * 64 + v as i64);
        }
    }
    r
}

fn frame<'a>(i: usize, r: &'a Rendered) -> FuseFrame<'a> {
    FuseFrame {
        index: i as u32,
        points_world: r.world.view(),
        conf: r.conf.view(),
        colors: r.colors.view(),
        keep: None,
        camera: camera(i),
        crop: CropGeometry::identity(W as u32, H as u32),
    }
}

fn fuse(n: usize, opts: FuseOptions) -> (Vec<FusedPoint>, FuseStats, Vec<Rendered>) {
    let frames: Vec<Rendered> = (0..n).map(render).collect();
    let mut fuser = Fuser::new(opts);
    let mut out = Vec::new();
    for (i, r) in frames.iter().enumerate() {
        fuser
            .push(&frame(i, r), &mut |p| {
                out.push(p.clone());
                Ok(())
            })
            .unwrap();
    }
    fuser
        .finish(&mut |p| {
            out.push(p.clone());
            Ok(())
        })
        .unwrap();
    (out, fuser.stats().clone(), frames)
}

/// (frame, column, row) of an observation.
type Seen = (u32, usize, usize);

/// The expected tracks: the (frame, pixel) sets that see one surface point.
fn expected(frames: &[Rendered]) -> Vec<Vec<Seen>> {
    let mut by_point: BTreeMap<(usize, i64), Vec<Seen>> = BTreeMap::new();
    for (i, r) in frames.iter().enumerate() {
        for ((v, u), &id) in r.seen.indexed_iter() {
            by_point.entry(id).or_default().push((i as u32, u, v));
        }
    }
    let mut tracks: Vec<_> = by_point.into_values().collect();
    tracks.sort();
    tracks
}

fn got(points: &[FusedPoint]) -> Vec<Vec<Seen>> {
    let mut tracks: Vec<Vec<Seen>> = points
        .iter()
        .map(|p| {
            p.track
                .iter()
                .map(|o| (o.frame, (o.x - 0.5) as usize, (o.y - 0.5) as usize))
                .collect()
        })
        .collect();
    tracks.sort();
    tracks
}

#[test]
fn tracks_are_exactly_the_pixels_that_see_one_point() {
    let (points, stats, frames) = fuse(6, FuseOptions::default());
    let want = expected(&frames);
    assert_eq!(got(&points), want);
    // The board hides part of the wall in every frame, and the wall is seen past the board's
    // edges: both kinds of track are there, and some are long.
    assert!(want.iter().any(|t| t.len() >= 5));
    assert_eq!(stats.frames, 6);
    assert_eq!(stats.observations, (6 * H * W) as u64);
    assert_eq!(stats.points, points.len() as u64);
    assert_eq!(stats.track_lengths.iter().sum::<u64>(), stats.points);
    let obs: u64 = (0..stats.track_lengths.len())
        .map(|n| n as u64 * stats.track_lengths[n])
        .sum();
    assert_eq!(obs, stats.observations);
    // A track is one surface point: the mean is that point, colour and confidence are of the
    // surest observation.
    for p in &points {
        let first = p.track[0];
        let r = &frames[first.frame as usize];
        let (u, v) = ((first.x - 0.5) as usize, (first.y - 0.5) as usize);
        for c in 0..3 {
            assert!((p.xyz[c] - r.world[(v, u, c)]).abs() < 1e-5, "{p:?}");
        }
        let best = p
            .track
            .iter()
            .map(|o| frames[o.frame as usize].conf[((o.y - 0.5) as usize, (o.x - 0.5) as usize)])
            .fold(f32::MIN, f32::max);
        assert_eq!(p.conf, best);
        assert!(p.track.windows(2).all(|w| w[0].frame < w[1].frame));
    }
}

#[test]
fn a_small_neighbourhood_still_chains_tracks_across_it() {
    // Each frame compared with the one before only: a wall point seen by frames 0..5 is still
    // one track, through the chain of neighbouring pairs.
    let opts = FuseOptions {
        neighbours: 1,
        ..FuseOptions::default()
    };
    let (points, _, frames) = fuse(6, opts);
    let want = expected(&frames);
    // Chains break only where a frame in between does not see the point (the board passes in
    // front of it): those tracks come out in pieces, every piece a run of consecutive frames.
    let got = got(&points);
    assert!(got.len() >= want.len());
    let mut pieces: Vec<_> = got.iter().flatten().copied().collect();
    pieces.sort();
    let mut all: Vec<_> = want.iter().flatten().copied().collect();
    all.sort();
    assert_eq!(pieces, all);
    for t in &got {
        assert!(t.windows(2).all(|w| w[1].0 == w[0].0 + 1), "{t:?}");
        assert!(
            want.iter().any(|w| t.iter().all(|o| w.contains(o))),
            "{t:?}"
        );
    }
    let longest = got.iter().map(Vec::len).max().unwrap();
    assert_eq!(longest, 6);
}

#[test]
fn tracks_never_exceed_the_cap_and_the_tolerance_decides_agreement() {
    let opts = FuseOptions {
        max_track: 2,
        ..FuseOptions::default()
    };
    let (points, _, _) = fuse(5, opts);
    assert!(points.iter().all(|p| p.track.len() <= 2));
    assert!(points.iter().any(|p| p.track.len() == 2));

    // Frame 1's depth scaled by 1.1: beyond a 2% tolerance nothing of it agrees with frame 0.
    let a = render(0);
    let mut b = render(1);
    b.world.mapv_inplace(|x| x * 1.1);
    let count = |rtol: f32| {
        let mut fuser = Fuser::new(FuseOptions {
            depth_rtol: rtol,
            ..FuseOptions::default()
        });
        let mut n = 0;
        let mut out = |_p: &FusedPoint| {
            n += 1;
            Ok(())
        };
        fuser.push(&frame(0, &a), &mut out).unwrap();
        fuser.push(&frame(1, &b), &mut out).unwrap();
        fuser.finish(&mut out).unwrap();
        n
    };
    assert_eq!(count(0.02), 2 * H * W);
    assert!(count(0.5) < 2 * H * W);
}

#[test]
fn kept_pixels_only_and_frames_in_order() {
    let r = render(0);
    let mut keep = Array2::from_elem((H, W), true);
    keep[(0, 0)] = false;
    let mut f = frame(0, &r);
    f.keep = Some(keep.view());
    let mut fuser = Fuser::new(FuseOptions::default());
    let mut n = 0;
    fuser
        .push(&f, &mut |_| {
            n += 1;
            Ok(())
        })
        .unwrap();
    let again = fuser.push(&frame(0, &r), &mut |_| Ok(())).unwrap_err();
    assert!(again.to_string().contains("came after"), "{again}");
    fuser
        .finish(&mut |_| {
            n += 1;
            Ok(())
        })
        .unwrap();
    assert_eq!(n, H * W - 1);
}

#[test]
fn memory_is_bounded_by_the_neighbourhood() {
    let opts = FuseOptions {
        neighbours: 2,
        ..FuseOptions::default()
    };
    let frames: Vec<Rendered> = (0..12).map(render).collect();
    let mut fuser = Fuser::new(opts);
    let mut peak = 0;
    for (i, r) in frames.iter().enumerate() {
        fuser.push(&frame(i, r), &mut |_| Ok(())).unwrap();
        assert!(fuser.held <= 2);
        peak = peak.max(fuser.held_bytes());
    }
    // Three frames' buffers (two held, one spare) and the open tracks of two frames.
    assert!(peak < 3 * H * W * 31 + 2 * H * W * 200, "{peak}");
}

/// A scene no exact grid describes: cameras that turn and move, a wavy surface with steps, depth
/// noise about the tolerance, holes in the keep mask, non-finite points, confidences with ties,
/// zeros and NaNs, and a crop.
fn rough_frames(n: usize, h: usize, w: usize) -> Vec<(Rendered, Camera, Array2<bool>)> {
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut rand = move || {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    let f = 0.9 * w as f64;
    (0..n)
        .map(|i| {
            let a = 0.012 * i as f64;
            let (s, c) = a.sin_cos();
            let r = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]];
            let centre = [0.03 * i as f64, 0.005 * i as f64, 0.01 * i as f64];
            let t = [0, 1, 2].map(|k| -(0..3).map(|j| r[k][j] * centre[j]).sum::<f64>());
            let cam = Camera {
                r,
                t,
                fx: f,
                fy: f * 1.01,
                cx: w as f64 / 2.0 + 0.3,
                cy: h as f64 / 2.0 - 0.2,
            };
            let mut rd = Rendered {
                world: Array3::zeros((h, w, 3)),
                conf: Array2::zeros((h, w)),
                colors: Array3::zeros((h, w, 3)),
                seen: Array2::from_elem((h, w), (0, 0)),
            };
            let mut keep = Array2::from_elem((h, w), true);
            for v in 0..h {
                for u in 0..w {
                    let ray = [
                        (u as f64 + 0.5 - cam.cx) / cam.fx,
                        (v as f64 + 0.5 - cam.cy) / cam.fy,
                        1.0,
                    ];
                    let step = if (u + 2 * i) % 17 < 5 { 0.6 } else { 0.0 };
                    let z =
                        (3.0 + 0.4 * (0.3 * u as f64).sin() - step) * (1.0 + 0.03 * (rand() - 0.5));
                    let pc = ray.map(|x| x * z);
                    // World = Rᵀ (p − t).
                    let world: [f64; 3] =
                        [0, 1, 2].map(|k| (0..3).map(|j| r[j][k] * (pc[j] - t[j])).sum());
                    for (k, x) in world.iter().enumerate() {
                        rd.world[(v, u, k)] = *x as f32;
                    }
                    let roll = rand();
                    if roll < 0.01 {
                        rd.world[(v, u, 1)] = f32::NAN;
                    } else if roll < 0.02 {
                        rd.world[(v, u, 2)] = f32::INFINITY;
                    }
                    keep[(v, u)] = rand() > 0.05;
                    rd.conf[(v, u)] = match (rand() * 20.0) as u32 {
                        0 => 0.0,
                        1 => f32::NAN,
                        2 => -1.0,
                        k => (k % 4) as f32 + 0.5,
                    };
                    for k in 0..3 {
                        rd.colors[(v, u, k)] = (rand() * 255.0) as u8;
                    }
                }
            }
            (rd, cam, keep)
        })
        .collect()
}

/// (xyz, rgb, conf, track) of every point in order, floats as bits.
type Bits = (Vec<u32>, [u8; 3], u32, Vec<(u32, u32, u32)>);

fn bits(p: &FusedPoint) -> Bits {
    (
        p.xyz.iter().map(|x| x.to_bits()).collect(),
        p.rgb,
        p.conf.to_bits(),
        p.track
            .iter()
            .map(|o| (o.frame, o.x.to_bits(), o.y.to_bits()))
            .collect(),
    )
}

#[test]
fn the_fusion_gives_the_reference_fusions_bits() {
    let (h, w) = (30, 44);
    let frames = rough_frames(23, h, w);
    let crop = CropGeometry {
        resized_w: 50,
        resized_h: 36,
        crop_x: 3,
        crop_y: 2,
        orig_w: 100,
        orig_h: 72,
    };
    let cases = [
        FuseOptions::default(),
        FuseOptions {
            depth_rtol: 0.05,
            neighbours: 3,
            max_track: 4,
        },
        FuseOptions {
            depth_rtol: 0.01,
            neighbours: 12,
            max_track: 64,
        },
    ];
    for opts in cases {
        let mut fast = Fuser::new(opts);
        let mut slow = reference::Fuser::new(opts);
        let (mut got, mut want) = (Vec::new(), Vec::new());
        for (i, (r, cam, keep)) in frames.iter().enumerate() {
            // Every fifth frame is skipped in the numbering, and one in three has all pixels kept.
            let f = FuseFrame {
                index: (i + i / 5) as u32,
                points_world: r.world.view(),
                conf: r.conf.view(),
                colors: r.colors.view(),
                keep: (i % 3 != 0).then(|| keep.view()),
                camera: *cam,
                crop,
            };
            fast.push(&f, &mut |p| {
                got.push(bits(p));
                Ok(())
            })
            .unwrap();
            slow.push(&f, &mut |p| {
                want.push(bits(p));
                Ok(())
            })
            .unwrap();
            if i == 15 {
                // A finish in the middle: both start afresh.
                fast.finish(&mut |p| {
                    got.push(bits(p));
                    Ok(())
                })
                .unwrap();
                slow.finish(&mut |p| {
                    want.push(bits(p));
                    Ok(())
                })
                .unwrap();
            }
        }
        fast.finish(&mut |p| {
            got.push(bits(p));
            Ok(())
        })
        .unwrap();
        slow.finish(&mut |p| {
            want.push(bits(p));
            Ok(())
        })
        .unwrap();
        assert_eq!(fast.stats(), slow.stats(), "{opts:?}");
        assert_eq!(got.len(), want.len(), "{opts:?}");
        assert!(got == want, "{opts:?}");
        // The scene fuses, and hits the cap and the frame rule.
        let s = fast.stats();
        assert!(s.points < s.observations / 2, "{opts:?}: {s:?}");
        assert!(s.track_lengths.len() > 3, "{opts:?}: {s:?}");
    }
}
