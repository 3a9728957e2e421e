//! The check that every graph output is finite, once per call.
//!
//! A model that returns NaN or infinities (a broken export, an over-aggressive quantisation)
//! would otherwise give a run that exits 0 with an empty or thinned point cloud, since the
//! filters drop non-finite points without a word. One pass over each output costs little
//! against the graph that made it (`benches/stages.rs` measures it on a full window).

use ndarray::{ArrayViewD, Axis};

use crate::engine::graphs::GraphKind;
use crate::{Error, Result};

/// Where a graph output comes from: the graph, the window it ran for and the frames of its
/// leading axis (padded copies of the last frame repeat it).
#[derive(Clone, Copy, Debug)]
pub struct Site<'a> {
    pub graph: GraphKind,
    pub window: usize,
    pub frames: &'a [usize],
}

impl Site<'_> {
    /// Fails unless every value of `output` is finite. With `per_frame`, the leading axis
    /// indexes `frames` and the error names the frames with bad values; otherwise (the carried
    /// state) it names the window's frames.
    pub fn check(&self, output: &str, values: ArrayViewD<'_, f32>, per_frame: bool) -> Result<()> {
        if all_finite(&values) {
            return Ok(());
        }
        let count = values.iter().filter(|v| !v.is_finite()).count();
        let mut frames: Vec<usize> = if per_frame && values.ndim() > 0 {
            values
                .axis_iter(Axis(0))
                .zip(self.frames)
                .filter(|(a, _)| a.iter().any(|v| !v.is_finite()))
                .map(|(_, f)| *f)
                .collect()
        } else {
            self.frames.to_vec()
        };
        frames.dedup();
        Err(Error::NonFinite {
            graph: self.graph.name().into(),
            output: output.into(),
            window: self.window,
            frames,
            count,
            total: values.len(),
        })
    }
}

/// A float is NaN or infinite exactly when its exponent bits are all ones, i.e. when its bits
/// without the sign are at least those of infinity; the largest of them is an integer max,
/// which the compiler vectorises (a float fold it may not reorder).
fn all_finite(values: &ArrayViewD<'_, f32>) -> bool {
    let magnitude = |v: &f32| v.to_bits() & 0x7fff_ffff;
    let largest = match values.as_slice_memory_order() {
        Some(s) => s.iter().map(magnitude).fold(0, u32::max),
        None => values.iter().map(magnitude).fold(0, u32::max),
    };
    largest < f32::INFINITY.to_bits()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    #[test]
    fn the_bit_test_agrees_with_is_finite() {
        let specials = [
            0.0,
            -0.0,
            f32::MIN_POSITIVE,
            f32::MAX,
            f32::MIN,
            1e-45,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -f32::NAN,
        ];
        for v in specials {
            let a = ndarray::arr1(&[1.0, v, 2.0]).into_dyn();
            assert_eq!(all_finite(&a.view()), v.is_finite(), "{v}");
            // Not in memory order: the strided path.
            let t =
                ndarray::Array2::from_shape_vec((3, 2), vec![1.0, 2.0, v, 3.0, 4.0, 5.0]).unwrap();
            let col = t.slice(ndarray::s![.., 0]).into_dyn();
            assert_eq!(all_finite(&col), v.is_finite(), "{v} strided");
        }
    }

    #[test]
    fn finite_outputs_pass() {
        let site = Site {
            graph: GraphKind::PointHead,
            window: 0,
            frames: &[0, 1],
        };
        let a = Array3::<f32>::from_elem((2, 3, 4), 7.0);
        site.check("conf", a.view().into_dyn(), true).unwrap();
    }

    #[test]
    fn each_kind_of_bad_value_names_graph_output_window_frames_and_count() {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let site = Site {
                graph: GraphKind::DecoderStep,
                window: 3,
                frames: &[6, 7, 8, 8],
            };
            let mut a = Array3::<f32>::zeros((4, 2, 2));
            a[[1, 0, 1]] = bad;
            a[[3, 1, 1]] = bad;
            a[[3, 1, 0]] = bad;
            let e = site
                .check("feat_final", a.view().into_dyn(), true)
                .unwrap_err();
            let Error::NonFinite {
                ref graph,
                ref output,
                window,
                ref frames,
                count,
                total,
            } = e
            else {
                panic!("{e}")
            };
            assert_eq!(
                (graph.as_str(), output.as_str()),
                ("decoder_step", "feat_final")
            );
            assert_eq!(
                (window, frames.as_slice(), count, total),
                (3, &[7, 8][..], 3, 16)
            );
            let msg = e.to_string();
            for needle in ["decoder_step", "feat_final", "window 3", "7, 8", "3 of 16"] {
                assert!(msg.contains(needle), "{needle}: {msg}");
            }
        }
    }

    #[test]
    fn a_whole_window_output_names_the_windows_frames() {
        let site = Site {
            graph: GraphKind::DecoderStep,
            window: 1,
            frames: &[2, 3, 4, 5],
        };
        let mut state = ndarray::Array2::<f32>::zeros((3, 3));
        state[[2, 2]] = f32::NAN;
        let e = site
            .check("state_out", state.view().into_dyn(), false)
            .unwrap_err();
        assert!(
            matches!(&e, Error::NonFinite { frames, count: 1, .. } if frames == &[2, 3, 4, 5]),
            "{e}"
        );
    }
}
