//! Which worker thread hears a cell: the sensor subscribers and the
//! queryables hand every message to the [`Router`], which decides by the
//! site's ownership ([`crate::handover`]) and a hash of the cell's id, so
//! one cell's messages stay in order on one thread.

use std::hash::{Hash, Hasher};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Sender, SyncSender};
use std::sync::{Arc, Mutex};

use pour_proto::keys::CellId;
use pour_proto::v1::PourStatus;
use pour_zenoh::now_ns;

use crate::engine::Inbound;
use crate::handover::{Ownership, Route};

/// A message for a worker: the cell, the input, and when it arrived.
pub(crate) type Routed = (CellId, Inbound, i64);

/// One worker's way in. Sensor data goes on a queue bounded by count and by
/// bytes; everything else (operators' targets and commands, cell
/// descriptions, ownership, the robots' reports) on a queue of its own that
/// the worker drains first: a flood of data never drops nor delays a stop.
pub(crate) struct WorkerQueue {
    pub data: SyncSender<Routed>,
    pub control: Sender<Routed>,
    /// Payload bytes queued on `data` (the worker takes them off).
    pub bytes: Arc<AtomicUsize>,
    pub max_bytes: usize,
}

pub(crate) struct Router {
    workers: Vec<WorkerQueue>,
    overflow: AtomicU64,
    unroutable: AtomicU64,
    /// Which cells this worker serves; `None`: all of them.
    shard: Option<Arc<Mutex<Ownership>>>,
}

impl Router {
    pub(crate) fn new(workers: Vec<WorkerQueue>, shard: Option<Arc<Mutex<Ownership>>>) -> Self {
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

    /// Queues `msg` for `cell`'s worker; sensor data beyond the queue's
    /// count or bytes is dropped (counted), anything else always queued.
    pub(crate) fn send(&self, cell: CellId, msg: Inbound) {
        let q = &self.workers[self.worker_of(&cell)];
        let data_len = msg.data_len();
        let routed = (cell, msg, pour_zenoh::steady_now_ns());
        let queued = match data_len {
            Some(n) if q.bytes.fetch_add(n, Ordering::AcqRel) + n > q.max_bytes => {
                q.bytes.fetch_sub(n, Ordering::AcqRel);
                false
            }
            Some(n) => {
                let sent = q.data.try_send(routed).is_ok();
                if !sent {
                    q.bytes.fetch_sub(n, Ordering::AcqRel);
                }
                sent
            }
            None => q.control.send(routed).is_ok(),
        };
        if !queued {
            self.overflow.fetch_add(1, Ordering::Relaxed);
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

#[cfg(test)]
mod tests {
    use super::*;
    use pour_proto::v1::CommandKind;

    #[test]
    fn data_is_bounded_in_bytes_and_an_operators_stop_never_waits_behind_it() {
        let (data, data_rx) = std::sync::mpsc::sync_channel(1000);
        let (control, control_rx) = std::sync::mpsc::channel();
        let bytes = Arc::new(AtomicUsize::new(0));
        let q = WorkerQueue {
            data,
            control,
            bytes: bytes.clone(),
            max_bytes: 10_000,
        };
        let router = Router::new(vec![q], None);
        let cell = CellId::new("lab", "c1").unwrap();
        // A flood: 100 audio messages of 512 bytes, 19 fit in 10 kB.
        for _ in 0..100 {
            router.send(cell.clone(), Inbound::Audio(vec![0; 512]));
        }
        assert_eq!(data_rx.try_iter().count(), 19);
        assert_eq!(router.lost(), 81);
        // The operator's stop is queued on its own, whatever the data did.
        let (tx, _rx) = tokio::sync::oneshot::channel();
        router.send(cell, Inbound::Command(CommandKind::Stop, tx));
        assert!(matches!(
            control_rx.try_recv(),
            Ok((_, Inbound::Command(CommandKind::Stop, _), _))
        ));
        assert_eq!(
            bytes.load(Ordering::Acquire),
            19 * 512,
            "the worker takes them off"
        );
    }
}
