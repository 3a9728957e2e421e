//! `wint3r serve`: the models opened once and kept warm behind HTTP and WebSocket (axum on
//! tokio). Live sessions stream frames in and provisional poses and final frames out (`live`);
//! jobs take a whole upload and leave the outputs of `wint3r reconstruct` (`jobs`); `/healthz`,
//! `/readyz` and `/metrics` are for the orchestrator (`app`, `metrics`). What a client may ask
//! is bounded (`limits`); SIGTERM drains (`shutdown`). The service is a caller of the library's
//! run, [`crate::reconstruct`], never a second copy of the pipeline.
//!
//! Threads: the async runtime only moves bytes; each live session's windows and each job run
//! on a blocking thread, on one model instance (`workers`) for all its windows.

mod app;
mod jobs;
mod limits;
mod live;
mod metrics;
mod page;
pub mod points;
mod queue;
mod scratch;
mod shutdown;
mod upload;
mod watch;
mod workers;

use std::ffi::OsString;
use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

pub use limits::Limits;
pub use live::DEFAULT_POINTS;
pub use shutdown::signal;
pub use watch::LiveView;

use crate::{Error, ModelOptions, Result};

#[derive(Clone, Debug)]
pub struct ServeOptions {
    pub models: PathBuf,
    pub addr: SocketAddr,
    /// Bearer token every request must carry; required for an address beyond loopback.
    pub token: Option<String>,
    /// Model instances (each session and job runs on one).
    pub workers: usize,
    /// How each instance opens (its `intra_threads` are per instance).
    pub model: ModelOptions,
    /// Where jobs keep their uploads and outputs.
    pub jobs_dir: PathBuf,
    pub limits: Limits,
    /// `reconstruct`'s options for every session and job (a job's fields override them).
    pub reconstruct_args: Vec<OsString>,
    /// How long a shutdown waits for sessions and jobs to finish before it exits anyway.
    pub shutdown_grace: Duration,
}

impl ServeOptions {
    /// Refuses what would expose the models to anyone: a non-loopback address without a token.
    pub fn check(&self) -> Result<()> {
        if !self.addr.ip().is_loopback() && self.token.as_deref().is_none_or(str::is_empty) {
            return Err(Error::Invalid(format!(
                "--addr {}: a server reachable from other machines needs --token (every \
                 request then carries `Authorization: Bearer TOKEN`)",
                self.addr
            )));
        }
        if self.workers == 0 {
            return Err(Error::Invalid("--workers must be at least 1".into()));
        }
        Ok(())
    }
}

/// Model instances and threads each for `cores` CPUs: an instance per 4 cores (windows of
/// different sessions then run side by side), the cores shared out among them.
pub fn default_workers(cores: usize) -> (usize, usize) {
    let workers = (cores / 4).max(1);
    (workers, (cores / workers).max(1))
}

/// Serves until `stop` resolves (or the models fail to open), then drains: no new connection,
/// every session's queued frames finished and sent, every job's outputs written for its
/// finished frames. `listening` is told the bound address (port 0 picks one).
pub async fn serve<F, L>(opts: ServeOptions, stop: F, listening: L) -> Result<()>
where
    F: Future<Output = ()> + Send + 'static,
    L: FnOnce(SocketAddr),
{
    opts.check()?;
    let common = &opts.reconstruct_args;
    let session =
        crate::batch::sequence_options("live", &opts.models, &std::env::temp_dir(), common, &[])
            .map_err(|why| Error::Invalid(format!("serve: the reconstruct options: {why}")))?;
    let mut session = session;
    if session.live_view.is_some() {
        return Err(Error::Invalid(
            "serve: --live-view is for `wint3r reconstruct`; the server's own live page is at `/`"
                .into(),
        ));
    }
    session.outputs = crate::writers::OutputSelection::none();
    session.emit_jsonl = false;
    let settings = app::Settings {
        models: opts.models.clone(),
        limits: opts.limits.clone(),
        token: opts.token.clone(),
        session,
        reconstruct_args: common.clone(),
    };
    let jobs = jobs::Jobs::open(&opts.jobs_dir)?;
    scratch::sweep_dead(&std::env::temp_dir());
    let app = Arc::new(app::App::new(settings, jobs));
    let listener = tokio::net::TcpListener::bind(opts.addr)
        .await
        .map_err(|e| Error::io(format!("--addr {}", opts.addr), e))?;
    let addr = listener
        .local_addr()
        .map_err(|e| Error::io(format!("--addr {}", opts.addr), e))?;
    listening(addr);

    let (failed_tx, failed_rx) = tokio::sync::oneshot::channel::<Error>();
    let opener = {
        let (app, opts) = (app.clone(), opts.clone());
        tokio::task::spawn_blocking(move || {
            match workers::Workers::open(&opts.models, &opts.model, opts.workers) {
                Ok((w, notes)) => {
                    for n in notes {
                        eprintln!("warning: {n}");
                    }
                    app.set_workers(w);
                }
                Err(e) => {
                    let _ = failed_tx.send(e);
                }
            }
        })
    };
    let runner = tokio::spawn(jobs::runner(app.clone()));
    let (fatal_tx, mut fatal_rx) = tokio::sync::oneshot::channel::<Error>();
    let drain = app.drain.clone();
    let until = async move {
        tokio::select! {
            () = stop => {}
            Ok(e) = failed_rx => {
                let _ = fatal_tx.send(e);
            }
        }
        drain.stop();
    };
    let served = axum::serve(listener, app::router(app.clone()))
        .with_graceful_shutdown(until)
        .await
        .map_err(|e| Error::io(format!("serving {addr}"), e));
    app.drain.stop();
    let drained = tokio::time::timeout(opts.shutdown_grace, async {
        app.drain.idle().await;
        let _ = runner.await;
    })
    .await;
    if drained.is_err() {
        eprintln!(
            "warning: sessions or jobs still running after {} s: exiting without them",
            opts.shutdown_grace.as_secs_f64()
        );
    }
    let _ = opener.await;
    if let Ok(e) = fatal_rx.try_recv() {
        return Err(e);
    }
    served
}

/// [`serve`] on a runtime of its own, stopped by SIGTERM or Ctrl-C: `wint3r serve`.
pub fn run(opts: ServeOptions, listening: impl FnOnce(SocketAddr)) -> Result<()> {
    opts.check()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("wint3r-serve")
        .enable_all()
        .build()
        .map_err(|e| Error::io("the async runtime", e))?;
    rt.block_on(serve(opts, signal(), listening))
}
