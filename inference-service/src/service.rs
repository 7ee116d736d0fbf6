//! The thin async shell: Zenoh subscribers (`ingest`) and
//! queryables in, worker threads (one [`Engine`] and ONNX session each) in
//! the middle, publications out (`publish`).
//!
//! Cells are spread over workers by a hash of their id, so one cell's
//! messages stay in order on one thread. A worker handles what is queued,
//! runs every due frame of its cells as one batch, and ticks its controllers
//! every few ms; it never waits for more input than is already there, so the
//! queueing delay of a batch is bounded by one model call.

use std::path::PathBuf;
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pour_proto::keys::{self, CellId, Queryable};
use pour_zenoh::zenoh::Session;
use pour_zenoh::{encode, now_ns};
use tokio::sync::mpsc::UnboundedSender;

use crate::engine::{Engine, EngineConfig, Outbound};
pub use crate::error::ServiceError;
use crate::error::zerr;
use crate::handover::Ownership;
use crate::membership::Membership;
use crate::pourlog::PourLog;
use crate::queries::{answer_container, answer_control, answer_pours, answer_target};
use crate::router::{Routed, Router};
use crate::runner::OnnxModel;
use crate::stats::{CellSnapshot, ServiceSnapshot};
use crate::{ingest, publish};

/// Service settings.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// Site to serve; `None` serves every site.
    pub site: Option<String>,
    pub model: PathBuf,
    pub workers: usize,
    pub engine: EngineConfig,
    /// SQLite pour log; `None` keeps it in memory.
    pub pour_log: Option<PathBuf>,
    /// Controller and aligner timers.
    pub tick: Duration,
    /// Per-worker input queue (messages beyond it are dropped and counted).
    pub queue: usize,
    /// How long a worker gathers messages before it runs a batch: the
    /// queueing delay bought for larger batches (at most 2 ms).
    pub batch_window: Duration,
    /// This process's id among the site's inference workers: with a site,
    /// the workers share the cells ([`crate::handover`]); `None` serves
    /// every cell it hears (one service per site, or every site).
    pub worker: Option<String>,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            site: None,
            model: PathBuf::from("models/mpnet.onnx"),
            workers: 1,
            engine: EngineConfig::default(),
            pour_log: None,
            tick: Duration::from_millis(5),
            queue: 1 << 16,
            batch_window: Duration::from_millis(1),
            worker: None,
        }
    }
}

/// A running service; dropping it stops the workers.
#[derive(Debug)]
pub struct Service {
    pub snapshot: Arc<Mutex<ServiceSnapshot>>,
    pub log: Arc<Mutex<PourLog>>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    _membership: Option<Membership>,
}

