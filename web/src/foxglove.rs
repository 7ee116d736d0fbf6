//! Foxglove live: a WebSocket server speaking the Foxglove protocol
//! (subprotocol `foxglove.sdk.v1`, or its first name `foxglove.websocket.v1`
//! through the [`door`]) that advertises every stream of every cell of the
//! site as a channel (topic = Zenoh key, encoding and schema `protobuf`, as
//! in the recordings) and forwards Zenoh samples byte for byte as they
//! arrive; and each cell's audio as a spectrogram image ([`waterfall`]).
//!
//! A cell's channels appear when the cell is heard (a status, an agent's
//! token) and go when it is forgotten ([`plan`]). A Zenoh key is subscribed
//! only while a Foxglove client subscribes to its channel, so an idle
//! bridge costs the site two discovery subscribers. The server has no
//! authentication: see `docs/foxglove.md`.

pub mod door;
pub mod plan;
pub mod waterfall;

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, LazyLock, Mutex};
use std::time::Duration;

use foxglove::schemas::RawImage;
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{ChannelBuilder, ChannelId, Context, Encode, PartialMetadata, RawChannel, Schema};
use pour_proto::keys::{self, CellId, Key, KeyError, Stream};
use pour_zenoh::zenoh::Session;
use pour_zenoh::zenoh::pubsub::Subscriber;
use pour_zenoh::zenoh::sample::{Sample, SampleKind};
use prost::Message;
use tokio::sync::mpsc;

pub use plan::{CHANNELS_PER_CELL, DEFAULT_ADDR, Listen, MAX_CELLS, MAX_CHANNELS, parse_listen};
use plan::{Cells, Change, Feed, Subscriptions};
use waterfall::Waterfall;

/// How often silent cells are looked for.
const EXPIRE_EVERY: Duration = Duration::from_secs(5);
/// Discovery samples queued for the bridge's task; beyond, they are
/// dropped (counted): a status comes again within half a second.
const DISCOVERY_QUEUE: usize = 4096;

#[derive(Debug, thiserror::Error)]
pub enum FoxgloveError {
    /// Told in one line (the crate's error already names the OS error).
    #[error("binding the Foxglove bridge at {addr}: {cause}")]
    Bind {
        addr: SocketAddr,
        cause: std::io::Error,
    },
    #[error("starting the Foxglove server: {0}")]
    Server(foxglove::FoxgloveError),
    #[error("the Foxglove bridge's Zenoh subscriptions: {0}")]
    Zenoh(String),
    #[error(transparent)]
    Key(#[from] KeyError),
}

/// Counters of the bridge (gauges and totals).
#[derive(Debug, Default)]
pub struct BridgeStats {
    pub cells: AtomicU64,
    pub channels: AtomicU64,
    /// Zenoh subscribers forwarding to a channel now.
    pub zenoh_subscriptions: AtomicU64,
    pub clients: AtomicU64,
    /// Samples passed on to subscribed clients.
    pub forwarded: AtomicU64,
    /// Samples that did not decode as their stream's message (not passed on).
    pub malformed: AtomicU64,
    /// New cells not advertised because [`MAX_CELLS`] were.
    pub refused_cells: AtomicU64,
    /// Discovery samples dropped because the bridge's queue was full.
    pub dropped_discovery: AtomicU64,
    /// Clients turned away because [`door::MAX_CLIENTS`] were connected.
    pub refused_clients: AtomicU64,
    /// Clients whose handshake was too slow, too large or malformed.
    pub refused_handshakes: AtomicU64,
}

/// [`BridgeStats`] read at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct StatsSnapshot {
    pub cells: u64,
    pub channels: u64,
    pub zenoh_subscriptions: u64,
    pub clients: u64,
    pub forwarded: u64,
    pub malformed: u64,
    pub refused_cells: u64,
    pub dropped_discovery: u64,
    pub refused_clients: u64,
    pub refused_handshakes: u64,
}

impl BridgeStats {
    pub fn snapshot(&self) -> StatsSnapshot {
        let r = |a: &AtomicU64| a.load(Ordering::Relaxed);
        StatsSnapshot {
            cells: r(&self.cells),
            channels: r(&self.channels),
            zenoh_subscriptions: r(&self.zenoh_subscriptions),
            clients: r(&self.clients),
            forwarded: r(&self.forwarded),
            malformed: r(&self.malformed),
            refused_cells: r(&self.refused_cells),
            dropped_discovery: r(&self.dropped_discovery),
            refused_clients: r(&self.refused_clients),
            refused_handshakes: r(&self.refused_handshakes),
        }
    }
}

