//! The library's one error type. Every variant names the file, graph or field at fault; a
//! failure of ONNX Runtime keeps its own error as the source.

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

    /// ONNX Runtime failed on a graph; its own error is kept as the source (see [`Error::chain`]).
    #[error("graph `{graph}`: {what}")]
    Ort {
        graph: String,
        what: String,
        #[source]
        source: ort::Error,
    },

    /// Bad input or arguments (exit code 2).
    #[error("{0}")]
    Invalid(String),

    /// A bug of this program, not of its input (exit code 1).
    #[error("internal error (a bug of wint3r, please report it): {0}")]
    Internal(String),
}

fn frame_list(frames: &[usize]) -> String {
    let list: Vec<String> = frames.iter().map(|f| f.to_string()).collect();
    list.join(", ")
}

impl Error {
    /// The message with every cause it does not already spell out, e.g. ONNX Runtime's own
    /// error behind an [`Error::Ort`]: what a program should print.
    pub fn chain(&self) -> String {
        let mut text = self.to_string();
        let mut cause = std::error::Error::source(self);
        while let Some(c) = cause {
            let t = c.to_string();
            if !text.contains(&t) {
                text = format!("{text}: {t}");
            }
            cause = c.source();
        }
        text
    }

    /// The CLI's exit code for this error: 2 for bad input or arguments; 1 for the rest: the
    /// model, the runtime, I/O, internal bugs.
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Invalid(_) | Error::Image { .. } => 2,
            _ => 1,
        }
    }

    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Error {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An error whose cause its message does not spell out.
    #[derive(Debug)]
    struct Outer(std::io::Error);
    impl std::fmt::Display for Outer {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("run failed")
        }
    }
    impl std::error::Error for Outer {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn chain_appends_each_cause_once() {
        let plain = Error::io("x.png", std::io::Error::other("disk on fire"));
        assert_eq!(
            plain.chain(),
            "x.png: disk on fire",
            "the cause is in the message"
        );
        let inner = std::io::Error::other("out of memory");
        let nested = Error::io("x.png", std::io::Error::other(Outer(inner)));
        assert_eq!(nested.to_string(), "x.png: run failed");
        assert_eq!(nested.chain(), "x.png: run failed: out of memory");
    }
}
