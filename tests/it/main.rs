//! The integration tests, one binary with a module per topic: built and linked once, where
//! fifteen binaries each linked the crate and its dependencies again. ONNX Runtime is loaded once
//! per process, so the tests that load its OpenVINO build in-process (`openvino`) each run in a
//! process of their own ([`common::in_own_process`]).

mod common;

mod bad_inputs;
mod batch;
mod camera_head_cache;
mod cli;
mod disk_full;
mod dist;
mod eval;
mod file_names;
mod fuse;
mod known_intrinsics;
mod masks;
mod metric_scale;
mod mixed_precision;
mod model_open;
mod openvino;
mod orchestration;
mod parity;
mod preprocess_parity;
#[cfg(feature = "rerun")]
mod rerun;
mod resume;
mod run_outcomes;
mod serve;
mod serve_limits;
mod serve_page;
mod test_helpers;
mod video;
mod viewer;
