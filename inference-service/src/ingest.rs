//! The sensor side of the shell: one subscriber per stream (audio, F/T,
//! scale, and the robot bridges' reports) over every cell of the site. A
//! payload goes to its cell's worker through the [`Router`]; a new cell is
//! served once it has streamed for half a second ([`probation`]), and is
//! then asked for its description and has its keys declared ([`pin_routes`]).

mod probation;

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

/// Cells this process asks about and declares keys for before it forgets
/// them all and starts again (the engines keep `EngineConfig::max_cells`
/// each).
const MAX_KNOWN: usize = 4096;

/// Whether a payload decodes, checked without keeping (or copying) it:
/// audio is read in place, F/T into this thread's one batch. The worker
/// reads it again the same way: neither allocates.
fn well_formed(stream: Stream, bytes: &[u8]) -> bool {
    use pour_proto::Message;
    use pour_proto::v1::{ScaleReading, WrenchBatch};
    use pour_proto::view::AudioFrameView;
    thread_local! {
        static WRENCH: std::cell::RefCell<WrenchBatch> = std::cell::RefCell::default();
    }
    match stream {
        Stream::Audio => AudioFrameView::decode(bytes).is_ok(),
        Stream::Ft => WRENCH.with_borrow_mut(|w| {
            w.clear();
            w.merge(bytes).is_ok()
        }),
        _ => ScaleReading::decode(bytes).is_ok(),
    }
}

/// What the subscribers share: the cells heard so far and their declared keys.
#[derive(Clone)]
struct Ingest {
    session: Session,
    router: Arc<Router>,
    known: Arc<Mutex<HashSet<CellId>>>,
    probation: Arc<Mutex<probation::Probation>>,
    pinned: Pinned,
    /// The service's runtime: a sample's callback may run on any thread
    /// (a publisher in the same process delivers on its own), and a new
    /// cell's info must be asked all the same.
    runtime: tokio::runtime::Handle,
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
        probation: Arc::default(),
        pinned: Arc::default(),
        runtime: tokio::runtime::Handle::current(),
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
        let mut adopted = false;
        match self.router.route(&cell) {
            Route::Drop => return,
            Route::Serve => {}
            Route::Adopt { previous } => {
                // Ask its info again: the engine starts the cell afresh.
                self.forget(&cell);
                self.router.send(cell.clone(), Inbound::Adopt(previous));
                adopted = true;
            }
            Route::Release => {
                self.forget(&cell);
                self.router.send(cell, Inbound::Release);
                return;
            }
        }
        let bytes = sample.payload().to_bytes().to_vec();
        let size = bytes.len();
        let well_formed = well_formed(stream, &bytes);
        let msg = match stream {
            Stream::Audio => Inbound::Audio(bytes),
            Stream::Ft => Inbound::Ft(bytes),
            _ => Inbound::Scale(bytes),
        };
        let known = self
            .known
            .lock()
            .map(|k| k.contains(&cell))
            .unwrap_or(false);
        if known || !well_formed {
            // A malformed payload goes to the engine to be counted there.
            self.router.send(cell, msg);
            return;
        }
        let proven = if adopted {
            Some(vec![msg])
        } else {
            self.probation
                .lock()
                .ok()
                .and_then(|mut p| p.hear(&cell, msg, size, pour_zenoh::steady_now_ns()))
        };
        let Some(held) = proven else { return };
        if self.admit(&cell) {
            let (s, r) = (self.session.clone(), self.router.clone());
            self.runtime.spawn(ask_info(s, r, cell.clone()));
            let (s, p) = (self.session.clone(), self.pinned.clone());
            self.runtime.spawn(pin_routes(s, cell.clone(), p));
        }
        self.router.send(cell, Inbound::Held(held));
    }

    /// Serves `cell` from now on (a cell handed over from another worker
    /// has proven itself there); whether it is new.
    fn admit(&self, cell: &CellId) -> bool {
        self.known
            .lock()
            .map(|mut k| {
                if k.len() >= MAX_KNOWN && !k.contains(cell) {
                    // Full: start afresh; real cells are asked again on
                    // their next sample.
                    tracing::warn!(cells = k.len(), "too many cells heard: forgetting them");
                    k.clear();
                    if let Ok(mut p) = self.pinned.lock() {
                        p.clear();
                    }
                }
                k.insert(cell.clone())
            })
            .unwrap_or(false)
    }

    fn forget(&self, cell: &CellId) {
        if let Ok(mut k) = self.known.lock() {
            k.remove(cell);
        }
    }
}

/// Asks a new cell's agents for its description (container, liquid).
async fn ask_info(session: Session, router: Arc<Router>, cell: CellId) {
    {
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
    }
}
