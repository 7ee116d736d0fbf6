//! The Foxglove bridge's decisions, sans-IO: which cells are advertised,
//! which channels each has, when a Zenoh key must be subscribed, and the
//! `--foxglove` flag. The bridge in [`super`] only carries them out.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::hash::Hash;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};

use pour_proto::keys::{CellId, Stream};

/// Cells advertised at once: beyond it, new cells are refused (and logged)
/// until one is forgotten, so invented cell ids cannot grow the channel
/// table, nor every client's advertisements, without bound.
pub const MAX_CELLS: usize = 256;

/// A cell's channels: one per stream, and its spectrogram.
pub const CHANNELS_PER_CELL: usize = Stream::ALL.len() + 1;

/// Channels advertised at once, at most.
pub const MAX_CHANNELS: usize = MAX_CELLS * CHANNELS_PER_CELL;

/// The spectrogram's message: Foxglove's Image panel draws it.
pub const SPECTROGRAM_SCHEMA: &str = "foxglove.RawImage";

/// A cell with no agent token that has not been heard (status) for this
/// long is forgotten and its channels removed, ns.
pub const FORGET_NS: i64 = 30_000_000_000;

/// The port Foxglove users expect.
pub const DEFAULT_ADDR: SocketAddr =
    SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::new(127, 0, 0, 1), 8765));

/// Where the bridge listens, from `--foxglove ADDR|off`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Listen {
    /// No bridge.
    Off,
    /// `required`: the address was given, so failing to bind it fails the
    /// start; the default address is only tried (a second gateway or demo
    /// on the same host goes on without Foxglove, with a warning).
    At { addr: SocketAddr, required: bool },
}

impl Default for Listen {
    fn default() -> Self {
        Listen::At {
            addr: DEFAULT_ADDR,
            required: false,
        }
    }
}

/// Parses `--foxglove`: `off` (or `none`), or an address such as
/// `127.0.0.1:8765` (port 0: a free port).
pub fn parse_listen(s: &str) -> Result<Listen, String> {
    match s.trim() {
        "off" | "none" => Ok(Listen::Off),
        a => a
            .parse()
            .map(|addr| Listen::At {
                addr,
                required: true,
            })
            .map_err(|_| format!("{s:?}: an address like 127.0.0.1:8765, or off")),
    }
}

/// What a channel carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feed {
    /// A stream's samples, byte for byte.
    Stream(Stream),
    /// Images of the cell's audio, made by the bridge.
    Spectrogram,
}

impl Feed {
    /// The stream a subscription to this channel subscribes to on Zenoh.
    pub fn source(self) -> Stream {
        match self {
            Feed::Stream(s) => s,
            Feed::Spectrogram => Stream::Audio,
        }
    }
}

/// One channel of a cell: a stream's topic is its Zenoh key, as in the
/// recordings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelSpec {
    pub topic: String,
    pub feed: Feed,
    /// Full protobuf message name (`pour.v1.HeightEstimate`).
    pub schema_name: String,
}

/// The spectrogram's topic: beside the audio's key (it is never on Zenoh).
pub fn spectrogram_topic(cell: &CellId) -> String {
    format!("{}/spectrogram", cell.stream(Stream::Audio))
}

/// The channels advertised for `cell`: one per stream, and its spectrogram.
pub fn channels_of(cell: &CellId) -> Vec<ChannelSpec> {
    let streams = Stream::ALL.into_iter().map(|stream| ChannelSpec {
        topic: cell.stream(stream),
        feed: Feed::Stream(stream),
        schema_name: pour_proto::schema_name(stream),
    });
    let spectrogram = ChannelSpec {
        topic: spectrogram_topic(cell),
        feed: Feed::Spectrogram,
        schema_name: SPECTROGRAM_SCHEMA.to_owned(),
    };
    streams.chain([spectrogram]).collect()
}

/// What happened to the set of advertised cells.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Change {
    /// Advertise the cell's channels.
    Added(CellId),
    /// Remove them.
    Removed(CellId),
    /// A new cell found the table full; reported once until it has room.
    Full(CellId),
}

#[derive(Debug, Default)]
struct Presence {
    agents: BTreeSet<String>,
    last_heard_ns: i64,
}

/// The cells of the site as heard on Zenoh: statuses and agents' tokens.
#[derive(Debug)]
pub struct Cells {
    cells: BTreeMap<CellId, Presence>,
    max: usize,
    full_reported: bool,
    /// New cells refused because the table was full.
    pub refused: u64,
}

