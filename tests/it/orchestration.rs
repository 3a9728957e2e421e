//! The stream over a fake graph set that records every call: windows, padding, slots, carry-over
//! of the state, camera-pool growth, emission order and timing, each frame encoded once.
//! No ONNX file is involved; the real graphs are exercised by `tests/it/parity.rs`.

use std::sync::Mutex;

use ndarray::{Array2, Array3, Array4, ArrayView2, ArrayView4};
use wint3r::engine::camera_cache::CameraCache;
use wint3r::engine::graphs::{CameraOut, DecoderOut, Graphs, PointsOut};
use wint3r::engine::snapshot::SavedStream;
use wint3r::engine::stream::{Stream, StreamSpec};

const ROWS: usize = 1;
const COLS: usize = 2;
const P: usize = 16;
/// The fake camera cache: (layers, heads, head_dim).
const KV: (usize, usize, usize) = (3, 2, 5);

/// The key the fake camera head returns for window `t`, slot position `j` (values: negated).
fn fake_key(t: usize, j: usize, l: usize, h: usize, d: usize) -> f32 {
    1.0 + (t * 10_000 + j * 1000 + l * 100 + h * 10 + d) as f32
}

#[derive(Default)]
struct Calls {
    encoded: Vec<Vec<usize>>,
    windows: Vec<Vec<usize>>,
    states_in: Vec<f32>,
    past_lengths: Vec<usize>,
    capacities: Vec<usize>,
    point_heads: usize,
}

/// Each image is filled with its frame index; every graph passes identities through so the test
/// can see which frames, windows and slots produced each output.
#[derive(Default)]
struct Fake {
    calls: Mutex<Calls>,
}

/// The fake point head's confidence for frame `f` in window `t`: varies, so the choice varies.
fn fake_conf(f: usize, t: usize) -> f32 {
    1.0 + ((f * 7 + t * 3) % 5) as f32
}

impl Graphs for Fake {
    fn encode(&self, images: ArrayView4<'_, f32>) -> wint3r::Result<Array4<f32>> {
        let ids: Vec<usize> = (0..images.shape()[0])
            .map(|i| images[[i, 0, 0, 0]] as usize)
            .collect();
        let mut out = Array4::zeros((ids.len(), ROWS, COLS, 1));
        for (i, id) in ids.iter().enumerate() {
            out.slice_mut(ndarray::s![i, .., .., ..]).fill(*id as f32);
        }
        self.calls.lock().unwrap().encoded.push(ids);
        Ok(out)
    }

    fn decode(
        &self,
        tokens: ArrayView4<'_, f32>,
        state: ArrayView2<'_, f32>,
    ) -> wint3r::Result<DecoderOut> {
        let ids: Vec<usize> = (0..4).map(|j| tokens[[j, 0, 0, 0]] as usize).collect();
        let window = state[[0, 0]];
        let mut calls = self.calls.lock().unwrap();
        calls.windows.push(ids.clone());
        calls.states_in.push(window);
        let mut feat = Array4::zeros((4, ROWS, COLS, 2));
        let mut camera = Array2::zeros((4, 4));
        for (j, id) in ids.iter().enumerate() {
            feat.slice_mut(ndarray::s![j, .., .., 0]).fill(*id as f32);
            feat.slice_mut(ndarray::s![j, .., .., 1]).fill(window);
            camera
                .row_mut(j)
                .assign(&ndarray::arr1(&[*id as f32, window, j as f32, 0.0]));
        }
        Ok(DecoderOut {
            state: state.to_owned() + 1.0,
            feat_final: feat.clone(),
            feat_global: feat,
            camera,
        })
    }

    fn point_head(
        &self,
        fg: ArrayView4<'_, f32>,
        _ff: ArrayView4<'_, f32>,
    ) -> wint3r::Result<PointsOut> {
        self.calls.lock().unwrap().point_heads += 1;
        let f = fg.shape()[0];
        let (h, w) = (ROWS * P, COLS * P);
        let mut points = Array4::zeros((f, h, w, 3));
        let mut conf = Array3::zeros((f, h, w));
        for j in 0..f {
            let (id, t) = (fg[[j, 0, 0, 0]] as usize, fg[[j, 0, 0, 1]] as usize);
            points.slice_mut(ndarray::s![j, .., .., 0]).fill(id as f32);
            points.slice_mut(ndarray::s![j, .., .., 1]).fill(t as f32);
            points.slice_mut(ndarray::s![j, .., .., 2]).fill(1.0);
            conf.slice_mut(ndarray::s![j, .., ..])
                .fill(fake_conf(id, t));
        }
        Ok(PointsOut { points, conf })
    }

