//! trajectory.tum: the camera-to-world trajectory in the TUM RGB-D format, one line per frame
//! in frame order, `timestamp tx ty tz qx qy qz qw` (unit quaternion, w ≥ 0), after one `#`
//! comment line naming the columns (TUM tools and evo skip `#` lines). The timestamp is
//! `FrameContext::timestamp` or else the frame index. Rewritten atomically at each checkpoint
//! and at finish.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;

use super::pose::Rigid;
use super::{FrameContext, RunSummary, SequenceInfo, Sink};
use crate::fs::atomic;
use crate::{FrameResult, Result};

/// Writes trajectory.tum.
pub struct Trajectory {
    path: PathBuf,
    /// By frame index: (timestamp, translation, quaternion xyzw).
    rows: BTreeMap<usize, (f64, [f64; 3], [f64; 4])>,
}

impl Trajectory {
    pub fn new(path: PathBuf) -> Trajectory {
        Trajectory {
            path,
            rows: BTreeMap::new(),
        }
    }

    fn write(&self) -> Result<()> {
        atomic::write_with(&self.path, |w| {
            writeln!(w, "# timestamp tx ty tz qx qy qz qw")?;
            for (ts, [tx, ty, tz], [qx, qy, qz, qw]) in self.rows.values() {
                writeln!(w, "{ts} {tx} {ty} {tz} {qx} {qy} {qz} {qw}")?;
            }
            Ok(())
        })
    }
}

impl Sink for Trajectory {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        let c2w = Rigid::from_pose(&f.pose, f.index)?;
        let ts = ctx.timestamp.unwrap_or(f.index as f64);
        self.rows
            .insert(f.index, (ts, c2w.translation(), c2w.xyzw()));
        Ok(())
    }

    fn checkpoint(&mut self, _summary: &RunSummary) -> Result<()> {
        self.write()
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        self.write()
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{context, frame};
    use super::*;

    #[test]
    fn one_line_per_frame_in_frame_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("trajectory.tum");
        let mut t = Trajectory::new(path.clone());
        t.begin(&SequenceInfo::default()).unwrap();
        for i in [3, 0, 2, 1] {
            let mut ctx = context(i, 2, 2);
            if i == 3 {
                ctx.timestamp = Some(1.25);
            }
            t.frame(&frame(i, 2, 2), &ctx).unwrap();
        }
        t.checkpoint(&RunSummary::default()).unwrap();
        t.finish(&RunSummary::default()).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "# timestamp tx ty tz qx qy qz qw");
        assert_eq!(lines.len(), 5);
        let ts: Vec<&str> = lines[1..]
            .iter()
            .map(|l| l.split(' ').next().unwrap())
            .collect();
        assert_eq!(ts, ["0", "1", "2", "1.25"]);
        for (i, l) in lines[1..].iter().enumerate() {
            let v: Vec<f64> = l.split(' ').map(|s| s.parse().unwrap()).collect();
            assert_eq!(v.len(), 8);
            assert_eq!(v[1], i as f64, "tx of frame {i}");
            let n: f64 = v[4..].iter().map(|x| x * x).sum();
            assert!((n - 1.0).abs() < 1e-12);
            // About y only: qx = qz = 0, qy = sin(0.05 i).
            assert!((v[5] - (0.05 * i as f64).sin()).abs() < 1e-6);
        }
    }
}
