//! Video files and live sources, read through the `ffmpeg` program: clips generated here by
//! ffmpeg itself (`-f lavfi testsrc`) in temporary folders, then read by the library's source
//! (frames, numbers, times, sampling, memory) and reconstructed by the real binary on the tiny
//! model at `--size 64` (outputs, timestamps, the source record, bad input, live behaviour).

use crate::common;

use common::cli::{DEADLINE, Run, read_json, reconstruct, wait_with_deadline};

use std::ffi::OsString;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use wint3r::sources::{self, Frame, SourceOptions};

const W: u32 = 96;
const H: u32 = 64;

// ---------------------------------------------------------------------------------------------
// Generating clips

fn ffmpeg_command() -> Command {
    let mut c = Command::new("ffmpeg");
    c.args(["-nostdin", "-hide_banner", "-loglevel", "error", "-y"]);
    c
}

/// Runs ffmpeg with `args`; a missing ffmpeg fails with the command that installs it.
fn ffmpeg(args: &[&str]) {
    let out = ffmpeg_command().args(args).output().unwrap_or_else(|e| {
        panic!("cannot run ffmpeg ({e}): install it with scripts/setup-ffmpeg.sh (or `make test`)")
    });
    assert!(
        out.status.success(),
        "ffmpeg {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 temp path")
}

/// ffmpeg's test pattern (a moving gradient, a frame counter) at `rate` frames per second.
fn testsrc(rate: u32) -> String {
    format!("testsrc=size={W}x{H}:rate={rate}")
}

/// A clip of `frames` test-pattern frames at `rate`, encoded with `codec` (ffmpeg arguments).
fn clip(dir: &Path, name: &str, rate: u32, frames: usize, codec: &[&str]) -> PathBuf {
    let path = dir.join(name);
    let n = frames.to_string();
    let src = testsrc(rate);
    let mut args = vec!["-f", "lavfi", "-i", &src, "-frames:v", &n];
    args.extend(codec);
    args.push(p(&path));
    ffmpeg(&args);
    path
}

/// The generator's frames as PNG files `000000.png`… (the lossless reference).
fn pngs(dir: &Path, rate: u32, frames: usize) -> PathBuf {
    let d = dir.join("pngs");
    std::fs::create_dir_all(&d).unwrap();
    let n = frames.to_string();
    let src = testsrc(rate);
    let pattern = d.join("%06d.png");
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        &src,
        "-frames:v",
        &n,
        "-start_number",
        "0",
        p(&pattern),
    ]);
    d
}

/// The generator's first `n` frames as PNGs (see [`pngs`]) and as a lossless FFV1 video of them.
fn lossless_clip(dir: &Path, n: usize) -> (PathBuf, PathBuf) {
    let folder = pngs(dir, 10, n);
    let video = dir.join("frames.mkv");
    let pattern = folder.join("%06d.png");
    ffmpeg(&[
        "-framerate",
        "10",
        "-start_number",
        "0",
        "-i",
        p(&pattern),
        "-c:v",
        "ffv1",
        "-pix_fmt",
        "bgr0",
        p(&video),
    ]);
    (folder, video)
}

fn read_png(path: &Path) -> image::RgbImage {
    image::open(path).unwrap().to_rgb8()
}

fn read_all(path: &Path, opts: &SourceOptions) -> Vec<Frame> {
    let source = sources::open(path, opts).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    sources::frames(source)
        .collect::<wint3r::Result<Vec<_>>>()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn every(n: usize) -> SourceOptions {
    SourceOptions {
        every: Some(n),
        ..SourceOptions::default()
    }
}

/// `|a - b| ≤ 1e-9 · max(|b|, 1)`: times are exact multiples of the time base, so only the
/// pts × time-base division rounds. NaN fails.
fn close_time(a: f64, b: f64) -> bool {
    close_time_in(a, b, 0.0)
}

/// As [`close_time`], in a container whose time base is `quantum` seconds (Matroska: 1 ms), so
/// that a time is rounded to it.
fn close_time_in(a: f64, b: f64, quantum: f64) -> bool {
    (a - b).abs() <= quantum / 2.0 + 1e-9 * b.abs().max(1.0)
}

fn mean_abs_diff(a: &image::RgbImage, b: &image::RgbImage) -> f64 {
    assert_eq!(a.dimensions(), b.dimensions());
    let s: u64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| u64::from(x.abs_diff(*y)))
        .sum();
    s as f64 / a.as_raw().len() as f64
}

fn numbers(frames: &[Frame]) -> Vec<u64> {
    frames.iter().map(|f| f.frame_number.unwrap()).collect()
}

// ---------------------------------------------------------------------------------------------
// The source: frames, times, sampling, rotation, memory

