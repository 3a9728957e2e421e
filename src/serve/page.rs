//! The live page, `GET /`: the browser side of a live session in one page of this server
//! (`viewer/live.html`, this project's own). It streams the webcam (JPEG at the rate the user
//! picks, `?live=1`) or a video file (every frame in order, under backpressure) to
//! `/v1/stream`, and draws each frame as it becomes final: its points, its camera, the path,
//! with the frames final, dropped and the latency per frame. `wint3r reconstruct --live-view`
//! serves the same page read-only ([`super::watch`]), fed from the run.
//!
//! three.js and OrbitControls are the vendored files of `viewer/` (the same as view.html's),
//! compiled in and served by the same server under `/live/`: the page reaches no other host.
//! With `--token`, the page's own address carries it (`/?access_token=…`) and the page passes
//! it on to its scripts and its WebSocket.

use axum::Router;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::routing::get;

use crate::writers::html::{ORBIT_CONTROLS, THREE};

const TEMPLATE: &str = include_str!("../../viewer/live.html");

/// Who feeds the page.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// `wint3r serve`: the page sends frames of its own session.
    Stream,
    /// `wint3r reconstruct --live-view`: the page only watches the run (`/v1/watch`).
    Watch,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Stream => "stream",
            Mode::Watch => "watch",
        }
    }
}

/// The page for `mode`.
pub fn html(mode: Mode) -> String {
    TEMPLATE.replacen("{{MODE}}", mode.name(), 1)
}

/// `/` and the page's scripts.
pub fn routes<S: Clone + Send + Sync + 'static>(mode: Mode) -> Router<S> {
    Router::new()
        .route(
            "/",
            get(move || async move { text(html(mode), "text/html; charset=utf-8") }),
        )
        .route(
            "/live/three.module.min.js",
            get(|| async { text(THREE, "text/javascript; charset=utf-8") }),
        )
        .route(
            "/live/OrbitControls.js",
            get(|| async { text(ORBIT_CONTROLS, "text/javascript; charset=utf-8") }),
        )
}

fn text(body: impl IntoResponse, kind: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, kind),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_page_names_its_mode_and_only_this_server_s_scripts() {
        assert_eq!(TEMPLATE.matches("{{MODE}}").count(), 1);
        let page = html(Mode::Watch);
        assert!(page.contains("data-mode=\"watch\""));
        assert!(!page.contains("{{"));
        // Nothing from another host: every URL the page names is a path of this server.
        for scheme in ["http://", "https://", "//cdn", "//unpkg"] {
            assert!(!page.contains(scheme), "{scheme}");
        }
        assert!(page.contains("'/live/three.module.min.js'"));
        assert!(page.contains("'/live/OrbitControls.js'"));
    }
}
