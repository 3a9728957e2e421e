//! Streaming WinT3R reconstruction in Rust over four separately exported ONNX graphs.
//!
//! The trip of one frame, one folder a step: [`sources`] (image files, a video or a live stream
//! through ffmpeg) → [`preprocess`] → the [`engine`]'s [`Stream::push`] (the
//! [`engine::schedule`] says a window is full; the four [`engine::Graphs`] calls run: encoder for
//! the frames new to the window, decoder step, point head, incremental camera head;
//! [`engine::merge`] makes frames final) → [`FrameResult`] → [`writers`] (and
//! [`writers::JsonLines`] as frames become final). Beside the engine: [`model`] (the manifest
//! contract, opening and verifying a model directory) and [`runtime`] (ONNX Runtime: the
//! library, sessions, the cache of optimised graphs, CPU facts); [`reconstruct`] ties them
//! into one run, and [`eval`] scores a run against ground truth.
//!
//! [`Model`] holds the checked contract ([`model::contract::Manifest`]) and the four ONNX
//! Runtime sessions and never changes; a [`Stream`] owns everything of one sequence: the encoder
//! tokens of the two overlap frames, the carried state, the camera head's key/value cache and the
//! frames that are not final yet.
//!
//! ```no_run
//! use wint3r::{Model, ModelOptions};
//!
//! # fn main() -> wint3r::Result<()> {
//! let model = Model::open("onnx/tiny".as_ref(), &ModelOptions::default())?;
//! let mut stream = model.stream()?;
//! for path in ["a.jpg", "b.jpg", "c.jpg", "d.jpg", "e.jpg"] {
//!     let frame = wint3r::preprocess::load(path.as_ref(), Default::default(), None)?;
//!     // Each result comes back with the tag its frame was pushed with: here, its file name.
//!     for done in stream.push(frame.tensor.view(), path)? {
//!         println!("{}: pose {:?} from window {}", done.tag, done.pose, done.pose_slot.window);
//!     }
//! }
//! for done in stream.finish()? {
//!     println!("{}: {} points", done.tag, done.points_world.len() / 3);
//! }
//! # Ok(())
//! # }
//! ```
//!
//! Memory is bounded per sequence except for the camera cache, which grows by
//! [`StreamSpec::cache_bytes_per_slot`](engine::StreamSpec::cache_bytes_per_slot) per slot, two
//! slots per frame: 8 KiB per slot for `tiny`, 192 KiB for `full` (2 × 16 layers × 16 heads ×
//! 96 × 4 bytes), i.e. 384 KiB per frame, plus at most ~25% of padding
//! ([`engine::camera_cache::CameraCache`] grows geometrically and the graph reads it in place); half of
//! that for a model directory made by `half-cache` (a float16 cache). Finished frames are handed
//! to the caller and dropped.

pub mod batch;
pub mod calib;
pub mod cli;
pub mod engine;
pub mod error;
pub mod eval;
pub mod fs;
pub mod fuse;
pub mod masks;
pub mod model;
pub mod preprocess;
pub mod reconstruct;
pub mod runtime;
pub mod serve;
pub mod sources;
pub mod writers;

pub use engine::{FrameResult, Pose, Slot, Stream};
pub use error::{Error, Result};
pub use model::{Model, ModelOptions};