/// Every container and codec decodes to the generator's frames, in order, with their numbers
/// and presentation times; the lossless one to the very same pixels.
#[test]
fn codecs_and_containers_give_the_generators_frames_and_times() {
    let dir = tempfile::tempdir().unwrap();
    let (rate, n) = (12, 12);
    let reference: Vec<image::RgbImage> = {
        let d = pngs(dir.path(), rate, n);
        (0..n)
            .map(|i| read_png(&d.join(format!("{i:06}.png"))))
            .collect()
    };
    let cases: [(&str, &[&str]); 7] = [
        ("h264.mp4", &["-c:v", "libx264", "-pix_fmt", "yuv420p"]),
        (
            "hevc.mov",
            &[
                "-c:v",
                "libx265",
                "-pix_fmt",
                "yuv420p",
                "-x265-params",
                "log-level=error",
            ],
        ),
        ("vp9.webm", &["-c:v", "libvpx-vp9", "-deadline", "realtime"]),
        (
            "av1.mkv",
            &["-c:v", "libaom-av1", "-cpu-used", "8", "-crf", "30"],
        ),
        ("mpeg4.avi", &["-c:v", "mpeg4", "-q:v", "2"]),
        ("mjpeg.mkv", &["-c:v", "mjpeg", "-q:v", "2"]),
        ("ffv1.mkv", &["-c:v", "ffv1", "-pix_fmt", "bgr0"]),
    ];
    for (name, codec) in cases {
        let path = clip(dir.path(), name, rate, n, codec);
        let frames = read_all(&path, &every(1));
        assert_eq!(frames.len(), n, "{name}: frame count");
        for (i, f) in frames.iter().enumerate() {
            assert_eq!(f.frame_number, Some(i as u64), "{name}");
            assert_eq!(f.name, format!("frame_{i:06}"), "{name}");
            let t = f.timestamp.unwrap_or(f64::NAN);
            let quantum = if name.ends_with(".mkv") || name.ends_with(".webm") {
                1e-3
            } else {
                0.0
            };
            let want = i as f64 / rate as f64;
            assert!(close_time_in(t, want, quantum), "{name} frame {i}: t = {t}");
            assert_eq!(f.image.dimensions(), (W, H), "{name} frame {i}");
            // Lossy codecs: the frame is nearer its own generator frame than the next one.
            let own = mean_abs_diff(&f.image, &reference[i]);
            if name.starts_with("ffv1") {
                assert_eq!(f.image, reference[i], "{name} frame {i}: lossless pixels");
            } else if i + 1 < n {
                let next = mean_abs_diff(&f.image, &reference[i + 1]);
                assert!(own < next, "{name} frame {i}: {own} vs next {next}");
            }
            assert!(own < 12.0, "{name} frame {i}: mean error {own}");
        }
    }
}

/// `--every N` (default 10 for video), `--fps F` by timestamps (also on a variable-frame-rate
/// clip), and `--max-frames`.
#[test]
fn sampling_by_count_by_rate_and_on_a_variable_frame_rate() {
    let dir = tempfile::tempdir().unwrap();
    let cfr = clip(dir.path(), "cfr.mp4", 30, 45, &["-c:v", "libx264"]);
    let got = |opts: SourceOptions| numbers(&read_all(&cfr, &opts));
    assert_eq!(got(SourceOptions::default()), [0, 10, 20, 30, 40]);
    assert_eq!(got(every(7)), [0, 7, 14, 21, 28, 35, 42]);
    let fps = |f: f64| SourceOptions {
        fps: Some(f),
        ..SourceOptions::default()
    };
    assert_eq!(got(fps(10.0)), (0..45).step_by(3).collect::<Vec<u64>>());
    assert_eq!(
        got(SourceOptions {
            max_frames: Some(2),
            ..SourceOptions::default()
        }),
        [0, 10]
    );

    // Ten frames 50 ms apart, then ten 250 ms apart: whole ticks of the generator's 1/20 s,
    // and whole milliseconds (Matroska's time base), so every time is exact.
    let ticks = |i: usize| if i < 10 { i } else { 10 + (i - 10) * 5 };
    let time = |i: usize| ticks(i) as f64 / 20.0;
    let vfr = dir.path().join("vfr.mkv");
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        &testsrc(20),
        "-frames:v",
        "20",
        "-vf",
        "setpts='if(lt(N,10),N,10+(N-10)*5)'",
        "-fps_mode",
        "passthrough",
        "-c:v",
        "ffv1",
        p(&vfr),
    ]);
    let all = read_all(&vfr, &every(1));
    assert_eq!(all.len(), 20);
    for (i, f) in all.iter().enumerate() {
        let t = f.timestamp.unwrap_or(f64::NAN);
        assert!(close_time(t, time(i)), "vfr frame {i}: {t} vs {}", time(i));
    }
    // The first frame at or after each multiple of 1/F seconds.
    for rate in [2.0, 5.0] {
        let mut want = Vec::new();
        let mut next_slot = 0.0;
        for i in 0..20 {
            if time(i) * rate + 1e-9 >= next_slot {
                want.push(i as u64);
                next_slot = (time(i) * rate + 1e-9).floor() + 1.0;
            }
        }
        assert_eq!(numbers(&read_all(&vfr, &fps(rate))), want, "--fps {rate}");
    }
}

