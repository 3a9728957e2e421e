//! Jobs: a video or a set of images uploaded whole (`POST /v1/reconstructions`, multipart),
//! queued, and reconstructed one at a time by [`reconstruct::run_with`] on a worker instance,
//! the outputs written by the run's own atomic writers into `JOBS_DIR/ID/out/`.
//!
//! `JOBS_DIR/ID/job.json` is the job's record (state, progress, inputs, options), rewritten
//! atomically at each change, so it can be read while the server runs and after it stopped.
//! A job stopped by a shutdown keeps its outputs for its finished frames (state `stopped`).

use std::collections::{BTreeMap, VecDeque};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Instant, SystemTime};

use axum::extract::{Multipart, Path as UrlPath, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use serde_json::json;
use tokio::sync::Notify;

use super::app::{App, error_response, unavailable};
use super::metrics::{Stage, add};
use super::upload::{self, Upload};
use crate::reconstruct::{self, Progress, ReconstructOptions};
use crate::{Error, Result};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    Queued,
    Running,
    Done,
    Failed,
    /// Stopped by a shutdown or a delete: the outputs hold its finished frames.
    Stopped,
    /// Never started: deleted, or the server stopped while it waited.
    Cancelled,
}

impl JobState {
    fn finished(self) -> bool {
        !matches!(self, JobState::Queued | JobState::Running)
    }
}

/// An uploaded file: the client's name is data, recorded here and never part of a path.
#[derive(Clone, Debug, Serialize)]
pub struct InputFile {
    pub client_name: Option<String>,
    /// Its name in the job's input folder, chosen by the server.
    pub stored_as: String,
    pub bytes: u64,
}

/// `job.json`, and the body of `GET /v1/reconstructions/{id}`.
#[derive(Clone, Debug, Serialize)]
pub struct JobRecord {
    pub id: String,
    pub state: JobState,
    pub created_unix: f64,
    pub started_unix: Option<f64>,
    pub finished_unix: Option<f64>,
    /// Frames read so far, of `frames_total` where the input says.
    pub frames_done: usize,
    pub frames_total: Option<usize>,
    /// Frames in the outputs (set when the job ends).
    pub frames_written: Option<usize>,
    pub error: Option<String>,
    pub warnings: Vec<String>,
    pub inputs: Vec<InputFile>,
    /// The job's `reconstruct` options, as flags.
    pub options: Vec<String>,
    /// The names `GET …/files/{name}` serves now.
    pub files: Vec<String>,
}

struct Job {
    record: JobRecord,
    opts: ReconstructOptions,
    stop: Arc<AtomicBool>,
    /// Deleted while running: removed when the run ends.
    remove_when_done: bool,
}

pub struct Jobs {
    dir: PathBuf,
    inner: Mutex<Inner>,
    wake: Notify,
    seq: AtomicU64,
}

#[derive(Default)]
struct Inner {
    jobs: BTreeMap<String, Job>,
    queue: VecDeque<String>,
}

/// The outputs a job serves: name → path under its `out/` folder.
const FILES: [&str; 9] = [
    "points.ply",
    "cameras.json",
    "trajectory.tum",
    "run.json",
    "scene.glb",
    "preview.png",
    "view.html",
    "transforms.json",
    // A server built with the feature rerun (`outputs=…,rrd`).
    "recording.rrd",
];

/// The folder outputs served as one zip each (made when the job ends): name → folders of
/// `out/` it holds, by their paths there.
const ZIPS: [(&str, &[&str]); 2] = [
    ("colmap.zip", &["colmap"]),
    ("depth.zip", &["depth", "conf"]),
];

fn now_unix() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn content_type(name: &str) -> &'static str {
    match name.rsplit('.').next() {
        Some("json") => "application/json",
        Some("tum") => "text/plain; charset=utf-8",
        Some("glb") => "model/gltf-binary",
        Some("png") => "image/png",
        Some("html") => "text/html; charset=utf-8",
        Some("zip") => "application/zip",
        _ => "application/octet-stream",
    }
}