    fn camera_head(
        &self,
        camera: ArrayView2<'_, f32>,
        cache: &CameraCache,
    ) -> wint3r::Result<CameraOut> {
        let (past, cap) = (cache.len(), cache.capacity());
        {
            let mut calls = self.calls.lock().unwrap();
            calls.past_lengths.push(past);
            calls.capacities.push(cap);
        }
        // The cache holds exactly what this fake returned for every earlier window, at slot
        // 4t + j of each (layer, head), and zeros past `len`.
        assert_eq!((cache.layers(), cache.heads(), cache.head_dim()), KV);
        assert!(cap >= past);
        for l in 0..KV.0 {
            let (k, v) = (cache.keys(l).to_f32(), cache.values(l).to_f32());
            assert_eq!(k.dim(), (KV.1, cap, KV.2));
            assert_eq!(v.dim(), (KV.1, cap, KV.2));
            for ((h, slot, d), &key) in k.indexed_iter() {
                let want = if slot < past {
                    fake_key(slot / 4, slot % 4, l, h, d)
                } else {
                    0.0
                };
                assert_eq!(key, want, "key l{l} h{h} slot {slot} d{d}");
                assert_eq!(v[[h, slot, d]], -want, "value l{l} h{h} slot {slot} d{d}");
            }
        }
        let mut poses = Array2::zeros((4, 7));
        for j in 0..4 {
            // t = (frame, window, position), identity rotation.
            poses.row_mut(j).assign(&ndarray::arr1(&[
                camera[[j, 0]],
                camera[[j, 1]],
                camera[[j, 2]],
                0.0,
                0.0,
                0.0,
                1.0,
            ]));
        }
        // Window t comes with past length 4t: its keys are coded by that t.
        assert_eq!(camera[[0, 1]] as usize, past / 4, "past length of window");
        let t = past / 4;
        let keys = Array4::from_shape_fn((KV.0, KV.1, 4, KV.2), |(l, h, j, d)| {
            fake_key(t, j, l, h, d)
        });
        let values = keys.mapv(|x| -x);
        Ok(CameraOut {
            poses,
            keys,
            values,
        })
    }
}

fn spec() -> StreamSpec {
    StreamSpec {
        window: 4,
        stride: 2,
        patch_size: P,
        cache_layers: KV.0,
        cache_heads: KV.1,
        cache_head_dim: KV.2,
        cache_dtype: Default::default(),
        initial_state: Array2::zeros((3, 2)),
    }
}

fn frame(i: usize) -> Array3<f32> {
    Array3::from_elem((3, ROWS * P, COLS * P), i as f32)
}

/// Upstream's windows (wint3r.md §4.1), written out for N = 1..9.
fn expected_windows(n: usize) -> Vec<Vec<usize>> {
    match n {
        1 => vec![vec![0, 0, 0, 0]],
        2 => vec![vec![0, 1, 1, 1]],
        3 => vec![vec![0, 1, 2, 2]],
        4 => vec![vec![0, 1, 2, 3]],
        5 => vec![vec![0, 1, 2, 3], vec![2, 3, 4, 4]],
        6 => vec![vec![0, 1, 2, 3], vec![2, 3, 4, 5]],
        7 => vec![vec![0, 1, 2, 3], vec![2, 3, 4, 5], vec![4, 5, 6, 6]],
        8 => vec![vec![0, 1, 2, 3], vec![2, 3, 4, 5], vec![4, 5, 6, 7]],
        9 => vec![
            vec![0, 1, 2, 3],
            vec![2, 3, 4, 5],
            vec![4, 5, 6, 7],
            vec![6, 7, 8, 8],
        ],
        _ => unreachable!(),
    }
}

struct Run {
    calls: Calls,
    /// (frame index, number of frames pushed when it came out; n + 1 means at finish)
    emitted: Vec<(usize, usize)>,
    results: Vec<wint3r::FrameResult<String>>,
    max_cached_tokens: usize,
}