/// A phone video's rotation metadata turns its frames upright, as autorotating players do.
#[test]
fn rotation_metadata_is_applied() {
    let dir = tempfile::tempdir().unwrap();
    // Lossless RGB H.264, so that a rotation of the pixels is exactly comparable.
    let base = clip(
        dir.path(),
        "base.mp4",
        10,
        3,
        &["-c:v", "libx264rgb", "-qp", "0"],
    );
    let rotated = dir.path().join("rotated.mp4");
    ffmpeg(&[
        "-i",
        p(&base),
        "-c",
        "copy",
        "-metadata:s:v:0",
        "rotate=90",
        p(&rotated),
    ]);
    // What ffmpeg's own autorotation (what players show) gives, as raw RGB.
    let shown = dir.path().join("shown.rgb");
    ffmpeg(&[
        "-i",
        p(&rotated),
        "-f",
        "rawvideo",
        "-pix_fmt",
        "rgb24",
        p(&shown),
    ]);
    let shown = std::fs::read(&shown).unwrap();
    let turned = read_all(&rotated, &every(1));
    assert_eq!(turned.len(), 3);
    let frame_bytes = (W * H * 3) as usize;
    assert_eq!(shown.len(), 3 * frame_bytes);
    let upright = read_all(&base, &every(1));
    for (i, (b, a)) in turned.iter().zip(&upright).enumerate() {
        assert_eq!(b.image.dimensions(), (H, W), "frame {i}: portrait");
        let want = &shown[i * frame_bytes..(i + 1) * frame_bytes];
        assert!(
            b.image.as_raw() == want,
            "frame {i} differs from ffmpeg's autorotation"
        );
        assert!(
            b.image != image::imageops::rotate90(&a.image),
            "frame {i} not turned"
        );
    }
    let record = sources::open(&rotated, &every(1)).unwrap().record();
    assert_eq!(record["rotation"], 90.0);
}

fn rss_kib() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

/// Frames are decoded and handed out one at a time: resident memory is flat over a
/// 10,000-frame clip (the reader holds at most one frame in its queue).
#[test]
fn decoding_memory_stays_flat_over_10000_frames() {
    if !common::in_own_process("video::decoding_memory_stays_flat_over_10000_frames") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = clip(dir.path(), "long.mp4", 100, 10_000, &["-c:v", "mpeg4"]);
    let mut source = sources::open(&path, &every(1)).unwrap();
    let never = std::sync::atomic::AtomicBool::new(false);
    let (mut count, mut at_1000) = (0u64, 0);
    while let Some(f) = source.next_frame(&never) {
        let f = f.unwrap();
        assert_eq!(f.frame_number, Some(count));
        count += 1;
        if count == 1000 {
            at_1000 = rss_kib();
        }
    }
    let at_end = rss_kib();
    assert_eq!(count, 10_000);
    assert_eq!(source.record()["frames_decoded"], 10_000);
    // One frame is 18 KiB; 9,000 frames held would be 160 MiB.
    assert!(
        at_end < at_1000 + 4 * 1024,
        "RSS grew from {at_1000} KiB at frame 1,000 to {at_end} KiB at 10,000"
    );
}

// ---------------------------------------------------------------------------------------------
// The binary

fn frames_of(out: &Path) -> Vec<Value> {
    read_json(&out.join("cameras.json"))["frames"]
        .as_array()
        .unwrap()
        .clone()
}

fn tum_rows(out: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(out.join("trajectory.tum"))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split(' ').map(String::from).collect())
        .collect()
}

