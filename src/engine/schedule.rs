//! Which frames form which window, when a window can run, and when a frame is final.
//!
//! WinT3R decodes overlapping windows of `window` frames that start every `stride` frames
//! (upstream: 4 and 2). At the end of the stream the sequence is padded with copies of the
//! last frame so that the last window is full: to `window` frames when there are fewer, else
//! up to the next multiple of `stride`. A padded copy keeps the index of the last frame, so
//! it simply gives that frame more slots.
//!
//! The engine's protocol, which the tests prove gives every frame exactly once, in order:
//!
//! 1. after frame `k` arrives, run [`Schedule::on_arrival`]`(k + 1)` if it returns a window,
//!    then emit [`Schedule::final_after`]`(index, None)`;
//! 2. at the end, with `n` frames, run each window of [`Schedule::on_finish`] and emit
//!    [`Schedule::final_after`]`(index, Some(n))` after each;
//! 3. then emit [`Schedule::final_at_finish`]`(n)` (non-empty only when no padded window
//!    was needed, e.g. `n = 4`, where frames 2 and 3 wait for a window that never comes).
//!
//! An empty stream (`n = 0`) has no windows, and finishing it yields nothing.

use std::ops::Range;

use crate::engine::frame::Slot;
use crate::error::{Error, Result};

/// Window size and stride of the sliding-window decoder.
///
/// The fields are private so that every schedule in use has passed [`Schedule::new`]'s
/// checks: the arithmetic below divides by the stride and relies on `window % stride == 0`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Schedule {
    window: usize,
    stride: usize,
}

/// One decoder window: its number and the frame index at each of its positions.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Window {
    /// 0-based number of the window; it starts at frame `index * stride`.
    pub index: usize,
    /// Frame index at each position; padded positions repeat the last frame's index.
    pub frames: Vec<usize>,
}

impl Window {
    /// `(frame, slot)` for each position, in position order.
    pub fn slots(&self) -> impl Iterator<Item = (usize, Slot)> + '_ {
        self.frames.iter().enumerate().map(|(position, &frame)| {
            (
                frame,
                Slot {
                    window: self.index,
                    position,
                },
            )
        })
    }
}

impl Default for Schedule {
    /// Upstream WinT3R: windows of 4 frames, stride 2.
    fn default() -> Schedule {
        Schedule {
            window: 4,
            stride: 2,
        }
    }
}

impl Schedule {
    /// A schedule of `window` frames per window, a new window every `stride` frames.
    ///
    /// Requires `1 <= stride <= window` and `window % stride == 0`: otherwise the padding
    /// rule (to a multiple of the stride) could leave the last frames in no window.
    pub fn new(window: usize, stride: usize) -> Result<Schedule> {
        if stride == 0 || window < stride || !window.is_multiple_of(stride) {
            return Err(Error::Invalid(format!(
                "schedule: window {window} and stride {stride} must satisfy \
                 1 <= stride <= window and window % stride == 0"
            )));
        }
        Ok(Schedule { window, stride })
    }

    pub fn window(&self) -> usize {
        self.window
    }

    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Length of the sequence after end padding; 0 for an empty sequence.
    pub fn padded_len(&self, n: usize) -> usize {
        if n == 0 {
            0
        } else if n < self.window {
            self.window
        } else if !n.is_multiple_of(self.stride) {
            n + (self.stride - n % self.stride)
        } else {
            n
        }
    }

    /// Every window of an `n`-frame sequence, in order.
    pub fn windows(&self, n: usize) -> Vec<Window> {
        (0..self.window_count(n))
            .map(|t| self.window_at(t, n))
            .collect()
    }

    /// For each frame, the slots where it appears, in window order.
    pub fn slots_of(&self, n: usize) -> Vec<Vec<Slot>> {
        let mut slots = vec![Vec::new(); n];
        for window in self.windows(n) {
            for (frame, slot) in window.slots() {
                slots[frame].push(slot);
            }
        }
        slots
    }

    /// The window that becomes runnable once `arrived` frames (0..arrived) are in, if any.
    ///
    /// Only windows without padding run here; those with padding wait for
    /// [`Schedule::on_finish`], because only then is it known that no more frames come.
    pub fn on_arrival(&self, arrived: usize) -> Option<Window> {
        let past_first = arrived.checked_sub(self.window)?;
        if past_first % self.stride != 0 {
            return None;
        }
        let index = past_first / self.stride;
        let start = index * self.stride;
        Some(Window {
            index,
            frames: (start..start + self.window).collect(),
        })
    }

