//! The real tiny camera head over [`CameraCache`]s: it reads only the `past_length` valid slots,
//! whatever the capacity (padding) and however the cache got there (one append or many, with
//! growths in between), and it does read them. And the float16 cache of a `half-cache` model
//! directory: its only deviation is the rounding of what it stores.

use crate::common;

use common::noise::noise;
use ndarray::{Array2, Array3, Array4, Axis};
use wint3r::engine::camera_cache::{CacheDtype, CameraCache};
use wint3r::engine::{CameraOut, Graphs};

/// The largest relative difference of the three outputs, each relative to its own magnitude;
/// fails on a non-finite value or a shape mismatch.
fn max_rel_diff(what: &str, a: &CameraOut, b: &CameraOut) -> f64 {
    let pairs = [
        (
            "poses",
            a.poses.view().into_dyn(),
            b.poses.view().into_dyn(),
        ),
        ("keys", a.keys.view().into_dyn(), b.keys.view().into_dyn()),
        (
            "values",
            a.values.view().into_dyn(),
            b.values.view().into_dyn(),
        ),
    ];
    pairs
        .iter()
        .map(|(name, x, y)| {
            assert_eq!(x.shape(), y.shape(), "{what}: {name} shape");
            common::rel_err(&format!("{what}: {name}"), x.iter(), y.iter()).1
        })
        .fold(0f64, f64::max)
}

#[test]
fn camera_head_reads_exactly_the_valid_slots() {
    let model = common::open_tiny();
    let spec = model.spec();
    let g = model.graphs();
    let (l, h, hd) = (spec.cache_layers, spec.cache_heads, spec.cache_head_dim);
    let cam_dim = model.manifest().config.cam_dim;
    let camera = Array2::from_shape_vec((4, cam_dim), noise(4 * cam_dim, 1)).unwrap();
    let slots = 4 * 70; // 70 windows: the incremental cache grows 64 → 128 → … → 320
    let kv = |seed| Array4::from_shape_vec((l, h, slots, hd), noise(l * h * slots * hd, seed));
    let (keys, values) = (kv(2).unwrap(), kv(3).unwrap());

    // Window by window, as a stream fills it.
    let mut grown = CameraCache::new(l, h, hd);
    for t in 0..slots / 4 {
        let w = ndarray::s![.., .., 4 * t..4 * t + 4, ..];
        grown
            .append(keys.slice(w), values.slice(w))
            .expect("append");
    }
    assert_eq!((grown.len(), grown.capacity()), (slots, 320));
    // The same slots in one append, in a cache with far more padding.
    let mut padded = CameraCache::new(l, h, hd);
    padded.reserve(4096).unwrap();
    padded.append(keys.view(), values.view()).unwrap();
    assert_eq!((padded.len(), padded.capacity()), (slots, 4096));

    let a = g.camera_head(camera.view(), &grown).expect("camera head");
    let b = g.camera_head(camera.view(), &padded).expect("camera head");
    assert_eq!(a.poses.dim(), (4, 7));
    assert_eq!(a.keys.dim(), (l, h, 4, hd));
    assert!(a.poses.iter().all(|x| x.is_finite()));
    let diff = max_rel_diff("capacity", &a, &b);
    assert!(
        diff <= 1e-5,
        "capacity changed the outputs by {diff:.2e} relative"
    );

    // The past is read: one changed valid slot changes the poses.
    let mut other = keys.clone();
    other[[0, 0, slots - 1, 0]] += 10.0;
    let mut changed = CameraCache::new(l, h, hd);
    changed.append(other.view(), values.view()).unwrap();
    let c = g.camera_head(camera.view(), &changed).expect("camera head");
    let diff = max_rel_diff("changed slot", &a, &c);
    assert!(diff > 1e-4, "the last slot made no difference ({diff:.2e})");

    // No past at all: capacity 0 or padding only.
    let empty = CameraCache::new(l, h, hd);
    let mut reserved = CameraCache::new(l, h, hd);
    reserved.reserve(64).unwrap();
    let e0 = g
        .camera_head(camera.view(), &empty)
        .expect("camera head, no past");
    let e1 = g
        .camera_head(camera.view(), &reserved)
        .expect("camera head, padding only");
    let diff = max_rel_diff("padding", &e0, &e1);
    assert!(
        diff <= 1e-5,
        "padding changed the outputs by {diff:.2e} relative"
    );
}

#[test]
fn a_cache_of_other_dims_is_an_error() {
    let model = common::open_tiny();
    let spec = model.spec();
    let cam_dim = model.manifest().config.cam_dim;
    let camera = Array2::<f32>::zeros((4, cam_dim));
    let (l, h, hd) = (spec.cache_layers, spec.cache_heads, spec.cache_head_dim);
    for cache in [
        CameraCache::new(l + 1, h, hd),
        CameraCache::new(l, h, hd + 1),
    ] {
        let mut cache = cache;
        cache.reserve(64).unwrap();
        let err = model
            .graphs()
            .camera_head(camera.view(), &cache)
            .expect_err("wrong cache dims")
            .to_string();
        assert!(err.contains("camera_head"), "{err}");
    }
}

/// The cache's valid slots as one float32 `[layers, heads, len, head_dim]` array per kind.
fn widened(cache: &CameraCache) -> (Array4<f32>, Array4<f32>) {
    let stack = |layer: &dyn Fn(usize) -> Array3<f32>| {
        let views: Vec<Array3<f32>> = (0..cache.layers())
            .map(|l| layer(l).slice_move(ndarray::s![.., ..cache.len(), ..]))
            .collect();
        ndarray::stack(Axis(0), &views.iter().map(|a| a.view()).collect::<Vec<_>>()).unwrap()
    };
    (
        stack(&|l| cache.keys(l).to_f32()),
        stack(&|l| cache.values(l).to_f32()),
    )
}

