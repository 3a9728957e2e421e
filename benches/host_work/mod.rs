//! The CLI's own work per frame outside the four graphs, at 512x384 (samples/scene's 640x480
//! JPEGs, resized): decoding, the rest of preprocessing, the point filters, focal estimation,
//! the world transform of the point map, and the writers' per-frame work. The maps are real:
//! the committed tiny graphs run the sequence once, outside the timed loops, so the filters see
//! the depth edges and the focal fit the outliers of a real reconstruction.
//!
//! Groups (criterion ids `host/<step>`): `decode_jpeg`, `resize_crop`, `normalise`, `filters`
//! (all default filters with their counts, as `wint3r reconstruct` runs them), `depth_edge`,
//! `estimate_focal`, `transform_points`, `write_points`, `write_cameras`, `write_depth` (each
//! writer alone through [`Writers`], in a fresh output folder per iteration), and
//! `write_defaults` (the default outputs' per-frame work together), and `write_depth_files` (the
//! depth maps' files waited for: `write_depth` is what the run waits for, their writing going on
//! on a thread of its own). Every iteration works on the
//! next of the 8 frames in turn, so a median is over all of them.
//!
//! A module of the `stages` bench binary (its own target would need a manifest entry):
//! `cargo bench --bench stages -- host/` runs these alone. WINT3R_BENCH_HOST_SECS sets the
//! measurement time per step (default 5 s).

use std::path::{Path, PathBuf};
use std::time::Duration;

use criterion::{BatchSize, Criterion, criterion_group};
use wint3r::FrameResult;
use wint3r::engine::geometry;
use wint3r::preprocess::{self, Size};
use wint3r::writers::filter::{FilterOptions, depth_edge, keep_mask_counted};
use wint3r::writers::{FrameContext, OutputSelection, SequenceInfo, Sink, Writers};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The sample frames' files, in order.
fn sample_paths() -> Vec<PathBuf> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(root().join("samples/scene"))
        .expect("samples/scene")
        .map(|e| e.expect("samples/scene entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .collect();
    paths.sort();
    assert!(!paths.is_empty(), "samples/scene has no frames");
    paths
}

/// One frame as the writers get it: the stream's result and the context the CLI builds.
struct Finished {
    result: FrameResult,
    rgb: ndarray::Array3<u8>,
    geometry: preprocess::CropGeometry,
}

/// The sequence through the tiny graphs, every frame's result with its preprocessed image.
fn reconstruct(frames: &[preprocess::Preprocessed]) -> Vec<Finished> {
    let model = super::open(&root().join("onnx/tiny"));
    let mut stream = model.stream::<usize>().expect("stream");
    let mut out = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        out.extend(stream.push(f.tensor.view(), i).expect("push"));
    }
    out.extend(stream.finish().expect("finish"));
    out.sort_by_key(|r| r.index);
    out.into_iter()
        .map(|r| {
            let (result, i) = r.split();
            Finished {
                result,
                rgb: frames[i].rgb.clone(),
                geometry: frames[i].geometry,
            }
        })
        .collect()
}

/// The context `wint3r reconstruct` gives the writers for a frame.
fn context(f: &Finished, name: &str) -> FrameContext {
    let opts = FilterOptions::default();
    let (keep, _) = keep_mask_counted(f.result.points_local.view(), f.result.conf.view(), &opts);
    let mut ctx = FrameContext::new(name, f.geometry, f.rgb.clone());
    ctx.focal = geometry::estimate_focal(f.result.points_local.view(), Some(f.result.conf.view()));
    ctx.keep = Some(keep);
    ctx
}

/// Writers for `selection` in a fresh folder under `parent`, begun on the sequence's size; the
/// folder goes when the returned handle drops.
fn fresh_writers(
    parent: &Path,
    selection: &OutputSelection,
    h: usize,
    w: usize,
) -> (tempfile::TempDir, Writers) {
    let dir = tempfile::tempdir_in(parent).expect("temp dir");
    let mut writers = Writers::new(dir.path(), selection).expect("writers");
    writers
        .begin(&SequenceInfo {
            model_width: w,
            model_height: h,
            expected_frames: None,
        })
        .expect("begin");
    (dir, writers)
}

