//! Per-frame accumulation of slot outputs into the frame's final result, as upstream merges.
//!
//! A frame appears in up to `window / stride` windows (more for the padded last frame), and
//! each gives it a point map, a confidence map and a pose. Upstream keeps, per frame, the
//! point map of the slot with the largest confidence sum and the pose of the newest slot.
//! [`PendingFrame`] does this as the slots come, holding only the best point map so far.

use ndarray::{Array2, Array3};

use crate::engine::frame::{FrameResult, Pose, Slot};
use crate::engine::geometry::{relative_to, transform_points};
use crate::error::{Error, Result};

/// The slot outputs of one frame that is not final yet.
#[derive(Debug, Default)]
pub struct PendingFrame {
    // Visible to the engine's snapshot, which saves and restores them as they are.
    pub(super) kept: Option<Kept>,
    /// Every slot added, to refuse one added twice; a handful per frame.
    pub(super) seen: Vec<Slot>,
}

/// What is kept of the slots so far: one point map and one pose.
#[derive(Debug)]
pub(super) struct Kept {
    pub(super) best: Candidate,
    pub(super) pose_slot: Slot,
    pub(super) pose: Pose,
}

#[derive(Debug)]
pub(super) struct Candidate {
    pub(super) slot: Slot,
    pub(super) points: Array3<f32>,
    pub(super) conf: Array2<f32>,
    pub(super) conf_sum: f64,
}

impl Candidate {
    /// Whether this candidate replaces `current`: strictly larger sum, or an equal sum from
    /// an earlier slot (upstream's argmax takes the first maximum), so the choice does not
    /// depend on the order slots are added in. A NaN sum ranks below every number, so a
    /// broken map never displaces a usable one.
    fn beats(&self, current: &Candidate) -> bool {
        let rank = |s: f64| if s.is_nan() { f64::NEG_INFINITY } else { s };
        let (mine, theirs) = (rank(self.conf_sum), rank(current.conf_sum));
        mine > theirs || (mine == theirs && self.slot < current.slot)
    }
}

impl PendingFrame {
    pub fn new() -> PendingFrame {
        PendingFrame::default()
    }

    /// Adds one slot's output: point map (H, W, 3), confidence (H, W) and raw pose.
    ///
    /// The maps are moved in and either kept or dropped at once, so a frame never holds
    /// more than one point map. Fails, keeping the frame as it was, when the shapes do not
    /// fit each other or the maps already kept, or when the slot was already added.
    pub fn add(
        &mut self,
        slot: Slot,
        points: Array3<f32>,
        conf: Array2<f32>,
        pose: Pose,
    ) -> Result<()> {
        let at = |reason: String| {
            Error::Invalid(format!(
                "slot (window {}, position {}): {reason}",
                slot.window, slot.position
            ))
        };
        let (h, w, c) = points.dim();
        if c != 3 || conf.dim() != (h, w) {
            return Err(at(format!(
                "point map {:?} and confidence {:?} do not form (H, W, 3) and (H, W)",
                points.dim(),
                conf.dim()
            )));
        }
        if let Some(kept) = &self.kept
            && kept.best.points.dim() != points.dim()
        {
            return Err(at(format!(
                "point map {:?} differs from the frame's earlier {:?}",
                points.dim(),
                kept.best.points.dim()
            )));
        }
        if self.seen.contains(&slot) {
            return Err(at("added twice to the same frame".to_owned()));
        }
        self.seen.push(slot);

        // f64 holds the sum of a map's f32 values almost exactly, so it does not depend on
        // the order of addition and near-ties resolve the same way on every run. (Upstream
        // sums in float32; a tie within its rounding could go the other way there.)
        let conf_sum = conf.iter().map(|&v| f64::from(v)).sum();
        let candidate = Candidate {
            slot,
            points,
            conf,
            conf_sum,
        };
        match &mut self.kept {
            None => {
                self.kept = Some(Kept {
                    best: candidate,
                    pose_slot: slot,
                    pose,
                })
            }
            Some(kept) => {
                if candidate.beats(&kept.best) {
                    kept.best = candidate;
                }
                // The newest slot is the largest (window, position); for the padded last
                // frame that is its last duplicate.
                if slot > kept.pose_slot {
                    kept.pose_slot = slot;
                    kept.pose = pose;
                }
            }
        }
        Ok(())
    }

    /// Slots added so far, in the order they came.
    pub fn slots(&self) -> &[Slot] {
        &self.seen
    }

    /// The slot whose point map is kept, once one was added.
    pub fn point_slot(&self) -> Option<Slot> {
        self.kept.as_ref().map(|k| k.best.slot)
    }

    /// The slot whose pose is kept (the newest), once one was added.
    pub fn pose_slot(&self) -> Option<Slot> {
        self.kept.as_ref().map(|k| k.pose_slot)
    }

    /// The newest raw pose, not re-anchored; frame 0's is the anchor for every frame.
    pub fn pose(&self) -> Option<Pose> {
        self.kept.as_ref().map(|k| k.pose)
    }

