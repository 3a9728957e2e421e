//! What the user brings besides the frames, and what a run does with it: known intrinsics
//! ([`intrinsics`]), a metric scale ([`scale`]) and masks ([`crate::masks`]).
//!
//! `Stage` is the one place a run consults them: before the model (each frame's camera and
//! mask, through the frame's resize and crop), after it (rays from the camera, masked pixels
//! out of the keep mask) and before the writers (the frames moved into metres). run.json gets
//! its record of each.

pub mod intrinsics;
pub mod scale;

use std::collections::BTreeMap;
use std::path::Path;

use ndarray::Array2;

pub use intrinsics::{KnownIntrinsics, Pinhole};
pub use scale::{ScaleRecord, ScaleSpec};

use crate::engine::frame::CropGeometry;
use crate::engine::geometry::transform_points;
use crate::masks::MaskDir;
use crate::writers::{FrameContext, Intrinsics};
use crate::{FrameResult, Result};

/// The user's inputs of a run (all optional).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct UserInputs {
    /// `--intrinsics`.
    pub intrinsics: Option<KnownIntrinsics>,
    /// `--rays-from-intrinsics`: point directions from the given camera, depth from the model.
    pub rays_from_intrinsics: bool,
    /// `--scale-distance` or `--scale-to`.
    pub scale: Option<ScaleSpec>,
    /// `--masks`.
    pub masks: Option<MaskDir>,
}

impl UserInputs {
    /// Refuses what does not fit a sequence of `frames` frames, when known before the run.
    pub fn check(&self, frames: Option<usize>) -> Result<()> {
        if self.rays_from_intrinsics && self.intrinsics.is_none() {
            return Err(crate::Error::Invalid(
                "--rays-from-intrinsics needs --intrinsics (the camera the rays come from)".into(),
            ));
        }
        if let Some(n) = frames {
            if let Some(k) = &self.intrinsics {
                k.check_count(n)?;
            }
            if let Some(s) = &self.scale {
                s.check_frames(n)?;
            }
        }
        Ok(())
    }
}

/// One frame's share of the user's inputs, at model resolution; travels with the frame.
#[derive(Clone, Debug, Default)]
pub struct FrameInputs {
    pub intrinsics: Option<Intrinsics>,
    /// Masked model pixels.
    pub masked: Option<Array2<bool>>,
}

/// Frames on their way to the writers.
pub(crate) enum Delivery {
    Now(Option<(FrameResult, FrameContext)>),
    Scaled(scale::Release),
}

impl Iterator for Delivery {
    type Item = Result<(FrameResult, FrameContext)>;

    fn next(&mut self) -> Option<Self::Item> {
        match self {
            Delivery::Now(f) => f.take().map(Ok),
            Delivery::Scaled(r) => r.next(),
        }
    }
}

/// A run's use of [`UserInputs`].
pub(crate) struct Stage {
    inputs: UserInputs,
    rescaler: Option<scale::Rescaler>,
    masked_pixels: u64,
    /// Points the masks removed that the filters kept.
    masked_points: u64,
    masks_read: usize,
}

impl Stage {
    pub fn new(inputs: &UserInputs, out: &Path) -> Stage {
        Stage {
            rescaler: inputs.scale.clone().map(|s| scale::Rescaler::new(s, out)),
            inputs: inputs.clone(),
            masked_pixels: 0,
            masked_points: 0,
            masks_read: 0,
        }
    }

    /// The frame at `position` among those read (skipped ones included), named `name` (as in
    /// the outputs), cut by `crop` to `size` (W, H). A mask that cannot be used is an
    /// [`crate::Error::Image`] (a bad frame); a camera that does not fit, an
    /// [`crate::Error::Invalid`].
    pub fn frame(
        &self,
        position: usize,
        name: &str,
        crop: &CropGeometry,
        size: (usize, usize),
    ) -> Result<FrameInputs> {
        let intrinsics = match &self.inputs.intrinsics {
            Some(k) => {
                let k = k.for_frame(position, name, crop.original_size())?;
                Some(intrinsics::to_model(&k, crop, size))
            }
            None => None,
        };
        let masked = match &self.inputs.masks {
            Some(m) => Some(m.load(name, crop, size)?),
            None => None,
        };
        Ok(FrameInputs { intrinsics, masked })
    }