#[test]
fn a_half_cache_head_computes_what_the_float32_head_computes_on_the_rounded_cache() {
    let full = common::open_tiny();
    let half = common::open_dir(&common::tiny_half_cache_dir());
    let spec = half.spec();
    assert_eq!(spec.cache_dtype, CacheDtype::Float16);
    assert_eq!(full.spec().cache_dtype, CacheDtype::Float32);
    assert_eq!(
        spec.cache_bytes_per_slot() * 2,
        full.spec().cache_bytes_per_slot()
    );
    let (l, h, hd) = (spec.cache_layers, spec.cache_heads, spec.cache_head_dim);
    let cam_dim = half.manifest().config.cam_dim;
    let camera = Array2::from_shape_vec((4, cam_dim), noise(4 * cam_dim, 5)).unwrap();
    let slots = 4 * 20;
    let kv = |seed| Array4::from_shape_vec((l, h, slots, hd), noise(l * h * slots * hd, seed));
    let (keys, values) = (kv(6).unwrap(), kv(7).unwrap());

    let mut c16 = CameraCache::with_dtype(l, h, hd, CacheDtype::Float16);
    c16.append(keys.view(), values.view()).unwrap();
    let (k16, v16) = widened(&c16);
    let rounding = common::rel_err("float16 rounding", k16.iter(), keys.iter()).1;
    assert!(
        rounding > 0.0 && rounding <= 2f64.powi(-11) * 1.01,
        "rounding {rounding:.2e}"
    );
    let mut c32 = CameraCache::new(l, h, hd);
    c32.append(k16.view(), v16.view()).unwrap();
    assert_eq!(c16.bytes() * 2, c32.bytes());

    let a = half
        .graphs()
        .camera_head(camera.view(), &c16)
        .expect("half cache");
    let b = full
        .graphs()
        .camera_head(camera.view(), &c32)
        .expect("float32 cache");
    let diff = max_rel_diff("half vs float32 head on the same values", &a, &b);
    println!("half-cache head vs float32 head on the rounded cache: {diff:.2e} relative");
    assert!(diff <= 1e-6, "{diff:.2e}");

    // Against the unrounded cache: the rounding shows, and stays small.
    let mut exact = CameraCache::new(l, h, hd);
    exact.append(keys.view(), values.view()).unwrap();
    let c = full.graphs().camera_head(camera.view(), &exact).unwrap();
    let diff = max_rel_diff("half cache vs float32 cache", &a, &c);
    println!("half cache vs float32 cache ({slots} slots): {diff:.2e} relative");
    assert!(diff > 0.0 && diff <= 1e-4, "{diff:.2e}");

    // A cache of the other dtype is refused by name, not handed to ONNX Runtime.
    for (model, cache, want) in [(&full, &c16, "float32"), (&half, &c32, "float16")] {
        let err = model
            .graphs()
            .camera_head(camera.view(), cache)
            .expect_err("wrong dtype")
            .to_string();
        assert!(
            err.contains("camera_head") && err.contains(&format!("reads a {want} cache")),
            "{err}"
        );
    }
}

#[test]
fn a_half_cache_stream_keeps_points_and_moves_poses_by_its_rounding_only() {
    let full = common::open_tiny();
    let half = common::open_dir(&common::tiny_half_cache_dir());
    let (hgt, wid) = (64, 96);
    let frames: Vec<_> = (0..40)
        .map(|i| {
            ndarray::Array3::from_shape_vec((3, hgt, wid), noise(3 * hgt * wid, 100 + i)).unwrap()
        })
        .collect();
    let run = |model: &wint3r::Model| {
        let mut stream = model.stream().unwrap();
        let mut out = Vec::new();
        for f in &frames {
            out.extend(stream.push(f.view(), ()).unwrap());
        }
        out.extend(stream.finish().unwrap());
        (out, stream.cache_slots(), stream.cache_bytes())
    };
    let (a, slots_a, bytes_a) = run(&full);
    let (b, slots_b, bytes_b) = run(&half);
    assert_eq!((a.len(), b.len()), (40, 40));
    assert_eq!(slots_a, slots_b);
    assert_eq!(bytes_a, 2 * bytes_b, "half the cache memory");
    let pose = |r: &wint3r::FrameResult| -> Vec<f32> {
        r.pose.t.iter().chain(&r.pose.q).copied().collect()
    };
    let (pa, pb): (Vec<f32>, Vec<f32>) = (
        a.iter().flat_map(pose).collect(),
        b.iter().flat_map(pose).collect(),
    );
    let dev = common::rel_err("poses, half vs float32 cache", pb.iter(), pa.iter()).1;
    println!("40 frames ({slots_a} slots): poses of the half cache within {dev:.2e} of float32's");
    assert!(dev > 0.0 && dev <= 1e-4, "{dev:.2e}");
    for (x, y) in a.iter().zip(&b) {
        // The camera cache feeds only the poses: local points, confidence and slots are equal.
        assert_eq!(x.points_local, y.points_local, "frame {}", x.index);
        assert_eq!(x.conf, y.conf, "frame {}", x.index);
        assert_eq!((x.point_slot, x.pose_slot), (y.point_slot, y.pose_slot));
    }
}