fn secs() -> u64 {
    std::env::var("WINT3R_BENCH_HOST_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5)
}

fn benches(c: &mut Criterion) {
    if std::env::var("WINT3R_BENCH_TINY").is_ok_and(|v| v == "0") {
        return; // the maps come from the tiny graphs
    }
    let paths = sample_paths();
    let bytes: Vec<Vec<u8>> = paths
        .iter()
        .map(|p| std::fs::read(p).expect("sample frame"))
        .collect();
    let decoded: Vec<image::RgbImage> = bytes
        .iter()
        .zip(&paths)
        .map(|(b, p)| preprocess::decode_rgb(b, p).expect("decode"))
        .collect();
    let size = Size::default();
    let frames = preprocess::load_sequence(&paths, size).expect("preprocess");
    let target = Some(frames[0].target());
    let (h, w, _) = frames[0].rgb.dim();
    assert_eq!((w, h), (512, 384), "samples/scene is 4:3");
    let finished = reconstruct(&frames);
    let names: Vec<String> = paths
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    let contexts: Vec<FrameContext> = finished
        .iter()
        .map(|f| context(f, &names[f.result.index]))
        .collect();
    let n = paths.len();
    let opts = FilterOptions::default();

    let mut g = c.benchmark_group("host");
    g.sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(secs()));
    let mut i = 0usize;
    let mut next = || {
        i += 1;
        (i - 1) % n
    };
    g.bench_function("decode_jpeg", |b| {
        b.iter(|| {
            let k = next();
            preprocess::decode_rgb(&bytes[k], &paths[k]).unwrap()
        })
    });
    g.bench_function("resize_crop", |b| {
        b.iter(|| preprocess::resize_crop(&decoded[next()], size, target).unwrap())
    });
    g.bench_function("normalise", |b| {
        b.iter(|| preprocess::normalise(frames[next()].rgb.view()))
    });
    g.bench_function("filters", |b| {
        b.iter(|| {
            let r = &finished[next()].result;
            keep_mask_counted(r.points_local.view(), r.conf.view(), &opts)
        })
    });
    g.bench_function("depth_edge", |b| {
        b.iter(|| {
            let r = &finished[next()].result;
            let depth = r.points_local.index_axis(ndarray::Axis(2), 2);
            depth_edge(depth, 0.05)
        })
    });
    g.bench_function("estimate_focal", |b| {
        b.iter(|| {
            let r = &finished[next()].result;
            geometry::estimate_focal(r.points_local.view(), Some(r.conf.view()))
        })
    });
    g.bench_function("transform_points", |b| {
        b.iter(|| {
            let r = &finished[next()].result;
            geometry::transform_points(&r.pose, r.points_local.view()).unwrap()
        })
    });
    // The writers' files go to a folder of their own under target/, removed at the end.
    let scratch = tempfile::tempdir_in(root().join("target")).expect("scratch dir");
    let only = |set: fn(&mut OutputSelection)| {
        let mut s = OutputSelection::none();
        set(&mut s);
        s
    };
    let writer_benches = [
        ("write_points", only(|s| s.points_ply = true)),
        ("write_cameras", only(|s| s.cameras_json = true)),
        ("write_depth", only(|s| s.depth = true)),
        ("write_defaults", OutputSelection::defaults()),
    ];
    for (id, selection) in writer_benches {
        g.bench_function(id, |b| {
            b.iter_batched(
                || (fresh_writers(scratch.path(), &selection, h, w), next()),
                // Returned, so that the folder is removed outside the timed part.
                |((dir, mut writers), k)| {
                    writers
                        .frame(&finished[k].result, &contexts[k])
                        .expect("frame");
                    (dir, writers)
                },
                BatchSize::PerIteration,
            )
        });
    }
    // The depth maps' files are written on a thread of their own: `write_depth` is what the
    // run waits for, this is the whole of the writing (the frame, then waiting for its files).
    let depth_only = only(|s| s.depth = true);
    g.bench_function("write_depth_files", |b| {
        b.iter_batched(
            || (fresh_writers(scratch.path(), &depth_only, h, w), next()),
            |((dir, mut writers), k)| {
                writers
                    .frame(&finished[k].result, &contexts[k])
                    .expect("frame");
                drop(writers);
                dir
            },
            BatchSize::PerIteration,
        )
    });
    g.finish();
}

criterion_group!(host, benches);
