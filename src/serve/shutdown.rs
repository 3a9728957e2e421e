//! Stopping: SIGTERM or Ctrl-C ends the accepting of connections, tells every live session and
//! the job runner to finish (the windows running go on, every job writes its outputs for its
//! finished frames), and [`Drain::idle`] resolves once the last of them is done.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use tokio::sync::{Notify, watch};

/// Resolves at the first SIGTERM or SIGINT.
pub async fn signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = ctrl_c => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = ctrl_c.await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}

/// The stop request, and the count of sessions and jobs still running.
pub struct Drain {
    stop: watch::Sender<bool>,
    active: AtomicUsize,
    idle: Notify,
}

impl Default for Drain {
    fn default() -> Drain {
        Drain {
            stop: watch::Sender::new(false),
            active: AtomicUsize::new(0),
            idle: Notify::new(),
        }
    }
}

impl Drain {
    pub fn stop(&self) {
        self.stop.send_replace(true);
    }

    pub fn stopping(&self) -> bool {
        *self.stop.borrow()
    }

    /// Resolves once [`Drain::stop`] was called (at once if it was).
    pub async fn stopped(&self) {
        let mut rx = self.stop.subscribe();
        let _ = rx.wait_for(|s| *s).await;
    }

    /// Counts one more running thing until the guard drops; None once stopping.
    pub fn enter(self: &Arc<Self>) -> Option<Running> {
        if self.stopping() {
            return None;
        }
        self.active.fetch_add(1, Ordering::SeqCst);
        Some(Running {
            drain: self.clone(),
        })
    }

    /// Resolves when nothing counted runs any more.
    pub async fn idle(&self) {
        loop {
            let woken = self.idle.notified();
            if self.active.load(Ordering::SeqCst) == 0 {
                return;
            }
            woken.await;
        }
    }
}

pub struct Running {
    drain: Arc<Drain>,
}

impl Drop for Running {
    fn drop(&mut self) {
        if self.drain.active.fetch_sub(1, Ordering::SeqCst) == 1 {
            self.drain.idle.notify_waiters();
        }
    }
}