/// Bytes of the files under `dir`.
fn du(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => du(&e.path()),
            Ok(_) => e.metadata().map_or(0, |m| m.len()),
            Err(_) => 0,
        })
        .sum()
}

impl Jobs {
    pub fn open(dir: &Path) -> Result<Jobs> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        Ok(Jobs {
            dir: dir.to_path_buf(),
            inner: Mutex::new(Inner::default()),
            wake: Notify::new(),
            seq: AtomicU64::new(0),
        })
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn bytes_used(&self) -> u64 {
        du(&self.dir)
    }

    /// (queued, running).
    pub fn counts(&self) -> (usize, usize) {
        let inner = self.lock();
        let running = inner
            .jobs
            .values()
            .filter(|j| j.record.state == JobState::Running)
            .count();
        (inner.queue.len(), running)
    }

    /// A fresh id: 16 hex digits no client chooses.
    pub fn new_id(&self) -> String {
        use sha2::Digest;
        let seq = self.seq.fetch_add(1, Ordering::SeqCst);
        let nanos = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let digest = sha2::Sha256::digest(format!("{nanos}:{seq}:{}", std::process::id()));
        digest[..8].iter().map(|b| format!("{b:02x}")).collect()
    }

    pub fn job_dir(&self, id: &str) -> PathBuf {
        self.dir.join(id)
    }

    fn save(&self, record: &JobRecord) {
        let path = self.job_dir(&record.id).join("job.json");
        if let Ok(bytes) = serde_json::to_vec_pretty(record) {
            // The record is a report; a failed rewrite leaves the previous one.
            let _ = crate::fs::atomic::write_bytes(&path, &bytes);
        }
    }

    fn submit(&self, record: JobRecord, opts: ReconstructOptions) {
        self.save(&record);
        let mut inner = self.lock();
        inner.queue.push_back(record.id.clone());
        inner.jobs.insert(
            record.id.clone(),
            Job {
                record,
                opts,
                stop: Arc::new(AtomicBool::new(false)),
                remove_when_done: false,
            },
        );
        drop(inner);
        self.wake.notify_one();
    }

    /// The next queued job, now running.
    fn start_next(&self) -> Option<(String, ReconstructOptions, Arc<AtomicBool>)> {
        let mut inner = self.lock();
        let id = inner.queue.pop_front()?;
        let job = inner.jobs.get_mut(&id)?;
        job.record.state = JobState::Running;
        job.record.started_unix = Some(now_unix());
        let got = (id, job.opts.clone(), job.stop.clone());
        let record = job.record.clone();
        drop(inner);
        self.save(&record);
        Some(got)
    }

    fn update(&self, id: &str, f: impl FnOnce(&mut JobRecord)) {
        let mut inner = self.lock();
        let Some(job) = inner.jobs.get_mut(id) else {
            return;
        };
        f(&mut job.record);
        let record = job.record.clone();
        drop(inner);
        self.save(&record);
    }

    /// The names of the outputs that exist now.
    fn files_of(&self, id: &str) -> Vec<String> {
        let dir = self.job_dir(id);
        let out = dir.join("out");
        let plain = FILES.iter().filter(|f| out.join(f).is_file());
        let zips = ZIPS
            .iter()
            .map(|(z, _)| z)
            .filter(|z| dir.join(z).is_file());
        plain.chain(zips).map(|s| s.to_string()).collect()
    }

    pub fn show(&self, id: &str) -> Option<JobRecord> {
        self.lock().jobs.get(id).map(|j| j.record.clone())
    }

    /// Forgets job `id`: Some(true) if its folder can go now, Some(false) if it runs (it is
    /// stopped, and goes when its run ends), None if there is no such job.
    fn remove(&self, id: &str) -> Option<bool> {
        let mut inner = self.lock();
        let job = inner.jobs.get_mut(id)?;
        if job.record.state == JobState::Running {
            job.stop.store(true, Ordering::SeqCst);
            job.remove_when_done = true;
            return Some(false);
        }
        inner.jobs.remove(id);
        inner.queue.retain(|q| q != id);
        Some(true)
    }

