//! `/metrics` in the Prometheus text format (version 0.0.4): counters of sessions, jobs and
//! frames, per-stage seconds as histograms, and the gauges (active sessions, queue depths)
//! read from the service's state when scraped. Written by hand: a dozen series need no crate.

use std::fmt::Write;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// Upper bounds of the seconds histograms: from a small frame's decode to a long job.
const BUCKETS: [f64; 14] = [
    0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0,
];

/// Where a live frame's time goes, and a job's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// The message's bytes to RGB pixels (on the session's worker thread).
    Decode,
    /// From the frame's arrival to its worker taking it.
    Queue,
    /// The worker's time on one frame: preprocess, its window when it completes one, writes.
    Step,
    /// From the frame's arrival to its final result sent (a window after it, at most).
    Final,
    /// A job, from its start to its outputs written.
    Job,
}

impl Stage {
    const ALL: [Stage; 5] = [
        Stage::Decode,
        Stage::Queue,
        Stage::Step,
        Stage::Final,
        Stage::Job,
    ];

    fn name(self) -> &'static str {
        match self {
            Stage::Decode => "decode",
            Stage::Queue => "queue",
            Stage::Step => "step",
            Stage::Final => "final",
            Stage::Job => "job",
        }
    }
}

#[derive(Default)]
struct Histogram {
    counts: [u64; BUCKETS.len()],
    count: u64,
    sum: f64,
}

/// Counters only go up; the histograms share one lock (an observation is a few adds).
#[derive(Default)]
pub struct Metrics {
    pub sessions_started: AtomicU64,
    pub sessions_refused: AtomicU64,
    pub frames_received: AtomicU64,
    pub frames_final: AtomicU64,
    pub frames_dropped: AtomicU64,
    pub frames_refused: AtomicU64,
    pub jobs_submitted: AtomicU64,
    pub jobs_refused: AtomicU64,
    pub jobs_done: AtomicU64,
    pub jobs_failed: AtomicU64,
    pub jobs_stopped: AtomicU64,
    pub unauthorized: AtomicU64,
    stages: Mutex<[Histogram; 5]>,
}

/// What is read from the service's state at scrape time.
pub struct Gauges {
    pub ready: bool,
    pub workers: usize,
    pub sessions_active: usize,
    /// Frames waiting in all live sessions' queues.
    pub session_queue_frames: usize,
    pub jobs_queued: usize,
    pub jobs_running: usize,
    /// Bytes under the jobs folder.
    pub job_bytes: u64,
}

pub fn add(counter: &AtomicU64, n: u64) {
    counter.fetch_add(n, Ordering::Relaxed);
}

impl Metrics {
    pub fn observe(&self, stage: Stage, seconds: f64) {
        let i = Stage::ALL.iter().position(|s| *s == stage).unwrap_or(0);
        let mut all = self.stages.lock().unwrap_or_else(|e| e.into_inner());
        let h = &mut all[i];
        for (b, c) in BUCKETS.iter().zip(h.counts.iter_mut()) {
            if seconds <= *b {
                *c += 1;
            }
        }
        h.count += 1;
        h.sum += seconds;
    }