fn run(n: usize) -> Run {
    let fake = Fake::default();
    let spec = spec();
    let mut stream = Stream::new(&fake, &spec).unwrap();
    assert_eq!(stream.shape(), None);
    let (mut emitted, mut results, mut max_cached_tokens) = (Vec::new(), Vec::new(), 0);
    for i in 0..n {
        // Each frame's tag must come back with its own result, whatever the window it ends in.
        for r in stream.push(frame(i).view(), format!("frame-{i}")).unwrap() {
            emitted.push((r.index, i + 1));
            results.push(r);
        }
        let (_, h, w) = frame(0).dim();
        assert_eq!(stream.shape(), Some((h, w)));
        max_cached_tokens = max_cached_tokens.max(stream.cached_token_frames().len());
    }
    for r in stream.finish().unwrap() {
        emitted.push((r.index, n + 1));
        results.push(r);
    }
    for r in &results {
        assert_eq!(r.tag, format!("frame-{}", r.index));
    }
    assert_eq!(stream.stats().frames_encoded, n);
    assert_eq!(stream.pending_frames(), 0);
    drop(stream);
    Run {
        calls: fake.calls.into_inner().unwrap(),
        emitted,
        results,
        max_cached_tokens,
    }
}

#[test]
fn windows_and_padding_match_upstream_for_1_to_9_frames() {
    for n in 1..=9 {
        let r = run(n);
        assert_eq!(r.calls.windows, expected_windows(n), "N={n}");
    }
}

#[test]
fn every_frame_is_encoded_exactly_once() {
    for n in 1..=20 {
        let r = run(n);
        let mut all: Vec<usize> = r.calls.encoded.concat();
        all.sort();
        assert_eq!(all, (0..n).collect::<Vec<_>>(), "N={n}");
        // The first window encodes its four frames in one batch, later windows their two new ones.
        if n >= 4 {
            assert_eq!(r.calls.encoded[0], vec![0, 1, 2, 3], "N={n}");
        }
    }
}

#[test]
fn state_is_carried_and_replaced_once_per_window() {
    for n in 1..=12 {
        let r = run(n);
        let want: Vec<f32> = (0..r.calls.windows.len()).map(|t| t as f32).collect();
        assert_eq!(r.calls.states_in, want, "N={n}");
    }
}

#[test]
fn camera_pool_grows_by_one_window_per_window() {
    for n in 1..=12 {
        let r = run(n);
        let want: Vec<usize> = (0..r.calls.windows.len()).map(|t| 4 * t).collect();
        assert_eq!(r.calls.past_lengths, want, "N={n}");
        // No capacity before the first window, then whole multiples of 64 slots.
        assert_eq!(r.calls.capacities[0], 0, "N={n}");
        assert!(r.calls.capacities[1..].iter().all(|c| *c == 64), "N={n}");
    }
}

/// A long stream: the cache grows geometrically and keeps every earlier window's keys in place
/// (the fake checks every slot of every call).
#[test]
fn camera_cache_grows_geometrically_and_keeps_every_slot() {
    let fake = Fake::default();
    let spec = spec();
    let mut stream = Stream::new(&fake, &spec).unwrap();
    for i in 0..200 {
        stream.push(frame(i).view(), ()).unwrap();
    }
    stream.finish().unwrap();
    let windows = stream.stats().windows;
    assert_eq!(stream.cache_slots(), 4 * windows);
    let cap = stream.camera_cache().capacity();
    assert_eq!(
        stream.cache_bytes(),
        2 * KV.0 * KV.1 * KV.2 * 4 * cap,
        "bytes"
    );
    assert_eq!(spec.cache_bytes_per_slot(), 2 * KV.0 * KV.1 * KV.2 * 4);
    drop(stream);
    let calls = fake.calls.into_inner().unwrap();
    let mut caps = calls.capacities.clone();
    caps.dedup();
    assert_eq!(caps, [0, 64, 128, 192, 256, 320, 448]);
}