    /// Stops every job: the running one at its next frame, the queued ones before they start.
    pub fn stop_all(&self) {
        let mut inner = self.lock();
        let queued: Vec<String> = inner.queue.drain(..).collect();
        let mut records = Vec::new();
        for job in inner.jobs.values_mut() {
            job.stop.store(true, Ordering::SeqCst);
        }
        for id in queued {
            if let Some(job) = inner.jobs.get_mut(&id) {
                job.record.state = JobState::Cancelled;
                job.record.error = Some("the server stopped before the job started".into());
                job.record.finished_unix = Some(now_unix());
                records.push(job.record.clone());
            }
        }
        drop(inner);
        for r in &records {
            self.save(r);
        }
        self.wake.notify_one();
    }
}

/// The job runner: one job at a time, until the server stops.
pub async fn runner(app: Arc<App>) {
    let Some(_running) = app.drain.enter() else {
        return;
    };
    let stopped = app.drain.stopped();
    tokio::pin!(stopped);
    loop {
        let woken = app.jobs.wake.notified();
        if app.drain.stopping() {
            app.jobs.stop_all();
            return;
        }
        let Some(workers) = app.workers() else {
            tokio::select! {
                () = woken => {}
                () = &mut stopped => {}
                () = tokio::time::sleep(std::time::Duration::from_millis(200)) => {}
            }
            continue;
        };
        let Some((id, opts, stop)) = app.jobs.start_next() else {
            tokio::select! {
                () = woken => {}
                () = &mut stopped => {}
            }
            continue;
        };
        let handle = {
            let (app, id, stop) = (app.clone(), id.clone(), stop.clone());
            let lease = workers.lease();
            tokio::task::spawn_blocking(move || run_job(&app, lease.model(), &id, &opts, &stop))
        };
        tokio::pin!(handle);
        let result = tokio::select! {
            r = &mut handle => r,
            () = &mut stopped => {
                app.jobs.stop_all();
                handle.await
            }
        };
        let outcome = result.unwrap_or_else(|_| Err(Error::Internal("the job panicked".into())));
        finish(&app, &id, outcome);
    }
}

fn finish(app: &App, id: &str, outcome: Result<reconstruct::RunReport>) {
    let m = &app.metrics;
    let files = app.jobs.files_of(id);
    app.jobs.update(id, |r| {
        r.finished_unix = Some(now_unix());
        r.files = files;
        match &outcome {
            Ok(rep) if rep.complete => {
                r.state = JobState::Done;
                r.frames_written = Some(rep.frames_written);
                add(&m.jobs_done, 1);
            }
            Ok(rep) => {
                r.state = JobState::Stopped;
                r.frames_written = Some(rep.frames_written);
                add(&m.jobs_stopped, 1);
            }
            Err(e) => {
                r.state = JobState::Failed;
                r.error = Some(e.chain());
                add(&m.jobs_failed, 1);
            }
        }
    });
    let remove = {
        let mut inner = app.jobs.lock();
        let remove = inner.jobs.get(id).is_some_and(|j| j.remove_when_done);
        if remove {
            inner.jobs.remove(id);
        }
        remove
    };
    if remove {
        let _ = std::fs::remove_dir_all(app.jobs.job_dir(id));
    }
}

struct JobProgress<'a> {
    app: &'a App,
    id: &'a str,
    last: Option<Instant>,
}

