//! File names are data: a video named like an ffmpeg option or protocol is the local file;
//! `--out` never lets a run's outputs become its inputs and must be a folder; frame names with
//! spaces, newlines, quotes, markup or bytes that are not UTF-8 come out of every text output
//! intact or as stated on stderr. Through the real `wint3r` binary on the tiny model, with
//! clips made by the real ffmpeg, in temporary folders; names are given relative to the run's
//! working folder, as a user types them, since an absolute path never looks like an option or a
//! protocol.

use crate::common;

use common::cli::{Run, read_json, reconstruct, tree, wait_with_deadline};

use std::collections::BTreeSet;
use std::ffi::{OsStr, OsString};
use std::io::{Cursor, Write};
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;
use std::process::{Command, Stdio};

use image::{Rgb, RgbImage};
use serde_json::Value;

// ---------------------------------------------------------------------------------------------
// Helpers

/// `wint3r reconstruct --models … --out OUT … -- INPUT` run in `cwd`, `extra` before the `--`.
fn reconstruct_in(cwd: &Path, input: &OsStr, out: &OsStr, extra: &[&str]) -> Run {
    let mut args: Vec<OsString> = vec![
        "reconstruct".into(),
        "--models".into(),
        common::tiny_dir().into(),
        "--out".into(),
        out.into(),
        "--quiet".into(),
        "--ort-lib".into(),
        common::ort_lib().into(),
        "--threads".into(),
        "2".into(),
        "--size".into(),
        "64".into(),
    ];
    args.extend(extra.iter().map(OsString::from));
    args.push("--".into());
    args.push(input.into());
    let mut child = Command::new(env!("CARGO_BIN_EXE_wint3r"))
        .args(&args)
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn wint3r");
    wait_with_deadline(&mut child, &args)
}

/// A clip of `frames` frames of ffmpeg's test pattern (96×64, 10 fps, lossless FFV1 in
/// Matroska) at `path`, written through a plain name and renamed, so that ffmpeg never sees
/// the odd name.
fn clip(path: &Path, frames: usize) {
    let tmp = path.with_file_name(format!("tmp-{frames}.mkv"));
    let out = Command::new("ffmpeg")
        .args(["-nostdin", "-hide_banner", "-loglevel", "error", "-y"])
        .args([
            "-f",
            "lavfi",
            "-i",
            "testsrc=size=96x64:rate=10",
            "-frames:v",
        ])
        .arg(frames.to_string())
        .args(["-c:v", "ffv1"])
        .arg(&tmp)
        .output()
        .unwrap_or_else(|e| panic!("cannot run ffmpeg ({e}): scripts/setup-ffmpeg.sh"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::rename(&tmp, path).unwrap();
}

/// A smooth 64×48 frame, different for each `seed`.
fn frame_png(seed: u32) -> Vec<u8> {
    let img = RgbImage::from_fn(64, 48, |x, y| {
        Rgb([
            (x * 4) as u8,
            (y * 5) as u8,
            ((x + 2 * y + 29 * seed) % 256) as u8,
        ])
    });
    let mut c = Cursor::new(Vec::new());
    img.write_to(&mut c, image::ImageFormat::Png).unwrap();
    c.into_inner()
}

/// `n` frames `000.png`… in `dir`.
fn frames(dir: &Path, n: u32) {
    std::fs::create_dir_all(dir).unwrap();
    for i in 0..n {
        std::fs::write(dir.join(format!("{i:03}.png")), frame_png(i)).unwrap();
    }
}

fn cameras(out: &Path) -> Vec<Value> {
    read_json(&out.join("cameras.json"))["frames"]
        .as_array()
        .unwrap()
        .clone()
}

/// The same frames, names and poses (to float rounding between two runs).
fn same_cameras(got: &[Value], want: &[Value]) {
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert_eq!(g["image"], w["image"]);
        let m = |v: &Value| -> Vec<f64> {
            v["c2w"]
                .as_array()
                .unwrap()
                .iter()
                .flat_map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
                .collect()
        };
        for (a, b) in m(g).iter().zip(m(w)) {
            assert!((a - b).abs() < 1e-5, "{} c2w: {a} vs {b}", g["image"]);
        }
    }
}

fn image_names(out: &Path) -> Vec<String> {
    cameras(out)
        .iter()
        .map(|f| f["image"].as_str().unwrap().to_string())
        .collect()
}

// ---------------------------------------------------------------------------------------------
// What ffmpeg opens

/// Local videos named like ffmpeg options or protocols are read as the files they are. Each
/// file has its own number of frames, and `concat:src.mkv` another than `src.mkv`, so reading
/// anything else shows in run.json's count of decoded frames.
#[test]
fn videos_named_like_options_or_protocols_are_read_as_the_local_files() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    clip(&d.join("src.mkv"), 4);
    clip(&d.join("x.mkv"), 4);
    std::fs::create_dir(d.join("rtsp:")).unwrap();
    let names: Vec<(&[u8], &[u8])> = vec![
        (b"-x.mkv", b"-x.mkv"),
        (b"-i.mkv", b"-i.mkv"),
        (b"-.mkv", b"-.mkv"),
        (b"pipe:0.mkv", b"pipe:0.mkv"),
        (b"pipe:1.mkv", b"pipe:1.mkv"),
        (b"concat:src.mkv", b"concat:src.mkv"),
        (b"file:x.mkv", b"file:x.mkv"),
        (b"subfile,,0,10,:x.mkv", b"subfile,,0,10,:x.mkv"),
        (b"data:x.mkv", b"data:x.mkv"),
        (
            b"a b \"q\" 'q'\nnew line.mkv",
            b"a b \"q\" 'q'\nnew line.mkv",
        ),
        (b"fr\xffme.mkv", b"fr\xffme.mkv"),
        // A URL-shaped local file, given with a folder in front.
        (b"rtsp:/x.mkv", b"./rtsp://x.mkv"),
    ];
    for (i, (file, arg)) in names.iter().enumerate() {
        let frames = 5 + i;
        clip(&d.join(OsStr::from_bytes(file)), frames);
        let out = d.join(format!("out{i}"));
        let arg = OsStr::from_bytes(arg);
        let run = reconstruct_in(
            d,
            arg,
            out.as_os_str(),
            &["--every", "1", "--outputs", "cameras,run"],
        );
        assert_eq!(run.code, Some(0), "{arg:?}: {}", run.describe());
        let source = &read_json(&out.join("run.json"))["source"];
        assert_eq!(source["kind"], "video", "{arg:?}: {source}");
        assert_eq!(source["frames_decoded"], frames, "{arg:?}: {source}");
        assert_eq!(source["input"], arg.to_string_lossy().as_ref(), "{source}");
        assert_eq!(cameras(&out).len(), frames, "{arg:?}");
    }
}

