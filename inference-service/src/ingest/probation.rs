//! A cell id must stream before the service spends anything on it. Until a
//! cell has been heard without a pause for `PERIOD_NS`, its payloads are
//! dropped: no engine slot, no info query, no declared keys, no status. A
//! stranger who publishes a payload or two for ever new invented ids (the
//! insecure-lab profile, a broken agent) costs a map entry each, bounded;
//! a real agent loses only its first half second.

use std::collections::HashMap;

use pour_proto::keys::CellId;

/// How long a new cell streams before it is served.
pub const PERIOD_NS: i64 = 500_000_000;
/// A pause longer than this starts a cell's probation over.
const PAUSE_NS: i64 = 250_000_000;
/// Cells on probation at once; beyond, the stale ones are forgotten.
const MAX: usize = 8192;

#[derive(Debug, Default)]
pub(crate) struct Probation {
    /// First and last time each cell on probation was heard.
    heard: HashMap<CellId, (i64, i64)>,
}

impl Probation {
    /// Whether `cell`, heard at `now_ns`, has streamed long enough to be
    /// served; once it has, it leaves probation.
    pub(crate) fn admits(&mut self, cell: &CellId, now_ns: i64) -> bool {
        if let Some((first, last)) = self.heard.get_mut(cell) {
            if now_ns - *last > PAUSE_NS {
                *first = now_ns;
            }
            *last = now_ns;
            if now_ns - *first >= PERIOD_NS {
                self.heard.remove(cell);
                return true;
            }
            return false;
        }
        if self.heard.len() >= MAX {
            self.heard.retain(|_, (_, last)| now_ns - *last <= PAUSE_NS);
            if self.heard.len() >= MAX {
                self.heard.clear();
            }
        }
        self.heard.insert(cell.clone(), (now_ns, now_ns));
        false
    }

    #[cfg(test)]
    fn len(&self) -> usize {
        self.heard.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    fn cell(i: usize) -> CellId {
        CellId::new("lab", &format!("x{i}")).unwrap()
    }

    #[test]
    fn a_cell_that_streams_is_served_after_its_period() {
        let mut p = Probation::default();
        let c = cell(0);
        let admitted = (0..40).find(|i| p.admits(&c, i * 16 * MS));
        assert_eq!(admitted, Some(32), "500 ms of 16 ms hops");
        assert_eq!(p.len(), 0, "it left probation");
    }

    #[test]
    fn a_pause_starts_the_probation_over() {
        let mut p = Probation::default();
        let c = cell(0);
        assert!(!p.admits(&c, 0));
        assert!(!p.admits(&c, 400 * MS), "a pause of 400 ms");
        assert!(!p.admits(&c, 800 * MS));
        assert!(p.admits(&c, 900 * MS));
    }

    #[test]
    fn invented_ids_cost_a_bounded_map() {
        let mut p = Probation::default();
        for i in 0..100_000 {
            assert!(!p.admits(&cell(i), i as i64 * MS / 10));
        }
        assert!(p.len() <= MAX, "{}", p.len());
    }
}
