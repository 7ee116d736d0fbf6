//! Declared key expressions of the service's hot paths: per-cell publishers
//! out and the sensor keys of known cells in.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use pour_proto::keys::{CellId, Stream};
use pour_zenoh::zenoh::Session;
use pour_zenoh::zenoh::key_expr::KeyExpr;
use pour_zenoh::zenoh::pubsub::Publisher;
use pour_zenoh::zenoh::qos::{CongestionControl, Priority};

/// One declared publisher per cell and stream: a declared key expression
/// travels as a number and receivers cache its routes, where a plain
/// `session.put` with a string key is parsed and matched on every message.
#[derive(Default)]
pub(crate) struct Publishers {
    by_key: HashMap<(CellId, Stream), Publisher<'static>>,
}

impl Publishers {
    pub(crate) async fn put(
        &mut self,
        session: &Session,
        cell: &CellId,
        stream: Stream,
        bytes: Vec<u8>,
    ) {
        let slot = (cell.clone(), stream);
        if !self.by_key.contains_key(&slot) {
            let key = cell.stream(stream);
            let declared = match session.declare_keyexpr(key.clone()).await {
                // A stop must overtake everything and never be dropped.
                Ok(ke) if stream == Stream::Cmd => {
                    session
                        .declare_publisher(ke)
                        .congestion_control(CongestionControl::Block)
                        .priority(Priority::RealTime)
                        .express(true)
                        .await
                }
                Ok(ke) => session.declare_publisher(ke).await,
                Err(e) => Err(e),
            };
            match declared {
                Ok(p) => {
                    self.by_key.insert(slot.clone(), p);
                }
                Err(e) => {
                    tracing::warn!(%key, "declaring a publisher failed: {e}");
                    if let Err(e) = session.put(&key, bytes).await {
                        tracing::warn!(%key, "publish failed: {e}");
                    }
                    return;
                }
            }
        }
        if let Some(p) = self.by_key.get(&slot)
            && let Err(e) = p.put(bytes).await
        {
            tracing::warn!(key = %p.key_expr(), "publish failed: {e}");
        }
    }
}

/// Key expressions declared for the sensor streams of known cells.
pub(crate) type Pinned = Arc<Mutex<Vec<KeyExpr<'static>>>>;

/// Declares a new cell's sensor keys in this session. Zenoh caches the
/// routes of declared resources; for keys it has never seen it matches each
/// arriving message against every subscription again (measured: the largest
/// cost of the service at 100 cells before this).
pub(crate) async fn pin_routes(session: Session, cell: CellId, pinned: Pinned) {
    {
        for stream in [Stream::Audio, Stream::Ft, Stream::Scale] {
            match session.declare_keyexpr(cell.stream(stream)).await {
                Ok(ke) => {
                    if let Ok(mut p) = pinned.lock() {
                        p.push(ke);
                    }
                }
                Err(e) => tracing::debug!(%cell, "declaring a key expression: {e}"),
            }
        }
    }
}
