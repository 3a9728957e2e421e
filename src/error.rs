//! The library's one error type. Every variant names the file, graph or field at fault.

use std::path::PathBuf;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("image {path}: {reason}")]
    Image { path: PathBuf, reason: String },

    #[error("{path}: not a valid .npy file: {reason}")]
    Npy { path: PathBuf, reason: String },

    #[error("ONNX Runtime library: {0}")]
    Runtime(String),

    #[error("model directory {dir}: {reason}")]
    ModelDir { dir: PathBuf, reason: String },

    #[error("manifest {path}: field `{field}`: expected {expected}, found {found}")]
    Manifest {
        path: PathBuf,
        field: String,
        expected: String,
        found: String,
    },

    #[error("graph `{graph}`: {reason}")]
    Graph { graph: String, reason: String },

    #[error("frame {index}: {reason}")]
    Frame { index: usize, reason: String },

    /// A graph returned NaN or infinite values: the model directory is broken.
    #[error(
        "graph `{graph}` output `{output}` in window {window} (frames {}): {count} of {total} \
         values are NaN or infinite; the model's graphs are broken (a failed export or an \
         over-aggressive quantisation?): check the directory with `wint3r_export.cli verify`",
        frame_list(frames)
    )]
    NonFinite {
        graph: String,
        output: String,
        window: usize,
        frames: Vec<usize>,
        count: usize,
        total: usize,
    },

    #[error("{0}")]
    Invalid(String),
}

fn frame_list(frames: &[usize]) -> String {
    let list: Vec<String> = frames.iter().map(|f| f.to_string()).collect();
    list.join(", ")
}

impl Error {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Error {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
