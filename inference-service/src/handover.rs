//! When a worker starts and stops serving a cell, sans-IO: the rendezvous
//! owner of [`crate::shard`] plus what the workers' statuses say.
//!
//! The policy (docs/deploy.md):
//! - A worker serves the cells it owns, except one whose pour another live
//!   worker is still carrying: that worker keeps the cell to the end of the
//!   pour, then lets go (a scale-up never cuts a pour short).
//! - When a worker dies its cells go to their next owners at once. A pour it
//!   was carrying has no controller any more: the robot's deadman stops it
//!   (no command within the deadline), and the new owner records the pour as
//!   aborted and sends an abort of its own.
//! - A worker that has just started waits [`WARMUP_NS`] (two status
//!   periods) before it takes a cell it has heard no status of, so that it
//!   learns of pours already running before it claims anything.
//!
//! Transitions are decided per cell on its next sensor message
//! ([`Ownership::route`]), so no timer or sweep is needed: sensor data
//! arrives every 16 ms.

use std::collections::{HashMap, HashSet};

use pour_proto::keys::CellId;
use pour_proto::v1::{PourState, PourStatus};

use crate::shard::LiveSet;

/// How long a new worker listens before taking unheard cells.
pub const WARMUP_NS: i64 = 1_000_000_000;

/// A pour in one of these states has a controller that must not be doubled.
pub fn is_active(status: &PourStatus) -> bool {
    matches!(
        PourState::try_from(status.state),
        Ok(PourState::Armed | PourState::Pouring | PourState::Stopping | PourState::Settling)
    )
}

/// What to do with one sensor message of a cell.
#[derive(Debug, Clone, PartialEq)]
pub enum Route {
    /// Not this worker's cell: drop the message.
    Drop,
    /// This worker serves the cell.
    Serve,
    /// This worker starts serving the cell now; `previous` is the last status
    /// another worker published for it (the engine continues its pour ids
    /// and records a pour that worker left unfinished).
    Adopt { previous: Option<PourStatus> },
    /// This worker stops serving the cell now (its engine drops it).
    Release,
}

/// One worker's view of who serves what.
#[derive(Debug, Clone)]
pub struct Ownership {
    me: String,
    live: LiveSet,
    started_ns: i64,
    /// The latest status another worker published for a cell.
    others: HashMap<CellId, PourStatus>,
    /// Cells whose pour this worker's controller is carrying.
    carrying: HashSet<CellId>,
    serving: HashSet<CellId>,
}

impl Ownership {
    pub fn new(me: impl Into<String>, now_ns: i64) -> Self {
        Self {
            me: me.into(),
            live: LiveSet::default(),
            started_ns: now_ns,
            others: HashMap::new(),
            carrying: HashSet::new(),
            serving: HashSet::new(),
        }
    }

    pub fn me(&self) -> &str {
        &self.me
    }

    pub fn live(&self) -> &LiveSet {
        &self.live
    }

    pub fn join(&mut self, worker: &str) -> bool {
        self.live.join(worker)
    }

    pub fn leave(&mut self, worker: &str) -> bool {
        self.live.leave(worker)
    }

    /// A status this worker published.
    pub fn own_status(&mut self, cell: &CellId, status: &PourStatus) {
        if is_active(status) {
            self.carrying.insert(cell.clone());
        } else {
            self.carrying.remove(cell);
        }
    }

    /// A status another worker published (its `worker` field names it).
    pub fn other_status(&mut self, cell: &CellId, status: PourStatus) {
        if status.worker != self.me {
            self.others.insert(cell.clone(), status);
        }
    }

    /// Whether another live worker is carrying a pour on `cell`.
    fn claimed_by_other(&self, cell: &CellId) -> bool {
        self.others.get(cell).is_some_and(|s| {
            is_active(s) && s.worker != self.me && self.live.workers().any(|w| w == s.worker)
        })
    }

    /// Whether this worker should serve `cell` now.
    pub fn should_serve(&self, cell: &CellId, now_ns: i64) -> bool {
        if self.carrying.contains(cell) {
            return true;
        }
        if !self.live.owns(&self.me, cell.cell()) || self.claimed_by_other(cell) {
            return false;
        }
        self.serving.contains(cell)
            || self.others.contains_key(cell)
            || now_ns - self.started_ns >= WARMUP_NS
    }

    /// Whether this worker serves `cell` at the moment (for its queryables).
    pub fn serving(&self, cell: &CellId) -> bool {
        self.serving.contains(cell)
    }