/// A named pipe called like ffmpeg's standard-output protocol is the pipe, read as a live
/// source.
#[test]
fn a_named_pipe_named_like_a_protocol_is_the_pipe() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let clip_path = d.join("clip.nut");
    clip(&clip_path, 6);
    let bytes = std::fs::read(&clip_path).unwrap();
    let pipe = d.join("pipe:1");
    let made = Command::new("mkfifo").arg(&pipe).status().expect("mkfifo");
    assert!(made.success());
    let writer_pipe = pipe.clone();
    let writer = std::thread::spawn(move || {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open(writer_pipe)
            .unwrap();
        // The reader may stop early on an error; what matters is what it decoded.
        let _ = f.write_all(&bytes);
    });
    let out = d.join("out");
    let run = reconstruct_in(
        d,
        OsStr::new("pipe:1"),
        out.as_os_str(),
        &["--outputs", "run"],
    );
    // A run that never opened the pipe leaves the writer waiting for a reader: be one.
    while !writer.is_finished() {
        let reader = std::fs::OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_NONBLOCK)
            .open(&pipe);
        std::thread::sleep(std::time::Duration::from_millis(50));
        drop(reader);
    }
    writer.join().unwrap();
    assert_eq!(run.code, Some(0), "{}", run.describe());
    let source = &read_json(&out.join("run.json"))["source"];
    assert_eq!(source["kind"], "live", "{source}");
    assert_eq!(source["frames_decoded"], 6, "{source}");
}

// ---------------------------------------------------------------------------------------------
// Outputs never become inputs

