//! Running the `wint3r` binary from tests, and reading back what it wrote.

use std::collections::BTreeSet;
use std::ffi::OsString;
use std::io::Read;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// No run of the binary may take longer than this; a hang is a failure, not a stuck test.
pub const DEADLINE: Duration = Duration::from_secs(300);

/// One finished run of the binary.
pub struct Run {
    pub code: Option<i32>,
    pub stdout: String,
    pub stderr: String,
    pub elapsed: Duration,
}

impl Run {
    pub fn describe(&self) -> String {
        format!(
            "exit {:?} after {:?}\n--- stdout\n{}--- stderr\n{}",
            self.code, self.elapsed, self.stdout, self.stderr
        )
    }

    /// Exit 0, exactly one summary line on stdout, no panic.
    pub fn assert_ok(&self) {
        assert_eq!(self.code, Some(0), "{}", self.describe());
        assert!(!self.stderr.contains("panicked"), "{}", self.describe());
        assert!(self.stdout.ends_with('\n'), "{}", self.describe());
        assert_eq!(self.stdout.lines().count(), 1, "{}", self.describe());
    }

    /// Exit `code`, no panic, nothing on stdout, and stderr an `error:` line containing every
    /// one of `needles`.
    pub fn assert_fails(&self, code: i32, needles: &[&str]) {
        assert_eq!(self.code, Some(code), "{}", self.describe());
        assert!(!self.stderr.contains("panicked"), "{}", self.describe());
        assert!(
            !self.stderr.contains("RUST_BACKTRACE"),
            "{}",
            self.describe()
        );
        assert_eq!(self.stdout, "", "{}", self.describe());
        assert!(self.stderr.contains("error"), "{}", self.describe());
        for n in needles {
            assert!(
                self.stderr.contains(n),
                "stderr lacks {n:?}\n{}",
                self.describe()
            );
        }
    }
}

/// Runs `wint3r args…` with a deadline: the child is killed and the test fails if it hangs.
pub fn wint3r<I, S>(args: I) -> Run
where
    I: IntoIterator<Item = S>,
    S: Into<OsString>,
{
    let args: Vec<OsString> = args.into_iter().map(Into::into).collect();
    let mut child = spawn(&args);
    wait_with_deadline(&mut child, &args)
}

/// Starts `wint3r args…` with no stdin and piped stdout/stderr (see [`wait_with_deadline`]).
pub fn spawn(args: &[OsString]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_wint3r"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn wint3r")
}

/// Waits for a child started with piped stdout and stderr, killing it past [`DEADLINE`].
pub fn wait_with_deadline(child: &mut Child, args: &[OsString]) -> Run {
    let drain = |mut r: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut s = Vec::new();
            let _ = r.read_to_end(&mut s);
            String::from_utf8_lossy(&s).into_owned()
        })
    };
    let out = drain(Box::new(child.stdout.take().expect("stdout")));
    let err = drain(Box::new(child.stderr.take().expect("stderr")));
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if start.elapsed() > DEADLINE {
            let _ = child.kill();
            let _ = child.wait();
            panic!("wint3r {args:?} did not finish within {DEADLINE:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    Run {
        code: status.code(),
        stdout: out.join().expect("stdout reader"),
        stderr: err.join().expect("stderr reader"),
        elapsed: start.elapsed(),
    }
}

/// `reconstruct <input> --models <models> --out <out> --quiet` plus `extra`, with the project's
/// ONNX Runtime library unless `extra` names one.
pub fn reconstruct_with(input: &Path, models: &Path, out: &Path, extra: &[&str]) -> Run {
    let mut args: Vec<OsString> = vec![
        "reconstruct".into(),
        input.into(),
        "--models".into(),
        models.into(),
        "--out".into(),
        out.into(),
        "--quiet".into(),
    ];
    if !extra.contains(&"--ort-lib") {
        args.extend(["--ort-lib".into(), super::ort_lib().into()]);
    }
    // The library's default (SessionOptions), which the CLI's own default (the machine's cores)
    // matches only on a 2-core machine: the CLI's results are compared with the library's.
    if !extra.contains(&"--threads") {
        args.extend(["--threads".into(), "2".into()]);
    }
    args.extend(extra.iter().map(OsString::from));
    wint3r(args)
}

/// `wint3r info --models MODELS` on the ONNX Runtime library of the tests.
pub fn info(models: &Path) -> Run {
    wint3r([
        OsString::from("info"),
        "--models".into(),
        models.into(),
        "--ort-lib".into(),
        super::ort_lib().into(),
    ])
}

/// [`reconstruct_with`] the committed tiny model.
pub fn reconstruct(input: &Path, out: &Path, extra: &[&str]) -> Run {
    reconstruct_with(input, &super::tiny_dir(), out, extra)
}

pub fn read_json(path: &Path) -> Value {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Every file under `root` (relative, '/'-separated) and every folder (with a trailing '/').
pub fn tree(root: &Path) -> BTreeSet<String> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeSet<String>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
            if p.is_dir() {
                out.insert(format!("{rel}/"));
                walk(root, &p, out);
            } else {
                out.insert(rel);
            }
        }
    }
    let mut out = BTreeSet::new();
    walk(root, root, &mut out);
    out
}

/// Every file and folder a run with the default outputs writes for `frames` frames.
pub fn full_layout(frames: usize) -> BTreeSet<String> {
    let mut s: BTreeSet<String> = [
        "points.ply",
        "scene.glb",
        "preview.png",
        "cameras.json",
        "trajectory.tum",
        "run.json",
        "depth/",
        "conf/",
        "colmap/",
        "colmap/sparse/",
        "colmap/sparse/0/",
        "colmap/sparse/0/cameras.bin",
        "colmap/sparse/0/images.bin",
        "colmap/sparse/0/points3D.bin",
    ]
    .map(String::from)
    .into();
    for i in 0..frames {
        s.insert(format!("depth/{i:06}.npy"));
        s.insert(format!("depth/{i:06}.png"));
        s.insert(format!("conf/{i:06}.npy"));
    }
    s
}