impl Drop for Service {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// Starts the service on `session`: workers, subscribers, queryables,
/// publisher and stats. Runs until the returned value is dropped.
pub async fn start(session: Session, cfg: ServiceConfig) -> Result<Service, ServiceError> {
    let site = cfg.site.as_deref();
    let log = Arc::new(Mutex::new(match &cfg.pour_log {
        Some(p) => PourLog::open(p)?,
        None => PourLog::in_memory()?,
    }));
    let sharded = site.zip(cfg.worker.as_deref());
    if let Some((_, worker)) = sharded {
        keys::validate_id(keys::IdKind::Worker, worker)?;
    }
    let shard = sharded.map(|(_, w)| Arc::new(Mutex::new(Ownership::new(w, now_ns()))));
    let (out_tx, out_rx) = tokio::sync::mpsc::unbounded_channel::<(CellId, Outbound)>();
    let snapshot = Arc::new(Mutex::new(ServiceSnapshot::default()));
    let per_worker: Arc<Mutex<Vec<ServiceSnapshot>>> = Arc::new(Mutex::new(vec![
            ServiceSnapshot::default();
            cfg.workers.max(1)
        ]));
    let mut senders = Vec::new();
    let mut ready = Vec::new();
    for w in 0..cfg.workers.max(1) {
        let (tx, rx) = std::sync::mpsc::sync_channel(cfg.queue);
        senders.push(tx);
        let (model_path, engine_cfg, tick, out) =
            (cfg.model.clone(), cfg.engine, cfg.tick, out_tx.clone());
        let batch_window = cfg.batch_window;
        let worker_name = sharded.map(|(_, w)| w.to_owned());
        let snaps = per_worker.clone();
        let (ok_tx, ok_rx) = std::sync::mpsc::channel();
        ready.push(ok_rx);
        std::thread::Builder::new()
            .name(format!("pour-worker-{w}"))
            .spawn(move || {
                // Each worker owns its session (ort sessions are per thread here).
                let model = match OnnxModel::load(&model_path) {
                    Ok(m) => {
                        let _ = ok_tx.send(Ok(()));
                        m
                    }
                    Err(e) => {
                        let _ = ok_tx.send(Err(e));
                        return;
                    }
                };
                worker_loop(
                    w,
                    Engine::new(engine_cfg, model)
                        .with_issuer(format!(
                            "pour-inference/{}-{}/w{w}",
                            worker_name.as_deref().unwrap_or("all"),
                            now_ns() / 1_000_000
                        ))
                        .with_worker(worker_name.as_deref().unwrap_or_default()),
                    rx,
                    out,
                    tick,
                    batch_window,
                    snaps,
                );
            })
            .map_err(zerr)?;
    }
    for r in ready {
        r.recv().map_err(zerr)??;
    }
    let router = Arc::new(Router::new(senders, shard.clone()));
    let membership = match (sharded, &shard) {
        (Some((site, _)), Some(shard)) => {
            Some(crate::membership::join(&session, site, shard.clone(), log.clone()).await?)
        }
        _ => None,
    };
    let subscribers = ingest::subscribe(&session, site, router.clone()).await?;
    let mut tasks = Vec::new();

    // Targets, operator commands and container choices.
    for kind in [Queryable::Target, Queryable::Control, Queryable::Container] {
        let queryable = session
            .declare_queryable(keys::queryable_of_all_cells(site, kind)?)
            .await
            .map_err(zerr)?;
        let router = router.clone();
        tasks.push(tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                if let Ok(key) = keys::parse(query.key_expr().as_str())
                    && !router.answers(key.cell())
                {
                    // Another worker's cell: dropping the query lets the
                    // asker's get finish with that worker's reply alone.
                    continue;
                }
                let router = router.clone();
                tokio::spawn(async move {
                    let reply = match kind {
                        Queryable::Control => answer_control(&router, &query).await,
                        Queryable::Container => answer_container(&router, &query).await,
                        _ => answer_target(&router, &query).await,
                    };
                    let _ = query.reply(query.key_expr().clone(), encode(&reply)).await;
                });
            }
        }));
    }
    tasks.push(tokio::spawn(async move {
        // The sensor subscribers live as long as the service's tasks.
        let _keep = subscribers;
        std::future::pending::<()>().await
    }));

    // Pour history, for the gateway (which reaches the log only through Zenoh).
    if let Some(site) = site {
        let pours_q = session
            .declare_queryable(keys::service_pours(site)?)
            .await
            .map_err(zerr)?;
        let log = log.clone();
        tasks.push(tokio::spawn(async move {
            while let Ok(query) = pours_q.recv_async().await {
                let body = answer_pours(&log, query.parameters().as_str());
                let _ = query.reply(query.key_expr().clone(), body).await;
            }
        }));
    }

    // Publications.
    let (s, l, r) = (session.clone(), log.clone(), router.clone());
    tasks.push(publish::spawn(s, l, r, sharded.is_some(), out_rx));

    // Stats, once a second.
    {
        let (session, snapshot, router) = (session.clone(), snapshot.clone(), router.clone());
        let stats_key = keys::service_stats(site.unwrap_or("all"))?;
        let workers = cfg.workers.max(1);
        let model_id = cfg.model.display().to_string();
        tasks.push(tokio::spawn(async move {
            let mut every = tokio::time::interval(Duration::from_secs(1));
            loop {
                every.tick().await;
                let mut total = ServiceSnapshot {
                    time_ns: now_ns(),
                    model: model_id.clone(),
                    workers,
                    unroutable: router.lost(),
                    ..ServiceSnapshot::default()
                };
                if let Some((me, live)) = router.membership() {
                    total.worker = me;
                    total.live_workers = live;
                }
                if let Ok(parts) = per_worker.lock() {
                    total.merge(&parts);
                }
                if let Ok(json) = serde_json::to_vec(&total) {
                    let _ = session.put(&stats_key, json).await;
                }
                if let Ok(mut s) = snapshot.lock() {
                    *s = total;
                }
            }
        }));
    }
    Ok(Service {
        snapshot,
        log,
        tasks,
        _membership: membership,
    })
}

fn worker_loop(
    index: usize,
    mut engine: Engine,
    rx: Receiver<Routed>,
    out: UnboundedSender<(CellId, Outbound)>,
    tick: Duration,
    batch_window: Duration,
    snaps: Arc<Mutex<Vec<ServiceSnapshot>>>,
) {
    let mut outputs = Vec::new();
    let mut next_tick = Instant::now() + tick;
    let mut next_snapshot = Instant::now();
    loop {
        let wait = next_tick.saturating_duration_since(Instant::now());
        match rx.recv_timeout(wait) {
            Ok((cell, msg, _received)) => {
                engine.handle(&cell, msg, now_ns(), &mut outputs);
                // Gather what arrives within the batch window, then run every
                // due frame in one batch: fewer, larger model calls and fewer
                // wake-ups, for at most `batch_window` of queueing delay.
                let until = Instant::now() + batch_window;
                loop {
                    let left = until.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        break;
                    }
                    match rx.recv_timeout(left) {
                        Ok((cell, msg, _)) => engine.handle(&cell, msg, now_ns(), &mut outputs),
                        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => break,
                        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return,
                    }
                }
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return,
        }
        if let Err(e) = engine.run_due(now_ns(), &mut outputs) {
            tracing::error!(worker = index, "model call failed: {e}");
        }
        if Instant::now() >= next_tick {
            engine.tick(now_ns(), &mut outputs);
            next_tick = Instant::now() + tick;
        }
        for o in outputs.drain(..) {
            if out.send(o).is_err() {
                return;
            }
        }
        if Instant::now() >= next_snapshot {
            next_snapshot = Instant::now() + Duration::from_millis(500);
            let s = snapshot_of(&engine);
            if let Ok(mut all) = snaps.lock()
                && let Some(slot) = all.get_mut(index)
            {
                *slot = s;
            }
        }
    }
}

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
                latency_p50_ms,
                latency_p99_ms,
                state: engine
                    .status(id)
                    .and_then(|st| pour_proto::v1::PourState::try_from(st.state).ok())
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
        ..ServiceSnapshot::default()
    }
}
