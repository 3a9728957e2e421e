//! Which decoded video frames are kept: every N-th one (upstream's `--interval`), or a rate by
//! the frames' timestamps, which suits variable-frame-rate phone videos.

/// A frame-sampling rule, applied in decoding order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Sampling {
    /// Frames 0, N, 2N, … of the decoded sequence.
    Every(usize),
    /// The first frame at or after each multiple of `1 / fps` seconds from the first frame.
    Fps(f64),
}

/// Applies a [`Sampling`] to frames one at a time.
#[derive(Clone, Debug)]
pub struct Sampler {
    rule: Sampling,
    first_time: Option<f64>,
    /// The next `1 / fps` slot a frame must reach to be kept.
    next_slot: i64,
}

impl Sampler {
    pub fn new(rule: Sampling) -> Sampler {
        Sampler {
            rule,
            first_time: None,
            next_slot: 0,
        }
    }

    /// Whether the frame with this decoding number and time is kept. A frame without a time
    /// under [`Sampling::Fps`] is kept when the previous one was (nothing better is known).
    pub fn keep(&mut self, frame_number: u64, time: Option<f64>) -> bool {
        match self.rule {
            Sampling::Every(n) => frame_number.is_multiple_of(n.max(1) as u64),
            Sampling::Fps(fps) => {
                let Some(t) = time else {
                    return self.first_time.is_none();
                };
                let t0 = *self.first_time.get_or_insert(t);
                // The small slack keeps a frame that is exactly on a slot boundary in spite of
                // rounding in pts × time base.
                let slot = ((t - t0) * fps + 1e-6).floor() as i64;
                if slot >= self.next_slot {
                    self.next_slot = slot + 1;
                    true
                } else {
                    false
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kept(rule: Sampling, times: &[f64]) -> Vec<usize> {
        let mut s = Sampler::new(rule);
        (0..times.len())
            .filter(|&i| s.keep(i as u64, Some(times[i])))
            .collect()
    }

    #[test]
    fn every_n_keeps_multiples_of_n() {
        let t: Vec<f64> = (0..25).map(|i| i as f64 / 30.0).collect();
        assert_eq!(kept(Sampling::Every(10), &t), [0, 10, 20]);
        assert_eq!(kept(Sampling::Every(1), &t).len(), 25);
    }

    #[test]
    fn fps_picks_the_first_frame_of_each_slot() {
        // 30 fps down to 10 fps: every third frame, exact boundaries included.
        let t: Vec<f64> = (0..30).map(|i| (i * 512) as f64 / 15360.0).collect();
        assert_eq!(
            kept(Sampling::Fps(10.0), &t),
            (0..30).step_by(3).collect::<Vec<_>>()
        );
        // Variable rate: dense then sparse frames; one per 0.5 s slot that has a frame.
        let t = [0.0, 0.1, 0.2, 0.45, 0.5, 0.55, 1.7, 1.75, 2.0, 3.9];
        assert_eq!(kept(Sampling::Fps(2.0), &t), [0, 4, 6, 8, 9]);
        // A rate above the video's keeps every frame.
        assert_eq!(kept(Sampling::Fps(100.0), &t).len(), t.len());
    }

    #[test]
    fn fps_starts_at_the_first_frames_time() {
        let t = [5.0, 5.2, 5.5, 6.0, 6.01];
        assert_eq!(kept(Sampling::Fps(2.0), &t), [0, 2, 3]);
    }
}
