//! The model instances, opened once at start: a session or job takes a lease on the least
//! busy one and runs all its windows there (its stream's state belongs to that instance's
//! sessions), on a blocking thread of its own.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::{Model, ModelOptions, Result};

pub struct Workers {
    list: Vec<Worker>,
}

struct Worker {
    model: Model,
    /// Sessions and jobs holding a lease on it.
    leases: AtomicUsize,
}

impl Workers {
    /// Opens `n` instances of the model in `dir`, one after the other (each build already
    /// uses the cores); the notes of the first open are returned.
    pub fn open(dir: &Path, opts: &ModelOptions, n: usize) -> Result<(Workers, Vec<String>)> {
        let mut list = Vec::with_capacity(n);
        let mut notes = Vec::new();
        for i in 0..n.max(1) {
            let model = Model::open(dir, opts)?;
            if i == 0 {
                notes = model.open_report().notes.clone();
            }
            list.push(Worker {
                model,
                leases: AtomicUsize::new(0),
            });
        }
        Ok((Workers { list }, notes))
    }

    pub fn len(&self) -> usize {
        self.list.len()
    }

    /// A lease on the instance with the fewest leases (the lowest index among equals).
    pub fn lease(self: &Arc<Self>) -> Lease {
        let index = (0..self.list.len())
            .min_by_key(|&i| self.list[i].leases.load(Ordering::SeqCst))
            .unwrap_or(0);
        self.list[index].leases.fetch_add(1, Ordering::SeqCst);
        Lease {
            workers: self.clone(),
            index,
        }
    }
}

/// One instance, held until dropped.
pub struct Lease {
    workers: Arc<Workers>,
    index: usize,
}

impl Lease {
    pub fn model(&self) -> &Model {
        &self.workers.list[self.index].model
    }

    pub fn index(&self) -> usize {
        self.index
    }
}

impl Drop for Lease {
    fn drop(&mut self) {
        self.workers.list[self.index]
            .leases
            .fetch_sub(1, Ordering::SeqCst);
    }
}
