//! The gateway's record of cells' raw signals, so that a cell opened in the
//! middle of a pour (or reconnected after a blip) shows its spectrogram and
//! F/T from the pour's start, and one opened after it the last pour.
//!
//! The service's statuses (heard where the view is fed) say when a pour
//! starts: a status of a running pour (pouring, stopping, settling) with a
//! new pour id. From then the gateway subscribes to the cell's audio and F/T
//! and keeps them ([`Signals`]: 90 s at most) until [`LINGER_NS`] after the
//! pour has ended; the record stays until the cell's next pour. Watchers of
//! a cell share its [`Signals`], each with its own cursor.
//!
//! At most [`MAX_RECORDED`] cells are recorded at once: a pour beyond them
//! takes the place of the pour that ended longest ago, or, when all of them
//! are running, is not recorded, and its view starts at opening (as does
//! that of a cell that has not poured since the gateway started). Those
//! cells are subscribed to only while watched, once for all their watchers.
//!
//! Memory: a record is under 490 KiB ([`crate::signals`]), so at most
//! ~16 MiB for [`MAX_RECORDED`]; a watched cell not recorded holds only its
//! live ring (42 KiB), and there are no more of those than event streams.
//!
//! [`Recorder`] is the logic, sans-IO; [`keep`] subscribes and unsubscribes
//! as it says.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Duration;

use pour_proto::keys::CellId;
use pour_proto::v1::{PourState, PourStatus};

use crate::link::{Link, SignalWatch};
use crate::signals::{Cursor, Delta, Signals, Since};

/// The most cells whose pours are recorded at once.
pub const MAX_RECORDED: usize = 32;
/// How long after a pour's end its signals are still recorded.
pub const LINGER_NS: i64 = 3_000_000_000;
/// A running pour of which no status came for this long has ended (the
/// service publishes one every 500 ms).
pub const SILENT_NS: i64 = 5_000_000_000;
/// A pour heard of within this long of its start is recorded from its start.
const START_SLACK_NS: i64 = 2_000_000_000;
/// How often [`keep`] looks again without being woken.
const PLAN_EVERY: Duration = Duration::from_millis(150);

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Pouring, stopping or settling: the states of a pour with its own id.
fn running(state: i32) -> bool {
    [PourState::Pouring, PourState::Stopping, PourState::Settling]
        .iter()
        .any(|s| *s as i32 == state)
}

#[derive(Debug)]
struct Pour {
    /// Pour id and start time (the service's).
    key: (u64, i64),
    heard_ns: i64,
    ended_ns: Option<i64>,
    /// Its signals are kept as they are; no longer subscribed for.
    frozen: bool,
}

#[derive(Debug)]
struct Entry {
    signals: Arc<Mutex<Signals>>,
    watchers: Arc<AtomicUsize>,
    /// `None`: not recorded, kept only for its watchers.
    pour: Option<Pour>,
}

impl Entry {
    fn watched(&self) -> bool {
        self.watchers.load(Ordering::Relaxed) > 0
    }
}

/// Which cells are recorded and which are to be subscribed to. Sans-IO.
#[derive(Debug, Default)]
pub struct Recorder {
    cells: BTreeMap<CellId, Entry>,
}

impl Recorder {
    /// Follows a status of the cell's service; true when a recording began.
    pub fn status(&mut self, cell: &CellId, s: &PourStatus, now_ns: i64) -> bool {
        let key = (s.pour_id, s.pour_started_ns);
        let current = self
            .cells
            .get_mut(cell)
            .and_then(|e| e.pour.as_mut())
            .filter(|p| p.key == key);
        if let Some(p) = current {
            p.heard_ns = now_ns;
            if !running(s.state) && p.ended_ns.is_none() {
                p.ended_ns = Some(now_ns);
            }
            return false;
        }
        if !running(s.state) {
            return false;
        }
        let recorded = self.cells.get(cell).is_some_and(|e| e.pour.is_some());
        if !recorded && self.recorded() >= MAX_RECORDED && !self.evict() {
            return false;
        }
        let from = if s.pour_started_ns == 0 || now_ns - s.pour_started_ns <= START_SLACK_NS {
            Since::PourStart
        } else {
            Since::PourJoined
        };
        let pour = Some(Pour {
            key,
            heard_ns: now_ns,
            ended_ns: None,
            frozen: false,
        });
        match self.cells.get_mut(cell) {
            Some(e) => {
                lock(&e.signals).restart(from);
                e.pour = pour;
            }
            None => {
                let e = Entry {
                    signals: Arc::new(Mutex::new(Signals::recording(from))),
                    watchers: Arc::default(),
                    pour,
                };
                self.cells.insert(cell.clone(), e);
            }
        }
        true
    }

