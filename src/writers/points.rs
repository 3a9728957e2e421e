//! The point-cloud sink: collects the kept world points of every frame and writes them at
//! finish as points.ply and/or COLMAP points3D.txt (the same points in both).
//!
//! Without a cap, points are streamed to a temp file beside points.ply that already has the
//! final layout (a header of fixed length, then 19-byte records), so memory stays flat and
//! finishing only rewrites the header and renames. A crash leaves the previous points.ply
//! alone and an orphan `.points.ply.*.tmp`.
//!
//! With a cap (`max_points`), a uniform random sample without replacement of
//! `min(N, max_points)` of the N kept points is held in memory (reservoir sampling, Vitter's
//! Algorithm R, driven by SplitMix64 seeded with [`SUBSAMPLE_SEED`]) and written in arrival
//! order. The sample depends only on the sequence of kept points, so the same run gives the
//! same file.

use std::io::{BufReader, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use super::atomic::{self, AtomicFile};
use super::ply::{self, RECORD, RESERVED_HEADER, Vertex};
use super::{FrameContext, RunSummary, SequenceInfo, Sink, check_frame, colmap};
use crate::{Error, FrameResult, Result};

/// Seed of the subsampling generator.
pub const SUBSAMPLE_SEED: u64 = 0x5749_4E54_3352_5345; // "WINT3RSE"

/// Writes points.ply and/or points3D.txt; see the module docs.
pub struct PointCloud {
    ply: Option<PathBuf>,
    points3d: Option<PathBuf>,
    /// None once finished.
    store: Option<Store>,
    scratch: Vec<u8>,
}

enum Store {
    /// Every kept point, in a file laid out as the final points.ply.
    All { file: AtomicFile, count: u64 },
    /// A reservoir of at most `cap` points, each with its arrival number.
    Sample {
        cap: usize,
        seen: u64,
        rng: SplitMix64,
        kept: Vec<(u64, Vertex)>,
    },
}

impl PointCloud {
    /// `ply` and `points3d` are the output paths (either may be off); the streamed body lives
    /// in `dir` (the directory of points.ply) until finish.
    pub fn new(
        dir: &Path,
        ply: Option<PathBuf>,
        points3d: Option<PathBuf>,
        max_points: Option<usize>,
    ) -> Result<PointCloud> {
        let store = match max_points {
            Some(cap) => Store::Sample {
                cap,
                seen: 0,
                rng: SplitMix64(SUBSAMPLE_SEED),
                kept: Vec::new(),
            },
            None => {
                let target = ply.clone().unwrap_or_else(|| dir.join("points.ply"));
                let mut file = AtomicFile::create(&target)?;
                // A valid empty PLY as placeholder; the real count goes in at finish.
                file.file()
                    .write_all(&ply::header(0, Some(RESERVED_HEADER)))
                    .map_err(|e| Error::io(&target, e))?;
                Store::All { file, count: 0 }
            }
        };
        Ok(PointCloud {
            ply,
            points3d,
            store: Some(store),
            scratch: Vec::new(),
        })
    }

    fn finish_all(&mut self, mut file: AtomicFile, count: u64) -> Result<()> {
        let target = file.target().to_path_buf();
        let mut first = None;
        if let Some(p3d) = &self.points3d {
            let f = file.file();
            let read = f.seek(SeekFrom::Start(RESERVED_HEADER as u64)).map(|_| ());
            match read {
                Ok(()) => {
                    let mut r = BufReader::with_capacity(1 << 20, f);
                    let mut buf = [0u8; RECORD];
                    let points =
                        (0..count).map(|_| r.read_exact(&mut buf).map(|()| Vertex::decode(&buf)));
                    if let Err(e) = colmap::write_points3d(p3d, count, points) {
                        first.get_or_insert(e);
                    }
                }
                Err(e) => {
                    first.get_or_insert(Error::io(&target, e));
                }
            }
        }
        if self.ply.is_some() {
            let f = file.file();
            let written = f
                .seek(SeekFrom::Start(0))
                .and_then(|_| f.write_all(&ply::header(count, Some(RESERVED_HEADER))));
            match written {
                Ok(()) => {
                    if let Err(e) = file.commit() {
                        first.get_or_insert(e);
                    }
                }
                Err(e) => {
                    first.get_or_insert(Error::io(&target, e));
                }
            }
        }
        // Without points.ply, dropping `file` removes the temp body.
        first.map_or(Ok(()), Err)
    }

    fn finish_sample(&mut self, mut kept: Vec<(u64, Vertex)>) -> Result<()> {
        kept.sort_unstable_by_key(|&(n, _)| n);
        let count = kept.len() as u64;
        let mut first = None;
        if let Some(p3d) = &self.points3d
            && let Err(e) = colmap::write_points3d(p3d, count, kept.iter().map(|&(_, v)| Ok(v)))
        {
            first.get_or_insert(e);
        }
        if let Some(path) = &self.ply {
            let res = atomic::write_with(path, |w| {
                w.write_all(&ply::header(count, None))?;
                let mut rec = Vec::with_capacity(RECORD);
                for (_, v) in &kept {
                    rec.clear();
                    v.encode(&mut rec);
                    w.write_all(&rec)?;
                }
                Ok(())
            });
            if let Err(e) = res {
                first.get_or_insert(e);
            }
        }
        first.map_or(Ok(()), Err)
    }
}

/// The frame's kept points in row-major pixel order: inside the keep mask (if any) and with
/// finite coordinates.
fn kept_vertices<'a>(
    f: &'a FrameResult,
    ctx: &'a FrameContext,
) -> impl Iterator<Item = Vertex> + 'a {
    let (h, w, _) = f.points_world.dim();
    (0..h)
        .flat_map(move |v| (0..w).map(move |u| (v, u)))
        .filter_map(move |(v, u)| {
            if ctx.keep.as_ref().is_some_and(|k| !k[(v, u)]) {
                return None;
            }
            let p = &f.points_world;
            let xyz = [p[(v, u, 0)], p[(v, u, 1)], p[(v, u, 2)]];
            if !xyz.iter().all(|c| c.is_finite()) {
                return None;
            }
            let c = &ctx.colors;
            Some(Vertex {
                xyz,
                rgb: [c[(v, u, 0)], c[(v, u, 1)], c[(v, u, 2)]],
                conf: f.conf[(v, u)],
            })
        })
}

