//! `wint3r serve`'s limits on jobs and its shutdown with live sessions open, against a real
//! server on 127.0.0.1 (a port the OS picks): the jobs' disk quota refuses an upload past it
//! with 507 and fails a job that starts over it; `--max-queued-jobs` answers 503 with
//! `Retry-After`; SIGTERM tells a live session, finishes its queued frames, sends them and the
//! end, and closes with 1001. Every wait is bounded.

use std::path::Path;
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use tokio_tungstenite::tungstenite::Message;
use wint3r::serve::Limits;

use crate::common;
use crate::serve::{
    ChildServer, SESSION_DEADLINE, TestServer, delete_job, http, long_video, multipart,
    pose_fields, post_job, reference, room_files, runtime, wait_job,
};

fn sample_jpegs(n: usize) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<_> = std::fs::read_dir(common::repo().join("samples/scene"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .collect();
    files.sort();
    assert!(files.len() >= n, "samples/scene has {} frames", files.len());
    files
        .iter()
        .take(n)
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(p).unwrap())
        })
        .collect()
}

fn upload(server: &TestServer, fields: &[(&str, &str)], files: &[(String, Vec<u8>)]) -> Value {
    let files: Vec<(&str, &[u8])> = files
        .iter()
        .map(|(n, b)| (n.as_str(), b.as_slice()))
        .collect();
    let r = post_job(server.addr, &multipart(fields, &files), &[]);
    let mut v = r.json();
    v["status"] = r.status.into();
    v
}

/// Job folders left in the jobs directory (the server keeps nothing else there but dot files).
fn job_folders(jobs: &Path) -> usize {
    std::fs::read_dir(jobs).map_or(0, |d| {
        d.flatten()
            .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
            .count()
    })
}

#[test]
fn the_jobs_disk_quota_refuses_uploads_past_it_with_507_and_fails_a_job_that_starts_over_it() {
    let quota = 1_000_000u64;
    let limits = Limits {
        max_job_bytes: quota,
        ..Limits::default()
    };
    // Without the edge filter the tiny model's cloud keeps every pixel: a job's outputs are
    // megabytes, well past the quota, while its upload is well inside it.
    let server = TestServer::start_with(limits, None, &["--no-edge-filter"]);

    // An upload larger than the quota: refused while it arrives, nothing kept.
    let room: Vec<(String, Vec<u8>)> = room_files()
        .iter()
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(p).unwrap())
        })
        .collect();
    let total: usize = room.iter().map(|(_, b)| b.len()).sum();
    assert!(total as u64 > quota, "the room's frames are {total} bytes");
    let v = upload(&server, &[], &room);
    assert_eq!(v["status"], 507, "{v}");
    assert_eq!(v["error"]["code"], "quota", "{v}");
    let message = v["error"]["message"].as_str().unwrap();
    assert!(message.contains("--max-job-bytes"), "{message}");
    assert_eq!(
        job_folders(&server.jobs),
        0,
        "the refused upload left a folder"
    );
    assert_eq!(server.metric("wint3r_jobs_refused_total"), 1.0);
    server.healthy();

    // Two uploads inside the quota, the second sent while the first runs: both are taken.
    let first = upload(&server, &[("outputs", "ply,cameras")], &sample_jpegs(6));
    assert_eq!(first["status"], 202, "{first}");
    let second = upload(&server, &[("outputs", "ply,cameras")], &sample_jpegs(1));
    assert_eq!(second["status"], 202, "{second}");
    let done = wait_job(server.addr, first["id"].as_str().unwrap());
    assert_eq!(done["state"], "done", "{done}");
    let used = server.metric("wint3r_job_bytes");
    assert!(
        used > quota as f64,
        "the first job's folder is {used} bytes"
    );

    // The second starts with the folder over its quota: it fails, saying why.
    let failed = wait_job(server.addr, second["id"].as_str().unwrap());
    assert_eq!(failed["state"], "failed", "{failed}");
    let why = failed["error"].to_string();
    assert!(
        why.contains("quota") && why.contains("--max-job-bytes"),
        "{why}"
    );

    // And now even a small upload has no room.
    let third = upload(&server, &[], &sample_jpegs(1));
    assert_eq!(third["status"], 507, "{third}");
    server.healthy();

    // Deleting the finished job gives the room back.
    let id = first["id"].as_str().unwrap();
    assert_eq!(delete_job(server.addr, id).status, 204);
    let fourth = upload(&server, &[("outputs", "cameras")], &sample_jpegs(1));
    assert_eq!(fourth["status"], 202, "{fourth}");
    assert_eq!(
        wait_job(server.addr, fourth["id"].as_str().unwrap())["state"],
        "done"
    );
}

