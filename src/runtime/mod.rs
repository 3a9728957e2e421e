//! ONNX Runtime: finding the library (`library`), building sessions on an execution provider
//! (`session`), the four sessions of a model as the engine's [`crate::engine::Graphs`]
//! ([`OrtGraphs`]), the cache of optimised graphs ([`graph_cache`]) and what the CPU can run
//! ([`cpu`]). It knows nothing of windows or output files.

pub mod cpu;
pub mod graph_cache;
mod library;
pub(crate) mod memory;
mod ort_graphs;
mod session;

pub use library::{BUNDLED_VERSION, MIN_VERSION, OPENVINO_LIB, environment, loaded_from, version};
pub use ort_graphs::{CacheUse, GraphOpen, OPENVINO_CACHE, OpenOutcome, OpenWith, OrtGraphs};
pub use session::{Build, Optimization, ParallelOpen, Provider, SessionOptions, open_session};