impl Sink for PointCloud {
    fn begin(&mut self, _seq: &SequenceInfo) -> Result<()> {
        Ok(())
    }

    fn frame(&mut self, f: &FrameResult, ctx: &FrameContext) -> Result<()> {
        check_frame(f, ctx)?;
        match self.store.as_mut() {
            None => Err(Error::Invalid(format!(
                "point cloud: frame {} arrived after finish",
                f.index
            ))),
            Some(Store::All { file, count }) => {
                self.scratch.clear();
                let mut n = 0u64;
                for v in kept_vertices(f, ctx) {
                    v.encode(&mut self.scratch);
                    n += 1;
                }
                let f = file.file();
                if let Err(e) = f.write_all(&self.scratch) {
                    // Cut a partly written frame off again so that the body stays exactly
                    // `count` records; the run may carry on without this frame's points.
                    let good = RESERVED_HEADER as u64 + *count * RECORD as u64;
                    let _ = f.set_len(good).and_then(|()| f.seek(SeekFrom::Start(good)));
                    return Err(Error::io(file.target(), e));
                }
                *count += n;
                Ok(())
            }
            Some(Store::Sample {
                cap,
                seen,
                rng,
                kept,
            }) => {
                for v in kept_vertices(f, ctx) {
                    if kept.len() < *cap {
                        kept.push((*seen, v));
                    } else {
                        let j = rng.below(*seen + 1);
                        if let Some(slot) = kept.get_mut(j as usize) {
                            *slot = (*seen, v);
                        }
                    }
                    *seen += 1;
                }
                Ok(())
            }
        }
    }

    fn finish(&mut self, _summary: &RunSummary) -> Result<()> {
        match self.store.take() {
            None => Ok(()),
            Some(Store::All { file, count }) => self.finish_all(file, count),
            Some(Store::Sample { kept, .. }) => self.finish_sample(kept),
        }
    }
}

