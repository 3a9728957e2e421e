//! `reconstruct --state-every K` and `--resume OUT` on the tiny model: a 300-frame run killed
//! with SIGKILL at ten random moments in turn, resumed each time, ends with every output file
//! of an uninterrupted run, byte for byte (run.json's timings aside); and a state from another
//! model, input, options or format version, or a damaged one, is refused naming what differs.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::common::cli::{Run, read_json, spawn, tree, wait_with_deadline, wint3r};
use crate::common::{ort_lib, tiny_dir};

/// Long edge of the model images: small, so that 300 frames take seconds.
const SIZE: &str = "64";
const OUTPUTS: &str = "ply,cameras,tum,depth,colmap,run,glb,html,nerfstudio,preview";
/// run.json's fields that time the run, or describe this process' open of the model.
const TIMINGS: [&str; 5] = [
    "wall_seconds",
    "frames_per_second",
    "stage_seconds",
    "first_frame_seconds",
    "open",
];

/// `n` generated 64×48 frames: smooth patterns that drift from frame to frame.
fn write_frames(dir: &Path, n: usize) -> PathBuf {
    let input = dir.join("frames");
    std::fs::create_dir_all(&input).unwrap();
    for i in 0..n {
        let t = i as f32 * 0.05;
        let img = image::RgbImage::from_fn(64, 48, |x, y| {
            let (x, y) = (x as f32, y as f32);
            image::Rgb([
                (128.0 + 100.0 * (x * 0.2 + t).sin()) as u8,
                (128.0 + 100.0 * (y * 0.25 - t * 0.7).cos()) as u8,
                ((x + y + 3.0 * i as f32) as u32 % 256) as u8,
            ])
        });
        img.save(input.join(format!("{i:04}.png"))).unwrap();
    }
    input
}

/// `reconstruct INPUT` on `models` with the test's options, then `flag DIR` and `extra`.
fn args(
    input: &Path,
    models: &Path,
    cache: &Path,
    flag: &str,
    dir: &Path,
    extra: &[&str],
) -> Vec<OsString> {
    let mut a: Vec<OsString> = vec![
        "reconstruct".into(),
        input.into(),
        "--models".into(),
        models.into(),
        "--ort-lib".into(),
        ort_lib().into(),
        "--threads".into(),
        "1".into(),
        "--size".into(),
        SIZE.into(),
        "--outputs".into(),
        OUTPUTS.into(),
        // The tiny model's depth is rough: the edge filter would leave no point, and the
        // cloud's outputs would be empty. A seeded subsample keeps them small.
        "--no-edge-filter".into(),
        "--max-points".into(),
        "20000".into(),
        "--cache-dir".into(),
        cache.into(),
        "--quiet".into(),
        flag.into(),
        dir.into(),
    ];
    a.extend(extra.iter().map(OsString::from));
    a
}

/// SplitMix64: the kill moments, from a seed the test prints.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Frames final at the last save in `out`, if there is a state.
fn saved_frames(out: &Path) -> Option<u64> {
    let text = std::fs::read(out.join(".resume/state.json")).ok()?;
    let v: Value = serde_json::from_slice(&text).ok()?;
    v["progress"]["frames_final"].as_u64()
}

/// Every file of `want` is in `got` with the same bytes, and nothing else is there (no state
/// folder, no temp file); run.json is compared without its timings.
fn assert_same_outputs(want: &Path, got: &Path) {
    let (a, b) = (tree(want), tree(got));
    assert_eq!(
        a,
        b,
        "the files of {} and {}",
        want.display(),
        got.display()
    );
    for rel in a.iter().filter(|r| !r.ends_with('/')) {
        let (x, y) = (want.join(rel), got.join(rel));
        if rel == "run.json" {
            let (mut x, mut y) = (read_json(&x), read_json(&y));
            for k in TIMINGS {
                x.as_object_mut().unwrap().remove(k);
                y.as_object_mut().unwrap().remove(k);
            }
            assert_eq!(x, y, "run.json but for its timings");
            assert_eq!(x["complete"], true);
        } else {
            let (bx, by) = (std::fs::read(&x).unwrap(), std::fs::read(&y).unwrap());
            assert!(
                bx == by,
                "{rel} differs ({} and {} bytes)",
                bx.len(),
                by.len()
            );
        }
    }
}

