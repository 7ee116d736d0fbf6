//! The autopilot over Zenoh: statuses and ground truth of every cell of a
//! site in, targets (with start) out through the service's `target`
//! queryable, ended pours out on a channel.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use pour_proto::keys::{self, CellId, Key, Queryable, Stream};
use pour_proto::v1::{GroundTruth, PourStatus, TargetReply, TargetRequest};
use pour_zenoh::zenoh::Session;
use pour_zenoh::{decode, encode};
use tokio::sync::mpsc::UnboundedSender;

use crate::autopilot::{Autopilot, AutopilotConfig, FinishedPour};

/// The running autopilot; dropping it stops it.
#[derive(Debug)]
pub struct Pilot {
    task: tokio::task::JoinHandle<()>,
}

impl Drop for Pilot {
    fn drop(&mut self) {
        self.task.abort();
    }
}

fn cell_of(key: &str) -> Option<CellId> {
    match keys::parse(key) {
        Ok(Key::Stream { cell, .. }) => Some(cell),
        _ => None,
    }
}

/// Starts driving every simulated cell of `site`.
pub async fn start(
    session: Session,
    site: &str,
    cfg: AutopilotConfig,
    ended: UnboundedSender<FinishedPour>,
) -> anyhow::Result<Pilot> {
    let pilot = Arc::new(Mutex::new(Autopilot::new(cfg)));
    let (p, tx) = (pilot.clone(), ended);
    let statuses = session
        .declare_subscriber(keys::stream_of_all_cells(Some(site), Stream::Status)?)
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let (Some(cell), Ok(status)) =
                (cell_of(key), decode::<PourStatus>(key, sample.payload()))
            else {
                return;
            };
            let finished = p.lock().ok().and_then(|mut a| a.on_status(&cell, status));
            if let Some(f) = finished {
                let _ = tx.send(f);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to statuses: {e}"))?;
    let p = pilot.clone();
    let truths = session
        .declare_subscriber(keys::stream_of_all_cells(Some(site), Stream::Truth)?)
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            if let (Some(cell), Ok(t)) =
                (cell_of(key), decode::<GroundTruth>(key, sample.payload()))
                && let Ok(mut a) = p.lock()
            {
                a.on_truth(&cell, t);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to ground truth: {e}"))?;
    let task = tokio::spawn(async move {
        let _keep = (statuses, truths);
        let mut every = tokio::time::interval(Duration::from_millis(100));
        loop {
            every.tick().await;
            let due = pilot
                .lock()
                .map(|mut a| a.due(pour_zenoh::now_ns()))
                .unwrap_or_default();
            for (cell, h) in due {
                tokio::spawn(set_target(session.clone(), cell, h));
            }
        }
    });
    Ok(Pilot { task })
}

async fn set_target(session: Session, cell: CellId, h_air_mm: f32) {
    let req = TargetRequest::start_at_h_air_mm(h_air_mm);
    let replies = session
        .get(cell.queryable(Queryable::Target))
        .payload(encode(&req))
        .timeout(Duration::from_secs(2))
        .await;
    let reply = match replies {
        Ok(r) => r.recv_async().await.ok(),
        Err(_) => None,
    };
    let answer = reply.and_then(|r| {
        r.result()
            .ok()
            .and_then(|s| decode::<TargetReply>("target reply", s.payload()).ok())
    });
    match answer {
        Some(r) if r.accepted => {
            tracing::info!(%cell, target_mm = r.target_h_air_mm, "autopilot: pour started")
        }
        Some(r) => tracing::warn!(%cell, "autopilot: target refused: {}", r.error),
        None => tracing::warn!(%cell, "autopilot: no inference service answered"),
    }
}