impl Progress for JobProgress<'_> {
    fn start(&mut self, total: usize) {
        self.app.jobs.update(self.id, |r| {
            r.frames_total = (total > 0).then_some(total);
        });
    }

    fn frame_done(&mut self, done: usize, total: usize, _elapsed: std::time::Duration) {
        // job.json at most 4 times a second; the state in memory every frame.
        let write = self.last.is_none_or(|t| t.elapsed().as_millis() >= 250);
        let mut inner = self.app.jobs.lock();
        let Some(job) = inner.jobs.get_mut(self.id) else {
            return;
        };
        job.record.frames_done = done;
        job.record.frames_total = (total >= done && total > 0).then_some(total);
        let record = job.record.clone();
        drop(inner);
        if write {
            self.app.jobs.save(&record);
            self.last = Some(Instant::now());
        }
    }

    fn warning(&mut self, message: &str) {
        self.app
            .jobs
            .update(self.id, |r| r.warnings.push(message.to_string()));
    }
}

fn run_job(
    app: &App,
    model: &crate::Model,
    id: &str,
    opts: &ReconstructOptions,
    stop: &AtomicBool,
) -> Result<reconstruct::RunReport> {
    let t = Instant::now();
    let quota = app.settings.limits.max_job_bytes;
    if app.jobs.bytes_used() > quota {
        return Err(Error::Invalid(format!(
            "the jobs folder is over its quota of {quota} bytes (--max-job-bytes): delete \
             finished jobs"
        )));
    }
    let mut progress = JobProgress {
        app,
        id,
        last: None,
    };
    let report = reconstruct::run_with(model, opts, stop, &mut progress)?;
    let dir = app.jobs.job_dir(id);
    for (name, folders) in ZIPS {
        let roots: Vec<PathBuf> = folders.iter().map(|f| opts.out.join(f)).collect();
        if roots.iter().any(|r| r.is_dir()) {
            zip_folders(&opts.out, &roots, &dir.join(name))?;
        }
    }
    app.metrics.observe(Stage::Job, t.elapsed().as_secs_f64());
    Ok(report)
}

/// Every file under `roots` into the zip `target` (written atomically), named by its path
/// under `base`, in sorted order.
fn zip_folders(base: &Path, roots: &[PathBuf], target: &Path) -> Result<()> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, out);
            } else if !e.file_name().to_string_lossy().starts_with('.') {
                out.push(p);
            }
        }
    }
    let mut files = Vec::new();
    for r in roots {
        walk(r, &mut files);
    }
    files.sort();
    crate::fs::atomic::write_with(target, |w| {
        let mut z = zip::ZipWriter::new(w);
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated);
        for f in &files {
            let name = f
                .strip_prefix(base)
                .unwrap_or(f)
                .to_string_lossy()
                .replace('\\', "/");
            z.start_file(name, opts).map_err(std::io::Error::other)?;
            z.write_all(&std::fs::read(f)?)?;
        }
        z.finish().map_err(std::io::Error::other)?;
        Ok(())
    })
}

