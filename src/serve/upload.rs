//! A job's multipart upload: its files stored under names the server picks (the client's
//! names are recorded as data and never reach a path), its fields turned into `reconstruct`'s
//! flags, the upload size and the jobs' disk quota counted as the bytes arrive.
//!
//! Files: one video (by its extension, or its content: MP4/MOV, Matroska/WebM, AVI), stored as
//! `input/video.EXT`; or any number of JPEG/PNG images (by their content), stored as
//! `input/NNNNNN.jpg|png` in upload order, which is the sequence's order. Fields: any long
//! flag of `wint3r reconstruct` (`size`, `every`, `max-frames`, `outputs=ply,cameras`, a switch
//! as `true`), except those that change how the model opens or where outputs go.

use std::io::Write;
use std::path::{Path, PathBuf};

use axum::extract::Multipart;
use axum::http::StatusCode;

use super::app::App;
use super::jobs::InputFile;
use crate::sources::VIDEO_EXTENSIONS;

/// Options whose value names a file or folder: on a server that would be the server's own
/// (client names never reach a path). `--intrinsics` is taken in its `fx,fy,cx,cy` form only.
const SERVER_PATHS: [&str; 3] = ["masks", "scale-to", "intrinsics"];
/// Options that would have the server connect to an address of the client's choosing.
const SERVER_CONNECTS: [&str; 1] = ["rerun-connect"];

