//! Time and memory per frame of the point-cloud fusion (`wint3r::fuse`), at the model's most
//! common resolution (512×384) with the default neighbourhood (8 frames).
//!
//! The frames are a rendered scene (a wall, a box face and a board, fronto-parallel, seen by a
//! camera that slides sideways), built outside the timed loop. `fuse/push_frame` is one frame
//! pushed into a fuser that already holds a full neighbourhood: its comparison with the eight
//! frames before it, the unions, and the points of the frame that leaves. Printed once: the
//! bytes the fuser holds (frames, union-find, scratch and open tracks) at its peak, and the mean
//! track length. RAYON_NUM_THREADS=1 gives the one-thread cost.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use ndarray::{Array2, Array3};
use wint3r::engine::frame::CropGeometry;
use wint3r::fuse::{Camera, FuseFrame, FuseOptions, Fuser};

const H: usize = 384;
const W: usize = 512;
const F: f64 = 400.0;
/// Frames rendered; the timed loop cycles through them with increasing indices.
const FRAMES: usize = 24;

struct Frame {
    world: Array3<f32>,
    conf: Array2<f32>,
    colors: Array3<u8>,
    x: f64,
}

fn render(i: usize) -> Frame {
    // 0.02 per frame: the wall (depth 8) moves 1 px, the box (4) 2 px, the board (2) 4 px.
    let x = 0.02 * i as f64;
    let planes = [(8.0, -1e3, 1e3), (4.0, -0.8, 0.6), (2.0, -0.1, 0.3)];
    let mut f = Frame {
        world: Array3::zeros((H, W, 3)),
        conf: Array2::zeros((H, W)),
        colors: Array3::zeros((H, W, 3)),
        x,
    };
    for v in 0..H {
        for u in 0..W {
            let ray = [
                (u as f64 + 0.5 - W as f64 / 2.0) / F,
                (v as f64 + 0.5 - H as f64 / 2.0) / F,
            ];
            let z = planes
                .iter()
                .filter(|p| (p.1..p.2).contains(&(x + p.0 * ray[0])))
                .map(|p| p.0)
                .fold(f64::INFINITY, f64::min);
            let p = [x + z * ray[0], z * ray[1], z];
            for (c, x) in p.iter().enumerate() {
                f.world[(v, u, c)] = *x as f32;
            }
            f.conf[(v, u)] = 1.0 + ((u + v) % 7) as f32;
            f.colors[(v, u, 0)] = (z * 30.0) as u8;
        }
    }
    f
}

fn view(f: &Frame, index: u32) -> FuseFrame<'_> {
    FuseFrame {
        index,
        points_world: f.world.view(),
        conf: f.conf.view(),
        colors: f.colors.view(),
        keep: None,
        camera: Camera {
            r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            t: [-f.x, 0.0, 0.0],
            fx: F,
            fy: F,
            cx: W as f64 / 2.0,
            cy: H as f64 / 2.0,
        },
        crop: CropGeometry::identity(W as u32, H as u32),
    }
}

fn bench(c: &mut Criterion) {
    let frames: Vec<Frame> = (0..FRAMES).map(render).collect();
    // Indices go on past FRAMES by whole laps so that each frame keeps its camera.
    let frame_at = |n: usize| {
        let lap = n / FRAMES;
        let i = if lap.is_multiple_of(2) {
            n % FRAMES
        } else {
            FRAMES - 1 - n % FRAMES
        };
        (&frames[i], n as u32)
    };
    let opts = FuseOptions::default();

    // Memory and track lengths over one pass through the rendered frames.
    let mut fuser = Fuser::new(opts);
    let mut peak = 0;
    for n in 0..FRAMES {
        let (f, index) = frame_at(n);
        fuser.push(&view(f, index), &mut |_| Ok(())).unwrap();
        peak = peak.max(fuser.held_bytes());
    }
    fuser.finish(&mut |_| Ok(())).unwrap();
    let s = fuser.stats();
    eprintln!(
        "fuse: {W}x{H}, {} neighbours: peak {:.1} MiB held ({:.1} MiB a frame), {} pixels -> {} points, mean track length {:.2}",
        opts.neighbours,
        peak as f64 / (1 << 20) as f64,
        peak as f64 / (1 << 20) as f64 / (opts.neighbours + 1) as f64,
        s.observations,
        s.points,
        s.mean_track_length()
    );

    let mut g = c.benchmark_group("fuse");
    g.throughput(Throughput::Elements((W * H) as u64));
    g.sample_size(20);
    let mut fuser = Fuser::new(opts);
    let mut n = 0;
    for _ in 0..opts.neighbours {
        let (f, index) = frame_at(n);
        fuser.push(&view(f, index), &mut |_| Ok(())).unwrap();
        n += 1;
    }
    g.bench_function("push_frame", |b| {
        b.iter(|| {
            let (f, index) = frame_at(n);
            let mut out = 0usize;
            fuser
                .push(&view(f, index), &mut |_| {
                    out += 1;
                    Ok(())
                })
                .unwrap();
            n += 1;
            out
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
