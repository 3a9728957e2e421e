//! Every map of every frame of a sequence through the library's stream, preprocessed as
//! `wint3r reconstruct` does (the first frame's model size for the rest): `points{i}.npy`
//! (world), `local_points{i}.npy`, `conf{i}.npy`. The Python package's tests compare its results
//! with these files, bit for bit.
//!
//! ```sh
//! cargo run --release --example stream_maps -- onnx/tiny OUT samples/scene/*.jpg
//! ```

use std::path::PathBuf;

use wint3r::{Model, ModelOptions};

fn main() -> wint3r::Result<()> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let [models, out, frames @ ..] = args.as_slice() else {
        return Err(wint3r::Error::Invalid(
            "usage: stream_maps MODELS OUT FRAME...".into(),
        ));
    };
    std::fs::create_dir_all(out).map_err(|e| wint3r::Error::io(out, e))?;
    let model = Model::open(models, &ModelOptions::default())?;
    let mut stream = model.stream()?;
    let mut target = None;
    let mut done = Vec::new();
    for path in frames {
        let frame = wint3r::preprocess::load(path, Default::default(), target)?;
        target.get_or_insert(frame.target());
        done.extend(stream.push(frame.tensor.view(), ())?);
    }
    done.extend(stream.finish()?);
    for f in &done {
        let i = f.index;
        for (name, map) in [
            ("points", f.points_world.view().into_dyn()),
            ("local_points", f.points_local.view().into_dyn()),
            ("conf", f.conf.view().into_dyn()),
        ] {
            let path = out.join(format!("{name}{i}.npy"));
            ndarray_npy::write_npy(&path, &map)
                .map_err(|e| wint3r::Error::io(&path, std::io::Error::other(e)))?;
        }
    }
    println!("{} frames -> {}", done.len(), out.display());
    Ok(())
}