    pub fn render(&self, g: &Gauges) -> String {
        let mut out = String::new();
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        let counters: [(&str, &str, u64); 12] = [
            (
                "wint3r_sessions_started_total",
                "live sessions accepted",
                get(&self.sessions_started),
            ),
            (
                "wint3r_sessions_refused_total",
                "live sessions refused (over --max-sessions, not ready, shutting down)",
                get(&self.sessions_refused),
            ),
            (
                "wint3r_frames_received_total",
                "frames received on live sessions",
                get(&self.frames_received),
            ),
            (
                "wint3r_frames_final_total",
                "frames made final and sent",
                get(&self.frames_final),
            ),
            (
                "wint3r_frames_dropped_total",
                "frames a keep-newest (live) queue dropped",
                get(&self.frames_dropped),
            ),
            (
                "wint3r_frames_refused_total",
                "frames refused: unreadable, over the resolution cap, after end",
                get(&self.frames_refused),
            ),
            (
                "wint3r_jobs_submitted_total",
                "jobs accepted",
                get(&self.jobs_submitted),
            ),
            (
                "wint3r_jobs_refused_total",
                "uploads refused (size, quota, options)",
                get(&self.jobs_refused),
            ),
            (
                "wint3r_jobs_done_total",
                "jobs that completed",
                get(&self.jobs_done),
            ),
            (
                "wint3r_jobs_failed_total",
                "jobs that failed",
                get(&self.jobs_failed),
            ),
            (
                "wint3r_jobs_stopped_total",
                "jobs stopped by a shutdown or a delete",
                get(&self.jobs_stopped),
            ),
            (
                "wint3r_unauthorized_total",
                "requests refused for a missing or wrong token",
                get(&self.unauthorized),
            ),
        ];
        for (name, help, v) in counters {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} counter\n{name} {v}"
            );
        }
        let gauges: [(&str, &str, u64); 7] = [
            (
                "wint3r_ready",
                "1 once the models are open",
                u64::from(g.ready),
            ),
            ("wint3r_workers", "model instances open", g.workers as u64),
            (
                "wint3r_sessions_active",
                "live sessions open now",
                g.sessions_active as u64,
            ),
            (
                "wint3r_session_queue_frames",
                "frames waiting in the live sessions' queues",
                g.session_queue_frames as u64,
            ),
            (
                "wint3r_jobs_queued",
                "jobs waiting to start",
                g.jobs_queued as u64,
            ),
            ("wint3r_jobs_running", "jobs running", g.jobs_running as u64),
            (
                "wint3r_job_bytes",
                "bytes the jobs' inputs and outputs take",
                g.job_bytes,
            ),
        ];
        for (name, help, v) in gauges {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} gauge\n{name} {v}");
        }
        let name = "wint3r_stage_seconds";
        let _ = writeln!(
            out,
            "# HELP {name} seconds per live frame and per job, by stage\n# TYPE {name} histogram"
        );
        let all = self.stages.lock().unwrap_or_else(|e| e.into_inner());
        for (stage, h) in Stage::ALL.iter().zip(all.iter()) {
            let s = stage.name();
            for (b, c) in BUCKETS.iter().zip(h.counts.iter()) {
                let _ = writeln!(out, "{name}_bucket{{stage=\"{s}\",le=\"{b}\"}} {c}");
            }
            let _ = writeln!(
                out,
                "{name}_bucket{{stage=\"{s}\",le=\"+Inf\"}} {}",
                h.count
            );
            let _ = writeln!(out, "{name}_sum{{stage=\"{s}\"}} {}", h.sum);
            let _ = writeln!(out, "{name}_count{{stage=\"{s}\"}} {}", h.count);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_are_cumulative() {
        let m = Metrics::default();
        m.observe(Stage::Final, 0.2);
        m.observe(Stage::Final, 3.0);
        add(&m.frames_final, 2);
        let text = m.render(&Gauges {
            ready: true,
            workers: 1,
            sessions_active: 0,
            session_queue_frames: 0,
            jobs_queued: 0,
            jobs_running: 0,
            job_bytes: 0,
        });
        for line in [
            "wint3r_frames_final_total 2",
            "wint3r_stage_seconds_bucket{stage=\"final\",le=\"0.1\"} 0",
            "wint3r_stage_seconds_bucket{stage=\"final\",le=\"0.25\"} 1",
            "wint3r_stage_seconds_bucket{stage=\"final\",le=\"5\"} 2",
            "wint3r_stage_seconds_bucket{stage=\"final\",le=\"+Inf\"} 2",
            "wint3r_stage_seconds_sum{stage=\"final\"} 3.2",
            "wint3r_ready 1",
        ] {
            assert!(
                text.lines().any(|l| l == line),
                "{line} missing from\n{text}"
            );
        }
    }
}
