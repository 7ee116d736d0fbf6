//! One stream's time base and reorder buffer: chunks in by sample index,
//! in-order samples out, holes filled once they are too old.

use std::collections::BTreeMap;

use super::{NS_PER_S, Reject};

/// A stream's time base and reorder buffer; `T` is one sample.
#[derive(Debug, Clone)]
pub(super) struct Stream<T> {
    rate_hz: f64,
    /// (index, time of that index) of the first message.
    pub(super) base: Option<(u64, i64)>,
    /// Next index to release (meaningful once `started`).
    pub(super) next: u64,
    /// The first release happened: until then the stream waits one window,
    /// so a first message that overtook an earlier one does not orphan it.
    started: bool,
    /// Chunks by first index, with their acquisition time.
    pending: BTreeMap<u64, (i64, Vec<T>)>,
    /// The sender began counting again: the next release reports a restart.
    restarted: bool,
    /// Emptied chunk buffers, for the next messages to fill: a stream in
    /// its steady state allocates nothing per message.
    spare: Vec<Vec<T>>,
}

/// Chunk buffers a stream keeps for reuse (a few suffice: chunks are
/// released about as fast as they come, the reorder window holds ~3).
const MAX_SPARE: usize = 16;

/// Sample indices beyond this are refused: far more than any stream reaches
/// (2^62 samples at 16 kHz is 9 million years), and index arithmetic on them
/// cannot overflow.
const MAX_INDEX: u64 = 1 << 62;

impl<T: Clone> Stream<T> {
    pub(super) fn new(rate_hz: f64) -> Self {
        Self {
            rate_hz,
            base: None,
            next: 0,
            started: false,
            pending: BTreeMap::new(),
            restarted: false,
            spare: Vec::new(),
        }
    }

    /// An empty buffer for a chunk's samples (a spare one when there is).
    pub(super) fn buffer(&mut self) -> Vec<T> {
        self.spare.pop().unwrap_or_default()
    }

    /// Keeps a chunk's buffer for [`Self::buffer`].
    pub(super) fn recycle(&mut self, mut chunk: Vec<T>) {
        if self.spare.len() < MAX_SPARE {
            chunk.clear();
            self.spare.push(chunk);
        }
    }

    pub(super) fn time_of(&self, index: u64) -> Option<i64> {
        let (i0, t0) = self.base?;
        let d = index as f64 - i0 as f64;
        Some(t0 + (d * NS_PER_S as f64 / self.rate_hz).round() as i64)
    }

    fn samples_in(&self, ns: i64) -> u64 {
        (ns as f64 * self.rate_hz / NS_PER_S as f64).ceil().max(0.0) as u64
    }

    /// Queues a chunk; `Err` if it lies entirely before what was released.
    /// A chunk far behind what was released, yet acquired about when the
    /// stream stands, comes from a sender that restarted and counts from 0
    /// again (its new epoch): the stream starts over from it.
    pub(super) fn insert(
        &mut self,
        index: u64,
        t_ns: i64,
        samples: Vec<T>,
        max_gap_ns: i64,
    ) -> Result<(), Reject> {
        if index > MAX_INDEX {
            self.recycle(samples);
            return Err(Reject::Index(index));
        }
        if self.base.is_none() {
            self.base = Some((index, t_ns));
        }
        let end = index + samples.len() as u64;
        let late = self.started && end <= self.next;
        let far_behind = late && self.next - index > self.samples_in(max_gap_ns);
        let acquired_now = self
            .time_of(self.next)
            .is_some_and(|t_next| t_ns >= t_next.saturating_sub(max_gap_ns));
        if far_behind && acquired_now {
            while let Some((_, (_, chunk))) = self.pending.pop_first() {
                self.recycle(chunk);
            }
            self.base = Some((index, t_ns));
            self.next = index;
            self.started = false;
            self.restarted = true;
        } else if late || self.pending.contains_key(&index) {
            self.recycle(samples);
            return Err(Reject::Late { index });
        }
        self.pending.insert(index, (t_ns, samples));
        Ok(())
    }

    /// Releases in-order samples; a hole older than `window_ns` (data
    /// acquired that long after it has arrived) is filled with `fill`.
    pub(super) fn release(
        &mut self,
        window_ns: i64,
        max_gap_ns: i64,
        fill: &T,
        out: &mut Vec<T>,
    ) -> Gap {
        let mut gap = if std::mem::take(&mut self.restarted) {
            out.clear();
            Gap::Restart
        } else {
            Gap::None
        };
        if !self.started {
            let (Some((&first, _)), Some((&last, (_, chunk)))) = (
                self.pending.first_key_value(),
                self.pending.last_key_value(),
            ) else {
                return gap;
            };
            if last + chunk.len() as u64 - first < self.samples_in(window_ns) {
                return gap;
            }
            self.started = true;
            self.next = first;
        }
        while let Some((&index, _)) = self.pending.first_key_value() {
            let Some((t_ns, chunk)) = self.pending.pop_first().map(|(_, c)| c) else {
                break;
            };
            if index > self.next {
                // How far past the hole the newest chunk began: the hole's age.
                let newest = self.pending.last_key_value().map_or(index, |(i, _)| *i);
                if newest - self.next <= self.samples_in(window_ns) {
                    self.pending.insert(index, (t_ns, chunk));
                    break;
                }
                let hole = index - self.next;
                if hole > self.samples_in(max_gap_ns) {
                    gap = Gap::Restart;
                    self.base = Some((index, t_ns));
                    out.clear();
                    self.next = index;
                } else {
                    gap = Gap::Filled(hole);
                    out.extend(std::iter::repeat_n(fill.clone(), hole as usize));
                    self.next = index;
                }
            }
            let skip = (self.next - index) as usize;
            if skip < chunk.len() {
                out.extend_from_slice(&chunk[skip..]);
                self.next = index + chunk.len() as u64;
            }
            self.recycle(chunk);
        }
        gap
    }
}

/// What releasing found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Gap {
    None,
    Filled(u64),
    Restart,
}