#[test]
fn frames_come_out_in_order_once_and_at_most_one_window_late() {
    for n in 1..=20 {
        let r = run(n);
        let order: Vec<usize> = r.emitted.iter().map(|e| e.0).collect();
        assert_eq!(order, (0..n).collect::<Vec<_>>(), "N={n}");
        for &(f, pushed) in &r.emitted {
            // Frame f's last window is window f/2, which runs when frame 2*(f/2)+3 arrives;
            // past the end of the stream it runs at finish.
            let last_window_ready = 2 * (f / 2) + 4;
            let expect = if last_window_ready <= n {
                last_window_ready
            } else {
                n + 1
            };
            assert_eq!(pushed, expect, "N={n} frame {f}");
        }
    }
}

#[test]
fn token_cache_holds_only_overlap_frames() {
    for n in 4..=20 {
        // Between windows only the two overlap frames are kept (plus one waiting frame's image).
        assert!(run(n).max_cached_tokens <= 2, "N={n}");
    }
}

#[test]
fn merge_takes_points_by_conf_sum_and_pose_from_the_newest_slot() {
    for n in 1..=12 {
        let r = run(n);
        let windows = expected_windows_any(n);
        for res in &r.results {
            let f = res.index;
            let slots: Vec<(usize, usize)> = windows
                .iter()
                .enumerate()
                .flat_map(|(t, fr)| {
                    fr.iter()
                        .enumerate()
                        .filter(move |(_, x)| **x == f)
                        .map(move |(j, _)| (t, j))
                })
                .collect();
            // Largest confidence sum, the earliest slot on ties.
            let mut best = slots[0];
            for &s in &slots[1..] {
                if fake_conf(f, s.0) > fake_conf(f, best.0) {
                    best = s;
                }
            }
            let newest = *slots.iter().max().unwrap();
            assert_eq!(
                (res.point_slot.window, res.point_slot.position),
                best,
                "N={n} frame {f}"
            );
            assert_eq!(
                (res.pose_slot.window, res.pose_slot.position),
                newest,
                "N={n} frame {f}"
            );
            assert_eq!(
                res.points_local[[0, 0, 1]],
                best.0 as f32,
                "N={n} frame {f}: kept map"
            );
            // Rotations are identities, so re-anchoring subtracts frame 0's translation, which is
            // (0, 0, p) for its newest slot (0, p): p = 3 when N = 1 (padding), else 0.
            let anchor_p = if n == 1 { 3.0 } else { 0.0 };
            let want = [f as f32, newest.0 as f32, newest.1 as f32 - anchor_p];
            assert_eq!(res.pose.t, want, "N={n} frame {f}");
            // World points = local points moved by the pose.
            assert_eq!(
                res.points_world[[0, 0, 0]],
                res.points_local[[0, 0, 0]] + want[0]
            );
        }
    }
}

fn expected_windows_any(n: usize) -> Vec<Vec<usize>> {
    let mut idx: Vec<usize> = (0..n).collect();
    if n < 4 {
        idx.resize(4, n - 1);
    } else if n % 2 == 1 {
        idx.push(n - 1);
    }
    (0..=idx.len() - 4)
        .step_by(2)
        .map(|s| idx[s..s + 4].to_vec())
        .collect()
}

#[test]
fn bad_frames_are_refused_with_their_index() {
    let fake = Fake::default();
    let spec = spec();
    let mut stream = Stream::new(&fake, &spec).unwrap();
    stream.push(frame(0).view(), ()).unwrap();
    let err = stream
        .push(Array3::zeros((3, 32, 16)).view(), ())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("frame 1") && err.contains("set by frame 0"),
        "{err}"
    );
    let err = stream
        .push(Array3::zeros((3, 17, 32)).view(), ())
        .unwrap_err()
        .to_string();
    assert!(err.contains("multiples of 16"), "{err}");
    stream.finish().unwrap();
    assert!(stream.push(frame(1).view(), ()).is_err());
}

#[test]
fn empty_stream_finishes_with_nothing() {
    let fake = Fake::default();
    let spec = spec();
    let mut stream: Stream<_> = Stream::new(&fake, &spec).unwrap();
    assert!(stream.finish().unwrap().is_empty());
    assert!(fake.calls.lock().unwrap().windows.is_empty());
}

/// The fake with one value of one output set to NaN on the call for window `window`.
struct Poisoned {
    fake: Fake,
    graph: &'static str,
    output: &'static str,
    window: usize,
    calls: Mutex<usize>,
}

impl Poisoned {
    fn new(graph: &'static str, output: &'static str, window: usize) -> Poisoned {
        Poisoned {
            fake: Fake::default(),
            graph,
            output,
            window,
            calls: Mutex::new(0),
        }
    }

