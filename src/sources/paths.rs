//! How an input argument is handed to the `ffmpeg` and `ffprobe` programs.
//!
//! ffmpeg reads its `-i` argument as an option when it begins with `-` and as a protocol when
//! it begins with a scheme and a colon (`pipe:1.mp4`, `concat:a.mp4|b.mp4`, `file:`, `data:`,
//! `subfile,,…:`…), so a local file whose name happens to spell one would be read as something
//! else: `pipe:1.mp4` reads standard input. The choice is made here, once, from the argument as
//! the user gave it, and ffmpeg is never left to guess:
//!
//! - `-` is standard input;
//! - `scheme://…` (RFC 3986's scheme: a letter, then letters, digits, `+`, `-` or `.`) is a URL;
//! - a path under `/dev/` that is no regular file or folder (a camera, or nothing yet) is a
//!   device, handed over as given (absolute, so neither an option nor a protocol, and ffmpeg's
//!   v4l2 input recognises `/dev/video*` by that name);
//! - anything else is a local path, handed over as `file:` and the absolute path, whatever the
//!   name holds (spaces, newlines, quotes, colons, a leading `-`, bytes that are not UTF-8);
//!   files and folders under `/dev/shm` are local paths too.
//!
//! A local file whose name looks like a URL is read as a file when given with a folder in front,
//! e.g. `./rtsp://x` (as `./-x` is for a name that begins with `-`).

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// What an input argument names, for ffmpeg.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Media {
    /// `-`: this process's standard input.
    Stdin,
    /// `scheme://…`, opened by ffmpeg's protocol for the scheme.
    Url(OsString),
    /// A path under `/dev/` (a camera), handed over as given.
    Device(PathBuf),
    /// Any other path: a local file, a named pipe; opened by ffmpeg's `file:` protocol only.
    Local(PathBuf),
}

impl Media {
    /// Classifies `input` by the argument as given; only a path under `/dev/` is looked at
    /// (a regular file or a folder there is a local path).
    pub fn of(input: &Path) -> Media {
        let raw = input.as_os_str();
        if raw == "-" {
            return Media::Stdin;
        }
        if is_url(raw.as_encoded_bytes()) {
            return Media::Url(raw.to_os_string());
        }
        if input.starts_with("/dev") && !input.is_file() && !input.is_dir() {
            return Media::Device(input.to_path_buf());
        }
        Media::Local(input.to_path_buf())
    }

    /// The argument for `ffmpeg -i` and `ffprobe`: never an option, never a protocol the user
    /// did not write.
    pub fn ffmpeg_arg(&self) -> Result<OsString> {
        Ok(match self {
            Media::Stdin => OsString::from("-"),
            Media::Url(u) => u.clone(),
            Media::Device(p) => p.clone().into_os_string(),
            Media::Local(p) => {
                let abs = std::path::absolute(p).map_err(|e| {
                    Error::Invalid(format!(
                        "{}: cannot make the path absolute: {e}",
                        p.display()
                    ))
                })?;
                let mut arg = OsString::from("file:");
                arg.push(abs.as_os_str());
                arg
            }
        })
    }
}

/// `scheme://` at the start, with RFC 3986's scheme characters.
fn is_url(s: &[u8]) -> bool {
    let Some(colon) = s.iter().position(|&c| c == b':') else {
        return false;
    };
    let scheme = &s[..colon];
    scheme.first().is_some_and(u8::is_ascii_alphabetic)
        && scheme
            .iter()
            .all(|c| c.is_ascii_alphanumeric() || b"+-.".contains(c))
        && s[colon..].starts_with(b"://")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::ffi::OsStrExt;

    fn arg(s: &str) -> OsString {
        Media::of(Path::new(s)).ffmpeg_arg().unwrap()
    }

    #[test]
    fn only_what_is_written_as_one_is_a_url_a_device_or_stdin() {
        assert_eq!(Media::of(Path::new("-")), Media::Stdin);
        for url in [
            "rtsp://cam/1",
            "udp://0.0.0.0:5000",
            "srt+x.y-z://h",
            "HTTP://h",
        ] {
            assert_eq!(Media::of(Path::new(url)), Media::Url(url.into()), "{url}");
            assert_eq!(arg(url), url);
        }
        assert_eq!(
            Media::of(Path::new("/dev/video0")),
            Media::Device("/dev/video0".into())
        );
        assert_eq!(arg("/dev/video0"), "/dev/video0");
        assert_eq!(
            Media::of(Path::new("/dev/null")),
            Media::Device("/dev/null".into())
        );
        // A folder under /dev is a local path.
        assert_eq!(Media::of(Path::new("/dev")), Media::Local("/dev".into()));
        // Protocol look-alikes, options and URL-shaped local paths are local files.
        for local in [
            "pipe:1.mp4",
            "concat:a.mp4|b.mp4",
            "file:x.mp4",
            "subfile,,0,10,:x.mp4",
            "-x.mp4",
            "--",
            "./rtsp://x.mp4",
            "1rtsp://x",
            "a b://c",
            "/devices/x.mp4",
            "./-",
        ] {
            assert!(
                matches!(Media::of(Path::new(local)), Media::Local(_)),
                "{local}"
            );
            let mut want = OsString::from("file:");
            want.push(std::path::absolute(local).unwrap());
            assert_eq!(arg(local), want, "{local}");
            assert!(want.as_bytes().starts_with(b"file:/"), "{want:?}");
        }
    }

    #[test]
    fn a_local_path_is_absolute_behind_file_and_keeps_its_bytes() {
        let cwd = std::env::current_dir().unwrap();
        let name = std::ffi::OsStr::from_bytes(b"a\nb \"c\xff.mp4");
        let mut want = OsString::from("file:");
        want.push(cwd.join(name));
        assert_eq!(Media::Local(name.into()).ffmpeg_arg().unwrap(), want);
        assert_eq!(arg("/abs/x.mp4"), "file:/abs/x.mp4");
    }
}