/// A lossless video (FFV1) reconstructs exactly like the folder of its frames: the same bytes
/// in every output that does not name or time a frame, the same poses in those that do.
#[test]
fn lossless_video_reconstructs_like_its_frames_as_images() {
    let dir = tempfile::tempdir().unwrap();
    let n = 10;
    let (folder, video) = lossless_clip(dir.path(), n);
    let (a, b) = (dir.path().join("images"), dir.path().join("video"));
    let args = ["--size", "64", "--no-edge-filter", "--max-depth", "2"];
    reconstruct(&folder, &a, &args).assert_ok();
    let mut vargs = args.to_vec();
    vargs.extend(["--every", "1"]);
    reconstruct(&video, &b, &vargs).assert_ok();

    let mut same = vec![
        "points.ply".to_string(),
        "colmap/sparse/0/cameras.bin".into(),
        "colmap/sparse/0/points3D.bin".into(),
    ];
    for i in 0..n {
        same.push(format!("depth/{i:06}.npy"));
        same.push(format!("depth/{i:06}.png"));
        same.push(format!("conf/{i:06}.npy"));
    }
    for f in &same {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(x == y, "{f} differs between the image folder and the video");
    }
    let (ta, tb) = (tum_rows(&a), tum_rows(&b));
    assert_eq!(ta.len(), n);
    assert_eq!(tb.len(), n);
    for i in 0..n {
        assert_eq!(
            ta[i][0],
            i.to_string(),
            "image folders keep the frame index"
        );
        let t: f64 = tb[i][0].parse().unwrap();
        assert!(
            close_time(t, i as f64 / 10.0),
            "video time of frame {i}: {t}"
        );
        assert_eq!(ta[i][1..], tb[i][1..], "pose of frame {i}");
    }
    let (ca, cb) = (frames_of(&a), frames_of(&b));
    for i in 0..n {
        for key in ["c2w", "quaternion", "intrinsics", "model_intrinsics"] {
            assert_eq!(ca[i][key], cb[i][key], "cameras.json frame {i} {key}");
        }
        assert_eq!(ca[i]["image"], format!("{i:06}.png"));
        assert!(ca[i].get("frame_number").is_none());
        assert_eq!(cb[i]["image"], format!("frame_{i:06}"));
        assert_eq!(cb[i]["frame_number"], i);
    }
}

/// A video's outputs carry each kept frame's time and number; run.json records the source;
/// `--emit jsonl` prints one parseable line per frame on stdout and the summary on stderr.
#[test]
fn video_outputs_carry_times_frame_numbers_and_the_source() {
    let dir = tempfile::tempdir().unwrap();
    let video = clip(dir.path(), "clip.mp4", 30, 45, &["-c:v", "libx264"]);
    let out = dir.path().join("out");
    let run = reconstruct(&video, &out, &["--size", "64", "--emit", "jsonl"]);
    assert_eq!(run.code, Some(0), "{}", run.describe());
    assert!(run.stderr.contains("5 frames"), "{}", run.describe());
    let kept = [0u64, 10, 20, 30, 40];
    let lines: Vec<Value> = run
        .stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect();
    assert_eq!(lines.len(), kept.len(), "{}", run.stdout);
    let tum = tum_rows(&out);
    let cams = frames_of(&out);
    assert_eq!(tum.len(), kept.len());
    for (i, &n) in kept.iter().enumerate() {
        let want = n as f64 / 30.0;
        let l = &lines[i];
        assert_eq!(l["index"], i);
        assert_eq!(l["frame_number"], n);
        assert!(close_time(l["time"].as_f64().unwrap_or(f64::NAN), want));
        assert_eq!(
            l["c2w"], cams[i]["c2w"],
            "jsonl and cameras.json pose of frame {i}"
        );
        assert_eq!(l["quaternion"], cams[i]["quaternion"]);
        assert!(l["focal"].as_f64().is_some_and(|f| f > 0.0), "{l}");
        assert!(l["points"].as_u64().is_some(), "{l}");
        assert!(l["window"].as_u64().is_some(), "{l}");
        let t: f64 = tum[i][0].parse().unwrap();
        assert!(close_time(t, want), "trajectory.tum time of frame {i}: {t}");
        assert_eq!(cams[i]["frame_number"], n);
        assert!(close_time(cams[i]["timestamp"].as_f64().unwrap(), want));
    }
    let run_json = read_json(&out.join("run.json"));
    assert_eq!(run_json["complete"], true);
    assert_eq!(run_json["frames"], 5);
    let s = &run_json["source"];
    assert_eq!(s["kind"], "video");
    assert_eq!(s["codec"], "h264");
    assert_eq!(
        (s["width"].clone(), s["height"].clone()),
        (W.into(), H.into())
    );
    assert!(close_time(s["fps"].as_f64().unwrap(), 30.0), "{s}");
    assert_eq!(s["frames_decoded"], 45);
    assert_eq!(s["frames_kept"], 5);
    assert_eq!(s["frames_dropped"], 0);
    assert_eq!(s["sampling"]["every"], 10);
}

