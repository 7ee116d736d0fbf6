//! The output side of the shell: what the workers produce goes out on the
//! cell's keys (estimates, statuses, profiles, robot commands), and each
//! ended pour into the pour log (and, sharded, to the other workers' logs).

use std::sync::{Arc, Mutex};

use pour_proto::keys::{self, CellId, Stream};
use pour_zenoh::zenoh::Session;
use pour_zenoh::{encode, now_ns};
use tokio::sync::mpsc::UnboundedReceiver;
use tokio::task::JoinHandle;

use crate::declared::Publishers;
use crate::engine::{Outbound, PourSummary};
use crate::pourlog::{PourLog, to_record};
use crate::router::Router;

/// Publishes the workers' outputs until every worker has gone.
pub(crate) fn spawn(
    session: Session,
    log: Arc<Mutex<PourLog>>,
    router: Arc<Router>,
    sharded: bool,
    mut outputs: UnboundedReceiver<(CellId, Outbound)>,
) -> JoinHandle<()> {
    tokio::spawn(async move {
        let mut publishers = Publishers::default();
        while let Some((cell, out)) = outputs.recv().await {
            let (stream, bytes) = match out {
                Outbound::Estimate(m) => (Stream::EstHeight, encode(&m)),
                Outbound::Status(m) => {
                    router.own_status(&cell, &m);
                    (Stream::Status, encode(&m))
                }
                Outbound::Profile(m) => (Stream::Profile, encode(&m)),
                Outbound::Robot(m) => (Stream::Cmd, encode(&m)),
                Outbound::PourEnded(summary) => {
                    log_pour(&session, &log, sharded, &cell, &summary).await;
                    continue;
                }
            };
            publishers.put(&session, &cell, stream, bytes).await;
        }
    })
}

/// Records an ended pour in this worker's log and, `sharded`, sends it to
/// the other workers' logs too.
async fn log_pour(
    session: &Session,
    log: &Mutex<PourLog>,
    sharded: bool,
    cell: &CellId,
    summary: &PourSummary,
) {
    let ended_ns = now_ns();
    if let Ok(log) = log.lock()
        && let Err(e) = log.record(&cell.to_string(), summary, ended_ns)
    {
        tracing::error!(%cell, "pour log: {e}");
    }
    if sharded {
        // The other workers' logs keep it too.
        let record = encode(&to_record(summary, ended_ns));
        if let Err(e) = session.put(keys::pour_record(cell), record).await {
            tracing::warn!(%cell, "publishing the pour record: {e}");
        }
    }
}
