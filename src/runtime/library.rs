//! Finding the ONNX Runtime library, and the one process-wide environment.
//!
//! The library is loaded at run time (ort's `load-dynamic`): from an explicit path, else
//! `ORT_DYLIB_PATH`, else a `libonnxruntime.so*` next to the executable (the real file, when it
//! is started through a symlink). `make build`, `make install` and `make dist` put
//! [`BUNDLED_VERSION`] there, so an installed binary finds the runtime it was set up with. A
//! missing library or one of the wrong version is an error, never a panic.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::environment::Environment;

use crate::{Error, Result};

/// The ONNX Runtime version this build's API level needs at least (1.24: the newest release
/// with the OpenVINO execution provider on PyPI; the default library is 1.31).
pub const MIN_VERSION: &str = "1.24";

/// The ONNX Runtime release `scripts/fetch-onnxruntime.sh` fetches (the `onnxruntime` wheel)
/// and the build puts beside the binary; the dist test checks the two agree.
pub const BUNDLED_VERSION: &str = "1.31.1";

/// Where `scripts/fetch-onnxruntime.sh openvino` puts the library with the OpenVINO execution
/// provider (ONNX Runtime 1.24.1 from the `onnxruntime-openvino` wheel, with OpenVINO 2025.4).
pub const OPENVINO_LIB: &str =
    ".cache/onnxruntime-openvino/onnxruntime/capi/libonnxruntime.so.1.24.1";

static ENV: OnceLock<Result<Environment, String>> = OnceLock::new();
/// The library loaded, and what named it (`--ort-lib`, `ORT_DYLIB_PATH`, next to the executable).
static LOADED: OnceLock<(PathBuf, &'static str)> = OnceLock::new();

/// The folders of the executable: as started, and with symlinks resolved (`make install`
/// links `bin/wint3r` to the binary beside its library).
fn exe_dirs() -> Vec<PathBuf> {
    let Ok(exe) = std::env::current_exe() else {
        return Vec::new();
    };
    let mut dirs: Vec<PathBuf> = [Some(exe.clone()), std::fs::canonicalize(&exe).ok()]
        .into_iter()
        .flatten()
        .filter_map(|e| e.parent().map(Path::to_path_buf))
        .collect();
    dirs.dedup();
    dirs
}

fn candidates(explicit: Option<&Path>) -> Vec<(PathBuf, &'static str)> {
    let mut out = Vec::new();
    if let Some(p) = explicit {
        out.push((p.to_path_buf(), "--ort-lib"));
        return out;
    }
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        out.push((PathBuf::from(p), "ORT_DYLIB_PATH"));
        return out;
    }
    for dir in exe_dirs() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        let mut libs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("libonnxruntime.so"))
            })
            .collect();
        libs.sort();
        out.extend(
            libs.into_iter()
                .rev()
                .map(|p| (p, "next to the executable")),
        );
    }
    out
}

/// Loads the library and builds the environment once per process; later calls return it.
/// `explicit` wins over `ORT_DYLIB_PATH`, which wins over a library next to the executable.
pub fn environment(explicit: Option<&Path>) -> Result<&'static Environment> {
    // One library per process: asking for another one once a library is loaded is an error,
    // not a silent use of the first.
    if let (Some(want), Some((loaded, origin))) = (explicit, LOADED.get()) {
        let same = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
        if same(want) != same(loaded) {
            return Err(Error::Runtime(format!(
                "ONNX Runtime is already loaded in this process from {} (from {origin}); {} \
                 cannot be loaded beside it: use one library per process",
                loaded.display(),
                want.display()
            )));
        }
    }
    let env = ENV.get_or_init(|| {
        let found = candidates(explicit);
        let Some((path, origin)) = found.into_iter().next() else {
            let dirs: Vec<String> = exe_dirs().iter().map(|d| d.display().to_string()).collect();
            return Err(format!(
                "no ONNX Runtime library found: no --ort-lib, no ORT_DYLIB_PATH, and no \
                 libonnxruntime.so* in {}. Pass --ort-lib PATH, set ORT_DYLIB_PATH, or put the \
                 library next to the executable: `scripts/fetch-onnxruntime.sh` downloads \
                 version {BUNDLED_VERSION} from PyPI into .cache/onnxruntime/, and `make build`, \
                 `make install` or `make dist` place it beside the binary",
                if dirs.is_empty() {
                    "the executable's folder".to_string()
                } else {
                    dirs.join(" or ")
                }
            ));
        };
        if !path.is_file() {
            return Err(format!("{} (from {origin}) does not exist", path.display()));
        }
        let builder = ort::init_from(&path)
            .map_err(|e| format!("cannot load {} (from {origin}): {e}", path.display()))?;
        let _ = LOADED.set((path.clone(), origin));
        builder
            .with_name("wint3r")
            .build()
            .map_err(|e| format!("{} (from {origin}): {e}", path.display()))
    });
    env.as_ref().map_err(|e| Error::Runtime(e.clone()))
}

/// The loaded library's version, from its file name (`libonnxruntime.so.1.31.1` → "1.31.1"),
/// and its build id; the C API's own version string is not exposed by the `ort` crate.
pub fn version() -> String {
    let Some((path, _)) = LOADED.get() else {
        return "not loaded".into();
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let version = name.strip_prefix("libonnxruntime.so.").unwrap_or("unknown");
    let commit = ort::info()
        .split(',')
        .find_map(|part| part.trim().strip_prefix("git-commit-id="))
        .unwrap_or("?");
    format!("{version} (commit {commit})")
}

/// The library loaded, and what named it: `--ort-lib`, `ORT_DYLIB_PATH` or "next to the
/// executable". None before [`environment`] succeeded.
pub fn loaded_from() -> Option<(&'static Path, &'static str)> {
    LOADED.get().map(|(p, origin)| (p.as_path(), *origin))
}