/// SplitMix64 (Steele, Lea & Flood 2014): tiny, fast, and fully determined by its seed.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (multiply-shift; the bias is below 2^-64·n, irrelevant here).
    fn below(&mut self, n: u64) -> u64 {
        ((u128::from(self.next()) * u128::from(n)) >> 64) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::super::colmap::tests::parse_points3d;
    use super::super::ply::tests::parse;
    use super::super::test_util::{context, frame};
    use super::*;
    use std::fs;

    fn run(dir: &Path, ply: bool, p3d: bool, cap: Option<usize>, frames: usize) {
        let ply = ply.then(|| dir.join("points.ply"));
        let p3d = p3d.then(|| dir.join("points3D.txt"));
        let mut pc = PointCloud::new(dir, ply, p3d, cap).unwrap();
        pc.begin(&SequenceInfo::default()).unwrap();
        for i in 0..frames {
            pc.frame(&frame(i, 3, 4), &context(i, 3, 4)).unwrap();
        }
        pc.finish(&RunSummary::default()).unwrap();
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn all_points_in_order_with_colours_and_confidence() {
        let dir = tempfile::tempdir().unwrap();
        run(dir.path(), true, true, None, 2);
        let got = parse(&fs::read(dir.path().join("points.ply")).unwrap());
        assert_eq!(got.len(), 24);
        let (f1, c1) = (frame(1, 3, 4), context(1, 3, 4));
        let v = got[12 + 4 + 2]; // frame 1, row 1, column 2
        assert_eq!(
            v.xyz,
            [
                f1.points_world[(1, 2, 0)],
                f1.points_world[(1, 2, 1)],
                f1.points_world[(1, 2, 2)]
            ]
        );
        assert_eq!(
            v.rgb,
            [
                c1.colors[(1, 2, 0)],
                c1.colors[(1, 2, 1)],
                c1.colors[(1, 2, 2)]
            ]
        );
        assert_eq!(v.conf, f1.conf[(1, 2)]);
        let p3d = parse_points3d(&fs::read_to_string(dir.path().join("points3D.txt")).unwrap());
        assert_eq!(p3d.len(), 24);
        for (a, b) in got.iter().zip(&p3d) {
            assert_eq!((a.xyz, a.rgb), (b.xyz, b.rgb));
        }
        assert_eq!(names(dir.path()), ["points.ply", "points3D.txt"]);
    }

    #[test]
    fn keep_mask_and_non_finite_points_are_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let mut pc =
            PointCloud::new(dir.path(), Some(dir.path().join("points.ply")), None, None).unwrap();
        let mut f = frame(0, 3, 4);
        f.points_world[(0, 0, 1)] = f32::NAN;
        let mut ctx = context(0, 3, 4);
        let mut keep = ndarray::Array2::from_elem((3, 4), true);
        keep[(2, 3)] = false;
        ctx.keep = Some(keep);
        pc.frame(&f, &ctx).unwrap();
        pc.finish(&RunSummary::default()).unwrap();
        let got = parse(&fs::read(dir.path().join("points.ply")).unwrap());
        assert_eq!(got.len(), 10);
        assert_eq!(got[0].xyz[0], f.points_world[(0, 1, 0)]);
    }

    #[test]
    fn capped_sample_is_exact_deterministic_and_shared() {
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        run(a.path(), true, true, Some(10), 3);
        run(b.path(), true, true, Some(10), 3);
        let pa = fs::read(a.path().join("points.ply")).unwrap();
        assert_eq!(pa, fs::read(b.path().join("points.ply")).unwrap());
        let sample = parse(&pa);
        assert_eq!(sample.len(), 10);
        // A subset of all points, in arrival order.
        let full = tempfile::tempdir().unwrap();
        run(full.path(), true, false, None, 3);
        let all = parse(&fs::read(full.path().join("points.ply")).unwrap());
        let mut pos = sample
            .iter()
            .map(|s| all.iter().position(|x| x == s).unwrap())
            .collect::<Vec<_>>();
        assert!(pos.windows(2).all(|w| w[0] < w[1]), "{pos:?}");
        pos.dedup();
        assert_eq!(pos.len(), 10);
        let p3d = parse_points3d(&fs::read_to_string(a.path().join("points3D.txt")).unwrap());
        assert_eq!(
            p3d.iter().map(|p| p.xyz).collect::<Vec<_>>(),
            sample.iter().map(|p| p.xyz).collect::<Vec<_>>()
        );
        // A cap above the count keeps everything.
        let big = tempfile::tempdir().unwrap();
        run(big.path(), true, false, Some(1000), 3);
        assert_eq!(
            parse(&fs::read(big.path().join("points.ply")).unwrap()),
            all
        );
    }

    #[test]
    fn colmap_only_and_abandoned_runs_leave_no_temp_files() {
        let dir = tempfile::tempdir().unwrap();
        run(dir.path(), false, true, None, 1);
        assert_eq!(names(dir.path()), ["points3D.txt"]);
        let other = tempfile::tempdir().unwrap();
        {
            let mut pc = PointCloud::new(
                other.path(),
                Some(other.path().join("points.ply")),
                None,
                None,
            )
            .unwrap();
            pc.frame(&frame(0, 3, 4), &context(0, 3, 4)).unwrap();
        }
        assert!(names(other.path()).is_empty());
    }

    #[test]
    fn splitmix_is_stable() {
        // Reference values of SplitMix64 from seed 0 (as in Vigna's splitmix64.c).
        let mut r = SplitMix64(0);
        assert_eq!(r.next(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next(), 0x6E78_9E6A_A1B9_65F4);
    }
}
