//! The stats task: once a second the workers' snapshots are merged into one
//! [`ServiceSnapshot`], put on the site's stats key, and kept for
//! `/metrics` ([`crate::metrics`]).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use pour_zenoh::now_ns;
use pour_zenoh::zenoh::Session;
use tokio::task::JoinHandle;

use crate::router::Router;
use crate::stats::ServiceSnapshot;
use crate::worker::Snapshots;

/// What the stats task reads and where it writes.
pub(crate) struct Report {
    pub session: Session,
    /// The stats key (`keys::service_stats`).
    pub key: String,
    pub model: String,
    pub router: Arc<Router>,
    /// Worker threads, and their latest snapshots.
    pub workers: usize,
    pub parts: Snapshots,
    /// The latest merged snapshot.
    pub snapshot: Arc<Mutex<ServiceSnapshot>>,
    /// Pour records the log could not take.
    pub log_failures: Arc<std::sync::atomic::AtomicU64>,
}

impl Report {
    pub(crate) fn spawn(self) -> JoinHandle<()> {
        tokio::spawn(async move {
            let mut every = tokio::time::interval(Duration::from_secs(1));
            loop {
                every.tick().await;
                let total = self.merged();
                if let Ok(json) = serde_json::to_vec(&total) {
                    let _ = self.session.put(&self.key, json).await;
                }
                if let Ok(mut s) = self.snapshot.lock() {
                    *s = total;
                }
            }
        })
    }

    fn merged(&self) -> ServiceSnapshot {
        let mut total = ServiceSnapshot {
            time_ns: now_ns(),
            model: self.model.clone(),
            workers: self.workers,
            unroutable: self.router.lost(),
            pour_log_failures: self.log_failures.load(std::sync::atomic::Ordering::Relaxed),
            ..ServiceSnapshot::default()
        };
        if let Some((me, live)) = self.router.membership() {
            total.worker = me;
            total.live_workers = live;
        }
        if let Ok(parts) = self.parts.lock() {
            total.merge(&parts);
        }
        total
    }
}