/// `--out` equal to the input folder (as written, by another spelling, through a symlink) is
/// refused before anything is written, naming both.
#[test]
fn out_equal_to_the_input_folder_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let input = d.join("frames");
    frames(&input, 3);
    std::os::unix::fs::symlink(&input, d.join("link")).unwrap();
    let before = tree(&input);
    for (inp, out) in [
        ("frames", "frames"),
        ("frames", "frames/."),
        ("frames", "link"),
        ("link/", "frames/../frames"),
    ] {
        let run = reconstruct_in(d, OsStr::new(inp), OsStr::new(out), &[]);
        run.assert_fails(
            2,
            &[
                &format!("--out {out}: the input {inp} is the folder"),
                "preview.png",
                "read as frames",
            ],
        );
        assert_eq!(tree(&input), before, "{inp} --out {out}: nothing written");
    }
    // Inside the input folder is fine, and the next run on the folder reads the same frames.
    let out = input.join("out");
    reconstruct(&input, &out, &["--size", "64"]).assert_ok();
    assert!(out.join("preview.png").is_file() && out.join("depth/000000.png").is_file());
    let first = cameras(&out);
    let again = d.join("again");
    reconstruct(&input, &again, &["--size", "64"]).assert_ok();
    assert_eq!(image_names(&again), ["000.png", "001.png", "002.png"]);
    same_cameras(&cameras(&again), &first);
}

/// The case: a glob over a tree that holds `--out`. Refused; and the outputs an earlier
/// run left inside the tree (here with `--out` inside a frames folder, which is allowed) are
/// left out of the glob with a warning: the same 8 frames and poses as the frames alone.
#[test]
fn a_glob_reaching_out_is_refused_and_earlier_outputs_are_never_frames() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    frames(&d.join("data/take"), 8);
    for (pattern, out) in [
        ("data/**/*.png", "data/out"),
        ("data/*/*.png", "data/out"),
        ("data/take/*.png", "data/take"),
        ("data/take/*.png", "data/take/depth/.."),
    ] {
        let run = reconstruct_in(d, OsStr::new(pattern), OsStr::new(out), &[]);
        run.assert_fails(
            2,
            &[&format!(
                "--out {out}: the input {pattern} reads the folder"
            )],
        );
        assert!(!d.join(out).join("run.json").exists());
    }

    let alone = d.join("alone");
    reconstruct(&d.join("data/take"), &alone, &["--size", "64"]).assert_ok();
    assert_eq!(cameras(&alone).len(), 8);
    // An earlier run that wrote its outputs (all of them) inside the tree.
    let inner = d.join("data/take/recon");
    reconstruct(
        &d.join("data/take"),
        &inner,
        &["--size", "64", "--outputs", "ply,cameras,depth,preview"],
    )
    .assert_ok();
    let run = reconstruct_in(
        d,
        OsStr::new("data/**/*.png"),
        OsStr::new("elsewhere"),
        &["--outputs", "cameras"],
    );
    run.assert_ok();
    assert!(run.stdout.starts_with("8 frames, "), "{}", run.describe());
    let depth = "data/take/recon/depth: 8 files written by wint3r (a run's depth previews: \
                 data/take/recon/depth/000000.png …), not frames: left out of the sequence";
    let preview = "data/take/recon/preview.png: written by wint3r (a run's preview), not a frame";
    for w in [depth, preview] {
        assert!(
            run.stderr.contains(&format!("warning: {w}")),
            "{}",
            run.stderr
        );
    }
    same_cameras(&cameras(&d.join("elsewhere")), &cameras(&alone));
    // A preview an older version left among the frames: left out too.
    std::fs::copy(inner.join("preview.png"), d.join("data/take/preview.png")).unwrap();
    let out = d.join("out3");
    let run = reconstruct(
        &d.join("data/take"),
        &out,
        &["--size", "64", "--outputs", "cameras"],
    );
    run.assert_ok();
    assert!(
        run.stderr.contains("preview.png: written by wint3r"),
        "{}",
        run.stderr
    );
    assert_eq!(cameras(&out).len(), 8);
}

/// A list naming frames in the folder `--out` writes pictures into: refused too.
#[test]
fn a_list_naming_frames_in_out_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    frames(&d.join("frames"), 2);
    std::fs::write(d.join("list.txt"), "frames/000.png\nframes/001.png\n").unwrap();
    let run = reconstruct_in(d, OsStr::new("list.txt"), OsStr::new("frames"), &[]);
    run.assert_fails(
        2,
        &[
            "--out frames: the input list.txt names",
            "000.png",
            "read as frames",
        ],
    );
    let run = reconstruct_in(d, OsStr::new("frames/000.png"), OsStr::new("frames"), &[]);
    run.assert_fails(2, &["--out frames: the input frames/000.png names"]);
}

