//! `--outputs rrd` and `--rerun-connect` (cargo feature `rerun`): the recording is read back
//! headless by the Rerun SDK for Python of the same version (`rerun_read.py`, in a venv of its
//! own made by `scripts/test_venv.py`), and its poses, cameras and points are those of
//! cameras.json and points.ply. Everything listens on 127.0.0.1 only.

use std::net::{Ipv4Addr, SocketAddr, TcpListener, TcpStream};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::common::{
    self,
    cli::{read_json, reconstruct, tree},
};

/// The SDK the recording is read with: the version of the crate wint3r is built with.
const REQUIREMENTS: [&str; 3] = ["rerun-sdk[datafusion]==0.36.3", "numpy", "pillow"];

/// Every output the comparison needs: per-frame points (`--no-fuse`) for points.ply to be the
/// frames' points one after the other, and no depth filter, so that every pixel of the tiny
/// model's random maps has its point.
const RUN: [&str; 4] = ["--no-edge-filter", "--no-fuse", "--max-depth", "0"];

/// The venv's interpreter, made on first use (a download of about 300 MB, kept in pip's cache).
fn python() -> PathBuf {
    let venv = common::repo().join("target/rerun-venv");
    let out = Command::new("python3")
        .arg(common::repo().join("scripts/test_venv.py"))
        .arg(&venv)
        .args(REQUIREMENTS)
        .output()
        .expect("python3 scripts/test_venv.py");
    assert!(
        out.status.success(),
        "making {}: {}",
        venv.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    PathBuf::from(String::from_utf8(out.stdout).unwrap().trim())
}

/// What the environment of the SDK's processes is: no analytics, its config in `home`.
fn sdk_env<'a>(cmd: &'a mut Command, home: &Path) -> &'a mut Command {
    cmd.env("RERUN_ANALYTICS", "0")
        .env("XDG_CONFIG_HOME", home.join("config"))
        .env("XDG_DATA_HOME", home.join("data"))
}

/// Reads `recording` back against the run in `out` (see rerun_read.py): its summary.
fn read_back(python: &Path, recording: &Path, out: &Path) -> Value {
    let home = tempfile::tempdir().unwrap();
    let mut cmd = Command::new(python);
    cmd.arg(common::repo().join("tests/it/rerun_read.py"))
        .arg(recording)
        .arg(out);
    let done = run_bounded(sdk_env(&mut cmd, home.path()), Duration::from_secs(300));
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert!(done.status.success(), "rerun_read.py failed:\n{stderr}");
    let summary: Value = serde_json::from_slice(&done.stdout).unwrap();
    eprintln!("rerun_read.py: {summary}");
    summary
}