/// A resolution change mid-stream: every frame goes to the first frame's bucket, and each
/// frame's intrinsics are for its own original size.
#[test]
fn a_resolution_change_keeps_the_first_frames_bucket() {
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = Vec::new();
    for (i, size) in ["96x64", "128x64"].iter().enumerate() {
        let part = dir.path().join(format!("{i}.mjpeg"));
        let src = format!("testsrc=size={size}:rate=10");
        ffmpeg(&[
            "-f",
            "lavfi",
            "-i",
            &src,
            "-frames:v",
            "4",
            "-f",
            "mjpeg",
            p(&part),
        ]);
        bytes.extend(std::fs::read(&part).unwrap());
    }
    let video = dir.path().join("mixed.mjpeg");
    std::fs::write(&video, bytes).unwrap();
    let out = dir.path().join("out");
    reconstruct(&video, &out, &["--size", "64", "--every", "1"]).assert_ok();
    let cams = frames_of(&out);
    assert_eq!(cams.len(), 8);
    for (i, c) in cams.iter().enumerate() {
        let orig = if i < 4 { 96 } else { 128 };
        assert_eq!(c["intrinsics"]["width"], orig, "frame {i}");
        for k in ["width", "height"] {
            assert_eq!(
                c["model_intrinsics"][k], cams[0]["model_intrinsics"][k],
                "frame {i}: the first frame's bucket"
            );
        }
    }
    let d0 = std::fs::read(out.join("depth/000000.npy")).unwrap();
    let d7 = std::fs::read(out.join("depth/000007.npy")).unwrap();
    assert_eq!(
        d0[..128],
        d7[..128],
        "the .npy headers (shapes) of frames 0 and 7"
    );
}

/// The library: an embedder's own frames (no file, no ffmpeg) through `run_source`, with the
/// times and numbers it gives them in the outputs.
#[test]
fn an_embedder_feeds_its_own_frames() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let frames = (0..6u32).map(|i| {
        Ok(Frame {
            image: image::RgbImage::from_fn(W, H, |x, y| {
                image::Rgb([(x * 2 + i * 9) as u8, (y * 3) as u8, (i * 40) as u8])
            }),
            name: format!("cam_{i}"),
            label: format!("camera frame {i}"),
            frame_number: Some(u64::from(i) * 2),
            timestamp: Some(f64::from(i) * 0.5),
        })
    });
    let mut source = sources::from_frames(frames);
    let mut opts = wint3r::reconstruct::ReconstructOptions::new("camera", common::tiny_dir(), &out);
    opts.model.ort_lib = Some(common::ort_lib());
    opts.size = wint3r::preprocess::Size::new(64).unwrap();
    let report = wint3r::reconstruct::run_source(
        &mut source,
        &opts,
        &std::sync::atomic::AtomicBool::new(false),
        &mut wint3r::reconstruct::NoProgress,
    )
    .unwrap();
    assert_eq!(report.frames_written, 6);
    assert!(report.complete);
    let tum = tum_rows(&out);
    let cams = frames_of(&out);
    assert_eq!(tum.len(), 6);
    for i in 0..6 {
        let t: f64 = tum[i][0].parse().unwrap();
        assert!(close_time(t, i as f64 * 0.5), "frame {i}: {t}");
        assert_eq!(cams[i]["image"], format!("cam_{i}"));
        assert_eq!(cams[i]["frame_number"], 2 * i);
    }
    let run_json = read_json(&out.join("run.json"));
    assert_eq!(run_json["source"]["kind"], "frames");
    assert_eq!(run_json["source"]["frames_given"], 6);
}

// ---------------------------------------------------------------------------------------------
// Bad input

fn wint3r_env(args: &[&str], env: &[(&str, &str)]) -> Run {
    let args: Vec<OsString> = args.iter().map(OsString::from).collect();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_wint3r"));
    cmd.args(&args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().expect("spawn wint3r");
    wait_with_deadline(&mut child, &args)
}

#[test]
fn without_ffmpeg_the_error_says_what_to_install() {
    let dir = tempfile::tempdir().unwrap();
    let video = clip(dir.path(), "clip.mp4", 10, 3, &["-c:v", "libx264"]);
    let empty = dir.path().join("empty-path");
    std::fs::create_dir(&empty).unwrap();
    let out = dir.path().join("out");
    let run = wint3r_env(
        &[
            "reconstruct",
            p(&video),
            "--models",
            p(&common::tiny_dir()),
            "--out",
            p(&out),
            "--ort-lib",
            p(&common::ort_lib()),
        ],
        &[("PATH", p(&empty))],
    );
    run.assert_fails(
        2,
        &[
            "clip.mp4",
            "ffprobe",
            "not installed",
            "apt-get install ffmpeg",
        ],
    );
}

#[test]
fn audio_only_and_zero_frame_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let audio = dir.path().join("sound.m4a");
    ffmpeg(&["-f", "lavfi", "-i", "sine=duration=1", p(&audio)]);
    let out = dir.path().join("out");
    reconstruct(&audio, &out, &[]).assert_fails(2, &["sound.m4a", "no video stream", "audio"]);
    // A YUV4MPEG2 header with no frame after it.
    let empty = dir.path().join("empty.y4m");
    std::fs::write(&empty, "YUV4MPEG2 W96 H64 F10:1 Ip A1:1 C420jpeg\n").unwrap();
    reconstruct(&empty, &out, &[]).assert_fails(2, &["empty.y4m", "no frames"]);
}