/// `--out` naming a file, a dangling symlink, a symlink to a file, or a path under a file: a
/// bad argument (exit 2) that says which, before the input or the model is opened.
#[test]
fn out_naming_a_file_or_a_dangling_symlink_is_a_bad_argument() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    frames(&d.join("frames"), 1);
    std::fs::write(d.join("notes.txt"), "x").unwrap();
    std::os::unix::fs::symlink(d.join("gone"), d.join("dangling")).unwrap();
    std::os::unix::fs::symlink(d.join("notes.txt"), d.join("to-file")).unwrap();
    for (out, needle) in [
        ("notes.txt", "--out notes.txt: a file, not a folder"),
        ("dangling", "--out dangling: a dangling symlink"),
        ("to-file", "--out to-file: a symlink to"),
        (
            "notes.txt/run",
            "--out notes.txt/run: notes.txt is a file, not a folder",
        ),
    ] {
        let run = reconstruct_in(d, OsStr::new("frames"), OsStr::new(out), &[]);
        run.assert_fails(2, &[needle]);
        assert!(!run.stderr.contains("os error"), "{}", run.stderr);
    }
    assert!(
        !d.join("gone").exists(),
        "nothing made at the symlink's target"
    );
    assert_eq!(std::fs::read_to_string(d.join("notes.txt")).unwrap(), "x");
}

// ---------------------------------------------------------------------------------------------
// Names in the outputs

/// The data lines of a COLMAP text file (after its `#` header).
fn colmap_lines(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    text.split('\n')
        .skip_while(|l| l.starts_with('#'))
        .map(String::from)
        .collect()
}

/// The JSON chunk of a GLB file.
fn glb_json(path: &Path) -> Value {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[..4], b"glTF");
    let len = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
    assert_eq!(&b[16..20], b"JSON");
    serde_json::from_slice(&b[20..20 + len]).unwrap()
}

/// The text of the `<script … id="ID">` element of a page, up to its `</script>`.
fn script<'a>(page: &'a str, id: &str) -> &'a str {
    let open = format!("id=\"{id}\">");
    let at = page.find(&open).unwrap_or_else(|| panic!("no script {id}")) + open.len();
    let len = page[at..].find("</script>").unwrap();
    &page[at..at + len]
}

fn ply_vertices(path: &Path) -> usize {
    let b = std::fs::read(path).unwrap();
    let head = String::from_utf8_lossy(&b[..b.len().min(1000)]).into_owned();
    head.lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap()
}