/// The running bridge; dropping it stops the server and its subscriptions.
#[derive(Debug)]
pub struct Bridge {
    /// Where it listens (the port chosen when 0 was asked).
    pub addr: SocketAddr,
    pub stats: Arc<BridgeStats>,
    server: Option<foxglove::WebSocketServerHandle>,
    task: tokio::task::JoinHandle<()>,
    door: tokio::task::JoinHandle<()>,
    _discovery: Vec<Subscriber<()>>,
}

impl Drop for Bridge {
    fn drop(&mut self) {
        self.task.abort();
        self.door.abort();
        if let Some(server) = self.server.take() {
            // Dropping the shutdown handle aborts the clients' tasks at once.
            drop(server.stop());
        }
    }
}

/// Carries out `--foxglove`: `None` when it is off, or when the default
/// address is taken (a warning says so); an address that was given must bind.
pub async fn start_as(
    listen: Listen,
    session: Session,
    site: &str,
) -> Result<Option<Bridge>, FoxgloveError> {
    let Listen::At { addr, required } = listen else {
        return Ok(None);
    };
    if !addr.ip().is_loopback() {
        tracing::warn!(
            "the Foxglove bridge at {addr} has no authentication: anyone who reaches it reads every stream of site {site:?}"
        );
    }
    match start(session, site, addr).await {
        Ok(bridge) => {
            tracing::info!("Foxglove at ws://{}", bridge.addr);
            Ok(Some(bridge))
        }
        Err(e @ FoxgloveError::Bind { .. }) if !required => {
            tracing::warn!("{e}; going on without Foxglove (--foxglove ADDR for another address)");
            Ok(None)
        }
        Err(e) => Err(e),
    }
}

/// Starts the bridge of `site` at `addr`.
pub async fn start(
    session: Session,
    site: &str,
    addr: SocketAddr,
) -> Result<Bridge, FoxgloveError> {
    keys::validate_id(keys::IdKind::Site, site)?;
    let stats = Arc::new(BridgeStats::default());
    // Discovery first: a server dropped on a later error would run on.
    // What it hears waits in the queue for the task.
    let (disc_tx, disc_rx) = mpsc::channel(DISCOVERY_QUEUE);
    let discovery = discover(&session, site, disc_tx, stats.clone()).await?;
    // The door first: failing to bind the address given is the one error
    // a user can do something about (another port).
    let door = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|cause| FoxgloveError::Bind { addr, cause })?;
    let bound = door.local_addr().unwrap_or(addr);
    let ctx = Context::new();
    let (sub_tx, sub_rx) = mpsc::unbounded_channel();
    let listener = Arc::new(Listener {
        tx: sub_tx,
        stats: stats.clone(),
    });
    // The crate's server listens behind the door, on a loopback port.
    let server = foxglove::WebSocketServer::new()
        .name(format!("pour-web {site}"))
        .bind("127.0.0.1", 0)
        .context(&ctx)
        .listener(listener)
        .start()
        .await
        .map_err(FoxgloveError::Server)?;
    let inner = SocketAddr::from(([127, 0, 0, 1], server.port()));
    let door = tokio::spawn(door::serve(door, inner, stats.clone()));
    let task = Task {
        session,
        ctx,
        stats: stats.clone(),
        cells: Cells::default(),
        channels: BTreeMap::new(),
        by_id: HashMap::new(),
        subs: Subscriptions::default(),
        zenoh: HashMap::new(),
    };
    let task = tokio::spawn(task.run(sub_rx, disc_rx));
    Ok(Bridge {
        addr: bound,
        stats,
        server: Some(server),
        task,
        door,
        _discovery: discovery,
    })
}

/// A Foxglove client's subscription, from the server's callbacks.
#[derive(Debug)]
enum ClientEvent {
    Subscribe(ChannelId),
    Unsubscribe(ChannelId),
}

/// What tells the bridge a cell exists.
#[derive(Debug)]
enum Discovery {
    Status(CellId),
    Agent {
        cell: CellId,
        agent: String,
        present: bool,
    },
}

/// The server's callbacks run in a client's poll loop and must not block:
/// they only queue the event for the bridge's task.
struct Listener {
    tx: mpsc::UnboundedSender<ClientEvent>,
    stats: Arc<BridgeStats>,
}

impl ServerListener for Listener {
    fn on_subscribe(&self, _client: Client, channel: ChannelView) {
        let _ = self.tx.send(ClientEvent::Subscribe(channel.id()));
    }

    fn on_unsubscribe(&self, _client: Client, channel: ChannelView) {
        let _ = self.tx.send(ClientEvent::Unsubscribe(channel.id()));
    }

    fn on_client_connect(&self) {
        self.stats.clients.fetch_add(1, Ordering::Relaxed);
    }

    fn on_client_disconnect(&self) {
        let _ = self
            .stats
            .clients
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1));
    }
}

