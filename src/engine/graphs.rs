//! The four graph calls as the stream sees them: the [`Graphs`] trait, the graphs' names
//! ([`GraphKind`]) and what each call returns. The ONNX Runtime implementation is
//! [`crate::runtime::OrtGraphs`]; tests drive the stream with a fake that records calls.

use std::time::Duration;

use ndarray::{Array2, Array4, ArrayView2, ArrayView4};

use super::camera_cache::CameraCache;
use crate::Result;

/// The four graphs of a model, in the order the runtime holds their sessions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum GraphKind {
    Encoder,
    DecoderStep,
    PointHead,
    CameraHead,
}

impl GraphKind {
    pub const ALL: [GraphKind; 4] = [
        GraphKind::Encoder,
        GraphKind::DecoderStep,
        GraphKind::PointHead,
        GraphKind::CameraHead,
    ];

    /// The graph's name in the manifest, the file names and errors.
    pub const fn name(self) -> &'static str {
        match self {
            GraphKind::Encoder => "encoder",
            GraphKind::DecoderStep => "decoder_step",
            GraphKind::PointHead => "point_head",
            GraphKind::CameraHead => "camera_head",
        }
    }

    /// Its place in [`GraphKind::ALL`] (and in the runtime's session array).
    pub const fn index(self) -> usize {
        self as usize
    }
}

impl std::fmt::Display for GraphKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The four graphs' names, in [`GraphKind::ALL`] order.
pub const GRAPH_NAMES: [&str; 4] = [
    GraphKind::Encoder.name(),
    GraphKind::DecoderStep.name(),
    GraphKind::PointHead.name(),
    GraphKind::CameraHead.name(),
];

/// Output of one decoder step over a window.
#[derive(Clone, Debug)]
pub struct DecoderOut {
    /// (state_size, dec_dim): replaces the carried state.
    pub state: Array2<f32>,
    /// (window, rows, cols, dec_dim): final, normalised tokens.
    pub feat_final: Array4<f32>,
    /// (window, rows, cols, dec_dim): last layer after its global stage.
    pub feat_global: Array4<f32>,
    /// (window, cam_dim): one camera token per frame of the window.
    pub camera: Array2<f32>,
}

/// Output of the point head for F frames.
#[derive(Clone, Debug)]
pub struct PointsOut {
    /// (F, H, W, 3) camera-frame points.
    pub points: Array4<f32>,
    /// (F, H, W).
    pub conf: ndarray::Array3<f32>,
}

/// Output of the incremental camera head for one window.
#[derive(Clone, Debug)]
pub struct CameraOut {
    /// (window, 7): last refinement iteration, `[t, q xyzw]`, camera-to-world.
    pub poses: Array2<f32>,
    /// (layers, heads, window, head_dim): this window's keys/values, to append to the cache.
    pub keys: Array4<f32>,
    pub values: Array4<f32>,
}

/// The four graph calls. Implementations must be pure functions of their inputs.
pub trait Graphs: Send + Sync {
    /// (F, 3, H, W) normalised images -> (F, rows, cols, enc_dim) tokens.
    fn encode(&self, images: ArrayView4<'_, f32>) -> Result<Array4<f32>>;
    /// One window's encoder tokens and the carried state.
    fn decode(&self, tokens: ArrayView4<'_, f32>, state: ArrayView2<'_, f32>)
    -> Result<DecoderOut>;
    fn point_head(
        &self,
        feat_global: ArrayView4<'_, f32>,
        feat_final: ArrayView4<'_, f32>,
    ) -> Result<PointsOut>;
    /// This window's (window, cam_dim) camera tokens against the cached keys/values of all
    /// earlier windows (`cache.len()` valid slots of `cache.capacity()`).
    fn camera_head(&self, camera: ArrayView2<'_, f32>, cache: &CameraCache) -> Result<CameraOut>;
}

/// Time spent inside `Session::run`, per graph (the rest of the wall time is orchestration).
#[derive(Clone, Copy, Debug, Default)]
pub struct RunTimes {
    pub encoder: Duration,
    pub decoder_step: Duration,
    pub point_head: Duration,
    pub camera_head: Duration,
}

impl RunTimes {
    /// The time of one graph.
    pub fn of(&self, kind: GraphKind) -> Duration {
        let mut t = *self;
        *t.of_mut(kind)
    }

    pub(crate) fn of_mut(&mut self, kind: GraphKind) -> &mut Duration {
        match kind {
            GraphKind::Encoder => &mut self.encoder,
            GraphKind::DecoderStep => &mut self.decoder_step,
            GraphKind::PointHead => &mut self.point_head,
            GraphKind::CameraHead => &mut self.camera_head,
        }
    }

    pub fn total(&self) -> Duration {
        self.encoder + self.decoder_step + self.point_head + self.camera_head
    }

    /// The time spent since `earlier` (an earlier reading of the same counters).
    pub fn since(&self, earlier: &RunTimes) -> RunTimes {
        RunTimes {
            encoder: self.encoder.saturating_sub(earlier.encoder),
            decoder_step: self.decoder_step.saturating_sub(earlier.decoder_step),
            point_head: self.point_head.saturating_sub(earlier.point_head),
            camera_head: self.camera_head.saturating_sub(earlier.camera_head),
        }
    }
}