    /// Whether this call of `graph` is the poisoned one (the encoder runs once per window
    /// that has new frames, which is every window here).
    fn hit(&self, graph: &str) -> bool {
        if graph != self.graph {
            return false;
        }
        let mut n = self.calls.lock().unwrap();
        *n += 1;
        *n == self.window + 1
    }
}

impl Graphs for Poisoned {
    fn encode(&self, images: ArrayView4<'_, f32>) -> wint3r::Result<Array4<f32>> {
        let mut out = self.fake.encode(images)?;
        if self.hit("encoder") {
            let last = out.shape()[0] - 1;
            out[[last, 0, 1, 0]] = f32::NAN;
        }
        Ok(out)
    }

    fn decode(
        &self,
        tokens: ArrayView4<'_, f32>,
        state: ArrayView2<'_, f32>,
    ) -> wint3r::Result<DecoderOut> {
        let mut out = self.fake.decode(tokens, state)?;
        if self.hit("decoder_step") {
            match self.output {
                "state_out" => out.state[[0, 1]] = f32::INFINITY,
                "feat_final" => out.feat_final[[1, 0, 0, 0]] = f32::NAN,
                "feat_global" => out.feat_global[[1, 0, 0, 0]] = f32::NAN,
                _ => out.camera[[1, 0]] = f32::NEG_INFINITY,
            }
        }
        Ok(out)
    }

    fn point_head(
        &self,
        fg: ArrayView4<'_, f32>,
        ff: ArrayView4<'_, f32>,
    ) -> wint3r::Result<PointsOut> {
        let mut out = self.fake.point_head(fg, ff)?;
        if self.hit("point_head") {
            match self.output {
                "points" => out.points[[1, 3, 4, 2]] = f32::NAN,
                _ => out.conf[[1, 0, 0]] = f32::NAN,
            }
        }
        Ok(out)
    }

    fn camera_head(
        &self,
        camera: ArrayView2<'_, f32>,
        cache: &CameraCache,
    ) -> wint3r::Result<CameraOut> {
        let mut out = self.fake.camera_head(camera, cache)?;
        if self.hit("camera_head") {
            match self.output {
                "poses" => out.poses[[1, 6]] = f32::NAN,
                "present_keys" => out.keys[[0, 0, 1, 0]] = f32::NAN,
                _ => out.values[[0, 0, 1, 0]] = f32::NAN,
            }
        }
        Ok(out)
    }
}

#[test]
fn a_non_finite_graph_output_fails_naming_graph_output_window_and_frames() {
    // Window 1 holds frames 2..=5; the poisoned value is in the second slot (frame 3), except
    // for the encoder (its batch is the new frames 4, 5: the last one) and outputs without a
    // per-frame axis (state, keys, values: the window's frames).
    let cases = [
        ("encoder", "tokens", "frames 5)"),
        ("decoder_step", "state_out", "frames 2, 3, 4, 5)"),
        ("decoder_step", "feat_final", "frames 3)"),
        ("decoder_step", "feat_global", "frames 3)"),
        ("decoder_step", "camera", "frames 3)"),
        ("point_head", "points", "frames 3)"),
        ("point_head", "conf", "frames 3)"),
        ("camera_head", "poses", "frames 3)"),
        ("camera_head", "present_keys", "frames 2, 3, 4, 5)"),
        ("camera_head", "present_values", "frames 2, 3, 4, 5)"),
    ];
    for (graph, output, frames) in cases {
        let graphs = Poisoned::new(graph, output, 1);
        let spec = spec();
        let mut stream = Stream::new(&graphs, &spec).unwrap();
        let mut done = Vec::new();
        let mut failure = None;
        for i in 0..8 {
            match stream.push(frame(i).view(), ()) {
                Ok(r) => done.extend(r.into_iter().map(|r| r.index)),
                Err(e) => {
                    failure = Some((i, e));
                    break;
                }
            }
        }
        let (at, e) = failure.unwrap_or_else(|| panic!("{graph} {output}: no error"));
        assert_eq!(
            at, 5,
            "{graph} {output}: window 1 runs when frame 5 arrives"
        );
        assert_eq!(
            done,
            [0, 1],
            "{graph} {output}: frames finished before it stay out"
        );
        assert!(
            matches!(&e, wint3r::Error::NonFinite { graph: g, output: o, window: 1, count: 1, .. }
                if g == graph && o == output),
            "{e}"
        );
        let msg = e.to_string();
        assert!(msg.contains(frames), "{graph} {output}: {msg}");
    }
}

