//! Streaming WinT3R reconstruction in Rust over four separately exported ONNX graphs.
//!
//! The trip of one frame: [`sources`] (image files, a video or a live stream through ffmpeg) →
//! [`preprocess`] → [`Stream::push`] → [`schedule`] says a window is full → [`graphs`] (encoder
//! for the frames new to the window, decoder step, point head, incremental camera head) →
//! [`merge`] → [`FrameResult`] → [`writers`] (and [`writers::JsonLines`] as frames become final).
//!
//! [`Model`] holds the checked contract ([`contract::Manifest`]) and the four ONNX Runtime
//! sessions and never changes; a [`Stream`] owns everything of one sequence: the encoder tokens
//! of the two overlap frames, the carried state, the camera head's key/value cache and the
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
//!     for done in stream.push(frame.tensor.view())? {
//!         println!("frame {}: pose {:?} from window {}", done.index, done.pose, done.pose_slot.window);
//!     }
//! }
//! for done in stream.finish()? {
//!     println!("frame {}: {} points", done.index, done.points_world.len() / 3);
//! }
//! # Ok(())
//! # }
//! ```
//!
//! Memory is bounded per sequence except for the camera cache, which grows by
//! [`StreamSpec::cache_bytes_per_slot`](stream::StreamSpec::cache_bytes_per_slot) per slot, two
//! slots per frame: 8 KiB per slot for `tiny`, 192 KiB for `full` (2 × 16 layers × 16 heads ×
//! 96 × 4 bytes), i.e. 384 KiB per frame, plus at most ~25% of padding
//! ([`camera_cache::CameraCache`] grows geometrically and the graph reads it in place); half of
//! that for a model directory made by `half-cache` (a float16 cache). Finished frames are handed
//! to the caller and dropped.

pub mod camera_cache;
pub mod cli;
pub mod contract;
pub mod cpu;
pub mod error;
pub mod eval;
pub mod filter;
pub mod finite;
pub mod frame;
pub mod fs;
pub mod geometry;
pub mod graph_cache;
pub mod graphs;
pub mod inputs;
pub mod memory;
pub mod merge;
pub mod model;
pub(crate) mod npy;
pub mod preprocess;
pub mod reconstruct;
pub mod runtime;
pub mod schedule;
pub mod sources;
pub mod stream;
pub mod writers;

pub use error::{Error, Result};
pub use frame::{FrameResult, Pose, Slot};
pub use model::{Model, ModelOptions};
pub use stream::Stream;