    /// Decides one sensor message of `cell`.
    pub fn route(&mut self, cell: &CellId, now_ns: i64) -> Route {
        let serve = self.should_serve(cell, now_ns);
        match (serve, self.serving.contains(cell)) {
            (true, true) => Route::Serve,
            (false, false) => Route::Drop,
            (true, false) => {
                self.serving.insert(cell.clone());
                Route::Adopt {
                    previous: self.others.get(cell).cloned(),
                }
            }
            (false, true) => {
                self.serving.remove(cell);
                self.carrying.remove(cell);
                Route::Release
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: i64 = 1_000_000_000;

    fn status(worker: &str, state: PourState, pour_id: u64) -> PourStatus {
        PourStatus {
            state: state as i32,
            pour_id,
            worker: worker.into(),
            ..PourStatus::default()
        }
    }

    /// A cell `w-a` owns among `w-a`, `w-b`, and one `w-b` owns.
    fn cells() -> (CellId, CellId) {
        let live = LiveSet::new(["w-a", "w-b"]);
        let mut of_a = None;
        let mut of_b = None;
        for i in 0..50 {
            let c = CellId::new("lab", &format!("cell-{i}")).unwrap();
            match live.owner(c.cell()) {
                Some("w-a") => of_a = of_a.or(Some(c)),
                _ => of_b = of_b.or(Some(c)),
            }
        }
        (of_a.unwrap(), of_b.unwrap())
    }

    #[test]
    fn a_lone_worker_takes_every_cell_after_its_warmup() {
        let (a, b) = cells();
        let mut w = Ownership::new("w-a", 0);
        w.join("w-a");
        assert_eq!(w.route(&a, S / 2), Route::Drop);
        assert_eq!(w.route(&a, S), Route::Adopt { previous: None });
        assert_eq!(w.route(&a, S + 1), Route::Serve);
        assert_eq!(w.route(&b, S + 2), Route::Adopt { previous: None });
        assert!(w.serving(&a) && w.serving(&b));
    }

    #[test]
    fn a_cell_heard_of_is_taken_before_the_warmup_ends() {
        let (a, _) = cells();
        let mut w = Ownership::new("w-a", 0);
        w.join("w-a");
        let old = status("w-old", PourState::Done, 7);
        w.other_status(&a, old.clone());
        assert_eq!(
            w.route(&a, 1),
            Route::Adopt {
                previous: Some(old)
            }
        );
    }

    #[test]
    fn a_dead_workers_pour_is_adopted_at_once() {
        let (a, _) = cells();
        let mut w = Ownership::new("w-a", 0);
        w.join("w-a");
        w.join("w-b");
        // w-b was pouring on a cell w-a owns (w-a had just come back).
        let pouring = status("w-b", PourState::Pouring, 3);
        w.other_status(&a, pouring.clone());
        assert_eq!(w.route(&a, 2 * S), Route::Drop, "w-b carries its pour");
        w.leave("w-b");
        assert_eq!(
            w.route(&a, 2 * S + 1),
            Route::Adopt {
                previous: Some(pouring)
            }
        );
    }

    #[test]
    fn a_scale_up_lets_the_old_owner_finish_its_pour() {
        let (_, b) = cells();
        // w-a served everything alone; w-b joins while w-a pours on b.
        let mut old = Ownership::new("w-a", 0);
        old.join("w-a");
        assert!(matches!(old.route(&b, 2 * S), Route::Adopt { .. }));
        let pouring = status("w-a", PourState::Pouring, 1);
        old.own_status(&b, &pouring);
        let mut new = Ownership::new("w-b", 10 * S);
        new.join("w-a");
        new.join("w-b");
        old.join("w-b");
        new.other_status(&b, pouring);
        assert_eq!(old.route(&b, 10 * S), Route::Serve, "old keeps its pour");
        assert_eq!(new.route(&b, 12 * S), Route::Drop, "new waits");
        // The pour ends: the old owner lets go, then the new one takes it.
        let done = status("w-a", PourState::Done, 1);
        old.own_status(&b, &done);
        new.other_status(&b, done.clone());
        assert_eq!(old.route(&b, 13 * S), Route::Release);
        assert_eq!(old.route(&b, 13 * S + 1), Route::Drop);
        assert_eq!(
            new.route(&b, 13 * S + 2),
            Route::Adopt {
                previous: Some(done)
            }
        );
    }

    #[test]
    fn an_idle_cell_moves_to_a_joining_owner_after_its_warmup() {
        let (_, b) = cells();
        let mut old = Ownership::new("w-a", 0);
        old.join("w-a");
        assert!(matches!(old.route(&b, 2 * S), Route::Adopt { .. }));
        old.own_status(&b, &status("w-a", PourState::Idle, 0));
        old.join("w-b");
        assert_eq!(old.route(&b, 3 * S), Route::Release);
        let mut new = Ownership::new("w-b", 3 * S);
        new.join("w-a");
        new.join("w-b");
        assert_eq!(new.route(&b, 3 * S + 1), Route::Drop);
        assert_eq!(new.route(&b, 4 * S), Route::Adopt { previous: None });
    }

    #[test]
    fn exactly_one_of_two_workers_serves_each_cell() {
        let mut a = Ownership::new("w-a", 0);
        let mut b = Ownership::new("w-b", 0);
        for w in [&mut a, &mut b] {
            w.join("w-a");
            w.join("w-b");
        }
        for i in 0..200 {
            let c = CellId::new("lab", &format!("c{i}")).unwrap();
            a.route(&c, 2 * S);
            b.route(&c, 2 * S);
            assert!(a.serving(&c) ^ b.serving(&c), "{c}");
        }
    }
}
