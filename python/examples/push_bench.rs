//! The library's side of `make bench-python`: decoded frames pushed through the crate's stream
//! exactly as `wint3r.Model.stream().push(array)` pushes them (preprocessed to the first
//! frame's model size, then `Stream::push`), without Python. One JSON line per sequence:
//! `{"frames": N, "seconds": S}`, the model's open and a first, warming sequence left out.
//!
//! ```sh
//! cargo run --release -p wint3r-python --example push_bench -- onnx/tiny 2 3 samples/scene/*.jpg
//! ```

use std::path::{Path, PathBuf};
use std::time::Instant;

use wint3r::preprocess::{self, Size};
use wint3r::{Error, Model, ModelOptions};

fn main() -> wint3r::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [models, threads, repeats, frames @ ..] = args.as_slice() else {
        return Err(Error::Invalid(
            "usage: push_bench MODELS THREADS SEQUENCES FRAME...".into(),
        ));
    };
    let number = |s: &str| {
        s.parse::<usize>()
            .map_err(|_| Error::Invalid(format!("{s:?} is not a whole number")))
    };
    let mut opts = ModelOptions::default();
    opts.session.intra_threads = number(threads)?;
    let model = Model::open(Path::new(models), &opts)?;
    let images = frames
        .iter()
        .map(|f| {
            let path = PathBuf::from(f);
            let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
            preprocess::decode_rgb(&bytes, &path)
        })
        .collect::<wint3r::Result<Vec<_>>>()?;
    // One sequence first that is not reported: the one-off allocations of a fresh process (the
    // Python side warms the same way), so that both sides are timed warm.
    for k in 0..=number(repeats)? {
        let start = Instant::now();
        let mut stream = model.stream::<()>()?;
        let mut target = None;
        let mut done = 0;
        for img in &images {
            let p = preprocess::from_rgb(img, Path::new("frame"), Size::default(), target)?;
            target.get_or_insert(p.target());
            done += stream.push(p.tensor.view(), ())?.len();
        }
        done += stream.finish()?.len();
        let seconds = start.elapsed().as_secs_f64();
        if k == 0 {
            continue;
        }
        println!("{{\"frames\": {done}, \"seconds\": {seconds}}}");
    }
    Ok(())
}