    fn recorded(&self) -> usize {
        self.cells.values().filter(|e| e.pour.is_some()).count()
    }

    /// Makes room: the record of the pour that ended longest ago goes (its
    /// watchers go on live). False when every recorded pour is running.
    fn evict(&mut self) -> bool {
        let oldest = self
            .cells
            .iter()
            .filter_map(|(id, e)| Some((e.pour.as_ref()?.ended_ns?, id)))
            .min()
            .map(|(_, id)| id.clone());
        let Some(id) = oldest else {
            return false;
        };
        if let Some(e) = self.cells.get_mut(&id) {
            if e.watched() {
                lock(&e.signals).to_live();
                e.pour = None;
            } else {
                self.cells.remove(&id);
            }
        }
        true
    }

    /// A watcher of the cell: its record if it has one, else its live
    /// signals, shared with the cell's other watchers.
    pub fn watch(&mut self, cell: &CellId) -> Watcher {
        let e = self.cells.entry(cell.clone()).or_insert_with(|| Entry {
            signals: Arc::new(Mutex::new(Signals::live())),
            watchers: Arc::default(),
            pour: None,
        });
        e.watchers.fetch_add(1, Ordering::Relaxed);
        Watcher {
            signals: e.signals.clone(),
            watchers: e.watchers.clone(),
            cursor: Cursor::default(),
        }
    }

    /// Ends silent pours, freezes those past their linger, forgets cells
    /// neither recorded nor watched, and says which cells to subscribe to.
    pub fn plan(&mut self, now_ns: i64) -> BTreeMap<CellId, Arc<Mutex<Signals>>> {
        self.cells.retain(|_, e| e.pour.is_some() || e.watched());
        let mut wanted = BTreeMap::new();
        for (id, e) in &mut self.cells {
            if let Some(p) = &mut e.pour {
                if p.ended_ns.is_none() && now_ns - p.heard_ns > SILENT_NS {
                    p.ended_ns = Some(p.heard_ns);
                }
                if !p.frozen && p.ended_ns.is_some_and(|end| now_ns - end > LINGER_NS) {
                    lock(&e.signals).freeze();
                    p.frozen = true;
                }
            }
            if e.watched() || e.pour.as_ref().is_some_and(|p| !p.frozen) {
                wanted.insert(id.clone(), e.signals.clone());
            }
        }
        wanted
    }
}

/// One watcher of a cell's signals; dropping it lets the gateway stop
/// listening to a cell that nobody watches and that is not recording.
#[derive(Debug)]
pub struct Watcher {
    signals: Arc<Mutex<Signals>>,
    watchers: Arc<AtomicUsize>,
    cursor: Cursor,
}

impl Watcher {
    /// What this watcher has not had yet.
    pub fn delta(&mut self) -> Delta {
        lock(&self.signals).delta(&mut self.cursor)
    }
}

impl Drop for Watcher {
    fn drop(&mut self) {
        self.watchers.fetch_sub(1, Ordering::Relaxed);
    }
}

/// The [`Recorder`] shared by the link (statuses), the event streams
/// (watchers) and [`keep`] (subscriptions).
#[derive(Debug, Default)]
pub struct SignalStore {
    recorder: Mutex<Recorder>,
    wake: tokio::sync::Notify,
}

impl SignalStore {
    pub fn status(&self, cell: &CellId, s: &PourStatus, now_ns: i64) {
        if lock(&self.recorder).status(cell, s, now_ns) {
            self.wake.notify_one();
        }
    }

    pub fn watch(&self, cell: &CellId) -> Watcher {
        let w = lock(&self.recorder).watch(cell);
        self.wake.notify_one();
        w
    }
}

