//! A live session's bounded frame queue, between the socket's task (async, must never block a
//! runtime thread) and the session's worker thread (blocking, runs the windows).
//!
//! [`Policy::Block`] (a recording): a full queue refuses the frame and the socket task waits on
//! [`FrameQueue::room`] before it reads the next message, so the client's sends slow down to the
//! model's pace through TCP and nothing is lost. [`Policy::KeepNewest`] (`?live=1`, a camera):
//! a full queue drops its oldest frame, counted, so the model always gets the newest one.
//! This is the policy pair of [`crate::sources::live_queue`], with an async producer.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

pub use crate::sources::live_queue::Policy;

pub struct FrameQueue<T> {
    state: Mutex<State<T>>,
    ready: Condvar,
    room: tokio::sync::Notify,
    capacity: usize,
    policy: Policy,
}

struct State<T> {
    items: VecDeque<T>,
    /// No frame follows (the client's `end`, a disconnect, the server's shutdown).
    ended: bool,
    /// The consumer is gone: offers are refused.
    closed: bool,
    dropped: u64,
}

/// What became of an offered frame.
#[derive(Debug, PartialEq)]
pub enum Offer<T> {
    Queued,
    /// Queued, and the oldest frame was dropped to make room.
    QueuedDropping,
    /// [`Policy::Block`] and no room: offer it again after [`FrameQueue::room`].
    Full(T),
    /// The consumer is gone, or the queue was ended.
    Closed,
}

/// What [`FrameQueue::take`] got.
#[derive(Debug, PartialEq)]
pub enum Taken<T> {
    Item(T),
    End,
    TimedOut,
}

impl<T> FrameQueue<T> {
    pub fn new(capacity: usize, policy: Policy) -> FrameQueue<T> {
        FrameQueue {
            state: Mutex::new(State {
                items: VecDeque::new(),
                ended: false,
                closed: false,
                dropped: 0,
            }),
            ready: Condvar::new(),
            room: tokio::sync::Notify::new(),
            capacity: capacity.max(1),
            policy,
        }
    }

    fn lock(&self) -> MutexGuard<'_, State<T>> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn offer(&self, item: T) -> Offer<T> {
        let mut s = self.lock();
        if s.closed || s.ended {
            return Offer::Closed;
        }
        let mut dropped = false;
        if s.items.len() >= self.capacity {
            if self.policy == Policy::Block {
                return Offer::Full(item);
            }
            s.items.pop_front();
            s.dropped += 1;
            dropped = true;
        }
        s.items.push_back(item);
        self.ready.notify_all();
        if dropped {
            Offer::QueuedDropping
        } else {
            Offer::Queued
        }
    }

    /// Resolves once a frame was taken since the last [`Offer::Full`] (a permit is kept, so a
    /// take between the offer and this call is not missed).
    pub async fn room(&self) {
        self.room.notified().await;
    }

    /// No more frames: the consumer gets [`Taken::End`] after the queued ones.
    pub fn end(&self) {
        self.lock().ended = true;
        self.ready.notify_all();
    }

    /// Ends the queue and drops what it holds (the client is gone: nobody wants those results).
    pub fn abandon(&self) {
        let mut s = self.lock();
        s.items.clear();
        s.ended = true;
        self.ready.notify_all();
    }

    /// The consumer is gone: offers are refused from now on.
    pub fn close(&self) {
        let mut s = self.lock();
        s.closed = true;
        s.items.clear();
        self.room.notify_one();
    }

    pub fn take(&self, timeout: Duration) -> Taken<T> {
        let deadline = Instant::now() + timeout;
        let mut s = self.lock();
        loop {
            if let Some(item) = s.items.pop_front() {
                self.room.notify_one();
                return Taken::Item(item);
            }
            if s.ended {
                return Taken::End;
            }
            let now = Instant::now();
            if now >= deadline {
                return Taken::TimedOut;
            }
            s = self
                .ready
                .wait_timeout(s, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    pub fn len(&self) -> usize {
        self.lock().items.len()
    }

    pub fn dropped(&self) -> u64 {
        self.lock().dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn keep_newest_drops_the_oldest_and_counts() {
        let q = FrameQueue::new(2, Policy::KeepNewest);
        assert_eq!(q.offer(1), Offer::Queued);
        assert_eq!(q.offer(2), Offer::Queued);
        assert_eq!(q.offer(3), Offer::QueuedDropping);
        q.end();
        assert_eq!(q.offer(4), Offer::Closed);
        assert_eq!(q.take(Duration::ZERO), Taken::Item(2));
        assert_eq!(q.take(Duration::ZERO), Taken::Item(3));
        assert_eq!(q.take(Duration::ZERO), Taken::End);
        assert_eq!(q.dropped(), 1);
    }

    #[test]
    fn block_refuses_when_full_and_wakes_the_producer_on_take() {
        let q = Arc::new(FrameQueue::new(1, Policy::Block));
        assert_eq!(q.offer(1), Offer::Queued);
        assert_eq!(q.offer(2), Offer::Full(2));
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .unwrap();
        let c = q.clone();
        let consumer = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(30));
            c.take(Duration::from_secs(5))
        });
        rt.block_on(async {
            tokio::time::timeout(Duration::from_secs(5), q.room())
                .await
                .expect("woken by the take")
        });
        assert_eq!(consumer.join().unwrap(), Taken::Item(1));
        assert_eq!(q.offer(2), Offer::Queued);
        assert_eq!(q.dropped(), 0);
    }

    #[test]
    fn take_times_out_and_abandon_ends_at_once() {
        let q: FrameQueue<i32> = FrameQueue::new(3, Policy::Block);
        assert_eq!(q.take(Duration::from_millis(10)), Taken::TimedOut);
        q.offer(1);
        q.abandon();
        assert_eq!(q.take(Duration::ZERO), Taken::End);
    }
}