/// Frame names with spaces, a tab, a newline, a carriage return, quotes, markup and the
/// viewer's own placeholders: cameras.json, scene.glb, view.html and `--emit jsonl` give them
/// back exactly, COLMAP's images.txt as stated (whitespace as `_`, one line each), with a
/// warning; trajectory.tum keeps one line per frame.
#[test]
fn odd_frame_names_survive_every_text_output() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in put \"dir\"");
    std::fs::create_dir(&input).unwrap();
    let names = [
        "0 two words.png",
        "1 new\nline.png",
        "2 tab\tcr\r.png",
        "3 \"double\" 'single' `back`.png",
        "4 <!--<script>{{POINTS}}{{SCENE}} & &amp; é.png",
        "5 \\back\\slash.png",
    ];
    for (i, n) in names.iter().enumerate() {
        std::fs::write(input.join(n), frame_png(i as u32)).unwrap();
    }
    let out = dir.path().join("out");
    let run = reconstruct(
        &input,
        &out,
        &[
            "--size",
            "64",
            "--outputs",
            "ply,cameras,tum,colmap,glb,html,run",
            "--colmap-format",
            "text",
            "--emit",
            "jsonl",
            // Points for every output to carry (the edge filter drops all at this size).
            "--no-edge-filter",
        ],
    );
    assert_eq!(run.code, Some(0), "{}", run.describe());
    assert_eq!(image_names(&out), names);

    let jsonl: Vec<String> = run
        .stdout
        .lines()
        .map(|l| {
            serde_json::from_str::<Value>(l).unwrap()["image"]
                .as_str()
                .unwrap()
                .into()
        })
        .collect();
    assert_eq!(jsonl, names, "{}", run.stdout);

    let tum = std::fs::read_to_string(out.join("trajectory.tum")).unwrap();
    let rows: Vec<&str> = tum.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(rows.len(), names.len(), "{tum}");
    assert!(rows.iter().all(|r| r.split(' ').count() == 8), "{tum}");

    let lines = colmap_lines(&out.join("colmap/sparse/0/images.txt"));
    let image_lines: Vec<&String> = lines.iter().step_by(2).take(names.len()).collect();
    for (i, l) in image_lines.iter().enumerate() {
        let fields: Vec<&str> = l.split(' ').collect();
        assert_eq!(fields.len(), 10, "{l:?}");
        assert_eq!(fields[0], (i + 1).to_string());
        let want: String = names[i]
            .chars()
            .map(|c| if c.is_whitespace() { '_' } else { c })
            .collect();
        assert_eq!(fields[9], want);
        // Every name here has whitespace: the first three are named on stderr, then a count.
        let warning = format!("COLMAP's images.txt names the frame {want:?}");
        assert_eq!(
            run.stderr.contains(&warning),
            i < 3,
            "{warning}\n{}",
            run.stderr
        );
    }
    assert!(
        run.stderr.contains("… and 3 more like the line above"),
        "{}",
        run.stderr
    );

    let glb = glb_json(&out.join("scene.glb"));
    let glb_names: BTreeSet<String> = glb["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|n| n["extras"]["image"].as_str().map(String::from))
        .collect();
    assert_eq!(glb_names, names.iter().map(|n| n.to_string()).collect());

    let page = std::fs::read_to_string(out.join("view.html")).unwrap();
    let scene_text = script(&page, "scene");
    let scene: Value = serde_json::from_str(scene_text).unwrap();
    let page_names: Vec<&str> = scene["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(page_names, names);
    // No `<` at all: no name can end the element or start the parser's escaped states
    // (`<!--` then `<script`, which would let the page's own `</script>` pass).
    assert!(!scene_text.contains('<'), "{scene_text}");
    // The points block is whole: one base64 record of 20 bytes per point of points.ply.
    let points = script(&page, "points");
    let b64: String = points.split_whitespace().collect();
    assert_eq!(b64.len() % 4, 0);
    let bytes = b64.len() / 4 * 3 - b64.bytes().rev().take_while(|&c| c == b'=').count();
    let vertices = ply_vertices(&out.join("points.ply"));
    assert!(vertices > 0);
    assert_eq!(bytes, 20 * vertices);
    let template = include_str!("../../viewer/view.html");
    assert_eq!(
        page.matches("</script>").count(),
        template.matches("</script>").count(),
        "the template's elements, no more"
    );

    let run_json = read_json(&out.join("run.json"));
    assert_eq!(run_json["source"]["input"], input.display().to_string());
}

/// A file name that is not UTF-8 and a name shared by frames of two folders: read, and said on
/// stderr (see src/sources/names.rs). A glob, which would pass the name that is not UTF-8 over
/// (the `glob` crate does), refuses it naming the file.
#[test]
fn names_the_outputs_cannot_keep_are_said_on_stderr() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let odd = d.join("a").join(OsStr::from_bytes(b"fr\xffme.png"));
    std::fs::create_dir_all(d.join("a")).unwrap();
    std::fs::create_dir_all(d.join("b")).unwrap();
    std::fs::write(&odd, frame_png(0)).unwrap();
    std::fs::write(d.join("a/1.png"), frame_png(1)).unwrap();
    std::fs::write(d.join("b/1.png"), frame_png(2)).unwrap();
    let out = d.join("out");
    let run = reconstruct_in(
        d,
        OsStr::new("a"),
        out.as_os_str(),
        &["--outputs", "cameras"],
    );
    run.assert_ok();
    assert_eq!(image_names(&out), ["1.png", "fr\u{FFFD}me.png"]);
    let w = "warning: a/fr\u{FFFD}me.png: the file name is not UTF-8: the outputs name the \
             frame \"fr\u{FFFD}me.png\"";
    assert!(run.stderr.contains(w), "{w}\n{}", run.stderr);

    let run = reconstruct_in(d, OsStr::new("[ab]/*"), out.as_os_str(), &[]);
    run.assert_fails(
        2,
        &["a/fr\u{FFFD}me.png: the name is not UTF-8, which a glob cannot match"],
    );
    std::fs::remove_file(&odd).unwrap();
    let run = reconstruct_in(
        d,
        OsStr::new("[ab]/*"),
        out.as_os_str(),
        &["--outputs", "cameras"],
    );
    run.assert_ok();
    assert_eq!(image_names(&out), ["1.png", "1.png"]);
    let w = "warning: 2 frames are named \"1.png\" in the outputs (a/1.png, b/1.png)";
    assert!(run.stderr.contains(w), "{w}\n{}", run.stderr);
}

