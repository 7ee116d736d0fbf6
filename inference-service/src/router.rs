//! Which worker thread hears a cell: the sensor subscribers and the
//! queryables hand every message to the [`Router`], which decides by the
//! site's ownership ([`crate::handover`]) and a hash of the cell's id, so
//! one cell's messages stay in order on one thread.

use std::hash::{Hash, Hasher};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::{Arc, Mutex};

use pour_proto::keys::CellId;
use pour_proto::v1::PourStatus;
use pour_zenoh::now_ns;

use crate::engine::Inbound;
use crate::handover::{Ownership, Route};

/// A message for a worker: the cell, the input, and when it arrived.
pub(crate) type Routed = (CellId, Inbound, i64);

pub(crate) struct Router {
    workers: Vec<SyncSender<Routed>>,
    overflow: AtomicU64,
    unroutable: AtomicU64,
    /// Which cells this worker serves; `None`: all of them.
    shard: Option<Arc<Mutex<Ownership>>>,
}

impl Router {
    pub(crate) fn new(
        workers: Vec<SyncSender<Routed>>,
        shard: Option<Arc<Mutex<Ownership>>>,
    ) -> Self {
        Self {
            workers,
            overflow: AtomicU64::default(),
            unroutable: AtomicU64::default(),
            shard,
        }
    }

    /// Decides a sensor message of `cell` by ownership.
    pub(crate) fn route(&self, cell: &CellId) -> Route {
        match &self.shard {
            None => Route::Serve,
            Some(s) => s
                .lock()
                .map(|mut s| s.route(cell, now_ns()))
                .unwrap_or(Route::Drop),
        }
    }

    /// Whether this worker answers `cell`'s queries (another worker does
    /// when it serves the cell; a query no worker answers times out).
    pub(crate) fn answers(&self, cell: &CellId) -> bool {
        self.shard
            .as_ref()
            .is_none_or(|s| s.lock().is_ok_and(|s| s.serving(cell)))
    }

    /// Tells the ownership what this worker published for `cell`.
    pub(crate) fn own_status(&self, cell: &CellId, status: &PourStatus) {
        if let Some(s) = &self.shard
            && let Ok(mut s) = s.lock()
        {
            s.own_status(cell, status);
        }
    }

    /// This worker's id and the live workers it sees, when sharded.
    pub(crate) fn membership(&self) -> Option<(String, Vec<String>)> {
        let s = self.shard.as_ref()?.lock().ok()?;
        Some((
            s.me().to_owned(),
            s.live().workers().map(str::to_owned).collect(),
        ))
    }

    fn worker_of(&self, cell: &CellId) -> usize {
        let mut h = std::collections::hash_map::DefaultHasher::new();
        cell.hash(&mut h);
        (h.finish() % self.workers.len() as u64) as usize
    }

    /// Queues `msg` for `cell`'s worker; a full queue drops it (counted).
    pub(crate) fn send(&self, cell: CellId, msg: Inbound) {
        let w = self.worker_of(&cell);
        match self.workers[w].try_send((cell, msg, pour_zenoh::steady_now_ns())) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.overflow.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Counts a payload on a key that names no cell.
    pub(crate) fn count_unroutable(&self) {
        self.unroutable.fetch_add(1, Ordering::Relaxed);
    }

    /// Payloads lost before a worker: unroutable keys and full queues.
    pub(crate) fn lost(&self) -> u64 {
        self.unroutable.load(Ordering::Relaxed) + self.overflow.load(Ordering::Relaxed)
    }
}