/// A cut file and a file damaged in the middle: the frames decoded before the damage are
/// reconstructed and written, and the error names the file and the frame.
#[test]
fn damaged_videos_keep_the_frames_before_the_damage() {
    let dir = tempfile::tempdir().unwrap();
    let whole = clip(dir.path(), "whole.mkv", 10, 60, &["-c:v", "ffv1"]);
    let bytes = std::fs::read(&whole).unwrap();
    let cut = dir.path().join("cut.mkv");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out = dir.path().join("out-cut");
    let run = reconstruct(&cut, &out, &["--size", "64", "--every", "4"]);
    run.assert_fails(2, &["cut.mkv", "truncated or damaged after frame"]);
    let run_json = read_json(&out.join("run.json"));
    assert_eq!(run_json["complete"], false);
    let decoded = run_json["source"]["frames_decoded"].as_u64().unwrap();
    assert!(
        (8..60).contains(&decoded),
        "{decoded} frames before the cut"
    );
    let written = decoded.div_ceil(4);
    assert_eq!(run_json["frames"], written);
    assert_eq!(frames_of(&out).len() as u64, written);
    assert!(
        run.stderr.contains(&format!("frame {}", decoded - 1)),
        "{}",
        run.describe()
    );

    // Scrambled bytes in the middle of an H.264 stream (a key frame every 5 frames).
    let h264 = clip(
        dir.path(),
        "h264.mp4",
        10,
        60,
        &["-c:v", "libx264", "-g", "5"],
    );
    let mut bytes = std::fs::read(&h264).unwrap();
    let mid = bytes.len() / 2;
    for b in &mut bytes[mid..mid + 3000] {
        *b = b.wrapping_mul(7).wrapping_add(13);
    }
    let bad = dir.path().join("scrambled.mp4");
    std::fs::write(&bad, &bytes).unwrap();
    let out = dir.path().join("out-bad");
    let run = reconstruct(&bad, &out, &["--size", "64", "--every", "1"]);
    run.assert_fails(2, &["scrambled.mp4", "decoding stopped at frame"]);
    let run_json = read_json(&out.join("run.json"));
    let decoded = run_json["source"]["frames_decoded"].as_u64().unwrap();
    assert!((1..60).contains(&decoded), "{decoded}");
    assert_eq!(run_json["frames"], decoded);
    assert!(
        run.stderr
            .contains(&format!("decoding stopped at frame {decoded}")),
        "{}",
        run.describe()
    );
}

/// A device that is not there, a refused URL and a silent one: a clear error, in bounded time.
#[test]
fn unopenable_devices_and_urls_fail_in_bounded_time() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    for (input, needle) in [
        ("/dev/video-absent", "No such file"),
        ("rtsp://127.0.0.1:1/none", "refused"),
    ] {
        let run = reconstruct(Path::new(input), &out, &["--read-timeout", "3"]);
        run.assert_fails(2, &[input, needle]);
        assert!(
            run.elapsed < Duration::from_secs(20),
            "{input}: {:?}",
            run.elapsed
        );
    }
    // Nothing sends to this port: no frame within the read timeout.
    let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let url = format!("udp://{}", socket.local_addr().unwrap());
    drop(socket);
    let run = reconstruct(Path::new(&url), &out, &["--read-timeout", "2"]);
    run.assert_fails(2, &[&url, "no frame for 2 s", "stalled"]);
    assert!(run.elapsed < Duration::from_secs(20), "{:?}", run.elapsed);
}

fn fifo(dir: &Path, name: &str) -> PathBuf {
    let path = dir.join(name);
    let ok = Command::new("mkfifo")
        .arg(&path)
        .status()
        .expect("mkfifo (coreutils)");
    assert!(ok.success());
    path
}

