//! Streaming WinT3R reconstruction in Rust over four separately exported ONNX graphs.
//!
//! The trip of one frame: [`preprocess`] → [`Stream::push`](stream::Stream::push) →
//! [`schedule`] says a window is full → [`graphs`] (encoder, decoder step, point head,
//! camera head) → [`merge`] → [`FrameResult`] → [`writers`].

pub mod contract;
pub mod error;
pub mod filter;
pub mod frame;
pub mod geometry;
pub mod graphs;
pub mod inputs;
pub mod merge;
pub mod model;
pub mod npy;
pub mod preprocess;
pub mod reconstruct;
pub mod runtime;
pub mod schedule;
pub mod stream;
pub mod writers;

pub use error::{Error, Result};
pub use frame::{FrameResult, Pose, Slot};
pub use model::{Model, ModelOptions};
pub use stream::Stream;
