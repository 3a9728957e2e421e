//! The streaming engine: a [`Stream`] takes preprocessed frames one at a time, runs each window
//! through the four graph calls ([`Graphs`]) when the [`schedule`] says it is full, keeps the
//! carried state and the [`camera_cache`], and hands back each frame once it is final
//! ([`merge`]: point map by confidence sum, pose from the newest window, re-anchored to frame 0)
//! with the tag it was pushed with, and before that, once its first window ran, its provisional
//! pose from that window ([`Stream::provisional`]). Every graph output is checked for
//! non-finite values ([`finite`]). It knows nothing of ONNX Runtime, files or formats.

pub mod camera_cache;
pub mod finite;
pub mod frame;
pub mod geometry;
pub mod graphs;
pub mod merge;
pub mod schedule;
pub mod snapshot;
pub mod stream;

pub use frame::{CropGeometry, FrameResult, Pose, Slot};
pub use graphs::{CameraOut, DecoderOut, GRAPH_NAMES, GraphKind, Graphs, PointsOut, RunTimes};
pub use snapshot::{SavedStream, Snapshot};
pub use stream::{Provisional, Stream, StreamSpec, StreamStats};