/// A stream that stops sending but stays open ends with the stated read-timeout error, after
/// the frames it did send are reconstructed.
#[test]
fn a_stalled_stream_times_out() {
    let dir = tempfile::tempdir().unwrap();
    let part = clip(dir.path(), "part.nut", 10, 5, &["-c:v", "mjpeg"]);
    let bytes = std::fs::read(&part).unwrap();
    let pipe = fifo(dir.path(), "stream");
    let writer_pipe = pipe.clone();
    // Writes five frames, then holds the pipe open without writing until the run is over.
    let (done, wait_done) = std::sync::mpsc::channel::<()>();
    let writer = std::thread::spawn(move || {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open(writer_pipe)
            .unwrap();
        f.write_all(&bytes).unwrap();
        let _ = wait_done.recv_timeout(Duration::from_secs(30));
    });
    let out = dir.path().join("out");
    let run = reconstruct(
        &pipe,
        &out,
        &["--size", "64", "--every", "1", "--read-timeout", "2"],
    );
    done.send(()).unwrap();
    writer.join().unwrap();
    // ffmpeg may hold the last frame or two back until more data comes.
    let run_json = read_json(&out.join("run.json"));
    let s = &run_json["source"];
    let decoded = s["frames_decoded"].as_u64().unwrap();
    assert!((1..=5).contains(&decoded), "{s}");
    let stalled = format!("no frame for 2 s after {decoded} decoded frames");
    run.assert_fails(2, &["stream", &stalled, "stalled", "--read-timeout"]);
    assert!(run.elapsed < Duration::from_secs(15), "{:?}", run.elapsed);
    assert_eq!(run_json["complete"], false);
    assert_eq!(s["kind"], "live");
    assert_eq!(s["frames_kept"], decoded);
    let given = s["frames_given"].as_u64().unwrap();
    assert!(given >= 1, "{s}");
    assert_eq!(
        given + s["frames_dropped"].as_u64().unwrap(),
        decoded,
        "{s}"
    );
    assert_eq!(run_json["frames"], given);
}

// ---------------------------------------------------------------------------------------------
// Live

/// `ffmpeg -re` writing an endless test pattern at `rate` frames per second into `pipe`.
fn feeder(pipe: &Path, rate: u32) -> Child {
    ffmpeg_command()
        .args(["-re", "-f", "lavfi", "-i", &testsrc(rate)])
        .args(["-c:v", "mjpeg", "-q:v", "5", "-f", "nut"])
        .arg(pipe)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("ffmpeg: install it with scripts/setup-ffmpeg.sh (or `make test`)")
}

/// `wint3r reconstruct PIPE --emit jsonl` with its JSON lines read as they come, each with the
/// time it arrived.
struct LiveRun {
    child: Child,
    start: Instant,
    lines: std::sync::mpsc::Receiver<(Duration, Value)>,
    stderr: std::thread::JoinHandle<String>,
}

impl LiveRun {
    fn start(pipe: &Path, out: &Path, extra: &[&str]) -> LiveRun {
        let start = Instant::now();
        let mut child = Command::new(env!("CARGO_BIN_EXE_wint3r"))
            .arg("reconstruct")
            .arg(pipe)
            .arg("--models")
            .arg(common::tiny_dir())
            .arg("--out")
            .arg(out)
            .arg("--ort-lib")
            .arg(common::ort_lib())
            // No --every: a live source keeps every frame by default (its queue thins them).
            .args(["--quiet", "--size", "64", "--emit", "jsonl"])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let stdout = BufReader::new(child.stdout.take().unwrap());
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in stdout.lines() {
                let line = line.unwrap();
                let v: Value =
                    serde_json::from_str(&line).unwrap_or_else(|e| panic!("{line}: {e}"));
                let _ = tx.send((start.elapsed(), v));
            }
        });
        let mut err = child.stderr.take().unwrap();
        let stderr = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = std::io::Read::read_to_string(&mut err, &mut s);
            s
        });
        LiveRun {
            child,
            start,
            lines,
            stderr,
        }
    }

    /// Waits for the exit (failing past [`DEADLINE`]): the exit code, when it ended, every JSON
    /// line, and stderr.
    fn finish(mut self) -> (Option<i32>, Duration, Vec<(Duration, Value)>, String) {
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if self.start.elapsed() > DEADLINE {
                let _ = self.child.kill();
                panic!("wint3r on a live pipe did not finish within {DEADLINE:?}");
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        let ended = self.start.elapsed();
        let stderr = self.stderr.join().unwrap();
        let lines = self.lines.iter().collect();
        (status.code(), ended, lines, stderr)
    }
}

