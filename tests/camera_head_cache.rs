//! The real tiny camera head over [`CameraCache`]s: it reads only the `past_length` valid slots,
//! whatever the capacity (padding) and however the cache got there (one append or many, with
//! growths in between), and it does read them.

mod common;

use common::noise::noise;
use ndarray::{Array2, Array4};
use wint3r::camera_cache::CameraCache;
use wint3r::graphs::{CameraOut, Graphs};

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
