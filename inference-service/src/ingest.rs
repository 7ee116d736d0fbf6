//! The sensor side of the shell: one subscriber per stream (audio, F/T,
//! scale, and the robot bridges' reports) over every cell of the site. A payload goes to its cell's worker
//! through the [`Router`]; a cell heard for the first time is asked for its
//! description and has its keys declared ([`pin_routes`]).

use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use pour_proto::keys::{self, CellId, Key, Queryable, Stream};
use pour_proto::v1::CellInfo;
use pour_zenoh::decode;
use pour_zenoh::zenoh::Session;
use pour_zenoh::zenoh::pubsub::Subscriber;
use pour_zenoh::zenoh::sample::Sample;

use crate::declared::{Pinned, pin_routes};
use crate::engine::Inbound;
use crate::error::{ServiceError, zerr};
use crate::handover::Route;
use crate::router::Router;

/// What the subscribers share: the cells heard so far and their declared keys.
#[derive(Clone)]
struct Ingest {
    session: Session,
    router: Arc<Router>,
    known: Arc<Mutex<HashSet<CellId>>>,
    pinned: Pinned,
}

/// Subscribes to the sensor streams of every cell (of `site`, or of all
/// sites); the subscribers live as long as the returned values.
pub(crate) async fn subscribe(
    session: &Session,
    site: Option<&str>,
    router: Arc<Router>,
) -> Result<Vec<Subscriber<()>>, ServiceError> {
    let ingest = Ingest {
        session: session.clone(),
        router,
        known: Arc::default(),
        pinned: Arc::default(),
    };
    let mut subscribers = Vec::new();
    for stream in [Stream::Audio, Stream::Ft, Stream::Scale] {
        let key = keys::stream_of_all_cells(site, stream)?;
        let ingest = ingest.clone();
        let sub = session
            .declare_subscriber(&key)
            .callback(move |sample| ingest.on_sample(&sample))
            .await
            .map_err(zerr)?;
        subscribers.push(sub);
    }
    // The robots' reports: only for cells this worker already serves.
    let key = keys::stream_of_all_cells(site, Stream::Robot)?;
    let router = ingest.router.clone();
    let sub = session
        .declare_subscriber(&key)
        .callback(move |sample| {
            if let Ok(Key::Stream { cell, .. }) = keys::parse(sample.key_expr().as_str())
                && router.answers(&cell)
            {
                router.send(cell, Inbound::Robot(sample.payload().to_bytes().to_vec()));
            }
        })
        .await
        .map_err(zerr)?;
    subscribers.push(sub);
    Ok(subscribers)
}

impl Ingest {
    fn on_sample(&self, sample: &Sample) {
        let key = sample.key_expr().as_str();
        let Ok(Key::Stream { cell, stream }) = keys::parse(key) else {
            self.router.count_unroutable();
            return;
        };
        match self.router.route(&cell) {
            Route::Drop => return,
            Route::Serve => {}
            Route::Adopt { previous } => {
                // Ask its info again: the engine starts the cell afresh.
                self.forget(&cell);
                self.router.send(cell.clone(), Inbound::Adopt(previous));
            }
            Route::Release => {
                self.forget(&cell);
                self.router.send(cell, Inbound::Release);
                return;
            }
        }
        let bytes = sample.payload().to_bytes().to_vec();
        let msg = match stream {
            Stream::Audio => Inbound::Audio(bytes),
            Stream::Ft => Inbound::Ft(bytes),
            _ => Inbound::Scale(bytes),
        };
        let first = self
            .known
            .lock()
            .map(|mut k| k.insert(cell.clone()))
            .unwrap_or(false);
        if first {
            ask_info(self.session.clone(), self.router.clone(), cell.clone());
            pin_routes(self.session.clone(), cell.clone(), self.pinned.clone());
        }
        self.router.send(cell, msg);
    }

    fn forget(&self, cell: &CellId) {
        if let Ok(mut k) = self.known.lock() {
            k.remove(cell);
        }
    }
}

/// Asks a new cell's agents for its description (container, liquid).
fn ask_info(session: Session, router: Arc<Router>, cell: CellId) {
    let Ok(handle) = tokio::runtime::Handle::try_current() else {
        return;
    };
    handle.spawn(async move {
        for attempt in 0..3u64 {
            let key = cell.queryable(Queryable::Info);
            if let Ok(replies) = session.get(&key).timeout(Duration::from_secs(2)).await {
                while let Ok(reply) = replies.recv_async().await {
                    if let Ok(sample) = reply.result() {
                        match decode::<CellInfo>(&key, sample.payload()) {
                            Ok(info) => {
                                router.send(cell.clone(), Inbound::Info(info));
                                return;
                            }
                            Err(e) => tracing::warn!(%cell, "{e}"),
                        }
                    }
                }
            }
            tokio::time::sleep(Duration::from_secs(2 + 3 * attempt)).await;
        }
        tracing::info!(%cell, "no cell info: container unknown (targets in mm only)");
    });
}