#[test]
fn a_poses_only_stream_skips_the_point_head_and_keeps_every_pose() {
    for n in [1, 2, 5, 8, 9] {
        let full = run(n);
        assert_eq!(full.calls.point_heads, full.calls.windows.len(), "N={n}");
        let fake = Fake::default();
        let spec = spec();
        let mut stream = Stream::new(&fake, &spec).unwrap().poses_only();
        let mut results = Vec::new();
        for i in 0..n {
            results.extend(stream.push(frame(i).view(), ()).unwrap());
        }
        results.extend(stream.finish().unwrap());
        let calls = fake.calls.into_inner().unwrap();
        assert_eq!(calls.point_heads, 0, "N={n}");
        assert_eq!(calls.windows, full.calls.windows, "N={n}: the same windows");
        assert_eq!(results.len(), n);
        for (r, f) in results.iter().zip(&full.results) {
            assert_eq!(
                (r.index, r.pose, r.pose_slot),
                (f.index, f.pose, f.pose_slot)
            );
            assert_eq!(r.points_local.dim(), (0, 0, 3));
            assert_eq!((r.conf.dim(), r.points_world.dim()), ((0, 0), (0, 0, 3)));
        }
    }
}

/// Saves `stream` as bytes and restores it on `graphs`: the stream's bytes, and the cache's
/// slots in two ranges (as a saver that writes every few windows appends them).
fn save_and_restore<'g>(
    stream: &Stream<'_, Fake, String>,
    graphs: &'g Fake,
    spec: &'g StreamSpec,
) -> (Stream<'g, Fake, String>, Vec<u8>, Vec<u8>) {
    let snap = stream.snapshot().unwrap();
    let bytes = snap.encode(|t, w| w.str(t));
    let len = snap.cache_len();
    let mid = len / 2;
    let (a, b) = (snap.cache_slots(0, mid), snap.cache_slots(mid, len));
    let mut saved = SavedStream::decode(&bytes, |r| r.string()).unwrap();
    saved.append_cache(mid, &a).unwrap();
    saved.append_cache(len - mid, &b).unwrap();
    let restored = Stream::restore(graphs, spec, saved).unwrap();
    (restored, bytes, snap.cache_slots(0, len))
}

/// A stream saved after any number of frames and restored on a fresh graph set goes on exactly
/// as the saved one: the same graph calls (windows, states, cache lengths and capacities, the
/// fake checking every cached slot), each frame encoded once over both, the same results with
/// their tags; and the restored stream's own snapshot is the saved one, byte for byte.
#[test]
fn a_restored_snapshot_goes_on_as_the_stream_it_was_taken_from() {
    let spec = spec();
    for n in [1, 2, 3, 4, 5, 8, 9, 13] {
        let whole = run(n);
        for cut in 0..=n {
            let before = Fake::default();
            let mut stream = Stream::new(&before, &spec).unwrap();
            let mut results = Vec::new();
            for i in 0..cut {
                results.extend(stream.push(frame(i).view(), format!("frame-{i}")).unwrap());
            }
            let after = Fake::default();
            let (mut restored, bytes, cache) = save_and_restore(&stream, &after, &spec);
            let again = restored.snapshot().unwrap();
            assert_eq!(again.encode(|t, w| w.str(t)), bytes, "N={n} cut {cut}");
            assert_eq!(again.cache_slots(0, again.cache_len()), cache);
            assert_eq!(
                restored.camera_cache().capacity(),
                stream.camera_cache().capacity()
            );
            drop(again);
            drop(stream);
            for i in cut..n {
                results.extend(
                    restored
                        .push(frame(i).view(), format!("frame-{i}"))
                        .unwrap(),
                );
            }
            results.extend(restored.finish().unwrap());
            drop(restored);

            let (b, a) = (
                before.calls.into_inner().unwrap(),
                after.calls.into_inner().unwrap(),
            );
            let at = b.windows.len();
            assert_eq!(
                [b.windows, a.windows].concat(),
                whole.calls.windows,
                "N={n} cut {cut}"
            );
            assert_eq!([b.states_in, a.states_in].concat(), whole.calls.states_in);
            assert_eq!(
                [b.past_lengths, a.past_lengths].concat(),
                whole.calls.past_lengths
            );
            assert_eq!(
                [b.capacities, a.capacities].concat(),
                whole.calls.capacities,
                "N={n} cut {cut}: the restored cache has the capacity the graph saw"
            );
            let mut encoded = [b.encoded, a.encoded].concat().concat();
            encoded.sort();
            assert_eq!(encoded, (0..n).collect::<Vec<_>>(), "N={n} cut {cut}");
            assert!(at <= whole.calls.windows.len());

            assert_eq!(results.len(), n, "N={n} cut {cut}");
            for (r, w) in results.iter().zip(&whole.results) {
                let what = format!("N={n} cut {cut} frame {}", w.index);
                assert_eq!(r.index, w.index, "{what}");
                assert_eq!(r.tag, w.tag, "{what}");
                assert_eq!(r.points_local, w.points_local, "{what}");
                assert_eq!(r.conf, w.conf, "{what}");
                assert_eq!(r.points_world, w.points_world, "{what}");
                assert_eq!(r.pose, w.pose, "{what}");
                assert_eq!(
                    (r.point_slot, r.pose_slot),
                    (w.point_slot, w.pose_slot),
                    "{what}"
                );
            }
        }
    }
}

