//! The composition root: [`start`] wires the shell's parts on one Zenoh
//! session and returns the running [`Service`].
//!
//! Sensor payloads come in through `ingest`, queries through
//! [`crate::queries`]; the `router` hands both to the worker threads
//! (`worker`: one [`crate::engine::Engine`] and ONNX session each); their
//! outputs go out through `publish`, and `report` publishes the stats. With
//! a site and a worker id, [`crate::membership`] shares the site's cells
//! with its other workers.

use std::sync::{Arc, Mutex};

use pour_proto::keys;
use pour_zenoh::now_ns;
use pour_zenoh::zenoh::Session;

pub use crate::config::ServiceConfig;
pub use crate::error::ServiceError;
use crate::error::zerr;
use crate::exclusive::Claim;
use crate::handover::Ownership;
use crate::membership::Membership;
use crate::pourlog::PourLog;
use crate::report::Report;
use crate::router::Router;
use crate::stats::ServiceSnapshot;
use crate::worker::Snapshots;
use crate::{calibrations, ingest, membership, publish, queries, worker};

/// A running service; dropping it stops the workers.
#[derive(Debug)]
pub struct Service {
    pub snapshot: Arc<Mutex<ServiceSnapshot>>,
    pub log: Arc<Mutex<PourLog>>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    _membership: Option<Membership>,
    claim: Option<Arc<Claim>>,
}

impl Service {
    /// Why this service gave its cells up to an older claim, once it has
    /// (pending for ever while it holds them, or without a site).
    pub async fn lost(&self) -> String {
        match &self.claim {
            Some(c) => c.lost().await,
            None => std::future::pending().await,
        }
    }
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
    // Pours a killed predecessor of this worker left running end as aborted.
    if let Ok(log) = log.lock() {
        log.abort_left_running(now_ns())?;
    }
    let sharded = site.zip(cfg.worker.as_deref());
    if let Some((_, worker)) = sharded {
        keys::validate_id(keys::IdKind::Worker, worker)?;
    }
    let claim = match site {
        Some(site) => Some(crate::exclusive::claim(&session, site, cfg.worker.as_deref()).await?),
        None => None,
    };
    let issuer = format!(
        "pour-inference/{}-{}",
        sharded.map_or("all", |(_, w)| w),
        claim.as_ref().map_or_else(
            || (now_ns() / 1_000_000).to_string(),
            |c| c.instance.clone()
        )
    );
    let shard = sharded.map(|(_, w)| Arc::new(Mutex::new(Ownership::new(w, now_ns()))));
    let (out_tx, out_rx) = publish::Outputs::channel();
    let workers = cfg.workers.max(1);
    let parts: Snapshots = Arc::new(Mutex::new(vec![ServiceSnapshot::default(); workers]));
    let book = log
        .lock()
        .map_err(zerr)
        .and_then(|log| calibrations::load(&log))?;
    let queues = worker::spawn(&cfg, &out_tx, &parts, &book, &issuer)?;
    let router = Arc::new(Router::new(queues, shard.clone()));
    let membership = match (sharded, shard) {
        (Some((site, _)), Some(shard)) => {
            Some(membership::join(&session, site, shard, log.clone(), book.clone()).await?)
        }
        _ => None,
    };
    let subscribers = ingest::subscribe(&session, site, router.clone()).await?;
    let mut tasks = queries::serve_cells(&session, site, &router).await?;
    tasks.push(tokio::spawn(async move {
        // The sensor subscribers live as long as the service's tasks.
        let _keep = subscribers;
        std::future::pending::<()>().await
    }));
    if let Some(site) = site {
        tasks.push(queries::serve_pours(&session, site, log.clone()).await?);
        tasks.push(queries::serve_acks(&session, site, log.clone()).await?);
        tasks.push(calibrations::serve(&session, site, log.clone(), book).await?);
    }
    let (s, l, r) = (session.clone(), log.clone(), router.clone());
    let keys = cfg.command_keys.clone();
    let log_failures = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let failures = log_failures.clone();
    let publisher = publish::spawn(s, l, r, sharded.is_some(), keys, failures, out_rx);
    let claim = claim.map(Arc::new);
    if let Some(claim) = claim.clone() {
        tasks.push(give_up_when_lost(claim, publisher.abort_handle()));
    }
    tasks.push(publisher);
    let snapshot = Arc::new(Mutex::new(ServiceSnapshot::default()));
    let report = Report {
        key: keys::service_stats(site.unwrap_or("all"))?,
        session,
        model: cfg.model.display().to_string(),
        router,
        workers,
        parts,
        snapshot: snapshot.clone(),
        log_failures,
    };
    tasks.push(report.spawn());
    Ok(Service {
        snapshot,
        log,
        tasks,
        _membership: membership,
        claim,
    })
}

/// Stops publishing (commands, estimates) the moment an older claim on
/// the same cells is heard.
fn give_up_when_lost(
    claim: Arc<Claim>,
    publisher: tokio::task::AbortHandle,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let why = claim.lost().await;
        publisher.abort();
        tracing::error!("stopped publishing: {why}");
    })
}
