//! The bounded hand-over between the thread that reads ffmpeg and the reconstruction.
//!
//! A video file is read at the reconstruction's pace ([`Policy::Block`]: the reader waits, so
//! no frame is lost). A live source cannot wait — a camera or a socket that is not read drops
//! data or stalls the sender — so it is read at its own pace and [`Policy::KeepNewest`] keeps
//! only the newest frames: when the reconstruction is ready it gets the most recent frame, and
//! every frame replaced before that is counted as dropped.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Policy {
    /// The producer waits for room.
    Block,
    /// The producer never waits: a full queue drops its oldest item.
    KeepNewest,
}

/// A bounded queue of `T` with one producer and one consumer, ended by one `L`.
pub struct Queue<T, L> {
    state: Mutex<State<T, L>>,
    changed: Condvar,
    capacity: usize,
    policy: Policy,
}

struct State<T, L> {
    items: VecDeque<T>,
    /// Set by the last item (end of stream, an error): never dropped, nothing after it.
    last: Option<L>,
    /// The consumer is gone: the producer should stop.
    closed: bool,
    dropped: u64,
}

/// What [`Queue::pop`] got.
#[derive(Debug, PartialEq)]
pub enum Popped<T, L> {
    Item(T),
    /// The producer's last item; nothing follows it.
    Last(L),
    TimedOut,
}

impl<T, L> Queue<T, L> {
    pub fn new(capacity: usize, policy: Policy) -> Queue<T, L> {
        Queue {
            state: Mutex::new(State {
                items: VecDeque::new(),
                last: None,
                closed: false,
                dropped: 0,
            }),
            changed: Condvar::new(),
            capacity: capacity.max(1),
            policy,
        }
    }

    fn lock(&self) -> MutexGuard<'_, State<T, L>> {
        // A panicked peer leaves the queue itself consistent.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Adds an item under the queue's policy; false when the consumer is gone.
    pub fn push(&self, item: T) -> bool {
        let mut s = self.lock();
        while self.policy == Policy::Block && s.items.len() >= self.capacity && !s.closed {
            s = self.changed.wait(s).unwrap_or_else(|e| e.into_inner());
        }
        if s.closed {
            return false;
        }
        if s.items.len() >= self.capacity {
            s.items.pop_front();
            s.dropped += 1;
        }
        s.items.push_back(item);
        self.changed.notify_all();
        true
    }

    /// The producer's final item (end of stream or its error), after every queued item.
    pub fn push_last(&self, item: L) {
        let mut s = self.lock();
        s.last = Some(item);
        self.changed.notify_all();
    }

    /// The oldest item, waiting at most `timeout` for one.
    pub fn pop(&self, timeout: Duration) -> Popped<T, L> {
        let deadline = Instant::now() + timeout;
        let mut s = self.lock();
        loop {
            if let Some(item) = s.items.pop_front() {
                self.changed.notify_all();
                return Popped::Item(item);
            }
            if let Some(last) = s.last.take() {
                return Popped::Last(last);
            }
            let now = Instant::now();
            if now >= deadline {
                return Popped::TimedOut;
            }
            s = self
                .changed
                .wait_timeout(s, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// The consumer is done: a waiting producer returns, later pushes are refused.
    pub fn close(&self) {
        self.lock().closed = true;
        self.changed.notify_all();
    }

    /// Items the [`Policy::KeepNewest`] policy has dropped so far.
    pub fn dropped(&self) -> u64 {
        self.lock().dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn keep_newest_drops_the_oldest_and_counts_them() {
        let q: Queue<i32, i32> = Queue::new(1, Policy::KeepNewest);
        for i in 0..5 {
            assert!(q.push(i));
        }
        q.push_last(-1);
        assert_eq!(q.pop(Duration::ZERO), Popped::Item(4));
        assert_eq!(q.pop(Duration::ZERO), Popped::Last(-1));
        assert_eq!(q.pop(Duration::ZERO), Popped::TimedOut);
        assert_eq!(q.dropped(), 4);
    }

    #[test]
    fn block_waits_for_room_and_loses_nothing() {
        let q: Arc<Queue<i32, i32>> = Arc::new(Queue::new(2, Policy::Block));
        let p = q.clone();
        let producer = std::thread::spawn(move || {
            for i in 0..100 {
                assert!(p.push(i));
            }
            p.push_last(-1);
        });
        let mut got = Vec::new();
        loop {
            match q.pop(Duration::from_secs(10)) {
                Popped::Item(i) => got.push(i),
                Popped::Last(_) => break,
                Popped::TimedOut => panic!("producer stalled"),
            }
        }
        producer.join().unwrap();
        assert_eq!(got, (0..100).collect::<Vec<_>>());
        assert_eq!(q.dropped(), 0);
    }

    #[test]
    fn close_releases_a_blocked_producer() {
        let q: Arc<Queue<i32, ()>> = Arc::new(Queue::new(1, Policy::Block));
        let p = q.clone();
        let producer = std::thread::spawn(move || (p.push(1), p.push(2)));
        std::thread::sleep(Duration::from_millis(50));
        q.close();
        assert_eq!(producer.join().unwrap(), (true, false));
    }

    #[test]
    fn pop_times_out() {
        let q: Queue<i32, ()> = Queue::new(1, Policy::Block);
        let t = Instant::now();
        assert_eq!(q.pop(Duration::from_millis(30)), Popped::TimedOut);
        assert!(t.elapsed() >= Duration::from_millis(30));
    }
}
