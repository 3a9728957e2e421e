//! The service's shared state ([`App`]), its routes, the bearer-token check in front of every
//! one of them, and the plain endpoints: `/healthz`, `/readyz`, `/metrics`; `/` is the live
//! page (`page`).

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use axum::Router;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use serde_json::json;

use super::jobs::{self, Jobs};
use super::limits::{Limits, RETRY_AFTER_SECONDS};
use super::live;
use super::metrics::{Gauges, Metrics, add};
use super::page;
use super::shutdown::Drain;
use super::workers::Workers;
use crate::reconstruct::ReconstructOptions;

/// What the service was started with.
pub struct Settings {
    pub models: PathBuf,
    pub limits: Limits,
    pub token: Option<String>,
    /// A live session's run: `reconstruct`'s options given to `serve`, no outputs.
    pub session: ReconstructOptions,
    /// `reconstruct`'s options given to `serve`, under each job's own.
    pub reconstruct_args: Vec<std::ffi::OsString>,
}

pub struct App {
    pub settings: Settings,
    pub metrics: Metrics,
    pub drain: Arc<Drain>,
    pub jobs: Jobs,
    workers: OnceLock<Arc<Workers>>,
    /// Open sessions: the depth of each one's queue.
    sessions: Mutex<HashMap<u64, Box<dyn Fn() -> usize + Send>>>,
    admitted: AtomicUsize,
    next_session: AtomicU64,
}

/// A live session's place under `--max-sessions`, held until dropped.
pub struct SessionSlot {
    app: Arc<App>,
}

impl Drop for SessionSlot {
    fn drop(&mut self) {
        self.app.admitted.fetch_sub(1, Ordering::SeqCst);
    }
}

impl App {
    pub fn new(settings: Settings, jobs: Jobs) -> App {
        App {
            settings,
            metrics: Metrics::default(),
            drain: Arc::new(Drain::default()),
            jobs,
            workers: OnceLock::new(),
            sessions: Mutex::new(HashMap::new()),
            admitted: AtomicUsize::new(0),
            next_session: AtomicU64::new(1),
        }
    }

    /// The model instances, once open.
    pub fn workers(&self) -> Option<Arc<Workers>> {
        self.workers.get().cloned()
    }

    pub fn set_workers(&self, w: Workers) {
        let _ = self.workers.set(Arc::new(w));
    }

    pub fn admit_session(self: &Arc<Self>) -> Option<SessionSlot> {
        let max = self.settings.limits.max_sessions;
        self.admitted
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| {
                (n < max).then_some(n + 1)
            })
            .ok()
            .map(|_| SessionSlot { app: self.clone() })
    }

    pub fn next_session_id(&self) -> u64 {
        self.next_session.fetch_add(1, Ordering::SeqCst)
    }

    pub fn register_session(&self, id: u64, depth: Box<dyn Fn() -> usize + Send>) {
        self.lock_sessions().insert(id, depth);
    }

    pub fn unregister_session(&self, id: u64) {
        self.lock_sessions().remove(&id);
    }

    fn lock_sessions(
        &self,
    ) -> std::sync::MutexGuard<'_, HashMap<u64, Box<dyn Fn() -> usize + Send>>> {
        self.sessions.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Session `id`'s run options: no outputs, a scratch folder of its own.
    pub fn session_options(&self, id: u64) -> ReconstructOptions {
        let mut o = self.settings.session.clone();
        o.out = super::scratch::session_dir(&std::env::temp_dir(), id);
        o.input = format!("live session {id}").into();
        o
    }

    fn gauges(&self) -> Gauges {
        let sessions = self.lock_sessions();
        let (jobs_queued, jobs_running) = self.jobs.counts();
        Gauges {
            ready: self.workers.get().is_some(),
            workers: self.workers.get().map_or(0, |w| w.len()),
            // Admitted ones: the count --max-sessions caps, held until a session is all gone.
            sessions_active: self.admitted.load(Ordering::SeqCst),
            session_queue_frames: sessions.values().map(|d| d()).sum(),
            jobs_queued,
            jobs_running,
            job_bytes: self.jobs.bytes_used(),
        }
    }
}

/// A JSON error body: `{"error": {"code": …, "message": …}}`.
pub fn error_response(status: StatusCode, code: &str, message: &str) -> Response {
    let body = json!({"error": {"code": code, "message": message}});
    (
        status,
        [(header::CONTENT_TYPE, "application/json")],
        body.to_string(),
    )
        .into_response()
}

/// 503 with `Retry-After`.
pub fn unavailable(message: &str) -> Response {
    let mut r = error_response(StatusCode::SERVICE_UNAVAILABLE, "unavailable", message);
    r.headers_mut()
        .insert(header::RETRY_AFTER, HeaderValue::from(RETRY_AFTER_SECONDS));
    r
}

pub fn router(app: Arc<App>) -> Router {
    // The upload's own count gives the clear 413; this only keeps multipart's framing in.
    let body_limit = usize::try_from(app.settings.limits.max_upload_bytes)
        .unwrap_or(usize::MAX)
        .saturating_add(1 << 20);
    Router::new()
        .merge(page::routes(page::Mode::Stream))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/v1/stream", get(live::stream))
        .route("/v1/reconstructions", axum::routing::post(jobs::create))
        .route(
            "/v1/reconstructions/{id}",
            get(jobs::show).delete(jobs::delete),
        )
        .route("/v1/reconstructions/{id}/files/{name}", get(jobs::file))
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(middleware::from_fn_with_state(app.clone(), auth))
        .with_state(app)
}

/// Equal strings, in a time that does not depend on where they differ.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

/// With `--token`, every request carries `Authorization: Bearer TOKEN` (or, where a browser
/// cannot set headers on a WebSocket, `?access_token=TOKEN`, RFC 6750 §2.3).
async fn auth(State(app): State<Arc<App>>, req: Request, next: Next) -> Response {
    let Some(token) = &app.settings.token else {
        return next.run(req).await;
    };
    let header = req
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    let query = req
        .uri()
        .query()
        .and_then(|q| q.split('&').find_map(|kv| kv.strip_prefix("access_token=")));
    let ok = header
        .into_iter()
        .chain(query)
        .any(|t| same(t.as_bytes(), token.as_bytes()));
    if ok {
        return next.run(req).await;
    }
    add(&app.metrics.unauthorized, 1);
    let mut r = error_response(
        StatusCode::UNAUTHORIZED,
        "unauthorized",
        "this server needs `Authorization: Bearer TOKEN` (its --token)",
    );
    r.headers_mut()
        .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    r
}

async fn healthz() -> Response {
    (StatusCode::OK, "ok\n").into_response()
}

async fn readyz(State(app): State<Arc<App>>) -> Response {
    if app.drain.stopping() {
        return unavailable("shutting down");
    }
    match app.workers() {
        Some(w) => (
            StatusCode::OK,
            format!("ready: {} model instances\n", w.len()),
        )
            .into_response(),
        None => unavailable("the models are still opening"),
    }
}

async fn metrics(State(app): State<Arc<App>>) -> Response {
    let text = app.metrics.render(&app.gauges());
    (
        StatusCode::OK,
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        text,
    )
        .into_response()
}