fn run_bounded(cmd: &mut Command, limit: Duration) -> std::process::Output {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("{cmd:?} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

/// The frames and points the run wrote, from its cameras.json and points.ply's header.
fn run_counts(out: &Path) -> (usize, usize) {
    let frames = read_json(&out.join("cameras.json"))["frames"]
        .as_array()
        .unwrap()
        .len();
    let ply = std::fs::read(out.join("points.ply")).unwrap();
    let header = String::from_utf8_lossy(&ply[..ply.len().min(1024)]);
    let points = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    (frames, points)
}

fn assert_matches_run(summary: &Value, out: &Path) {
    let (frames, points) = run_counts(out);
    assert_eq!(frames, 8, "the sample scene's frames");
    assert_eq!(summary["frames"], frames, "{summary}");
    assert_eq!(summary["points"], points, "{summary}");
    assert!(points > 0);
    // Every pixel has its point here: each frame's image was compared with its points' colours.
    assert_eq!(summary["images_compared"], frames, "{summary}");
}

#[test]
fn the_recording_holds_the_poses_cameras_points_and_images_of_the_other_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let scene = common::repo().join("samples/scene");
    let mut args = RUN.to_vec();
    args.extend(["--outputs", "rrd,cameras,ply"]);
    reconstruct(&scene, &out, &args).assert_ok();
    // Renamed into place at finish: no temp file is left beside it.
    let files: Vec<String> = tree(&out).into_iter().collect();
    assert_eq!(files, ["cameras.json", "points.ply", "recording.rrd"]);
    let summary = read_back(&python(), &out.join("recording.rrd"), &out);
    assert_matches_run(&summary, &out);
}

/// A port nothing listens on now (a listener bound and closed again).
fn free_port() -> u16 {
    let l = TcpListener::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
    l.local_addr().unwrap().port()
}

fn listening(port: u16) -> bool {
    let addr = SocketAddr::from((Ipv4Addr::LOCALHOST, port));
    TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_ok()
}

/// Stops the SDK's process (SIGINT: it ends its file as on Ctrl-C) and waits, bounded.
fn interrupt(child: &mut Child) {
    // SAFETY: kill(2) on the pid of a child this test started and has not reaped.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the Rerun server did not stop within 30 s of SIGINT");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn rerun_connect_streams_the_same_to_a_running_viewer() {
    let python = python();
    let dir = tempfile::tempdir().unwrap();
    let received = dir.path().join("received.rrd");
    // The SDK's own `rerun` (the viewer's program) as a headless server that saves what
    // arrives, on 127.0.0.1 and a port of its own.
    let port = free_port();
    let rerun = python.with_file_name("rerun");
    let mut cmd = Command::new(&rerun);
    cmd.args(["--bind", "127.0.0.1", "--port", &port.to_string(), "--save"])
        .arg(&received)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    // SIGINT at its default disposition, whatever this process inherited (a background job
    // starts with it ignored, and so would the server), so that `interrupt` stops it.
    // SAFETY: signal(2) is async-signal-safe, as pre_exec requires.
    unsafe {
        cmd.pre_exec(|| {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
            Ok(())
        });
    }
    let mut server = sdk_env(&mut cmd, dir.path()).spawn().expect("spawn rerun");
    let start = Instant::now();
    while !listening(port) {
        if let Some(status) = server.try_wait().unwrap() {
            panic!("rerun --save exited before it listened: {status}");
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "rerun did not listen on 127.0.0.1:{port} within 60 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = dir.path().join("out");
    let addr = format!("127.0.0.1:{port}");
    let mut args = RUN.to_vec();
    args.extend(["--outputs", "cameras,ply", "--rerun-connect", &addr]);
    let run = reconstruct(&common::repo().join("samples/scene"), &out, &args);
    interrupt(&mut server);
    run.assert_ok();
    assert!(!run.stderr.contains("Rerun viewer"), "{}", run.describe());
    let summary = read_back(&python, &received, &out);
    assert_matches_run(&summary, &out);
}

#[test]
fn no_viewer_at_the_address_is_a_warning_and_the_run_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let addr = format!("127.0.0.1:{}", free_port());
    let mut args = RUN.to_vec();
    args.extend(["--outputs", "cameras", "--rerun-connect", &addr]);
    let run = reconstruct(&common::repo().join("samples/scene"), &out, &args);
    run.assert_ok();
    assert!(
        run.stderr.contains(&format!(
            "no Rerun viewer answered at rerun+http://{addr}/proxy"
        )),
        "{}",
        run.describe()
    );
    assert!(run.stderr.contains("goes on"), "{}", run.describe());
    // Bounded: the wait for the viewer, not more, on top of the tiny model's run.
    assert!(run.elapsed < Duration::from_secs(60), "{}", run.describe());
    assert_eq!(
        read_json(&out.join("cameras.json"))["frames"]
            .as_array()
            .unwrap()
            .len(),
        8
    );
}

#[test]
fn a_bad_address_is_refused_before_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let run = reconstruct(
        &common::repo().join("samples/scene"),
        &dir.path().join("out"),
        &["--rerun-connect", "http://[::1"],
    );
    run.assert_fails(2, &["--rerun-connect", "not a Rerun viewer's address"]);
    assert!(!dir.path().join("out").exists());
}
