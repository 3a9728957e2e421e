//! A binary that finds its runtime: the `make dist` tarball and the `make install` layout run
//! from any directory with nothing set, and `wint3r --version` says which library it loaded.
//!
//! Both are made by scripts/package.py from this test's own build of the binary (the Makefile
//! targets pass the release build), then run with an empty environment, from a folder that
//! holds nothing of the project.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use wint3r::runtime::BUNDLED_VERSION;

const BIN: &str = env!("CARGO_BIN_EXE_wint3r");

fn run_tool(cmd: &mut Command, install: &str) -> Output {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{cmd:?}: {e} (install it: {install})"));
    assert!(
        out.status.success(),
        "{cmd:?} failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs scripts/package.py and returns the path it prints (the tarball or bin/wint3r).
fn package(action: &str, dest: &Path) -> PathBuf {
    let out = run_tool(
        Command::new("python3")
            .arg(common::repo().join("scripts/package.py"))
            .args([action])
            .arg(dest)
            .arg("--binary")
            .arg(BIN),
        "apt-get install -y --no-install-recommends python3",
    );
    let printed = String::from_utf8(out.stdout).unwrap();
    PathBuf::from(printed.trim().lines().last().expect("a path on stdout"))
}

/// `exe args…` with an empty environment (so no ORT_DYLIB_PATH), from an empty folder.
fn bare(exe: &Path, args: &[&str]) -> (Option<i32>, String, String) {
    let cwd = tempfile::tempdir().unwrap();
    let out = Command::new(exe)
        .args(args)
        .current_dir(cwd.path())
        .env_clear()
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `--version` names the crate version, the runtime's version, the library beside `exe` and
/// the CPU's class.
fn assert_finds_runtime_beside(exe: &Path, lib_dir: &Path) {
    let (code, stdout, stderr) = bare(exe, &["--version"]);
    assert_eq!(code, Some(0), "{stdout}{stderr}");
    let lib = lib_dir.join(format!("libonnxruntime.so.{BUNDLED_VERSION}"));
    let want = [
        format!("wint3r {}\n", env!("CARGO_PKG_VERSION")),
        format!("onnx runtime {BUNDLED_VERSION} (commit "),
        format!("from {} (next to the executable)\n", lib.display()),
        format!("cpu {} (", wint3r::runtime::cpu::class().title()),
    ];
    for w in &want {
        assert!(stdout.contains(w.as_str()), "{w:?} not in:\n{stdout}");
    }
    let models = common::tiny_dir();
    let (code, stdout, stderr) = bare(exe, &["info", "--models", models.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{stdout}{stderr}");
    assert!(
        stdout.contains(&format!("onnx runtime     {BUNDLED_VERSION} ")),
        "{stdout}"
    );
}

#[test]
fn dist_tarball_runs_from_any_directory() {
    let work = tempfile::tempdir().unwrap();
    let tarball = package("dist", &work.path().join("dist"));
    let name = format!("wint3r-{}-x86_64-linux-gnu", env!("CARGO_PKG_VERSION"));
    assert_eq!(
        tarball.file_name().unwrap().to_string_lossy(),
        format!("{name}.tar.gz")
    );
    let unpacked = work.path().join("unpacked");
    std::fs::create_dir(&unpacked).unwrap();
    run_tool(
        Command::new("tar")
            .arg("-xzf")
            .arg(&tarball)
            .arg("-C")
            .arg(&unpacked),
        "apt-get install -y --no-install-recommends tar gzip",
    );
    let root = unpacked.join(&name);
    let mut top: Vec<String> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    top.sort();
    let lib_name = format!("libonnxruntime.so.{BUNDLED_VERSION}");
    assert_eq!(top, ["README.md", lib_name.as_str(), "licenses", "wint3r"]);
    for f in [
        "licenses/LICENSE-MIT",
        "licenses/LICENSE-APACHE",
        "licenses/onnxruntime/LICENSE",
        "licenses/onnxruntime/ThirdPartyNotices.txt",
        "licenses/rust-crates.md",
        "licenses/fonts/LICENSE-Liberation.txt",
    ] {
        let len = std::fs::metadata(root.join(f))
            .map(|m| m.len())
            .unwrap_or(0);
        assert!(len > 0, "{f} missing or empty");
    }
    let crates = std::fs::read_to_string(root.join("licenses/rust-crates.md")).unwrap();
    for c in ["| ort |", "| mozjpeg-sys |", "| ndarray |", "| clap |"] {
        assert!(crates.contains(c), "{c} not listed");
    }
    assert!(
        !crates.contains("| criterion |"),
        "dev-dependencies are not in the binary"
    );
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    assert!(
        readme.contains(&lib_name) && readme.contains("--version"),
        "{readme}"
    );

    assert_finds_runtime_beside(&root.join("wint3r"), &root);
    assert_needs_only_the_base_system(&[root.join("wint3r"), root.join(&lib_name)]);
}

/// `make install`'s layout: bin/wint3r is a symlink; the runtime is found beside its target.
#[test]
fn installed_binary_finds_its_runtime_through_the_bin_symlink() {
    let prefix = tempfile::tempdir().unwrap();
    let link = package("install", prefix.path());
    assert_eq!(link, prefix.path().join("bin/wint3r"));
    assert!(std::fs::symlink_metadata(&link).unwrap().is_symlink());
    let home = prefix.path().join("lib/wint3r");
    assert_finds_runtime_beside(&link, &home);
    assert!(
        prefix
            .path()
            .join("share/doc/wint3r/licenses/rust-crates.md")
            .is_file()
    );
}

/// Without a library anywhere it looks, the error says where it looked and how to get one, with
/// the version the project fetches (it used to name a stale one).
#[test]
fn binary_without_a_runtime_says_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    let exe = dir.path().join("wint3r");
    std::fs::copy(BIN, &exe).unwrap();
    let (code, stdout, stderr) = bare(&exe, &["--version"]);
    assert_eq!(code, Some(1), "{stdout}{stderr}");
    assert!(stdout.starts_with("wint3r "), "{stdout}");
    for needle in [
        "no ONNX Runtime library found",
        &dir.path().display().to_string(),
        "scripts/fetch-onnxruntime.sh",
        &format!("version {BUNDLED_VERSION}"),
    ] {
        assert!(stderr.contains(needle), "{needle:?} not in: {stderr}");
    }
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// The version the runtime expects beside it is the one scripts/fetch-onnxruntime.sh fetches.
#[test]
fn bundled_version_is_what_the_fetch_script_fetches() {
    let out = run_tool(
        &mut Command::new(common::repo().join("scripts/fetch-onnxruntime.sh")),
        "apt-get install -y --no-install-recommends python3-pip",
    );
    let printed = String::from_utf8(out.stdout).unwrap();
    let lib = PathBuf::from(printed.trim().lines().last().expect("a path on stdout"));
    assert_eq!(
        lib.file_name().unwrap().to_string_lossy(),
        format!("libonnxruntime.so.{BUNDLED_VERSION}")
    );
}

/// Every shared library the binary and the runtime need is one a minimal Debian system has
/// (glibc, libgcc, libstdc++: apt itself needs them), so the tarball runs on a clean machine.
fn assert_needs_only_the_base_system(files: &[PathBuf]) {
    const BASE: [&str; 9] = [
        "linux-vdso.so",
        "libc.so",
        "libm.so",
        "libdl.so",
        "librt.so",
        "libpthread.so",
        "libgcc_s.so",
        "libstdc++.so",
        "ld-linux-x86-64.so",
    ];
    for f in files {
        let out = run_tool(
            Command::new("ldd").arg(f),
            "apt-get install -y --no-install-recommends libc-bin",
        );
        let text = String::from_utf8_lossy(&out.stdout);
        let libs: Vec<&str> = text
            .lines()
            .filter_map(|l| l.split_whitespace().next())
            .collect();
        assert!(libs.len() >= 2, "{}: {text}", f.display());
        for lib in libs {
            let name = lib.rsplit('/').next().unwrap_or(lib);
            assert!(
                BASE.iter().any(|b| name.starts_with(b)),
                "{} needs {name}, which a clean Debian machine may lack:\n{text}",
                f.display()
            );
        }
        assert!(!text.contains("not found"), "{}: {text}", f.display());
    }
}