/// Kills `child` (SIGKILL) and reaps it; panics with its output if it had already exited.
fn kill(mut child: Child, what: &str) {
    if let Some(status) = child.try_wait().unwrap() {
        let run = wait_with_deadline(&mut child, &[]);
        panic!(
            "{what}: exited ({status}) before its kill\n{}",
            run.describe()
        );
    }
    child.kill().unwrap();
    child.wait().unwrap();
}

#[test]
fn a_run_killed_ten_times_ends_with_the_outputs_of_an_uninterrupted_run() {
    let start = Instant::now();
    let seed = std::env::var("WINT3R_RESUME_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos() as u64
        });
    println!("kill moments from seed {seed} (WINT3R_RESUME_SEED={seed} repeats them)");
    let mut rng = Rng(seed);
    let dir = tempfile::tempdir().unwrap();
    let input = write_frames(dir.path(), 300);
    let cache = dir.path().join("cache");
    let tiny = tiny_dir();

    let whole = dir.path().join("whole");
    let t = Instant::now();
    let run = wint3r(args(&input, &tiny, &cache, "--out", &whole, &[]));
    run.assert_ok();
    let t_whole = t.elapsed();
    assert!(run.stdout.starts_with("300 frames"), "{}", run.describe());
    println!("uninterrupted: {t_whole:?}");

    let out = dir.path().join("killed");
    let mut next = args(
        &input,
        &tiny,
        &cache,
        "--out",
        &out,
        &["--state-every", "2"],
    );
    let mut seen = Vec::new();
    for k in 0..10 {
        let mut child = spawn(&next);
        let t = Instant::now();
        // Every third kill lands at a moment from the start (opening the model, feeding the
        // saved frames to the writers again, skipping the input); the others wait for a save
        // past a random frame of their eleventh of the sequence, then land anywhere in the
        // frames after it (a window, a frame written, a save).
        let wait = if k % 3 == 2 {
            Duration::from_secs_f64(0.6 * rng.unit())
        } else {
            let slice = 300.0 / 11.0;
            let target = ((k as f64 + rng.unit()) * slice) as u64;
            while saved_frames(&out).is_none_or(|f| f < target) {
                if child.try_wait().unwrap().is_some() {
                    let run = wait_with_deadline(&mut child, &next);
                    panic!("kill {k}: the run ended before a save\n{}", run.describe());
                }
                assert!(t.elapsed() < Duration::from_secs(120), "kill {k}: no save");
                std::thread::sleep(Duration::from_millis(2));
            }
            t.elapsed() + t_whole.mul_f64(0.02 * rng.unit())
        };
        if let Some(rest) = wait.checked_sub(t.elapsed()) {
            std::thread::sleep(rest);
        }
        kill(child, &format!("kill {k}"));
        let at = saved_frames(&out);
        println!("kill {k} after {:?}: state at {at:?} frames", t.elapsed());
        seen.push(at);
        next = args(&input, &tiny, &cache, "--resume", &out, &[]);
    }
    let fin = wint3r(next);
    fin.assert_ok();
    assert!(fin.stdout.starts_with("300 frames"), "{}", fin.describe());
    let distinct: std::collections::BTreeSet<_> = seen.iter().flatten().collect();
    assert!(distinct.len() >= 6, "the kills came after saves {seen:?}");
    assert!(
        seen[9].is_some_and(|f| f >= 240),
        "the last kill came late: {seen:?}"
    );
    assert_same_outputs(&whole, &out);
    assert!(
        !out.join(".resume").exists(),
        "the state goes with the run's end"
    );
    println!("test wall time {:?}", start.elapsed());
}

/// A state left by a run that failed at an unreadable frame (its last save is before it).
fn failed_run(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let input = write_frames(dir, 24);
    std::fs::write(input.join("0017.png"), b"not a png").unwrap();
    let (cache, out) = (dir.join("cache"), dir.join("out"));
    let run = wint3r(args(
        &input,
        &tiny_dir(),
        &cache,
        "--out",
        &out,
        &["--state-every", "1"],
    ));
    run.assert_fails(2, &["0017.png"]);
    assert!(
        out.join(".resume/state.json").is_file(),
        "{}",
        run.describe()
    );
    (input, cache, out)
}

fn resume(input: &Path, models: &Path, cache: &Path, out: &Path, extra: &[&str]) -> Run {
    wint3r(args(input, models, cache, "--resume", out, extra))
}