impl Default for Cells {
    fn default() -> Self {
        Self::with_cap(MAX_CELLS)
    }
}

impl Cells {
    pub fn with_cap(max: usize) -> Self {
        Self {
            cells: BTreeMap::new(),
            max,
            full_reported: false,
            refused: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.cells.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    pub fn contains(&self, cell: &CellId) -> bool {
        self.cells.contains_key(cell)
    }

    /// A status of `cell` arrived.
    pub fn heard(&mut self, cell: &CellId, now_ns: i64) -> Option<Change> {
        let change = match self.admit(cell) {
            Admit::Refused(change) => return change,
            Admit::New => Some(Change::Added(cell.clone())),
            Admit::Known => None,
        };
        if let Some(p) = self.cells.get_mut(cell) {
            p.last_heard_ns = p.last_heard_ns.max(now_ns);
        }
        change
    }

    /// An agent's liveliness token of `cell` appeared or went away.
    pub fn agent(
        &mut self,
        cell: &CellId,
        agent: &str,
        present: bool,
        now_ns: i64,
    ) -> Option<Change> {
        if !present {
            // Gone agents keep the cell for FORGET_NS (its worker may still
            // report it); an unknown cell is not added by a departure.
            if let Some(p) = self.cells.get_mut(cell) {
                p.agents.remove(agent);
                p.last_heard_ns = p.last_heard_ns.max(now_ns);
            }
            return None;
        }
        let change = self.heard(cell, now_ns);
        if let Some(p) = self.cells.get_mut(cell) {
            p.agents.insert(agent.to_owned());
        }
        change
    }

    /// Forgets cells without agents that have been silent for [`FORGET_NS`].
    pub fn expire(&mut self, now_ns: i64) -> Vec<Change> {
        let gone: Vec<CellId> = self
            .cells
            .iter()
            .filter(|(_, p)| p.agents.is_empty() && now_ns - p.last_heard_ns >= FORGET_NS)
            .map(|(c, _)| c.clone())
            .collect();
        for c in &gone {
            self.cells.remove(c);
        }
        if !gone.is_empty() {
            self.full_reported = false;
        }
        gone.into_iter().map(Change::Removed).collect()
    }

    /// Adds `cell` if it is new and there is room.
    fn admit(&mut self, cell: &CellId) -> Admit {
        if self.cells.contains_key(cell) {
            return Admit::Known;
        }
        if self.cells.len() >= self.max {
            self.refused += 1;
            let first = !std::mem::replace(&mut self.full_reported, true);
            return Admit::Refused(first.then(|| Change::Full(cell.clone())));
        }
        self.cells.insert(cell.clone(), Presence::default());
        Admit::New
    }
}

enum Admit {
    Known,
    New,
    /// With `Full` the first time since the table last had room.
    Refused(Option<Change>),
}

/// How many Foxglove clients subscribe to each channel: a Zenoh key is
/// subscribed on the first and undeclared after the last.
#[derive(Debug)]
pub struct Subscriptions<Id> {
    counts: HashMap<Id, usize>,
}

impl<Id> Default for Subscriptions<Id> {
    fn default() -> Self {
        Self {
            counts: HashMap::new(),
        }
    }
}

impl<Id: Eq + Hash + Copy> Subscriptions<Id> {
    /// A client subscribed; `true` when it is the first (subscribe on Zenoh).
    pub fn subscribe(&mut self, id: Id) -> bool {
        let n = self.counts.entry(id).or_insert(0);
        *n += 1;
        *n == 1
    }

    /// A client unsubscribed (or left); `true` when it was the last
    /// (undeclare). One never subscribed is ignored.
    pub fn unsubscribe(&mut self, id: Id) -> bool {
        match self.counts.get_mut(&id) {
            Some(n) if *n > 1 => {
                *n -= 1;
                false
            }
            Some(_) => {
                self.counts.remove(&id);
                true
            }
            None => false,
        }
    }

    /// Channels with at least one subscriber.
    pub fn active(&self) -> usize {
        self.counts.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(c: &str) -> CellId {
        CellId::new("demo", c).unwrap()
    }

    #[test]
    fn channels_are_the_zenoh_keys_with_their_message_names() {
        let ch = channels_of(&cell("c1"));
        assert_eq!(ch.len(), CHANNELS_PER_CELL);
        let est = ch
            .iter()
            .find(|c| c.feed == Feed::Stream(Stream::EstHeight))
            .unwrap();
        assert_eq!(est.topic, cell("c1").stream(Stream::EstHeight));
        assert_eq!(est.schema_name, "pour.v1.HeightEstimate");
        let topics: BTreeSet<_> = ch.iter().map(|c| &c.topic).collect();
        assert_eq!(topics.len(), ch.len(), "distinct topics");
        assert_eq!(MAX_CHANNELS, 10 * 256);
        let sp = ch.iter().find(|c| c.feed == Feed::Spectrogram).unwrap();
        // Beside the audio's key, under it.
        let audio = cell("c1").stream(Stream::Audio);
        assert_eq!(sp.topic, format!("{audio}/spectrogram"));
        assert_eq!(sp.schema_name, "foxglove.RawImage");
        assert_eq!(sp.feed.source(), Stream::Audio);
    }

    #[test]
    fn the_flag_takes_an_address_or_off() {
        assert_eq!(parse_listen("off"), Ok(Listen::Off));
        assert_eq!(
            parse_listen("127.0.0.1:0"),
            Ok(Listen::At {
                addr: "127.0.0.1:0".parse().unwrap(),
                required: true
            })
        );
        assert!(parse_listen("[::1]:8765").is_ok());
        for bad in ["", "8765", "localhost:8765", "127.0.0.1", "on"] {
            assert!(parse_listen(bad).is_err(), "{bad:?}");
        }
        assert_eq!(
            Listen::default(),
            Listen::At {
                addr: DEFAULT_ADDR,
                required: false
            }
        );
        assert_eq!(DEFAULT_ADDR.to_string(), "127.0.0.1:8765");
    }

    #[test]
    fn cells_appear_once_and_are_forgotten_when_silent_without_agents() {
        let mut cells = Cells::default();
        assert_eq!(cells.heard(&cell("c1"), 0), Some(Change::Added(cell("c1"))));
        assert_eq!(cells.heard(&cell("c1"), 1), None);
        assert_eq!(
            cells.agent(&cell("c2"), "sim", true, 0),
            Some(Change::Added(cell("c2")))
        );
        // A departure does not add an unknown cell.
        assert_eq!(cells.agent(&cell("c3"), "sim", false, 0), None);
        assert_eq!(cells.len(), 2);
        // c2 has an agent: kept however long it is silent.
        assert_eq!(
            cells.expire(FORGET_NS + 1),
            vec![Change::Removed(cell("c1"))]
        );
        assert!(cells.contains(&cell("c2")));
        cells.agent(&cell("c2"), "sim", false, 2 * FORGET_NS);
        assert!(cells.expire(2 * FORGET_NS + 1).is_empty(), "not yet");
        assert_eq!(
            cells.expire(3 * FORGET_NS),
            vec![Change::Removed(cell("c2"))]
        );
        assert!(cells.is_empty());
        // Heard again: advertised again.
        assert_eq!(
            cells.heard(&cell("c1"), 4 * FORGET_NS),
            Some(Change::Added(cell("c1")))
        );
    }

    #[test]
    fn the_table_is_capped_and_says_so_once() {
        let mut cells = Cells::with_cap(2);
        cells.heard(&cell("a"), 0);
        cells.heard(&cell("b"), 0);
        assert_eq!(cells.heard(&cell("x"), 0), Some(Change::Full(cell("x"))));
        assert_eq!(cells.heard(&cell("y"), 0), None);
        assert_eq!(cells.agent(&cell("z"), "sim", true, 0), None);
        assert_eq!((cells.len(), cells.refused), (2, 3));
        // Known cells still refresh.
        assert_eq!(cells.heard(&cell("a"), FORGET_NS), None);
        assert_eq!(
            cells.expire(FORGET_NS + 1),
            vec![Change::Removed(cell("b"))]
        );
        assert_eq!(cells.heard(&cell("y"), 0), Some(Change::Added(cell("y"))));
        assert_eq!(cells.heard(&cell("z"), 0), Some(Change::Full(cell("z"))));
    }

    #[test]
    fn a_key_is_subscribed_from_the_first_client_to_the_last() {
        let mut subs = Subscriptions::default();
        assert!(subs.subscribe(7u64));
        assert!(!subs.subscribe(7));
        assert!(subs.subscribe(8));
        assert_eq!(subs.active(), 2);
        assert!(!subs.unsubscribe(7));
        assert!(subs.unsubscribe(7));
        assert!(!subs.unsubscribe(7), "never below zero");
        assert!(!subs.unsubscribe(9), "unknown");
        assert!(subs.unsubscribe(8));
        assert_eq!(subs.active(), 0);
    }
}