/// A named pipe fed in real time at 1,000 frames per second, far faster than the model takes
/// them: the reader keeps the newest frame and counts the rest as dropped, `--duration` ends the
/// run (complete) after 2 s of stream, and JSON lines arrive while it runs.
#[test]
fn a_live_pipe_keeps_the_newest_frames_and_stops_at_the_duration() {
    let dir = tempfile::tempdir().unwrap();
    let pipe = fifo(dir.path(), "live");
    let rate = 1000;
    let mut feed = feeder(&pipe, rate);
    let out = dir.path().join("out");
    let run = LiveRun::start(&pipe, &out, &["--duration", "2"]);
    let (code, ended, lines, stderr) = run.finish();
    let _ = feed.kill();
    let _ = feed.wait();
    assert_eq!(code, Some(0), "{stderr}");
    // 2 s of stream: frames 0 to 2 * rate - 1, read in real time (or slower).
    let kept = 2 * u64::from(rate);
    assert!(ended >= Duration::from_millis(1900), "{ended:?}");
    let run_json = read_json(&out.join("run.json"));
    assert_eq!(run_json["complete"], true);
    let s = &run_json["source"];
    assert_eq!(s["kind"], "live");
    assert_eq!(s["frames_kept"], kept, "{s}");
    let (given, dropped) = (
        s["frames_given"].as_u64().unwrap(),
        s["frames_dropped"].as_u64().unwrap(),
    );
    assert_eq!(given + dropped, kept, "{s}");
    assert!(dropped > 0, "the model kept up with {rate} fps? {s}");
    assert_eq!(run_json["frames"], given);
    assert_eq!(lines.len() as u64, given);
    // Frames in order, each with its stream time; the first final long before the end.
    let numbers: Vec<u64> = lines
        .iter()
        .map(|(_, v)| v["frame_number"].as_u64().unwrap())
        .collect();
    assert!(numbers.windows(2).all(|w| w[0] < w[1]), "{numbers:?}");
    for (_, v) in &lines {
        let n = v["frame_number"].as_f64().unwrap();
        assert!(
            close_time(v["time"].as_f64().unwrap_or(f64::NAN), n / f64::from(rate)),
            "{v}"
        );
    }
    assert!(
        lines[0].0 + Duration::from_millis(500) < ended,
        "first line at {:?}, run ended at {ended:?}",
        lines[0].0
    );
}

/// Ctrl-C on an endless live source: exit 130, and complete files for every frame finished.
#[test]
fn interrupting_a_live_run_keeps_the_finished_frames() {
    let dir = tempfile::tempdir().unwrap();
    let pipe = fifo(dir.path(), "live");
    let mut feed = feeder(&pipe, 25);
    let out = dir.path().join("out");
    let run = LiveRun::start(&pipe, &out, &[]);
    let first = run.lines.recv_timeout(DEADLINE).expect("a first JSON line");
    let ok = Command::new("kill")
        .args(["-INT", &run.child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    let (code, _, mut lines, stderr) = run.finish();
    let _ = feed.kill();
    let _ = feed.wait();
    lines.insert(0, first);
    assert_eq!(code, Some(130), "{stderr}");
    let run_json = read_json(&out.join("run.json"));
    assert_eq!(run_json["complete"], false);
    let frames = run_json["frames"].as_u64().unwrap();
    assert_eq!(lines.len() as u64, frames, "{stderr}");
    assert_eq!(tum_rows(&out).len() as u64, frames);
    assert_eq!(frames_of(&out).len() as u64, frames);
}

/// transforms.json for a video names the decoded frames, written beside it at their original
/// size: here pixel for pixel the generator's frames, since FFV1 is lossless.
#[test]
fn nerfstudio_output_of_a_video_writes_its_frames() {
    let dir = tempfile::tempdir().unwrap();
    let n = 5;
    let (folder, video) = lossless_clip(dir.path(), n);
    let out = dir.path().join("out");
    let args = [
        "--size",
        "64",
        "--every",
        "1",
        "--no-edge-filter",
        "--outputs",
        "ply,nerfstudio",
    ];
    reconstruct(&video, &out, &args).assert_ok();
    let doc: Value =
        serde_json::from_slice(&std::fs::read(out.join("transforms.json")).unwrap()).unwrap();
    let frames = doc["frames"].as_array().unwrap();
    assert_eq!(frames.len(), n);
    for (i, f) in frames.iter().enumerate() {
        let file = f["file_path"].as_str().unwrap();
        assert_eq!(file, format!("images/frame_{i:06}.png"));
        let got = read_png(&out.join(file));
        assert_eq!((got.width(), got.height()), (W, H));
        assert_eq!(
            (f["w"].as_u64(), f["h"].as_u64()),
            (Some(u64::from(W)), Some(u64::from(H)))
        );
        let want = read_png(&folder.join(format!("{i:06}.png")));
        assert!(got == want, "frame {i}: not the decoded frame");
    }
}
