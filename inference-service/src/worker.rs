//! The worker threads: each owns an [`Engine`] with its own ONNX session and
//! a queue from the [`Router`](crate::router::Router).
//!
//! A worker handles what is queued, runs every due frame of its cells as
//! one batch, and ticks its controllers every few ms; it never waits for
//! more input than is already there, so the queueing delay of a batch is
//! bounded by one model call.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pour_proto::keys::CellId;
use pour_proto::v1::PourState;
use pour_zenoh::steady_now_ns;

use crate::cell::SharedCalibrations;
use crate::config::ServiceConfig;
use crate::engine::{Engine, Outbound};
use crate::error::{ServiceError, zerr};
use crate::publish::Outputs;
use crate::router::{Routed, WorkerQueue};
use crate::runner::OnnxModel;
use crate::stats::{CellSnapshot, ServiceSnapshot};

/// Each worker's latest snapshot, for the stats task to merge.
pub(crate) type Snapshots = Arc<Mutex<Vec<ServiceSnapshot>>>;

/// Starts `snapshots.len()` workers; returns their queues once every one
/// has loaded its model (or the first loading error).
pub(crate) fn spawn(
    cfg: &ServiceConfig,
    out: &Outputs,
    snapshots: &Snapshots,
    book: &SharedCalibrations,
    issuer: &str,
) -> Result<Vec<WorkerQueue>, ServiceError> {
    let count = snapshots.lock().map(|s| s.len()).map_err(zerr)?;
    let mut queues = Vec::new();
    let mut ready = Vec::new();
    for index in 0..count {
        let (data, data_rx) = std::sync::mpsc::sync_channel(cfg.queue);
        let (control, control_rx) = std::sync::mpsc::channel();
        let bytes = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        queues.push(WorkerQueue {
            data,
            control,
            bytes: bytes.clone(),
            max_bytes: cfg.queue_bytes,
        });
        let rx = Inlets {
            data: data_rx,
            control: control_rx,
            bytes,
        };
        let (ok_tx, ok_rx) = std::sync::mpsc::channel();
        ready.push(ok_rx);
        let (cfg, out, snapshots) = (cfg.clone(), out.clone(), snapshots.clone());
        let (book, issuer) = (book.clone(), format!("{issuer}/w{index}"));
        std::thread::Builder::new()
            .name(format!("pour-worker-{index}"))
            .spawn(move || {
                // Each worker owns its session (ort sessions are per thread here).
                let model = match OnnxModel::load(&cfg.model) {
                    Ok(m) => {
                        let _ = ok_tx.send(Ok(()));
                        m
                    }
                    Err(e) => {
                        let _ = ok_tx.send(Err(e));
                        return;
                    }
                };
                let timers = Timers {
                    tick: cfg.tick,
                    batch_window: cfg.batch_window,
                };
                let restarts = AtomicU64::new(0);
                let mut model = Some(model);
                supervise(index, &restarts, || {
                    let model = match model.take() {
                        Some(m) => m,
                        None => OnnxModel::load(&cfg.model).map_err(|e| e.to_string())?,
                    };
                    let w = Worker {
                        index,
                        rx: &rx,
                        out: &out,
                        timers,
                        snaps: &snapshots,
                        restarts: &restarts,
                    };
                    run(engine(&cfg, model, &book, &issuer), w);
                    Ok(())
                });
            })
            .map_err(zerr)?;
    }
    for r in ready {
        r.recv().map_err(zerr)??;
    }
    Ok(queues)
}

/// Runs `attempt` until it returns: a worker that panics (a bug; bad input
/// is refused, never a panic) starts again, counted in `restarts`, with
/// fresh cells that their sensors bring back at once.
fn supervise(index: usize, restarts: &AtomicU64, mut attempt: impl FnMut() -> Result<(), String>) {
    loop {
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(&mut attempt)) {
            Ok(Ok(())) => return,
            Ok(Err(e)) => {
                tracing::error!(worker = index, "worker stopped: {e}");
                return;
            }
            Err(_) => {
                let n = restarts.fetch_add(1, Ordering::Relaxed) + 1;
                tracing::error!(worker = index, restarts = n, "worker panicked: restarted");
            }
        }
    }
}

/// A worker's engine; `issuer` names the process's claim and the worker.
fn engine(
    cfg: &ServiceConfig,
    model: OnnxModel,
    book: &SharedCalibrations,
    issuer: &str,
) -> Engine {
    // The worker id names the engine only when sharded.
    let name = cfg.site.as_ref().and(cfg.worker.as_deref());
    Engine::new(cfg.engine, model)
        .with_issuer(issuer.to_owned())
        .with_worker(name.unwrap_or_default())
        .with_calibrations(book.clone())
}

/// What a worker's loop works with, across its restarts.
struct Worker<'a> {
    index: usize,
    rx: &'a Inlets,
    out: &'a Outputs,
    timers: Timers,
    snaps: &'a Snapshots,
    restarts: &'a AtomicU64,
}

/// A worker's ends of its [`WorkerQueue`].
struct Inlets {
    data: Receiver<Routed>,
    control: Receiver<Routed>,
    bytes: Arc<std::sync::atomic::AtomicUsize>,
}