/// The statuses and agents' tokens of every cell of `site`.
async fn discover(
    session: &Session,
    site: &str,
    tx: mpsc::Sender<Discovery>,
    stats: Arc<BridgeStats>,
) -> Result<Vec<Subscriber<()>>, FoxgloveError> {
    let zerr = |e: pour_zenoh::zenoh::Error| FoxgloveError::Zenoh(e.to_string());
    let queue = move |tx: &mpsc::Sender<Discovery>, d: Discovery| {
        if tx.try_send(d).is_err() {
            stats.dropped_discovery.fetch_add(1, Ordering::Relaxed);
        }
    };
    let (t, q) = (tx.clone(), queue.clone());
    let status = session
        .declare_subscriber(keys::stream_of_all_cells(Some(site), Stream::Status)?)
        .callback(move |s: Sample| {
            if let Ok(Key::Stream { cell, .. }) = keys::parse(s.key_expr().as_str()) {
                q(&t, Discovery::Status(cell));
            }
        })
        .await
        .map_err(zerr)?;
    let alive = session
        .liveliness()
        .declare_subscriber(keys::liveliness_of_all_cells(Some(site))?)
        .history(true)
        .callback(move |s: Sample| {
            if let Some((cell, agent)) = keys::alive_of_key(s.key_expr().as_str()) {
                let present = s.kind() == SampleKind::Put;
                queue(
                    &tx,
                    Discovery::Agent {
                        cell,
                        agent,
                        present,
                    },
                );
            }
        })
        .await
        .map_err(zerr)?;
    Ok(vec![status, alive])
}

/// The descriptor set without its source info (comments): what Foxglove
/// needs to decode, in a quarter of the bytes (it is in every advertisement).
fn schema_data() -> &'static [u8] {
    static DATA: LazyLock<Vec<u8>> =
        LazyLock::new(|| {
            match prost_types::FileDescriptorSet::decode(pour_proto::FILE_DESCRIPTOR_SET) {
                Ok(mut set) => {
                    for f in &mut set.file {
                        f.source_code_info = None;
                    }
                    set.encode_to_vec()
                }
                Err(_) => pour_proto::FILE_DESCRIPTOR_SET.to_vec(),
            }
        });
    &DATA
}

/// A sample's time: the Zenoh timestamp when it has one, else its arrival.
fn log_time(sample: &Sample) -> u64 {
    let stamped = sample.timestamp().and_then(|t| {
        t.get_time()
            .to_system_time()
            .duration_since(std::time::UNIX_EPOCH)
            .ok()
    });
    match stamped {
        Some(d) => u64::try_from(d.as_nanos()).unwrap_or(u64::MAX),
        None => pour_zenoh::now_ns().max(0) as u64,
    }
}

/// The bridge's state, owned by one task: the only place it changes.
struct Task {
    session: Session,
    ctx: Arc<Context>,
    stats: Arc<BridgeStats>,
    cells: Cells,
    channels: BTreeMap<CellId, Vec<Arc<RawChannel>>>,
    /// Each channel, what it carries and the Zenoh key it is made from.
    by_id: HashMap<ChannelId, (Arc<RawChannel>, Feed, String)>,
    subs: Subscriptions<ChannelId>,
    zenoh: HashMap<ChannelId, Subscriber<()>>,
}