#[test]
fn a_state_of_another_model_input_option_or_format_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let (input, cache, out) = failed_run(dir.path());
    let tiny = tiny_dir();
    let header = out.join(".resume/state.json");
    let saved = std::fs::read(&header).unwrap();

    let half = crate::common::tiny_half_cache_dir();
    resume(&input, &half, &cache, &out, &[])
        .assert_fails(2, &["another run", "its model was", "manifest.json sha256"]);
    let other = write_frames(&dir.path().join("other"), 24);
    resume(&other, &tiny, &cache, &out, &[]).assert_fails(2, &["another run", "its input was"]);
    resume(&input, &tiny, &cache, &out, &["--max-depth", "3"])
        .assert_fails(2, &["another run", "filters was"]);
    resume(&input, &tiny, &cache, &out, &["--every", "2"])
        .assert_fails(2, &["another run", "frame selection was"]);

    let mut v: Value = serde_json::from_slice(&saved).unwrap();
    v["version"] = 999.into();
    std::fs::write(&header, serde_json::to_vec(&v).unwrap()).unwrap();
    resume(&input, &tiny, &cache, &out, &[])
        .assert_fails(2, &["format version 999", "reads version 1"]);
    std::fs::write(&header, &saved[..saved.len() / 2]).unwrap();
    resume(&input, &tiny, &cache, &out, &[]).assert_fails(2, &["state.json", "damaged"]);
    std::fs::write(&header, &saved).unwrap();
    let stream = out
        .join(".resume")
        .join(v["stream"]["file"].as_str().unwrap());
    let mut bytes = std::fs::read(&stream).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&stream, &bytes).unwrap();
    resume(&input, &tiny, &cache, &out, &[]).assert_fails(2, &["damaged", "digest"]);
    bytes[last] ^= 1;
    std::fs::write(&stream, &bytes).unwrap();
    let frames = out.join(".resume/frames.log");
    let mut log = std::fs::read(&frames).unwrap();
    log[20] ^= 0x40;
    std::fs::write(&frames, &log).unwrap();
    resume(&input, &tiny, &cache, &out, &[]).assert_fails(2, &["frames.log", "record 0", "digest"]);
    log[20] ^= 0x40;
    std::fs::write(&frames, &log).unwrap();

    // The unreadable frame mended: the input is not the one the state was saved for.
    let good = write_frames(&dir.path().join("good"), 24);
    std::fs::copy(good.join("0017.png"), input.join("0017.png")).unwrap();
    resume(&input, &tiny, &cache, &out, &[]).assert_fails(2, &["0017.png", "changed since"]);
}

#[test]
fn resume_needs_a_state_and_a_source_that_can_be_read_again() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_frames(dir.path(), 6);
    let cache = dir.path().join("cache");
    let out = dir.path().join("out");
    let tiny = tiny_dir();
    resume(&input, &tiny, &cache, &out, &[])
        .assert_fails(2, &["nothing to resume", "--state-every"]);
    let run = wint3r(args(
        &input,
        &tiny,
        &cache,
        "--out",
        &out,
        &["--state-every", "1"],
    ));
    run.assert_ok();
    assert!(!out.join(".resume").exists());
    resume(&input, &tiny, &cache, &out, &[])
        .assert_fails(2, &["nothing to resume", "complete run"]);
    let live = wint3r(args(
        Path::new("-"),
        &tiny,
        &cache,
        "--out",
        &dir.path().join("live"),
        &["--state-every", "1"],
    ));
    live.assert_fails(2, &["live source cannot be resumed"]);
    let both = wint3r(args(
        &input,
        &tiny,
        &cache,
        "--out",
        &out,
        &["--resume", out.to_str().unwrap()],
    ));
    both.assert_fails(2, &["--resume", "--out"]);
}