#[test]
fn jobs_past_max_queued_jobs_are_refused_with_503_and_retry_after() {
    let dir = tempfile::tempdir().unwrap();
    let video = std::fs::read(long_video(dir.path())).unwrap();
    let limits = Limits {
        max_queued_jobs: 1,
        ..Limits::default()
    };
    let server = TestServer::start(limits, None);
    let long = [("long.mkv".to_string(), video)];
    let fields = [("every", "1"), ("size", "160"), ("outputs", "cameras")];

    let running = upload(&server, &fields, &long);
    assert_eq!(running["status"], 202, "{running}");
    let running = running["id"].as_str().unwrap().to_string();
    let t = Instant::now();
    loop {
        let v = http(
            server.addr,
            "GET",
            &format!("/v1/reconstructions/{running}"),
            &[],
            &[],
        )
        .json();
        match v["state"].as_str() {
            Some("running") => break,
            Some("queued") => {}
            _ => panic!("{v}: the long job ended before the test could queue behind it"),
        }
        assert!(t.elapsed() < Duration::from_secs(120), "not running: {v}");
        std::thread::sleep(Duration::from_millis(20));
    }
    // One waits (the cap), the next is refused.
    let queued = upload(&server, &fields, &long);
    assert_eq!(queued["status"], 202, "{queued}");
    let files: Vec<(&str, &[u8])> = long.iter().map(|(n, b)| (n.as_str(), &b[..])).collect();
    let r = post_job(server.addr, &multipart(&fields, &files), &[]);
    assert_eq!(r.status, 503, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.header("Retry-After"), Some("5"));
    let v = r.json();
    assert_eq!(v["error"]["code"], "unavailable", "{v}");
    let message = v["error"]["message"].as_str().unwrap();
    assert!(message.contains("--max-queued-jobs"), "{message}");
    assert_eq!(server.metric("wint3r_jobs_queued"), 1.0);
    assert_eq!(server.metric("wint3r_jobs_refused_total"), 1.0);
    assert_eq!(
        job_folders(&server.jobs),
        2,
        "the refused upload left a folder"
    );
    server.healthy();

    // Both stopped and removed: the server is as before.
    for id in [queued["id"].as_str().unwrap(), running.as_str()] {
        let r = delete_job(server.addr, id);
        assert!(matches!(r.status, 202 | 204), "DELETE {id}: {}", r.status);
    }
    let t = Instant::now();
    while job_folders(&server.jobs) > 0 {
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "the jobs are not removed"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(server.metric("wint3r_jobs_queued"), 0.0);
    server.healthy();
}

/// `wint3r_frames_received_total` of the server at `addr`.
fn received(addr: std::net::SocketAddr) -> f64 {
    let text = String::from_utf8(http(addr, "GET", "/metrics", &[], &[]).body).unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix("wint3r_frames_received_total "))
        .expect("wint3r_frames_received_total in /metrics")
        .parse()
        .unwrap()
}

/// What a client saw of a session the server shut down.
#[derive(Default)]
struct Seen {
    frames: Vec<Value>,
    shutdown: bool,
    end: Option<Value>,
    close: Option<u16>,
    after_end_refusals: usize,
}