impl Task {
    async fn run(
        mut self,
        mut clients: mpsc::UnboundedReceiver<ClientEvent>,
        mut discovery: mpsc::Receiver<Discovery>,
    ) {
        let mut expire = tokio::time::interval(EXPIRE_EVERY);
        expire.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            tokio::select! {
                Some(ev) = clients.recv() => self.client(ev).await,
                Some(d) = discovery.recv() => {
                    let now = pour_zenoh::now_ns();
                    let change = match d {
                        Discovery::Status(cell) => self.cells.heard(&cell, now),
                        Discovery::Agent { cell, agent, present } => {
                            self.cells.agent(&cell, &agent, present, now)
                        }
                    };
                    if let Some(c) = change {
                        self.apply(c);
                    }
                    self.count_refused();
                }
                _ = expire.tick() => {
                    for c in self.cells.expire(pour_zenoh::now_ns()) {
                        self.apply(c);
                    }
                }
                else => break,
            }
        }
    }

    async fn client(&mut self, ev: ClientEvent) {
        match ev {
            ClientEvent::Subscribe(id) => {
                if self.subs.subscribe(id) {
                    self.declare(id).await;
                }
            }
            ClientEvent::Unsubscribe(id) => {
                if self.subs.unsubscribe(id)
                    && let Some(sub) = self.zenoh.remove(&id)
                {
                    tracing::info!("Foxglove: unsubscribed {}", sub.key_expr());
                    drop(sub);
                }
            }
        }
        self.stats
            .zenoh_subscriptions
            .store(self.zenoh.len() as u64, Ordering::Relaxed);
    }

    /// Subscribes to the channel's key on Zenoh, forwarding what decodes.
    async fn declare(&mut self, id: ChannelId) {
        // A channel removed since the client subscribed: nothing to forward.
        let Some((channel, feed, key)) = self.by_id.get(&id).cloned() else {
            return;
        };
        let forward = forwarder(feed, channel.clone(), self.stats.clone());
        let declared = self.session.declare_subscriber(key).callback(forward).await;
        match declared {
            Ok(sub) => {
                tracing::info!("Foxglove: subscribed {}", channel.topic());
                self.zenoh.insert(id, sub);
            }
            Err(e) => tracing::warn!("Foxglove: subscribing {}: {e}", channel.topic()),
        }
    }

    fn apply(&mut self, change: Change) {
        match change {
            Change::Added(cell) => self.advertise(cell),
            Change::Removed(cell) => {
                for ch in self.channels.remove(&cell).unwrap_or_default() {
                    self.by_id.remove(&ch.id());
                    // Subscribed clients are told, and unsubscribe.
                    ch.close();
                }
                tracing::info!("Foxglove: {cell} forgotten, its channels removed");
            }
            Change::Full(cell) => tracing::warn!(
                "Foxglove: {MAX_CELLS} cells advertised, the most there may be; {cell} and further new cells are not, until a cell is forgotten"
            ),
        }
        self.stats
            .cells
            .store(self.channels.len() as u64, Ordering::Relaxed);
        self.stats
            .channels
            .store(self.by_id.len() as u64, Ordering::Relaxed);
    }

    fn count_refused(&self) {
        self.stats
            .refused_cells
            .store(self.cells.refused, Ordering::Relaxed);
    }

    fn advertise(&mut self, cell: CellId) {
        let mut built = Vec::new();
        for spec in plan::channels_of(&cell) {
            let schema = match spec.feed {
                Feed::Stream(_) => Some(Schema::new(
                    spec.schema_name,
                    "protobuf",
                    Cow::Borrowed(schema_data()),
                )),
                Feed::Spectrogram => RawImage::get_schema(),
            };
            let channel = ChannelBuilder::new(spec.topic.clone())
                .context(&self.ctx)
                .message_encoding("protobuf")
                .schema(schema)
                .add_metadata("site", cell.site())
                .add_metadata("cell", cell.cell())
                .build_raw();
            match channel {
                Ok(ch) => {
                    let key = cell.stream(spec.feed.source());
                    self.by_id.insert(ch.id(), (ch.clone(), spec.feed, key));
                    built.push(ch);
                }
                Err(e) => tracing::warn!("Foxglove: channel {}: {e}", spec.topic),
            }
        }
        tracing::info!("Foxglove: {cell} advertised ({} channels)", built.len());
        self.channels.insert(cell, built);
    }
}

/// What a Zenoh subscriber of `feed` does with a sample: a stream's is
/// passed on if it decodes; the audio of a spectrogram becomes an image
/// every few frames.
fn forwarder(
    feed: Feed,
    channel: Arc<RawChannel>,
    stats: Arc<BridgeStats>,
) -> impl Fn(Sample) + Send + Sync + 'static {
    let waterfall = Mutex::new(Waterfall::default());
    let frame_id = channel.metadata().get("cell").cloned().unwrap_or_default();
    move |s: Sample| {
        let bytes = s.payload().to_bytes();
        let time_ns = log_time(&s);
        let malformed = || stats.malformed.fetch_add(1, Ordering::Relaxed);
        let out = match feed {
            Feed::Stream(stream) => {
                if !pour_proto::decodes(stream, &bytes) {
                    malformed();
                    return;
                }
                bytes.into_owned()
            }
            Feed::Spectrogram => {
                let Ok(frame) = pour_proto::v1::AudioFrame::decode(&bytes[..]) else {
                    malformed();
                    return;
                };
                let Ok(mut w) = waterfall.lock() else { return };
                if !w.push(&frame) {
                    return;
                }
                w.image(time_ns, &frame_id).encode_to_vec()
            }
        };
        channel.log_with_meta(&out, PartialMetadata::with_log_time(time_ns));
        stats.forwarded.fetch_add(1, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schema_decodes_every_stream_and_is_smaller_without_comments() {
        let data = schema_data();
        assert!(data.len() <= pour_proto::FILE_DESCRIPTOR_SET.len());
        let set = prost_types::FileDescriptorSet::decode(data).unwrap();
        let names = pour_proto::message_names(&set);
        for s in Stream::ALL {
            assert!(names.contains(&pour_proto::schema_name(s)));
        }
        assert!(set.file.iter().all(|f| f.source_code_info.is_none()));
    }
}