    /// The windows left to run at the end of an `n`-frame stream, after `windows_run`
    /// windows from [`Schedule::on_arrival`]. They are the ones that contain padding, or
    /// the only window when `n < window`.
    ///
    /// Fails when `windows_run` is not what `on_arrival` gives for `n` frames: the engine's
    /// bookkeeping is then wrong and the windows it would run are not upstream's.
    pub fn on_finish(&self, n: usize, windows_run: usize) -> Result<Vec<Window>> {
        let expected = self.full_windows(n);
        if windows_run != expected {
            return Err(Error::Invalid(format!(
                "schedule: {windows_run} windows ran for {n} frames; expected {expected}"
            )));
        }
        Ok((windows_run..self.window_count(n))
            .map(|t| self.window_at(t, n))
            .collect())
    }

    /// Frames that become final when window `window` has run.
    ///
    /// `n_known` is `None` while streaming (window from `on_arrival`): the next window
    /// starts at `(window + 1) * stride`, so everything before it is final. It is `Some(n)`
    /// for windows from `on_finish`: the range is clipped to `n`, and the last window of
    /// the sequence makes all remaining frames final.
    pub fn final_after(&self, window: usize, n_known: Option<usize>) -> Range<usize> {
        let start = window * self.stride;
        let next_start = start + self.stride;
        match n_known {
            None => start..next_start,
            Some(n) => {
                let end = if window + 1 >= self.window_count(n) {
                    n
                } else {
                    next_start.min(n)
                };
                start.min(end)..end
            }
        }
    }

    /// Frames that become final at the end of an `n`-frame stream without another window
    /// running: the tail of the last streamed window when no padding was needed (`n = 4`:
    /// frames 2..4). Empty when `on_finish` has windows, as their `final_after` covers it.
    pub fn final_at_finish(&self, n: usize) -> Range<usize> {
        let full = self.full_windows(n);
        if self.window_count(n) > full {
            n..n
        } else {
            (full * self.stride).min(n)..n
        }
    }

    /// Number of windows of an `n`-frame sequence, padding included.
    fn window_count(&self, n: usize) -> usize {
        match self.padded_len(n).checked_sub(self.window) {
            Some(rest) => rest / self.stride + 1,
            None => 0,
        }
    }

    /// Number of windows that need no padding: those `on_arrival` gives.
    fn full_windows(&self, n: usize) -> usize {
        match n.checked_sub(self.window) {
            Some(rest) => rest / self.stride + 1,
            None => 0,
        }
    }