/// `POST /v1/reconstructions`.
pub async fn create(State(app): State<Arc<App>>, multipart: Multipart) -> Response {
    let m = &app.metrics;
    if app.drain.stopping() {
        add(&m.jobs_refused, 1);
        return unavailable("the server is shutting down");
    }
    if app.workers().is_none() {
        add(&m.jobs_refused, 1);
        return unavailable("the models are still opening: try again (see /readyz)");
    }
    let limits = &app.settings.limits;
    if app.jobs.counts().0 >= limits.max_queued_jobs {
        add(&m.jobs_refused, 1);
        return unavailable(&format!(
            "{} jobs are waiting (--max-queued-jobs): try again later",
            limits.max_queued_jobs
        ));
    }
    let id = app.jobs.new_id();
    let dir = app.jobs.job_dir(&id);
    let upload = upload::receive(&app, multipart, &dir).await;
    let Upload {
        input,
        files,
        options,
    } = match upload {
        Ok(u) => u,
        Err((status, code, message)) => {
            let _ = std::fs::remove_dir_all(&dir);
            add(&m.jobs_refused, 1);
            return error_response(status, code, &message);
        }
    };
    let out = dir.join("out");
    let parsed = crate::batch::sequence_options(
        &input.to_string_lossy(),
        &app.settings.models,
        &out,
        &app.settings.reconstruct_args,
        &options,
    );
    let opts = match parsed {
        Ok(o) => o,
        Err(why) => {
            let _ = std::fs::remove_dir_all(&dir);
            add(&m.jobs_refused, 1);
            return error_response(StatusCode::BAD_REQUEST, "bad_option", &why);
        }
    };
    let record = JobRecord {
        id: id.clone(),
        state: JobState::Queued,
        created_unix: now_unix(),
        started_unix: None,
        finished_unix: None,
        frames_done: 0,
        frames_total: None,
        frames_written: None,
        error: None,
        warnings: Vec::new(),
        inputs: files,
        options,
        files: Vec::new(),
    };
    app.jobs.submit(record, opts);
    add(&m.jobs_submitted, 1);
    let body = json!({"id": id, "state": "queued", "href": format!("/v1/reconstructions/{id}")});
    (
        StatusCode::ACCEPTED,
        [
            (header::CONTENT_TYPE, "application/json".to_string()),
            (header::LOCATION, format!("/v1/reconstructions/{id}")),
        ],
        body.to_string(),
    )
        .into_response()
}

fn no_job(id: &str) -> Response {
    error_response(
        StatusCode::NOT_FOUND,
        "not_found",
        &format!("no job {id:?} on this server"),
    )
}

/// `GET /v1/reconstructions/{id}`.
pub async fn show(State(app): State<Arc<App>>, UrlPath(id): UrlPath<String>) -> Response {
    let Some(mut record) = app.jobs.show(&id) else {
        return no_job(&id);
    };
    if !record.state.finished() {
        record.files = app.jobs.files_of(&id);
    }
    let body = serde_json::to_string(&record).unwrap_or_default();
    ([(header::CONTENT_TYPE, "application/json")], body).into_response()
}

/// `GET /v1/reconstructions/{id}/files/{name}`: only the names of [`FILES`] and [`ZIPS`];
/// the path is built from the table, never from the request.
pub async fn file(
    State(app): State<Arc<App>>,
    UrlPath((id, name)): UrlPath<(String, String)>,
) -> Response {
    if app.jobs.show(&id).is_none() {
        return no_job(&id);
    }
    let dir = app.jobs.job_dir(&id);
    let path = if let Some(f) = FILES.iter().find(|f| **f == name) {
        dir.join("out").join(f)
    } else if let Some((z, _)) = ZIPS.iter().find(|(z, _)| *z == name) {
        dir.join(z)
    } else {
        let known: Vec<&str> = FILES.iter().copied().chain(ZIPS.map(|(z, _)| z)).collect();
        return error_response(
            StatusCode::NOT_FOUND,
            "no_such_file",
            &format!(
                "{name:?} is not an output name; the names are {}",
                known.join(", ")
            ),
        );
    };
    let read = tokio::task::spawn_blocking(move || std::fs::read(&path)).await;
    match read {
        Ok(Ok(bytes)) => ([(header::CONTENT_TYPE, content_type(&name))], bytes).into_response(),
        _ => error_response(
            StatusCode::NOT_FOUND,
            "not_written",
            &format!("job {id} has no {name} (not selected, or not written yet)"),
        ),
    }
}

/// `DELETE /v1/reconstructions/{id}`: a queued or finished job goes at once (204); a running
/// one is stopped and goes when its run ends (202).
pub async fn delete(State(app): State<Arc<App>>, UrlPath(id): UrlPath<String>) -> Response {
    match app.jobs.remove(&id) {
        None => no_job(&id),
        Some(false) => StatusCode::ACCEPTED.into_response(),
        Some(true) => {
            let dir = app.jobs.job_dir(&id);
            let _ = tokio::task::spawn_blocking(move || std::fs::remove_dir_all(dir)).await;
            StatusCode::NO_CONTENT.into_response()
        }
    }
}