impl Inlets {
    /// Hands the engine every control message waiting (before any data).
    fn control(&self, engine: &mut Engine, outputs: &mut Vec<(CellId, Outbound)>) {
        while let Ok((cell, msg, _)) = self.control.try_recv() {
            engine.handle(&cell, msg, steady_now_ns(), outputs);
        }
    }

    /// One data message: off the byte count, into the engine.
    fn data(&self, routed: Routed, engine: &mut Engine, outputs: &mut Vec<(CellId, Outbound)>) {
        let (cell, msg, _) = routed;
        if let Some(n) = msg.data_len() {
            self.bytes.fetch_sub(n, Ordering::AcqRel);
        }
        self.control(engine, outputs);
        engine.handle(&cell, msg, steady_now_ns(), outputs);
    }
}

/// A worker's timers.
#[derive(Debug, Clone, Copy)]
struct Timers {
    tick: Duration,
    batch_window: Duration,
}

/// Hands the publication task what the engine produced; false once it has gone.
fn send(out: &Outputs, outputs: &mut Vec<(CellId, Outbound)>) -> bool {
    outputs.drain(..).all(|o| out.send(o).is_ok())
}

/// The worker loop; returns when its queue or its output closes.
fn run(mut engine: Engine, w: Worker<'_>) {
    let Worker {
        index,
        rx,
        out,
        timers,
        snaps,
        restarts,
    } = w;
    let mut outputs = Vec::new();
    let mut next_tick = Instant::now() + timers.tick;
    let mut next_snapshot = Instant::now();
    loop {
        rx.control(&mut engine, &mut outputs);
        let wait = next_tick.saturating_duration_since(Instant::now());
        match rx.data.recv_timeout(wait) {
            Ok(routed) => {
                rx.data(routed, &mut engine, &mut outputs);
                // Gather what arrives within the batch window, then run every
                // due frame in one batch: fewer, larger model calls and fewer
                // wake-ups, for at most `batch_window` of queueing delay.
                let until = Instant::now() + timers.batch_window;
                loop {
                    let left = until.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        break;
                    }
                    match rx.data.recv_timeout(left) {
                        Ok(routed) => rx.data(routed, &mut engine, &mut outputs),
                        Err(RecvTimeoutError::Timeout) => break,
                        Err(RecvTimeoutError::Disconnected) => return,
                    }
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return,
        }
        // A round that decides a stop ends the call: the stop goes out
        // before the next round's model call.
        loop {
            match engine.run_due_until_stop(steady_now_ns(), &mut outputs) {
                Ok(true) if send(out, &mut outputs) => {}
                Ok(true) => return,
                Ok(false) => break,
                Err(e) => {
                    tracing::error!(worker = index, "model call failed: {e}");
                    break;
                }
            }
        }
        if Instant::now() >= next_tick {
            engine.tick(steady_now_ns(), &mut outputs);
            next_tick = Instant::now() + timers.tick;
        }
        if !send(out, &mut outputs) {
            return;
        }
        if Instant::now() >= next_snapshot {
            next_snapshot = Instant::now() + Duration::from_millis(500);
            let mut s = snapshot_of(&engine);
            s.worker_restarts = restarts.load(Ordering::Relaxed);
            if let Ok(mut all) = snaps.lock()
                && let Some(slot) = all.get_mut(index)
            {
                *slot = s;
            }
        }
    }
}

/// One worker's part of the service snapshot.
fn snapshot_of(engine: &Engine) -> ServiceSnapshot {
    let cells = engine
        .cells()
        .map(|(id, s)| {
            let (latency_p50_ms, latency_p99_ms) = s.latency_p50_p99_ms();
            CellSnapshot {
                cell: id.to_string(),
                messages: s.messages,
                malformed: s.malformed,
                rejected: s.rejected,
                estimates: s.estimates,
                gaps: engine
                    .align_stats(id)
                    .map_or(0, |a| a.audio_gaps + a.ft_gaps),
                latency_p50_ms,
                latency_p99_ms,
                state: engine
                    .status(id)
                    .and_then(|st| PourState::try_from(st.state).ok())
                    .map(|p| format!("{p:?}"))
                    .unwrap_or_default(),
            }
        })
        .collect();
    let st = &engine.stats;
    ServiceSnapshot {
        cells,
        batches: st.batches,
        mean_batch: if st.batches > 0 {
            st.batched_frames as f64 / st.batches as f64
        } else {
            0.0
        },
        largest_batch: st.largest_batch,
        cells_refused: st.cells_refused,
        ..ServiceSnapshot::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_worker_that_panics_is_restarted_and_counted() {
        let restarts = AtomicU64::new(0);
        let mut attempts = 0;
        supervise(0, &restarts, || {
            attempts += 1;
            assert!(attempts > 2, "a bug in attempt {attempts}");
            Ok(())
        });
        assert_eq!((attempts, restarts.load(Ordering::Relaxed)), (3, 2));
        // An error (the model cannot be loaded again) ends it.
        supervise(0, &restarts, || Err("no model".into()));
        assert_eq!(restarts.load(Ordering::Relaxed), 2);
    }
}
