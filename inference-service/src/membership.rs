//! The Zenoh side of sharding: this worker's liveliness token, the live set
//! of the site's workers, the other workers' statuses, and the pour records
//! every worker copies into its own log. The decisions are
//! [`crate::handover`]'s; this file only feeds it.

use std::sync::{Arc, Mutex};

use pour_proto::keys::{self, Key, Stream};
use pour_proto::v1::{PourRecord, PourStatus};
use pour_zenoh::decode;
use pour_zenoh::zenoh::Session;
use pour_zenoh::zenoh::liveliness::LivelinessToken;
use pour_zenoh::zenoh::sample::SampleKind;

use crate::cell::SharedCalibrations;
use crate::error::{ServiceError, zerr};
use crate::handover::Ownership;
use crate::pourlog::{PourLog, from_record};

/// What keeps this worker a member of its site; dropping it leaves.
pub struct Membership {
    _token: LivelinessToken,
}

impl std::fmt::Debug for Membership {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Membership")
    }
}

/// Declares this worker, and follows the site's workers, their statuses and
/// their pour records (folding their end corrections into `book`).
pub async fn join(
    session: &Session,
    site: &str,
    shard: Arc<Mutex<Ownership>>,
    log: Arc<Mutex<PourLog>>,
    book: SharedCalibrations,
) -> Result<Membership, ServiceError> {
    let me = shard.lock().map(|s| s.me().to_owned()).map_err(zerr)?;
    // Follow the live set first, so this worker sees its own token arrive.
    let s = shard.clone();
    session
        .liveliness()
        .declare_subscriber(keys::workers_of_site(site)?)
        .history(true)
        .callback(move |sample| {
            let Some(worker) = keys::worker_of_key(sample.key_expr().as_str()) else {
                return;
            };
            let Ok(mut s) = s.lock() else { return };
            let changed = match sample.kind() {
                SampleKind::Put => s.join(worker),
                SampleKind::Delete => s.leave(worker),
            };
            if changed {
                tracing::info!(
                    worker,
                    joined = sample.kind() == SampleKind::Put,
                    live = s.live().len(),
                    "inference workers changed"
                );
            }
        })
        .background()
        .await
        .map_err(zerr)?;
    let token = session
        .liveliness()
        .declare_token(keys::worker_liveliness(site, &me)?)
        .await
        .map_err(zerr)?;

    let s = shard.clone();
    session
        .declare_subscriber(keys::stream_of_all_cells(Some(site), Stream::Status)?)
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let Ok(Key::Stream { cell, .. }) = keys::parse(key) else {
                return;
            };
            let Ok(status) = decode::<PourStatus>(key, sample.payload()) else {
                return;
            };
            if status.worker.is_empty() {
                return;
            }
            if let Ok(mut s) = s.lock() {
                s.other_status(&cell, status);
            }
        })
        .background()
        .await
        .map_err(zerr)?;

    session
        .declare_subscriber(keys::pour_records_of_site(site)?)
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let Some(cell) = keys::cell_of_pour_record(key) else {
                return;
            };
            let record = match decode::<PourRecord>(key, sample.payload()) {
                Ok(r) => r,
                Err(e) => {
                    tracing::warn!(%cell, "pour record: {e}");
                    return;
                }
            };
            let Some((summary, ended_ns)) = from_record(record) else {
                tracing::warn!(%cell, "pour record without a status");
                return;
            };
            if let Ok(log) = log.lock() {
                match log.record(&cell.to_string(), &summary, ended_ns) {
                    Ok(true) => {
                        tracing::debug!(%cell, "pour record copied");
                        // Another worker's pour taught the log; the engines
                        // here learn the same.
                        if let (Some(fit), Ok(mut book)) = (summary.end_correction_fit, book.lock())
                        {
                            book.learn(&summary.status.container_id, fit);
                        }
                    }
                    Ok(false) => {}
                    Err(e) => tracing::error!(%cell, "pour log: {e}"),
                }
            }
        })
        .background()
        .await
        .map_err(zerr)?;
    Ok(Membership { _token: token })
}