#[test]
fn sigterm_finishes_a_live_sessions_queued_frames_sends_them_and_closes_with_1001() {
    let dir = tempfile::tempdir().unwrap();
    let mut server = ChildServer::spawn(&dir.path().join("jobs"), &["--size", "256"]);
    let url = format!("ws://{}/v1/stream?points=0", server.addr);
    // The room there and back: 16 frames, more than the queue and the first windows hold,
    // so that at the signal some wait in the queue and one may wait for room in it.
    let mut files = room_files();
    files.extend(room_files().into_iter().rev());
    let total = files.len();
    let frames: Vec<Vec<u8>> = files.iter().map(|p| std::fs::read(p).unwrap()).collect();
    let (pid, addr) = (server.pid(), server.addr);

    let seen = runtime().block_on(async {
        tokio::time::timeout(SESSION_DEADLINE, async {
            let (ws, _) = tokio_tungstenite::connect_async(url.as_str())
                .await
                .expect("connect");
            let (mut tx, mut rx) = ws.split();
            // A recording (backpressure): every frame, and no end; the signal ends it.
            let sender = tokio::spawn(async move {
                for f in frames {
                    if tx.send(Message::Binary(f.into())).await.is_err() {
                        break;
                    }
                }
                tx
            });
            let mut seen = Seen::default();
            let mut signalled = false;
            while let Some(msg) = rx.next().await {
                match msg {
                    Ok(Message::Text(t)) => {
                        let v: Value = serde_json::from_str(&t).unwrap();
                        match v["type"].as_str() {
                            Some("frame") if v["final"] == true => seen.frames.push(v),
                            Some("shutdown") => seen.shutdown = true,
                            Some("end") => seen.end = Some(v),
                            Some("error") if v["code"] == "frame_after_end" => {
                                seen.after_end_refusals += 1
                            }
                            Some("error") => panic!("{v}"),
                            _ => {}
                        }
                    }
                    Ok(Message::Close(c)) => {
                        seen.close = c.map(|c| u16::from(c.code));
                        break;
                    }
                    Ok(_) => {}
                    Err(e) => panic!("the connection failed: {e}"),
                }
                // The first window has run: once the server has read every frame (some wait
                // in the queue, one may wait for room in it), stop it.
                if !signalled && !seen.frames.is_empty() {
                    signalled = true;
                    tokio::task::spawn_blocking(move || {
                        let t = Instant::now();
                        while received(addr) < total as f64 {
                            assert!(t.elapsed() < Duration::from_secs(120), "frames not read");
                            std::thread::sleep(Duration::from_millis(5));
                        }
                        unsafe { libc::kill(pid, libc::SIGTERM) };
                    });
                }
            }
            drop(sender.await);
            seen
        })
        .await
        .expect("the session ends in time")
    });
    let (status, err) = server.wait();
    assert!(status.success(), "{status:?}\n{err}");

    assert!(seen.shutdown, "no shutdown message");
    assert_eq!(seen.close, Some(1001), "close code");
    let end = seen.end.expect("an end message");
    let n = end["frames"].as_u64().unwrap() as usize;
    // Every frame was read before the signal: all of them are finished.
    assert_eq!(n, total, "{end}");
    assert_eq!(seen.frames.len(), n, "{end}: every frame counted was sent");
    let indices: Vec<u64> = seen
        .frames
        .iter()
        .map(|f| f["index"].as_u64().unwrap())
        .collect();
    assert_eq!(indices, (0..n as u64).collect::<Vec<_>>());
    assert_eq!(seen.after_end_refusals, 0);

    // The frames it finished are those reconstruct gives on the same frames, bit for bit.
    let input = dir.path().join("first");
    std::fs::create_dir_all(&input).unwrap();
    for (i, p) in files.iter().enumerate() {
        std::fs::copy(p, input.join(format!("{i:02}.png"))).unwrap();
    }
    let want = reference(&input, &["--size", "256"]);
    let got: Vec<Value> = seen.frames.iter().map(pose_fields).collect();
    assert_eq!(
        got, want,
        "poses after SIGTERM differ from reconstruct on the same frames"
    );
}