pub type Refusal = (StatusCode, &'static str, String);

fn bad(message: impl Into<String>) -> Refusal {
    (StatusCode::BAD_REQUEST, "bad_upload", message.into())
}

pub struct Upload {
    /// The run's input: the images' folder or the video file.
    pub input: PathBuf,
    pub files: Vec<InputFile>,
    pub options: Vec<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Image(&'static str),
    Video,
}

/// What a file is, from its first bytes and (for a video) the extension of the client's name.
fn kind_of(head: &[u8], client_name: Option<&str>) -> Option<(Kind, String)> {
    if head.starts_with(b"\x89PNG\r\n\x1a\n") {
        return Some((Kind::Image("png"), "png".into()));
    }
    if head.starts_with(&[0xFF, 0xD8, 0xFF]) {
        return Some((Kind::Image("jpg"), "jpg".into()));
    }
    let ext = client_name
        .and_then(|n| n.rsplit_once('.'))
        .map(|(_, e)| e.to_ascii_lowercase())
        .filter(|e| VIDEO_EXTENSIONS.contains(&e.as_str()));
    if let Some(e) = ext {
        return Some((Kind::Video, e));
    }
    if head.len() >= 12 && &head[4..8] == b"ftyp" {
        return Some((Kind::Video, "mp4".into()));
    }
    if head.starts_with(&[0x1A, 0x45, 0xDF, 0xA3]) {
        return Some((Kind::Video, "mkv".into()));
    }
    if head.len() >= 12 && head.starts_with(b"RIFF") && &head[8..12] == b"AVI " {
        return Some((Kind::Video, "avi".into()));
    }
    None
}

/// A field `key` = `value` as a `reconstruct` flag.
fn flag(key: &str, value: &str, flags: &[(String, bool)]) -> Result<Option<String>, Refusal> {
    let key = key.trim_start_matches("--").replace('_', "-");
    // The server opens the models, places the outputs and takes the input from the upload.
    let key_str = key.as_str();
    if crate::batch::OPEN_MODEL_FLAGS.contains(&key_str) || ["input", "quiet"].contains(&key_str) {
        return Err(bad(format!(
            "option `{key}` is the server's to set, not a job's"
        )));
    }
    let Some((_, takes)) = flags.iter().find(|(f, _)| *f == key) else {
        return Err(bad(format!(
            "unknown option `{key}`: not a long flag of `wint3r reconstruct`"
        )));
    };
    if SERVER_CONNECTS.contains(&key_str) {
        return Err(bad(format!(
            "option `{key}` would have the server connect to another address, which a job \
             cannot: fetch `recording.rrd` (`outputs=…,rrd`) instead"
        )));
    }
    let value = value.trim();
    let numbers = value.split(',').all(|v| v.trim().parse::<f64>().is_ok());
    if SERVER_PATHS.contains(&key.as_str()) && !(key == "intrinsics" && numbers) {
        return Err(bad(format!(
            "option `{key}` would name a file on the server, which a job cannot{}",
            if key == "intrinsics" {
                ": give the camera as fx,fy,cx,cy"
            } else {
                ""
            }
        )));
    }
    if *takes {
        return Ok((!value.is_empty()).then(|| format!("--{key}={value}")));
    }
    match value {
        "true" | "1" | "yes" | "" => Ok(Some(format!("--{key}"))),
        "false" | "0" | "no" => Ok(None),
        _ => Err(bad(format!(
            "`{key}` is a switch: true or false, not {value:?}"
        ))),
    }
}

fn multipart_error(e: axum::extract::multipart::MultipartError) -> Refusal {
    (
        e.status(),
        "bad_upload",
        format!("the multipart body: {}", e.body_text()),
    )
}

/// Receives the upload into `dir/input/`.
pub async fn receive(app: &App, mut multipart: Multipart, dir: &Path) -> Result<Upload, Refusal> {
    let limits = &app.settings.limits;
    let quota_left = limits.max_job_bytes.saturating_sub(app.jobs.bytes_used());
    let input_dir = dir.join("input");
    std::fs::create_dir_all(&input_dir).map_err(|e| {
        (
            StatusCode::INTERNAL_SERVER_ERROR,
            "io",
            format!("the job's folder: {e}"),
        )
    })?;
    let flags = crate::batch::reconstruct_flags();
    let mut files: Vec<InputFile> = Vec::new();
    let mut kinds: Vec<Kind> = Vec::new();
    let mut options = Vec::new();
    let mut total = 0u64;
    // After a refusal the rest of the body is read and dropped (at most the router's body
    // limit), so that the client, still sending, gets the answer rather than a reset.
    let mut refused: Option<Refusal> = None;
    loop {
        let field = match multipart.next_field().await {
            Ok(Some(f)) => f,
            Ok(None) => break,
            Err(e) => return Err(refused.unwrap_or_else(|| multipart_error(e))),
        };
        let mut field = field;
        let field_name = field.name().unwrap_or("").to_string();
        let client_name = field
            .file_name()
            .map(|n| n.chars().take(255).collect::<String>());
        if client_name.is_none() && field_name != "file" {
            let value = match field.text().await {
                Ok(v) => v,
                Err(e) => return Err(refused.unwrap_or_else(|| multipart_error(e))),
            };
            total += value.len() as u64;
            if refused.is_none() {
                match flag(&field_name, &value, &flags) {
                    Ok(f) => options.extend(f),
                    Err(r) => refused = Some(r),
                }
            }
            continue;
        }
        let mut file: Option<std::fs::File> = None;
        let mut bytes = 0u64;
        // The first bytes, gathered until there are enough to tell the kind.
        let mut head: Vec<u8> = Vec::new();
        loop {
            let chunk = match field.chunk().await {
                Ok(Some(c)) => Some(c),
                Ok(None) => None,
                Err(e) => return Err(refused.unwrap_or_else(|| multipart_error(e))),
            };
            let done = chunk.is_none();
            let chunk = chunk.unwrap_or_default();
            total += chunk.len() as u64;
            bytes += chunk.len() as u64;
            if refused.is_some() {
                if done {
                    break;
                }
                continue;
            }
            if total > limits.max_upload_bytes {
                refused = Some((
                    StatusCode::PAYLOAD_TOO_LARGE,
                    "upload_too_large",
                    format!(
                        "the upload is over this server's {} bytes (--max-upload-bytes)",
                        limits.max_upload_bytes
                    ),
                ));
                continue;
            }
            if total > quota_left {
                refused = Some((
                    StatusCode::INSUFFICIENT_STORAGE,
                    "quota",
                    format!(
                        "the jobs' disk quota ({} bytes, --max-job-bytes) has no room for this \
                         upload: delete finished jobs",
                        limits.max_job_bytes
                    ),
                ));
                continue;
            }
            let mut pending: &[u8] = &chunk;
            if file.is_none() {
                head.extend_from_slice(&chunk);
                if head.len() < 16 && !done {
                    continue;
                }
                if head.is_empty() {
                    break;
                }
                let Some((kind, ext)) = kind_of(&head, client_name.as_deref()) else {
                    refused = Some((
                        StatusCode::UNSUPPORTED_MEDIA_TYPE,
                        "unsupported_file",
                        format!(
                            "file {}: not a JPEG or PNG image, nor a video file (by its \
                             extension: {})",
                            files.len(),
                            VIDEO_EXTENSIONS.join(", ")
                        ),
                    ));
                    continue;
                };
                let stored = match kind {
                    Kind::Video => format!("video.{ext}"),
                    Kind::Image(_) => format!("{:06}.{ext}", files.len()),
                };
                let f = std::fs::File::create(input_dir.join(&stored)).map_err(|e| {
                    (
                        StatusCode::INTERNAL_SERVER_ERROR,
                        "io",
                        format!("storing a file: {e}"),
                    )
                })?;
                kinds.push(kind);
                files.push(InputFile {
                    client_name: client_name.clone(),
                    stored_as: stored,
                    bytes: 0,
                });
                file = Some(f);
                pending = &head;
            }
            if let Some(f) = file.as_mut() {
                f.write_all(pending).map_err(|e| {
                    (
                        StatusCode::INTERNAL_SERVER_ERROR,
                        "io",
                        format!("storing a file: {e}"),
                    )
                })?;
            }
            if done {
                break;
            }
        }
        if let Some(last) = files.last_mut().filter(|_| file.is_some()) {
            last.bytes = bytes;
        }
    }
    if let Some(r) = refused {
        return Err(r);
    }
    let videos = kinds.iter().filter(|k| **k == Kind::Video).count();
    let input = match (videos, kinds.len()) {
        (0, 0) => {
            return Err(bad(
                "no file: send a video or images as multipart file parts",
            ));
        }
        (0, _) => input_dir,
        (1, 1) => input_dir.join(&files[0].stored_as),
        _ => {
            return Err(bad("one video, or images only: a job is one sequence"));
        }
    };
    Ok(Upload {
        input,
        files,
        options,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn files_are_known_by_content_and_a_video_by_its_extension() {
        let png = b"\x89PNG\r\n\x1a\n0000";
        assert_eq!(
            kind_of(png, Some("../../x.mp4")).unwrap().0,
            Kind::Image("png")
        );
        assert_eq!(
            kind_of(b"anything at all", Some("../clip.MOV")),
            Some((Kind::Video, "mov".into()))
        );
        assert_eq!(
            kind_of(b"\0\0\0\x20ftypisom", Some("noext")),
            Some((Kind::Video, "mp4".into()))
        );
        assert_eq!(kind_of(b"#!/bin/sh", Some("run.sh")), None);
    }

    #[test]
    fn fields_become_flags() {
        let flags = crate::batch::reconstruct_flags();
        assert_eq!(
            flag("size", "384", &flags).unwrap(),
            Some("--size=384".into())
        );
        assert_eq!(
            flag("max_frames", "4", &flags).unwrap(),
            Some("--max-frames=4".into())
        );
        assert_eq!(
            flag("no-edge-filter", "true", &flags).unwrap(),
            Some("--no-edge-filter".into())
        );
        assert_eq!(flag("no-edge-filter", "false", &flags).unwrap(), None);
        assert!(
            flag("out", "/etc", &flags)
                .unwrap_err()
                .2
                .contains("server")
        );
        for (key, value) in [
            ("masks", "/etc"),
            ("scale_to", "/etc/passwd"),
            ("intrinsics", "/etc/passwd"),
        ] {
            let why = flag(key, value, &flags).unwrap_err().2;
            assert!(why.contains("a file on the server"), "{key}: {why}");
        }
        let why = flag("rerun_connect", "10.0.0.2:9876", &flags)
            .unwrap_err()
            .2;
        assert!(why.contains("connect to another address"), "{why}");
        assert_eq!(
            flag("intrinsics", "500,500,320,240", &flags).unwrap(),
            Some("--intrinsics=500,500,320,240".into())
        );
        assert!(flag("threads", "64", &flags).is_err());
        assert!(
            flag("bogus", "1", &flags)
                .unwrap_err()
                .2
                .contains("unknown")
        );
    }
}