    /// Window `t` of an `n`-frame sequence (`n >= 1`); positions past the end repeat the
    /// last frame, which is what the padding appends.
    fn window_at(&self, t: usize, n: usize) -> Window {
        let start = t * self.stride;
        let last = n.saturating_sub(1);
        Window {
            index: t,
            frames: (start..start + self.window).map(|p| p.min(last)).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(s: &Schedule, n: usize) -> Vec<Vec<usize>> {
        s.windows(n).into_iter().map(|w| w.frames).collect()
    }

    /// Every schedule the property tests run over: upstream's and a few others.
    fn schedules() -> Vec<Schedule> {
        [(4, 2), (2, 1), (6, 2), (6, 3), (3, 3), (8, 4), (1, 1)]
            .into_iter()
            .map(|(w, s)| Schedule::new(w, s).expect("valid schedule"))
            .collect()
    }

    #[test]
    fn upstream_windows_for_small_sequences() {
        let s = Schedule::default();
        assert_eq!(frames(&s, 0), Vec::<Vec<usize>>::new());
        assert_eq!(frames(&s, 1), vec![vec![0, 0, 0, 0]]);
        assert_eq!(frames(&s, 2), vec![vec![0, 1, 1, 1]]);
        assert_eq!(frames(&s, 3), vec![vec![0, 1, 2, 2]]);
        assert_eq!(frames(&s, 4), vec![vec![0, 1, 2, 3]]);
        assert_eq!(frames(&s, 5), vec![vec![0, 1, 2, 3], vec![2, 3, 4, 4]]);
        assert_eq!(frames(&s, 6), vec![vec![0, 1, 2, 3], vec![2, 3, 4, 5]]);
        assert_eq!(
            frames(&s, 7),
            vec![vec![0, 1, 2, 3], vec![2, 3, 4, 5], vec![4, 5, 6, 6]]
        );
        assert_eq!(
            frames(&s, 8),
            vec![vec![0, 1, 2, 3], vec![2, 3, 4, 5], vec![4, 5, 6, 7]]
        );
        assert_eq!(
            frames(&s, 9),
            vec![
                vec![0, 1, 2, 3],
                vec![2, 3, 4, 5],
                vec![4, 5, 6, 7],
                vec![6, 7, 8, 8]
            ]
        );
        for (n, w) in (0..=9).map(|n| (n, s.windows(n))) {
            let indices: Vec<usize> = w.iter().map(|w| w.index).collect();
            assert_eq!(indices, (0..w.len()).collect::<Vec<_>>(), "n = {n}");
        }
    }

    #[test]
    fn padded_len_follows_upstream_rule() {
        let s = Schedule::default();
        let got: Vec<usize> = (0..=9).map(|n| s.padded_len(n)).collect();
        assert_eq!(got, vec![0, 4, 4, 4, 4, 6, 6, 8, 8, 10]);
    }

    #[test]
    fn slots_of_padded_frames() {
        let s = Schedule::default();
        let slot = |window, position| Slot { window, position };
        assert_eq!(
            s.slots_of(1),
            vec![vec![slot(0, 0), slot(0, 1), slot(0, 2), slot(0, 3)]]
        );
        assert_eq!(
            s.slots_of(2),
            vec![vec![slot(0, 0)], vec![slot(0, 1), slot(0, 2), slot(0, 3)]]
        );
        assert_eq!(
            s.slots_of(5),
            vec![
                vec![slot(0, 0)],
                vec![slot(0, 1)],
                vec![slot(0, 2), slot(1, 0)],
                vec![slot(0, 3), slot(1, 1)],
                vec![slot(1, 2), slot(1, 3)],
            ]
        );
        assert!(s.slots_of(0).is_empty());
    }

    #[test]
    fn every_slot_belongs_to_one_frame_and_every_frame_has_one() {
        for s in schedules() {
            for n in 1..=40 {
                let slots = s.slots_of(n);
                let total: usize = slots.iter().map(Vec::len).sum();
                assert_eq!(total, s.windows(n).len() * s.window(), "{s:?} n = {n}");
                assert!(slots.iter().all(|v| !v.is_empty()), "{s:?} n = {n}");
                // Slots of a frame come in window order, so the last one is the newest.
                assert!(slots.iter().all(|v| v.windows(2).all(|p| p[0] < p[1])));
            }
        }
    }

    #[test]
    fn invalid_schedules_are_refused() {
        assert!(Schedule::new(4, 0).is_err());
        assert!(Schedule::new(0, 0).is_err());
        assert!(Schedule::new(2, 4).is_err());
        assert!(Schedule::new(5, 2).is_err());
        assert_eq!(Schedule::new(4, 2).ok(), Some(Schedule::default()));
    }

    /// What the engine does, following the module's protocol: the windows it runs, and for
    /// each frame the step at which it became final (steps: each window run, then finish).
    struct Replay {
        windows: Vec<Window>,
        final_order: Vec<usize>,
        final_step: Vec<Option<usize>>,
    }

    fn replay(s: &Schedule, n: usize) -> Replay {
        let mut r = Replay {
            windows: Vec::new(),
            final_order: Vec::new(),
            final_step: vec![None; n],
        };
        let emit = |range: Range<usize>, step: usize, r: &mut Replay| {
            for f in range {
                assert!(f < n, "{s:?} n = {n}: frame {f} out of range");
                assert_eq!(
                    r.final_step[f], None,
                    "{s:?} n = {n}: frame {f} final twice"
                );
                r.final_step[f] = Some(step);
                r.final_order.push(f);
            }
        };
        for arrived in 1..=n {
            if let Some(w) = s.on_arrival(arrived) {
                // A window only runs once all its frames have arrived.
                assert!(w.frames.iter().all(|&f| f < arrived));
                let range = s.final_after(w.index, None);
                r.windows.push(w);
                emit(range, r.windows.len() - 1, &mut r);
            }
        }
        let tail = s
            .on_finish(n, r.windows.len())
            .expect("consistent bookkeeping");
        for w in tail {
            let range = s.final_after(w.index, Some(n));
            r.windows.push(w);
            emit(range, r.windows.len() - 1, &mut r);
        }
        let finish_step = r.windows.len();
        emit(s.final_at_finish(n), finish_step, &mut r);
        r
    }

    #[test]
    fn streaming_gives_the_same_windows_as_the_whole_sequence() {
        for s in schedules() {
            for n in 0..=40 {
                assert_eq!(replay(&s, n).windows, s.windows(n), "{s:?} n = {n}");
            }
        }
    }

    #[test]
    fn every_frame_becomes_final_once_in_order() {
        for s in schedules() {
            for n in 0..=40 {
                let r = replay(&s, n);
                assert_eq!(r.final_order, (0..n).collect::<Vec<_>>(), "{s:?} n = {n}");
            }
        }
    }

    #[test]
    fn no_window_after_a_frame_is_final_contains_it() {
        for s in schedules() {
            for n in 1..=40 {
                let r = replay(&s, n);
                for (t, w) in r.windows.iter().enumerate() {
                    for &f in &w.frames {
                        let step = r.final_step[f].expect("every frame final");
                        assert!(
                            step >= t,
                            "{s:?} n = {n}: frame {f} final before window {t}"
                        );
                    }
                }
            }
        }
    }

    /// Upstream (4, 2): a frame is final at most one step after the first window containing
    /// it. In general a frame is in up to `window / stride` windows, and it is final right
    /// after the last of them, or at finish when the stream might still have gone on.
    #[test]
    fn a_frame_is_final_soon_after_its_windows() {
        for s in schedules() {
            let overlap = s.window() / s.stride() - 1;
            for n in 1..=40 {
                let r = replay(&s, n);
                for f in 0..n {
                    let containing: Vec<usize> = (0..r.windows.len())
                        .filter(|&t| r.windows[t].frames.contains(&f))
                        .collect();
                    let first = *containing.first().expect("every frame is in a window");
                    let last = *containing.last().expect("every frame is in a window");
                    let step = r.final_step[f].expect("every frame final");
                    assert!(step <= first + overlap, "{s:?} n = {n}: frame {f}");
                    assert!(step <= last + 1, "{s:?} n = {n}: frame {f}");
                    if s == Schedule::default() {
                        assert!(step <= first + 1, "n = {n}: frame {f}");
                    }
                }
            }
        }
    }

    #[test]
    fn upstream_finalisation_steps() {
        let s = Schedule::default();
        // n = 4: window 0 makes frames 0, 1 final; 2, 3 wait for the end of the stream.
        assert_eq!(s.final_after(0, None), 0..2);
        assert_eq!(s.on_finish(4, 1).ok(), Some(Vec::new()));
        assert_eq!(s.final_at_finish(4), 2..4);
        // n = 5: the padded window 1 makes 2..5 final.
        assert_eq!(s.final_after(1, Some(5)), 2..5);
        assert_eq!(s.final_at_finish(5), 5..5);
        // n = 1: the only window is padded and runs at the end.
        assert_eq!(s.on_arrival(1), None);
        assert_eq!(
            s.on_finish(1, 0).ok(),
            Some(vec![Window {
                index: 0,
                frames: vec![0, 0, 0, 0]
            }])
        );
        assert_eq!(s.final_after(0, Some(1)), 0..1);
    }

    #[test]
    fn empty_stream_has_nothing() {
        let s = Schedule::default();
        assert!(s.windows(0).is_empty());
        assert_eq!(s.on_arrival(0), None);
        assert_eq!(s.on_finish(0, 0).ok(), Some(Vec::new()));
        assert!(s.final_at_finish(0).is_empty());
        assert!(s.slots_of(0).is_empty());
    }

    #[test]
    fn inconsistent_finish_is_an_error() {
        let s = Schedule::default();
        assert!(s.on_finish(5, 0).is_err());
        assert!(s.on_finish(5, 2).is_err());
        assert!(s.on_finish(3, 1).is_err());
    }
}