/// A video is decoded again up to where the killed run was (its frames are only known by
/// decoding them), and the resumed run writes what an uninterrupted one does: transforms.json's
/// frames of the video included.
#[test]
fn a_killed_video_run_resumes_to_the_same_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let video = dir.path().join("clip.mkv");
    let status = std::process::Command::new("ffmpeg")
        .args(["-nostdin", "-hide_banner", "-loglevel", "error", "-y"])
        .args(["-f", "lavfi", "-i", "testsrc=size=96x64:rate=25"])
        .args(["-frames:v", "200", "-c:v", "ffv1"])
        .arg(&video)
        .status()
        .expect("ffmpeg: install it with scripts/setup-ffmpeg.sh (or `make test`)");
    assert!(status.success());
    let (cache, tiny) = (dir.path().join("cache"), tiny_dir());
    let whole = dir.path().join("whole");
    let every = ["--every", "2"];
    wint3r(args(&video, &tiny, &cache, "--out", &whole, &every)).assert_ok();

    let out = dir.path().join("killed");
    let first = args(
        &video,
        &tiny,
        &cache,
        "--out",
        &out,
        &["--every", "2", "--state-every", "1"],
    );
    let mut child = spawn(&first);
    let t = Instant::now();
    while saved_frames(&out).is_none_or(|f| f < 40) {
        if child.try_wait().unwrap().is_some() {
            let run = wait_with_deadline(&mut child, &first);
            panic!("the run ended before its kill\n{}", run.describe());
        }
        assert!(t.elapsed() < Duration::from_secs(120), "no save");
        std::thread::sleep(Duration::from_millis(2));
    }
    kill(child, "the video run");
    let run = resume(&video, &tiny, &cache, &out, &every);
    run.assert_ok();
    assert!(run.stdout.starts_with("100 frames"), "{}", run.describe());
    assert!(whole.join("images").is_dir());
    assert_same_outputs(&whole, &out);
}

/// Ctrl-C (SIGINT) saves the state where the run stopped, writes the partial outputs, says how
/// to go on; going on ends with the uninterrupted run's outputs.
#[test]
fn an_interrupted_run_saves_where_it_stopped_and_goes_on_from_there() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_frames(dir.path(), 80);
    let (cache, tiny) = (dir.path().join("cache"), tiny_dir());
    let whole = dir.path().join("whole");
    wint3r(args(&input, &tiny, &cache, "--out", &whole, &[])).assert_ok();

    let out = dir.path().join("stopped");
    let first = args(
        &input,
        &tiny,
        &cache,
        "--out",
        &out,
        &["--state-every", "1000"],
    );
    let mut child = spawn(&first);
    // With K = 1000 no window saves: the only save is the stop's.
    let t = Instant::now();
    while !out.join("depth/000010.npy").exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before its stop"
        );
        assert!(t.elapsed() < Duration::from_secs(120), "no frame written");
        std::thread::sleep(Duration::from_millis(2));
    }
    let int = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(int.success());
    let run = wait_with_deadline(&mut child, &first);
    assert_eq!(run.code, Some(130), "{}", run.describe());
    assert!(run.stderr.contains("--resume"), "{}", run.describe());
    let at = saved_frames(&out).expect("a state saved at the stop");
    assert!((10..80).contains(&at), "saved at {at}");
    assert_eq!(read_json(&out.join("run.json"))["complete"], false);
    resume(&input, &tiny, &cache, &out, &[]).assert_ok();
    assert_same_outputs(&whole, &out);
}

/// What the user brings travels with each saved frame: a run with known intrinsics, rays from
/// them and masks, stopped and resumed, ends with the outputs of one that was not.
#[test]
fn a_run_with_intrinsics_and_masks_resumes_to_the_same_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_frames(dir.path(), 40);
    let masks = dir.path().join("masks");
    std::fs::create_dir_all(&masks).unwrap();
    for i in 0..40u32 {
        let img = image::GrayImage::from_fn(64, 48, |x, y| {
            image::Luma([u8::from((x + i) % 16 < 4 && y > 10)])
        });
        img.save(masks.join(format!("{i:04}.png"))).unwrap();
    }
    let user = [
        "--intrinsics",
        "58,57,32.5,24.5",
        "--rays-from-intrinsics",
        "--masks",
        masks.to_str().unwrap(),
    ];
    let (cache, tiny) = (dir.path().join("cache"), tiny_dir());
    let whole = dir.path().join("whole");
    wint3r(args(&input, &tiny, &cache, "--out", &whole, &user)).assert_ok();
    let masked = read_json(&whole.join("run.json"))["masks"]["masked_points"].clone();
    assert!(
        masked.as_u64().unwrap_or(0) > 0,
        "the masks removed points: {masked}"
    );

    let out = dir.path().join("killed");
    let mut extra = user.to_vec();
    extra.extend(["--state-every", "1"]);
    let first = args(&input, &tiny, &cache, "--out", &out, &extra);
    let mut child = spawn(&first);
    let t = Instant::now();
    while saved_frames(&out).unwrap_or(0) < 10 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before its kill"
        );
        assert!(t.elapsed() < Duration::from_secs(120), "no state saved");
        std::thread::sleep(Duration::from_millis(2));
    }
    kill(child, "the run with intrinsics and masks");
    resume(&input, &tiny, &cache, &out, &user).assert_ok();
    assert_same_outputs(&whole, &out);
}
