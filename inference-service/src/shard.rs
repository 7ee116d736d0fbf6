//! Which inference worker serves which cell: rendezvous (highest random
//! weight) hashing over the live set of workers, sans-IO.
//!
//! Every worker sees the same live set (Zenoh liveliness tokens) and
//! computes the same owner for every cell without talking to the others.
//! When a worker leaves, only its cells move, each to the worker that
//! scores next highest for it; when one joins, it takes roughly 1/n of the
//! cells and nothing else moves.

use std::collections::BTreeSet;

/// 64-bit FNV-1a then a SplitMix64 finaliser: stable across processes,
/// machines and Rust versions (std's hasher is none of these), and well
/// mixed for short, similar ids such as `cell-1`, `cell-2`.
fn score(worker: &str, cell: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in worker.bytes().chain([0xff]).chain(cell.bytes()) {
        h = (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3);
    }
    h = (h ^ (h >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^ (h >> 31)
}

/// The live workers of a site and the ownership they imply.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LiveSet {
    workers: BTreeSet<String>,
}

impl LiveSet {
    pub fn new<I: IntoIterator<Item = S>, S: Into<String>>(workers: I) -> Self {
        Self {
            workers: workers.into_iter().map(Into::into).collect(),
        }
    }

    /// A worker's token appeared; false if it was already known.
    pub fn join(&mut self, worker: &str) -> bool {
        self.workers.insert(worker.to_owned())
    }

    /// A worker's token disappeared; false if it was not known.
    pub fn leave(&mut self, worker: &str) -> bool {
        self.workers.remove(worker)
    }

    pub fn len(&self) -> usize {
        self.workers.len()
    }

    pub fn is_empty(&self) -> bool {
        self.workers.is_empty()
    }

    pub fn workers(&self) -> impl Iterator<Item = &str> {
        self.workers.iter().map(String::as_str)
    }

    /// The worker that serves `cell` (ties, at 2^-64, go to the smaller id).
    pub fn owner(&self, cell: &str) -> Option<&str> {
        self.workers
            .iter()
            .max_by(|a, b| score(a, cell).cmp(&score(b, cell)).then(b.cmp(a)))
            .map(String::as_str)
    }

    pub fn owns(&self, worker: &str, cell: &str) -> bool {
        self.owner(cell) == Some(worker)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cells(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("cell-{i}")).collect()
    }

    #[test]
    fn every_cell_has_exactly_one_owner_and_the_load_is_shared() {
        let live = LiveSet::new(["w-a", "w-b", "w-c"]);
        let mut count = std::collections::HashMap::new();
        for c in cells(3000) {
            let owners: Vec<&str> = live.workers().filter(|w| live.owns(w, &c)).collect();
            assert_eq!(owners.len(), 1, "{c}: {owners:?}");
            *count.entry(owners[0].to_owned()).or_insert(0) += 1;
        }
        for (w, n) in &count {
            assert!((850..=1150).contains(n), "{w} serves {n} of 3000");
        }
    }

    #[test]
    fn when_a_worker_leaves_only_its_cells_move() {
        let mut live = LiveSet::new(["w-a", "w-b", "w-c"]);
        let before: Vec<(String, String)> = cells(600)
            .into_iter()
            .map(|c| {
                let o = live.owner(&c).unwrap().to_owned();
                (c, o)
            })
            .collect();
        assert!(live.leave("w-b"));
        for (c, was) in &before {
            let now = live.owner(c).unwrap();
            if was == "w-b" {
                assert_ne!(now, "w-b");
            } else {
                assert_eq!(now, was, "{c} moved without cause");
            }
        }
        // It comes back: the same cells return to it.
        assert!(live.join("w-b"));
        for (c, was) in &before {
            assert_eq!(live.owner(c).unwrap(), was);
        }
    }

    #[test]
    fn ownership_is_the_same_for_every_observer() {
        // Workers learn of each other in different orders.
        let one = LiveSet::new(["w-c", "w-a", "w-b"]);
        let mut two = LiveSet::default();
        for w in ["w-b", "w-c", "w-a"] {
            two.join(w);
        }
        for c in cells(100) {
            assert_eq!(one.owner(&c), two.owner(&c));
        }
        assert_eq!(LiveSet::default().owner("cell-1"), None);
    }

    #[test]
    fn the_score_is_pinned() {
        // Workers of different builds must agree: the hash is part of the
        // deployment contract.
        assert_eq!(score("w-a", "cell-1"), score("w-a", "cell-1"));
        assert_ne!(score("w-a", "cell-1"), score("w-a", "cell-2"));
        assert_ne!(score("w-ab", "c"), score("w-a", "bc"));
        assert_eq!(score("w-a", "cell-1"), 0xf2f5_4b91_ec34_842f);
    }
}