    /// Bytes of point and confidence maps held: those of one slot at most.
    pub fn heap_bytes(&self) -> usize {
        self.kept.as_ref().map_or(0, |k| {
            (k.best.points.len() + k.best.conf.len()) * std::mem::size_of::<f32>()
        })
    }

    /// The final result of frame `index`: the kept point map, and the newest pose
    /// re-anchored to `anchor` (frame 0's raw pose) and applied to it.
    ///
    /// Fails when no slot was added, which means the engine finalised too early.
    pub fn finish<T>(self, index: usize, anchor: &Pose, tag: T) -> Result<FrameResult<T>> {
        let Some(kept) = self.kept else {
            return Err(Error::Frame {
                index,
                reason: "finished with no slot output".to_owned(),
            });
        };
        let pose = relative_to(anchor, &kept.pose);
        let points_world = transform_points(&pose, kept.best.points.view())?;
        Ok(FrameResult {
            index,
            points_local: kept.best.points,
            conf: kept.best.conf,
            points_world,
            pose,
            point_slot: kept.best.slot,
            pose_slot: kept.pose_slot,
            tag,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::schedule::Schedule;

    const H: usize = 3;
    const W: usize = 4;

    fn slot(window: usize, position: usize) -> Slot {
        Slot { window, position }
    }

    /// A point map filled with `tag`, so the test can tell which one was kept.
    fn points(tag: f32) -> Array3<f32> {
        Array3::from_elem((H, W, 3), tag)
    }

    /// A confidence map summing to `sum`.
    fn conf(sum: f32) -> Array2<f32> {
        Array2::from_elem((H, W), sum / (H * W) as f32)
    }

    fn pose(tag: f32) -> Pose {
        Pose {
            t: [tag, 0.0, 0.0],
            q: [0.0, 0.0, 0.0, 1.0],
        }
    }

    fn add(frame: &mut PendingFrame, s: Slot, tag: f32, sum: f32) {
        frame
            .add(s, points(tag), conf(sum), pose(tag))
            .expect("valid slot");
    }

    fn kept_tag(frame: PendingFrame) -> f32 {
        let result = frame.finish(1, &Pose::IDENTITY, ()).expect("has slots");
        result.points_local[[0, 0, 0]]
    }

    #[test]
    fn point_map_of_the_largest_confidence_sum() {
        let mut frame = PendingFrame::new();
        add(&mut frame, slot(0, 2), 1.0, 12.0);
        add(&mut frame, slot(1, 0), 2.0, 24.0);
        add(&mut frame, slot(2, 0), 3.0, 18.0);
        assert_eq!(frame.point_slot(), Some(slot(1, 0)));
        let result = frame.finish(3, &Pose::IDENTITY, ()).expect("has slots");
        assert_eq!(result.point_slot, slot(1, 0));
        assert_eq!(result.points_local, points(2.0));
        assert_eq!(result.conf, conf(24.0));
        assert_eq!(result.index, 3);
    }

    #[test]
    fn ties_keep_the_earliest_slot_in_any_order() {
        let mut frame = PendingFrame::new();
        add(&mut frame, slot(0, 2), 1.0, 12.0);
        add(&mut frame, slot(1, 0), 2.0, 12.0);
        assert_eq!(frame.point_slot(), Some(slot(0, 2)));
        assert_eq!(kept_tag(frame), 1.0);

        let mut frame = PendingFrame::new();
        add(&mut frame, slot(1, 0), 2.0, 12.0);
        add(&mut frame, slot(0, 2), 1.0, 12.0);
        assert_eq!(frame.point_slot(), Some(slot(0, 2)));
        assert_eq!(frame.pose_slot(), Some(slot(1, 0)));
    }

    #[test]
    fn padded_last_frame() {
        // n = 5: frame 4 appears twice in window 1, once as itself and once as padding.
        let slots = Schedule::default().slots_of(5);
        assert_eq!(slots[4], vec![slot(1, 2), slot(1, 3)]);
        let mut frame = PendingFrame::new();
        add(&mut frame, slots[4][0], 1.0, 12.0);
        add(&mut frame, slots[4][1], 2.0, 12.0);
        let result = frame.finish(4, &Pose::IDENTITY, ()).expect("has slots");
        assert_eq!(result.point_slot, slot(1, 2));
        assert_eq!(result.pose_slot, slot(1, 3));
        assert_eq!(result.pose.t[0], 2.0);

        // n = 1: four slots of the one frame; the best sum wins, the last pose is kept.
        let mut frame = PendingFrame::new();
        for (s, sum) in Schedule::default().slots_of(1)[0]
            .iter()
            .zip([12.0, 30.0, 30.0, 6.0])
        {
            add(&mut frame, *s, s.position as f32, sum);
        }
        assert_eq!(frame.point_slot(), Some(slot(0, 1)));
        assert_eq!(frame.pose_slot(), Some(slot(0, 3)));
        assert_eq!(frame.pose().map(|p| p.t[0]), Some(3.0));
    }

    #[test]
    fn pose_of_the_newest_slot() {
        let mut frame = PendingFrame::new();
        add(&mut frame, slot(0, 2), 1.0, 50.0);
        add(&mut frame, slot(1, 0), 2.0, 10.0);
        assert_eq!(frame.pose_slot(), Some(slot(1, 0)));
        // An older slot added late does not replace the newest pose.
        add(&mut frame, slot(0, 3), 3.0, 10.0);
        let result = frame.finish(2, &Pose::IDENTITY, ()).expect("has slots");
        assert_eq!(result.pose_slot, slot(1, 0));
        assert_eq!(result.pose.t, [2.0, 0.0, 0.0]);
        assert_eq!(result.point_slot, slot(0, 2));
    }

    #[test]
    fn only_one_point_map_is_kept() {
        let one = (H * W * 3 + H * W) * std::mem::size_of::<f32>();
        let mut frame = PendingFrame::new();
        assert_eq!(frame.heap_bytes(), 0);
        for (t, sum) in [5.0, 9.0, 1.0, 9.5, 2.0, 20.0, 3.0].into_iter().enumerate() {
            add(&mut frame, slot(t, 0), t as f32, sum);
            assert_eq!(frame.heap_bytes(), one);
        }
        assert_eq!(frame.slots().len(), 7);
        assert_eq!(frame.point_slot(), Some(slot(5, 0)));
    }

    #[test]
    fn nan_sum_never_displaces_a_number() {
        let mut frame = PendingFrame::new();
        add(&mut frame, slot(0, 0), 1.0, f32::NAN);
        add(&mut frame, slot(0, 1), 2.0, 1.0);
        add(&mut frame, slot(0, 2), 3.0, f32::NAN);
        assert_eq!(frame.point_slot(), Some(slot(0, 1)));
    }

    #[test]
    fn frame_zero_world_points_are_its_local_points() {
        let mut rng_like = 0.37f32;
        let local = Array3::from_shape_fn((H, W, 3), |_| {
            rng_like = (rng_like * 7.3 + 0.11).fract();
            rng_like * 4.0 - 2.0
        });
        let raw = Pose {
            t: [0.4, -1.2, 2.5],
            q: [0.3, -0.1, 0.6, 1.7],
        };
        let mut frame = PendingFrame::new();
        frame
            .add(slot(0, 0), local.clone(), conf(12.0), raw)
            .expect("valid slot");
        let anchor = frame.pose().expect("has a pose");
        let result = frame.finish(0, &anchor, ()).expect("has slots");
        assert_eq!(result.pose.t, [0.0; 3]);
        assert_eq!(&result.pose.q[..3], &[0.0; 3]);
        assert_eq!(result.points_world, local);
        assert_eq!(result.points_local, local);
    }

    #[test]
    fn other_frames_are_moved_by_their_relative_pose() {
        let anchor = Pose {
            t: [1.0, 0.0, 0.0],
            q: [0.0, 0.0, 0.0, 2.0],
        };
        let raw = Pose {
            t: [1.0, 2.0, 0.0],
            q: [0.0, 0.0, 1.0, 1.0],
        }; // 90° about z
        let mut frame = PendingFrame::new();
        frame
            .add(slot(0, 1), points(1.0), conf(12.0), raw)
            .expect("valid slot");
        let result = frame.finish(1, &anchor, ()).expect("has slots");
        // (1, 1, 1) rotated to (−1, 1, 1), then moved by (0, 2, 0).
        let expected = [-1.0f32, 3.0, 1.0];
        for (c, e) in expected.into_iter().enumerate() {
            assert!((result.points_world[[2, 3, c]] - e).abs() < 1e-6);
        }
    }

    #[test]
    fn bad_input_is_refused() {
        let mut frame = PendingFrame::new();
        let bad_points = Array3::<f32>::zeros((H, W, 4));
        assert!(
            frame
                .add(slot(0, 0), bad_points, conf(1.0), pose(0.0))
                .is_err()
        );
        let bad_conf = Array2::<f32>::zeros((W, H));
        assert!(
            frame
                .add(slot(0, 0), points(0.0), bad_conf, pose(0.0))
                .is_err()
        );
        assert!(frame.slots().is_empty());

        add(&mut frame, slot(0, 0), 1.0, 1.0);
        let other = Array3::<f32>::zeros((H + 1, W, 3));
        let other_conf = Array2::<f32>::zeros((H + 1, W));
        assert!(frame.add(slot(1, 0), other, other_conf, pose(0.0)).is_err());
        assert!(
            frame
                .add(slot(0, 0), points(2.0), conf(9.0), pose(0.0))
                .is_err()
        );
        assert_eq!(frame.slots(), &[slot(0, 0)]);
        assert_eq!(kept_tag(frame), 1.0);

        let empty = PendingFrame::new();
        assert!(empty.finish(0, &Pose::IDENTITY, ()).is_err());
    }
}