    /// Before the filters: the point maps' directions from the given camera.
    pub fn points(&self, f: &mut FrameResult, inputs: &FrameInputs) -> Result<()> {
        if let (true, Some(k)) = (self.inputs.rays_from_intrinsics, &inputs.intrinsics)
            && f.points_local.dim().2 == 3
            && !f.points_local.is_empty()
        {
            f.points_local = intrinsics::rays_from(f.points_local.view(), k);
            f.points_world = transform_points(&f.pose, f.points_local.view())?;
        }
        Ok(())
    }

    /// After the filters: the masked pixels out of `keep`, counted.
    pub fn keep(&mut self, keep: &mut Array2<bool>, inputs: &FrameInputs) {
        let Some(m) = &inputs.masked else { return };
        self.masks_read += 1;
        if m.dim() != keep.dim() {
            // No point maps (a trajectory-only run): nothing to drop.
            return;
        }
        for (k, &drop) in keep.iter_mut().zip(m) {
            if drop {
                self.masked_pixels += 1;
                if *k {
                    self.masked_points += 1;
                    *k = false;
                }
            }
        }
    }

    /// The frame in the context it goes to the writers with: the given camera set.
    pub fn context(&self, ctx: &mut FrameContext, inputs: &FrameInputs) {
        if let Some(k) = inputs.intrinsics {
            ctx.intrinsics = Some(k);
            // --emit jsonl's focal is the camera's.
            ctx.focal = Some(k.fx);
        }
    }

    /// The frames ready for the writers once `f` is final (it alone, unless a scale waits),
    /// each read back as it is taken.
    pub fn deliver(&mut self, f: FrameResult, ctx: FrameContext) -> Result<Delivery> {
        match self.rescaler.as_mut() {
            Some(r) => Ok(Delivery::Scaled(r.push(f, ctx)?)),
            None => Ok(Delivery::Now(Some((f, ctx)))),
        }
    }

    /// At the end: the frames still waiting for the scale, and why it could not be found.
    pub fn finish(&mut self) -> (Delivery, Option<crate::Error>) {
        match self.rescaler.as_mut() {
            Some(r) => {
                let (frames, failed) = r.finish();
                (Delivery::Scaled(frames), failed)
            }
            None => (Delivery::Now(None), None),
        }
    }

    /// What run.json records, by key.
    pub fn record(&self) -> BTreeMap<String, serde_json::Value> {
        let mut out = BTreeMap::new();
        if let Some(k) = &self.inputs.intrinsics {
            out.insert(
                "intrinsics".into(),
                serde_json::json!({
                    "given": k.describe(),
                    "rays_from_intrinsics": self.inputs.rays_from_intrinsics,
                }),
            );
        }
        if let Some(r) = &self.rescaler {
            let v = match r.record() {
                Some(rec) => serde_json::to_value(rec).unwrap_or_default(),
                // Not found (yet): the outputs are in the model's units.
                None => serde_json::json!({ "scale": null }),
            };
            out.insert("scale".into(), v);
        }
        if let Some(m) = &self.inputs.masks {
            out.insert(
                "masks".into(),
                serde_json::json!({
                    // Absolute, for `eval` run from another folder.
                    "dir": std::fs::canonicalize(m.dir())
                        .unwrap_or_else(|_| m.dir().to_path_buf())
                        .display()
                        .to_string(),
                    "frames": self.masks_read,
                    "masked_pixels": self.masked_pixels,
                    "masked_points": self.masked_points,
                }),
            );
        }
        out
    }
}