/// The same clip through a path that is absolute and one that is relative: the same frames.
#[test]
fn relative_and_absolute_video_paths_read_the_same_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    clip(&d.join("-v.mkv"), 7);
    let abs = d.join("-v.mkv");
    let (o1, o2) = (d.join("o1"), d.join("o2"));
    let r1 = reconstruct_in(
        d,
        OsStr::new("-v.mkv"),
        o1.as_os_str(),
        &["--outputs", "cameras"],
    );
    let r2 = reconstruct(&abs, &o2, &["--size", "64", "--outputs", "cameras"]);
    r1.assert_ok();
    r2.assert_ok();
    same_cameras(&cameras(&o1), &cameras(&o2));
}

/// `wint3r eval`: a report path that would replace a file eval reads, or a plot folder that is
/// a file, is a bad argument; the plots written into a frames folder are never frames.
#[test]
fn eval_writes_over_nothing_it_reads_and_its_plots_are_never_frames() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let input = d.join("frames");
    frames(&input, 4);
    let run = d.join("run");
    reconstruct(
        &input,
        &run,
        &["--size", "64", "--outputs", "cameras,tum,run"],
    )
    .assert_ok();
    let cameras_before = std::fs::read(run.join("cameras.json")).unwrap();
    std::fs::write(d.join("notes.txt"), "x").unwrap();
    let eval = |extra: &[&Path]| {
        let mut args: Vec<OsString> = vec!["eval".into(), "--run".into(), run.clone().into()];
        args.extend(["--gt".into(), run.clone().into()]);
        for pair in extra.chunks(2) {
            args.push(pair[0].into());
            args.push(pair[1].into());
        }
        common::cli::wint3r(args)
    };
    let out_flag = Path::new("--out");
    let plot_flag = Path::new("--plot");
    eval(&[out_flag, &run.join("cameras.json")])
        .assert_fails(2, &["--out", "cameras.json", "a file of --run"]);
    assert_eq!(
        std::fs::read(run.join("cameras.json")).unwrap(),
        cameras_before
    );
    eval(&[plot_flag, &d.join("notes.txt")])
        .assert_fails(2, &["--plot", "notes.txt: a file, not a folder"]);
    // Plots into the frames folder: the next run there reads the same four frames.
    let report = run.join("eval.json");
    let done = eval(&[out_flag, &report, plot_flag, &input]);
    assert_eq!(done.code, Some(0), "{}", done.describe());
    assert!(input.join("trajectory_top.png").is_file() && report.is_file());
    let again = d.join("again");
    let second = reconstruct(&input, &again, &["--size", "64", "--outputs", "cameras"]);
    second.assert_ok();
    assert!(
        second.stdout.starts_with("4 frames, "),
        "{}",
        second.describe()
    );
    assert!(
        second
            .stderr
            .contains("2 files written by wint3r (`wint3r eval --plot` plots"),
        "{}",
        second.stderr
    );
}

/// Under /dev, only what is no regular file or folder is a device: a video and a folder of
/// frames in /dev/shm are read as a video file and as images.
#[test]
fn files_and_folders_under_dev_shm_are_local() {
    assert!(
        Path::new("/dev/shm").is_dir(),
        "this test needs /dev/shm (tmpfs)"
    );
    let dir = tempfile::tempdir_in("/dev/shm").unwrap();
    let d = dir.path();
    clip(&d.join("clip.mkv"), 25);
    frames(&d.join("frames"), 2);
    let out = d.join("out");
    let run = reconstruct(
        &d.join("clip.mkv"),
        &out,
        &["--size", "64", "--outputs", "run"],
    );
    run.assert_ok();
    let source = &read_json(&out.join("run.json"))["source"];
    assert_eq!(source["kind"], "video", "{source}");
    assert_eq!(source["frames_decoded"], 25, "{source}");
    assert_eq!(
        source["frames_kept"], 3,
        "every 10th frame of a file: {source}"
    );
    let run = reconstruct(
        &d.join("frames"),
        &out,
        &["--size", "64", "--outputs", "run"],
    );
    run.assert_ok();
    assert_eq!(read_json(&out.join("run.json"))["source"]["kind"], "images");
}
