//! A cell id must stream before the service spends anything on it. Until a
//! cell has been heard without a pause for `PERIOD_NS`, its payloads are
//! held here: no engine slot, no info query, no declared keys, no status.
//! Once it has, they go to the engine in order, so a real cell loses
//! nothing (its first estimate comes half a second later). A stranger who
//! publishes a payload or two for ever new invented ids (the insecure-lab
//! profile, a broken agent) costs an entry each, bounded in count and bytes.
//! When the bytes are full, payloads are no longer held but the cells'
//! probation goes on: a site of more cells than the bytes hold half a
//! second of (about 800), starting together, is served, and loses some of
//! its first half-second, instead of being forgotten again and again.

use std::collections::HashMap;

use pour_proto::keys::CellId;

use crate::engine::Inbound;

/// How long a new cell streams before it is served.
pub const PERIOD_NS: i64 = 500_000_000;
/// A pause longer than this starts a cell's probation over.
const PAUSE_NS: i64 = 250_000_000;
/// Cells on probation at once, and the bytes they may hold in all; beyond
/// either, the stale ones are forgotten (and then all).
const MAX_CELLS: usize = 8192;
const MAX_BYTES: usize = 16 << 20;
/// Bytes one cell may hold (half a second of a real cell is ~20 KiB).
const MAX_CELL_BYTES: usize = 256 << 10;

#[derive(Debug, Default)]
struct Held {
    first_ns: i64,
    last_ns: i64,
    bytes: usize,
    payloads: Vec<Inbound>,
}

#[derive(Debug, Default)]
pub(crate) struct Probation {
    cells: HashMap<CellId, Held>,
    bytes: usize,
    /// When cells gone quiet were last forgotten (once a second).
    swept_ns: i64,
}

impl Probation {
    /// Holds `msg` (of `size` bytes) of `cell`, heard at `now_ns`; once the
    /// cell has streamed long enough, it leaves probation and everything it
    /// sent comes back, oldest first.
    pub(crate) fn hear(
        &mut self,
        cell: &CellId,
        msg: Inbound,
        size: usize,
        now_ns: i64,
    ) -> Option<Vec<Inbound>> {
        if !self.cells.contains_key(cell) {
            self.make_room(size, now_ns);
        }
        let held = self.cells.entry(cell.clone()).or_insert_with(|| Held {
            first_ns: now_ns,
            last_ns: now_ns,
            ..Held::default()
        });
        if now_ns - held.last_ns > PAUSE_NS {
            // It went quiet: what it held is too old to align with what comes.
            self.bytes -= held.bytes;
            *held = Held {
                first_ns: now_ns,
                ..Held::default()
            };
        }
        held.last_ns = now_ns;
        let keep = held.bytes + size <= MAX_CELL_BYTES && self.bytes + size <= MAX_BYTES;
        let leaves = now_ns - held.first_ns >= PERIOD_NS;
        if keep || leaves {
            // The payload that ends the probation goes on whatever the bytes.
            held.bytes += size;
            self.bytes += size;
            held.payloads.push(msg);
        }
        if !leaves {
            return None;
        }
        let held = self.cells.remove(cell)?;
        self.bytes -= held.bytes;
        Some(held.payloads)
    }

    /// Forgets cells gone quiet (once a second, and whenever full), then
    /// all, until one more cell fits; the bytes held are swept with them.
    fn make_room(&mut self, size: usize, now_ns: i64) {
        let bytes_full = self.bytes + size > MAX_BYTES;
        let full = |p: &Self| p.cells.len() >= MAX_CELLS;
        if full(self) || bytes_full || now_ns - self.swept_ns > 1_000_000_000 {
            self.swept_ns = now_ns;
            self.cells.retain(|_, h| now_ns - h.last_ns <= PAUSE_NS);
            self.bytes = self.cells.values().map(|h| h.bytes).sum();
        }
        if full(self) {
            self.cells.clear();
            self.bytes = 0;
        }
    }

    #[cfg(test)]
    fn len(&self) -> usize {
        self.cells.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    fn cell(i: usize) -> CellId {
        CellId::new("lab", &format!("x{i}")).unwrap()
    }

    fn audio(i: u8) -> Inbound {
        Inbound::Audio(vec![i; 10])
    }

    #[test]
    fn a_cell_that_streams_is_served_after_its_period_and_loses_nothing() {
        let mut p = Probation::default();
        let c = cell(0);
        let mut out = None;
        for i in 0..40u8 {
            out = p.hear(&c, audio(i), 10, i64::from(i) * 16 * MS);
            if out.is_some() {
                assert_eq!(i, 32, "500 ms of 16 ms hops");
                break;
            }
        }
        let out = out.expect("admitted");
        assert_eq!(out.len(), 33, "every payload, in order");
        assert!(matches!(&out[32], Inbound::Audio(b) if b[0] == 32));
        assert_eq!((p.len(), p.bytes), (0, 0), "it left probation");
    }

    #[test]
    fn a_pause_starts_the_probation_over() {
        let mut p = Probation::default();
        let c = cell(0);
        assert!(p.hear(&c, audio(0), 10, 0).is_none());
        assert!(
            p.hear(&c, audio(1), 10, 400 * MS).is_none(),
            "after a pause"
        );
        for t in [500, 600, 700, 800] {
            assert!(p.hear(&c, audio(2), 10, t * MS).is_none());
        }
        let out = p
            .hear(&c, audio(3), 10, 900 * MS)
            .expect("500 ms since the pause");
        assert_eq!(out.len(), 6, "what came before the pause is dropped");
    }

    #[test]
    fn more_cells_than_the_bytes_hold_starting_together_are_all_served() {
        let mut p = Probation::default();
        // 2000 cells, each 40 KiB a second (more than a real cell's), in
        // step: half a second of them is 40 MiB, over the bytes held.
        let cells: Vec<CellId> = (0..2000).map(cell).collect();
        let mut served = vec![false; cells.len()];
        for hop in 0..40i64 {
            for (i, c) in cells.iter().enumerate() {
                if served[i] {
                    continue; // served: no longer heard by probation
                }
                let t = hop * 16 * MS + i as i64 * 5_000;
                let out = p.hear(c, Inbound::Audio(vec![0; 640]), 640, t);
                if let Some(held) = out {
                    assert!(!served[i] && !held.is_empty());
                    served[i] = true;
                }
                assert!(p.bytes <= MAX_BYTES + 640);
            }
        }
        assert!(served.iter().all(|&s| s), "every cell left probation");
        assert_eq!((p.len(), p.bytes), (0, 0));
    }

    #[test]
    fn invented_ids_cost_a_bounded_map() {
        let mut p = Probation::default();
        // A thousand new ids a second for 100 s: those gone quiet go within
        // a second, so at most about 1.25 s of them are held.
        for i in 0..100_000 {
            assert!(p.hear(&cell(i), audio(0), 1000, i as i64 * MS).is_none());
            assert!(p.len() <= 1_300 && p.bytes <= 1_300 * 1000, "{}", p.len());
        }
        // Ten thousand a second: the caps hold.
        for i in 0..100_000 {
            assert!(
                p.hear(&cell(i), audio(0), 1000, 200_000 * MS + i as i64 * MS / 10)
                    .is_none()
            );
            assert!(p.len() <= MAX_CELLS && p.bytes <= MAX_BYTES);
        }
    }
}
