//! A full disk mid-run: a clear error naming the file, and every file finished before it valid.
//!
//! The disk is a 3 MB tmpfs mounted for the test (the tests run as root on the project's
//! machines; a failed mount fails the test with the reason rather than skipping it).

use crate::common;

use std::path::Path;
use std::process::Command;

struct Mount(std::path::PathBuf);

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

fn frames(dir: &Path, n: usize) {
    for i in 0..n {
        let img = image::RgbImage::from_fn(160, 120, |x, y| {
            image::Rgb([
                (x * 3 + i as u32 * 40) as u8,
                (y * 2) as u8,
                ((x + y) % 256) as u8,
            ])
        });
        img.save(dir.join(format!("{i:03}.png"))).unwrap();
    }
}

#[test]
fn full_disk_fails_clearly_and_keeps_finished_files() {
    let root = tempfile::tempdir().unwrap();
    let (input, disk) = (root.path().join("in"), root.path().join("disk"));
    std::fs::create_dir_all(&input).unwrap();
    std::fs::create_dir_all(&disk).unwrap();
    frames(&input, 6);
    let status = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=3m", "tmpfs"])
        .arg(&disk)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "cannot mount a tmpfs for the test: {}",
        String::from_utf8_lossy(&status.stderr)
    );
    let _mount = Mount(disk.clone());
    let out = disk.join("out");
    // Depth + confidence maps are 1.5 MB per frame at 512x384: the disk fills at frame 1 or 2.
    let run = Command::new(env!("CARGO_BIN_EXE_wint3r"))
        .arg("reconstruct")
        .arg(&input)
        .args(["--models"])
        .arg(common::tiny_dir())
        .arg("--out")
        .arg(&out)
        .args(["--outputs", "depth,run", "--quiet", "--ort-lib"])
        .arg(common::ort_lib())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "stderr: {stderr}");
    assert!(stderr.contains("No space left on device"), "{stderr}");
    assert!(
        stderr.contains(&out.display().to_string()),
        "the error names the file: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    // Every depth map that exists is complete and parses; no temporary file is left behind.
    let mut complete = 0;
    for entry in std::fs::read_dir(out.join("depth")).unwrap() {
        let p = entry.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(!name.starts_with('.'), "temporary file left: {name}");
        if name.ends_with(".npy") {
            let a: ndarray::ArrayD<f32> =
                ndarray_npy::read_npy(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            assert_eq!(a.shape(), [384, 512]);
            complete += 1;
        }
    }
    assert!(
        complete >= 1,
        "at least the first frame was written before the disk filled"
    );
}