/// Subscribes to the audio and F/T of the cells the recorder wants, and
/// drops the subscriptions of the others; runs as long as the link.
pub async fn keep(link: Link) {
    let store = link.signals.clone();
    let mut subscribed: BTreeMap<CellId, (Arc<Mutex<Signals>>, SignalWatch)> = BTreeMap::new();
    loop {
        tokio::select! {
            () = store.wake.notified() => {}
            () = tokio::time::sleep(PLAN_EVERY) => {}
        }
        let wanted = lock(&store.recorder).plan(pour_zenoh::now_ns());
        subscribed.retain(|id, (s, _)| wanted.get(id).is_some_and(|w| Arc::ptr_eq(w, s)));
        for (id, signals) in wanted {
            if subscribed.contains_key(&id) {
                continue;
            }
            match link.watch_signals(&id, signals.clone()).await {
                Ok(watch) => {
                    subscribed.insert(id, (signals, watch));
                }
                // Tried again at the next plan.
                Err(e) => tracing::warn!("signals of {id}: {e}"),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: i64 = 1_000_000_000;

    fn cell(i: usize) -> CellId {
        CellId::new("lab", &format!("c{i}")).unwrap()
    }

    fn status(pour_id: u64, state: PourState, started: i64) -> PourStatus {
        PourStatus {
            pour_id,
            state: state as i32,
            pour_started_ns: started,
            ..PourStatus::default()
        }
    }

    #[test]
    fn a_pour_is_recorded_from_its_start_until_its_linger_ends_and_kept() {
        let mut r = Recorder::default();
        let c = cell(1);
        assert!(!r.status(&c, &status(0, PourState::Armed, 0), 0));
        assert!(r.plan(0).is_empty(), "nothing before a pour");
        assert!(r.status(&c, &status(1, PourState::Pouring, 10 * S), 10 * S));
        assert!(!r.status(&c, &status(1, PourState::Pouring, 10 * S), 11 * S));
        assert!(r.plan(11 * S).contains_key(&c));
        r.status(&c, &status(1, PourState::Done, 10 * S), 20 * S);
        assert!(r.plan(20 * S + LINGER_NS).contains_key(&c), "lingers");
        assert!(r.plan(21 * S + LINGER_NS).is_empty(), "then stops");
        // The kept pour is what a watcher opening later gets first.
        let mut w = r.watch(&c);
        assert_eq!(w.delta().reset, Some(Since::PourStart));
        assert!(r.plan(30 * S).contains_key(&c), "live while watched");
        drop(w);
        assert!(r.plan(31 * S).is_empty());
        assert_eq!(r.recorded(), 1, "kept until the next pour");
        // Heard of only long after its start; then the service goes silent.
        r.status(&c, &status(2, PourState::Stopping, 40 * S), 50 * S);
        let mut w = r.watch(&c);
        assert_eq!(w.delta().reset, Some(Since::PourJoined));
        drop(w);
        assert!(r.plan(50 * S + SILENT_NS).contains_key(&c));
        assert!(r.plan(51 * S + SILENT_NS + LINGER_NS).is_empty());
    }

    #[test]
    fn at_most_max_recorded_cells_and_the_oldest_ended_pour_makes_room() {
        let mut r = Recorder::default();
        for i in 0..MAX_RECORDED {
            assert!(r.status(&cell(i), &status(1, PourState::Pouring, 0), 0));
        }
        let late = cell(MAX_RECORDED);
        assert!(
            !r.status(&late, &status(1, PourState::Pouring, 0), 0),
            "all running"
        );
        let mut w = r.watch(&late);
        assert_eq!(w.delta().reset, Some(Since::Open), "starts at opening");
        assert_eq!(r.plan(S).len(), MAX_RECORDED + 1, "watched, subscribed");
        // Cells 3 and 5 end; 5 first, and someone watches it.
        r.status(&cell(5), &status(1, PourState::Done, 0), 2 * S);
        r.status(&cell(3), &status(1, PourState::Done, 0), 3 * S);
        let mut on5 = r.watch(&cell(5));
        on5.delta();
        assert!(r.status(&late, &status(1, PourState::Pouring, 4 * S), 4 * S));
        assert_eq!(w.delta().reset, Some(Since::PourStart), "now recorded");
        assert_eq!(r.recorded(), MAX_RECORDED);
        assert_eq!(
            on5.delta().reset,
            Some(Since::Open),
            "5 made room, goes live"
        );
        let wanted = r.plan(5 * S);
        assert!(wanted.contains_key(&cell(5)) && wanted.contains_key(&cell(3)));
        drop(on5);
        assert!(!r.plan(10 * S).contains_key(&cell(5)), "forgotten");
        assert_eq!(r.cells.len(), MAX_RECORDED);
    }
}