/// Saved state that does not fit is refused, naming what: another layout version, bytes cut
/// short or trailing, a cache short of its slots, another model's sizes, a finished stream.
#[test]
fn a_saved_stream_that_does_not_fit_is_refused() {
    let spec = spec();
    let fake = Fake::default();
    let mut stream = Stream::new(&fake, &spec).unwrap();
    for i in 0..7 {
        stream.push(frame(i).view(), format!("frame-{i}")).unwrap();
    }
    let snap = stream.snapshot().unwrap();
    let bytes = snap.encode(|t, w| w.str(t));
    let cache = snap.cache_slots(0, snap.cache_len());
    let slots = snap.cache_len();
    let first = snap.cache_slots(0, slots - 4);
    drop(snap);
    let decode = |b: &[u8]| {
        SavedStream::decode(b, |r| r.string())
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };

    let mut other = bytes.clone();
    other[8] = 9; // the version follows the 8 magic bytes
    let err = decode(&other);
    assert!(
        err.contains("layout version 9") && err.contains("reads version 1"),
        "{err}"
    );
    let err = decode(&bytes[..bytes.len() - 3]);
    assert!(err.contains("cut short"), "{err}");
    let err = decode(&[bytes.as_slice(), &[0]].concat());
    assert!(err.contains("after the end"), "{err}");
    let err = decode(b"not a stream at all");
    assert!(err.contains("magic"), "{err}");

    // The cache short of a window's slots.
    let mut saved = SavedStream::decode(&bytes, |r| r.string()).unwrap();
    saved.append_cache(slots - 4, &first).unwrap();
    let err = Stream::restore(&fake, &spec, saved)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("camera cache has 4 slots of 8 saved"), "{err}");
    let mut saved = SavedStream::decode(&bytes, |r| r.string()).unwrap();
    let err = saved
        .append_cache(slots + 4, &cache)
        .unwrap_err()
        .to_string();
    assert!(err.contains("slots"), "{err}");
    let err = Stream::restore(&fake, &spec, saved)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("camera cache has 0 slots of 8 saved"), "{err}");

    // Another model: other cache sizes, another state.
    for other in [
        StreamSpec {
            cache_heads: KV.1 + 1,
            ..spec.clone()
        },
        StreamSpec {
            initial_state: Array2::zeros((4, 2)),
            ..spec.clone()
        },
    ] {
        let mut saved = SavedStream::decode(&bytes, |r| r.string()).unwrap();
        if saved.cache_len() > 0 && other.cache_heads == KV.1 {
            saved.append_cache(slots, &cache).unwrap();
        }
        let err = Stream::restore(&fake, &other, saved)
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("camera cache of") || err.contains("state tokens"),
            "{err}"
        );
    }
    stream.finish().unwrap();
    assert!(
        stream.snapshot().is_err(),
        "a finished stream has nothing to go on with"
    );
}
