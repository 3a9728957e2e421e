//! The image reader as a source: the files [`crate::sources::inputs::list`] finds, every `every`-th one,
//! decoded one at a time (upright by their EXIF orientation).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use super::{Frame, Source, SourceOptions, inputs, names};
use crate::{Error, Result, preprocess};

pub struct ImageSource {
    input: PathBuf,
    paths: std::vec::IntoIter<PathBuf>,
    listed: usize,
    kept: usize,
    decoded: usize,
    warnings: Vec<String>,
}

impl ImageSource {
    pub fn open(input: &Path, opts: &SourceOptions) -> Result<ImageSource> {
        let listing = inputs::list(input)?;
        let paths = listing.files;
        if opts.fps.is_some() || opts.duration.is_some() {
            return Err(Error::Invalid(format!(
                "{}: --fps and --duration need a video (images have no timestamps); use --every",
                input.display()
            )));
        }
        let every = opts.every.unwrap_or(1);
        if every == 0 {
            return Err(Error::Invalid("--every/--stride must be at least 1".into()));
        }
        if opts.max_frames == Some(0) {
            return Err(Error::Invalid("--max-frames must be at least 1".into()));
        }
        let listed = paths.len();
        let mut warnings = listing.warnings;
        let mut paths: Vec<PathBuf> = paths.into_iter().step_by(every).collect();
        if let Some(m) = opts.max_frames {
            paths.truncate(m);
        }
        warnings.extend(names::warnings(&paths));
        Ok(ImageSource {
            input: input.to_path_buf(),
            kept: paths.len(),
            paths: paths.into_iter(),
            listed,
            decoded: 0,
            warnings,
        })
    }
}

/// Reads one image. A file that cannot be read (missing, no permission) is bad input like one
/// that cannot be decoded (naming the file); anything but a regular file (a FIFO, a device, a
/// folder named in a list) is refused before it is opened, as reading it could block forever.
fn read_image(path: &Path) -> Result<image::RgbImage> {
    if let Ok(md) = std::fs::metadata(path)
        && !md.is_file()
    {
        return Err(Error::Image {
            path: path.into(),
            reason: "not a regular file".into(),
        });
    }
    let bytes = std::fs::read(path).map_err(|source| Error::Image {
        path: path.into(),
        reason: format!("cannot read the file: {source}"),
    })?;
    preprocess::decode_rgb(&bytes, path)
}

impl Source for ImageSource {
    fn next_frame(&mut self, stop: &AtomicBool) -> Option<Result<Frame>> {
        if stop.load(Ordering::SeqCst) {
            return None;
        }
        let path = self.paths.next()?;
        let image = match read_image(&path) {
            Ok(img) => img,
            Err(e) => return Some(Err(e)),
        };
        self.decoded += 1;
        Some(Ok(Frame {
            image,
            name: names::frame_name(&path),
            label: path.display().to_string(),
            frame_number: None,
            timestamp: None,
        }))
    }

    fn expected_frames(&self) -> Option<usize> {
        Some(self.kept)
    }

    /// Skips the files without reading them: those that were read count as decoded.
    fn skip(&mut self, n: usize, unreadable: usize, _stop: &AtomicBool) -> Result<()> {
        for k in 0..n {
            if self.paths.next().is_none() {
                return Err(Error::Invalid(format!(
                    "{}: the input has {k} frames; the saved run had read {n}",
                    self.input.display()
                )));
            }
        }
        self.decoded += n.saturating_sub(unreadable);
        Ok(())
    }

    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }

    fn record(&self) -> serde_json::Value {
        serde_json::json!({
            "kind": "images",
            "input": self.input.display().to_string(),
            "frames_listed": self.listed,
            "frames_kept": self.kept,
            "frames_decoded": self.decoded,
        })
    }
}
