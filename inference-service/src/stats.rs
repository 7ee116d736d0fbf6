//! Operational counters: per-cell messages, drops and latency, per-engine
//! batch sizes; a JSON snapshot for the stats key and Prometheus text.

use std::collections::VecDeque;
use std::fmt::Write as _;

use serde::Serialize;

/// Dropped input is logged at most this often per cell and kind.
const LOG_INTERVAL_NS: i64 = 10_000_000_000;
/// Latencies kept per cell for percentiles.
/// Latest latencies kept per cell (8 s of hops); small, so snapshots of
/// hundreds of cells do not stall a worker.
const LATENCY_WINDOW: usize = 512;

/// Why input was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drop {
    /// Not a decodable message.
    Malformed,
    /// Decoded but refused (rate, NaN, size, time, duplicate).
    Rejected,
}

/// Counters of one cell.
#[derive(Debug, Clone, Default)]
pub struct CellStats {
    pub messages: u64,
    pub malformed: u64,
    pub rejected: u64,
    pub estimates: u64,
    latencies_ns: VecDeque<i64>,
    last_log_ns: [Option<i64>; 2],
    suppressed: [u64; 2],
}

impl CellStats {
    /// Counts a drop and logs it unless one of its kind was logged recently.
    pub fn drop(&mut self, kind: Drop, cell: &impl std::fmt::Display, reason: &str, now_ns: i64) {
        let k = match kind {
            Drop::Malformed => {
                self.malformed += 1;
                0
            }
            Drop::Rejected => {
                self.rejected += 1;
                1
            }
        };
        let due = self.last_log_ns[k].is_none_or(|t| now_ns - t >= LOG_INTERVAL_NS);
        if due {
            tracing::warn!(%cell, suppressed = self.suppressed[k], "dropped input: {reason}");
            self.last_log_ns[k] = Some(now_ns);
            self.suppressed[k] = 0;
        } else {
            self.suppressed[k] += 1;
        }
    }

    /// One estimate published `latency_ns` after its newest sample was acquired.
    pub fn estimate(&mut self, latency_ns: i64) {
        self.estimates += 1;
        // The whole window at once: no growth (allocation) as it fills.
        if self.latencies_ns.capacity() < LATENCY_WINDOW {
            self.latencies_ns
                .reserve_exact(LATENCY_WINDOW - self.latencies_ns.len());
        }
        if self.latencies_ns.len() == LATENCY_WINDOW {
            self.latencies_ns.pop_front();
        }
        self.latencies_ns.push_back(latency_ns);
    }

    /// Latency percentile (0..=100) over the recent window, ms.
    pub fn latency_ms(&self, percentile: f64) -> Option<f64> {
        percentile_ms(self.latencies_ns.iter().copied(), percentile)
    }

    /// Median and 99th percentile latency over the recent window, ms, from
    /// one pass (selection, not a sort).
    pub fn latency_p50_p99_ms(&self) -> (Option<f64>, Option<f64>) {
        let mut v: Vec<i64> = self.latencies_ns.iter().copied().collect();
        if v.is_empty() {
            return (None, None);
        }
        let rank = |p: f64| ((p / 100.0) * (v.len() - 1) as f64).round() as usize;
        let (r50, r99) = (rank(50.0), rank(99.0));
        let p99 = *v.select_nth_unstable(r99).1;
        let p50 = *v[..=r99].select_nth_unstable(r50).1;
        (Some(p50 as f64 / 1e6), Some(p99 as f64 / 1e6))
    }
}

/// Percentile of nanosecond values, in ms.
pub fn percentile_ms(values: impl Iterator<Item = i64>, percentile: f64) -> Option<f64> {
    let mut v: Vec<i64> = values.collect();
    if v.is_empty() {
        return None;
    }
    v.sort_unstable();
    let rank = ((percentile / 100.0) * (v.len() - 1) as f64).round() as usize;
    Some(v[rank.min(v.len() - 1)] as f64 / 1e6)
}

/// Counters of one engine (worker).
#[derive(Debug, Clone, Default)]
pub struct EngineStats {
    pub batches: u64,
    pub batched_frames: u64,
    pub largest_batch: usize,
    /// Malformed first messages of cells not kept (they made no cell).
    pub unadmitted: u64,
    /// New cells refused beyond `max_cells`.
    pub cells_refused: u64,
}

impl EngineStats {
    pub fn batch(&mut self, size: usize) {
        self.batches += 1;
        self.batched_frames += size as u64;
        self.largest_batch = self.largest_batch.max(size);
    }
}

/// A snapshot of one cell for publication.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CellSnapshot {
    pub cell: String,
    pub messages: u64,
    pub malformed: u64,
    pub rejected: u64,
    pub estimates: u64,
    /// Holes in the audio or F/T sample indices (filled, or a restart).
    pub gaps: u64,
    pub latency_p50_ms: Option<f64>,
    pub latency_p99_ms: Option<f64>,
    pub state: String,
}

/// A snapshot of the whole service.
#[derive(Debug, Clone, Serialize, PartialEq, Default)]
pub struct ServiceSnapshot {
    pub time_ns: i64,
    pub model: String,
    pub workers: usize,
    pub cells: Vec<CellSnapshot>,
    pub batches: u64,
    pub mean_batch: f64,
    pub largest_batch: usize,
    /// Payloads on keys that name no valid cell, or of unknown streams.
    pub unroutable: u64,
    /// This worker's id among the site's workers (empty when unsharded) and
    /// the live workers it sees.
    pub worker: String,
    pub live_workers: Vec<String>,
    /// Worker threads restarted after a panic.
    pub worker_restarts: u64,
    /// Pour records that could not be written to the log (after retries).
    pub pour_log_failures: u64,
    /// New cells refused beyond the engines' limit.
    pub cells_refused: u64,
}

impl ServiceSnapshot {
    /// Adds the workers' snapshots to this one: their cells (sorted by id),
    /// batch counts, and the mean and largest batch over all of them.
    pub fn merge(&mut self, parts: &[ServiceSnapshot]) {
        let mut frames = self.mean_batch * self.batches as f64;
        for p in parts {
            self.cells.extend(p.cells.iter().cloned());
            self.batches += p.batches;
            frames += p.mean_batch * p.batches as f64;
            self.largest_batch = self.largest_batch.max(p.largest_batch);
            self.worker_restarts += p.worker_restarts;
            self.cells_refused += p.cells_refused;
        }
        self.mean_batch = if self.batches > 0 {
            frames / self.batches as f64
        } else {
            0.0
        };
        self.cells.sort_by(|a, b| a.cell.cmp(&b.cell));
    }

    /// Prometheus text exposition format.
    pub fn prometheus(&self) -> String {
        let mut s = String::new();
        let mut metric = |name: &str, kind: &str, help: &str| {
            let _ = writeln!(s, "# HELP pour_{name} {help}\n# TYPE pour_{name} {kind}");
        };
        metric("cells", "gauge", "Cells with live state.");
        metric("batches_total", "counter", "Model calls in streaming mode.");
        metric("batch_size_mean", "gauge", "Mean cells per model call.");
        metric("batch_size_max", "gauge", "Largest model call.");
        metric(
            "unroutable_total",
            "counter",
            "Payloads on keys that name no cell.",
        );
        metric(
            "worker_restarts_total",
            "counter",
            "Worker threads restarted after a panic.",
        );
        metric("cell_fault", "gauge", "1 while a cell is in Fault.");
        metric(
            "cells_refused_total",
            "counter",
            "New cells refused beyond the limit.",
        );
        metric(
            "log_failures_total",
            "counter",
            "Pour records lost: the log refused them after retries.",
        );
        metric("messages_total", "counter", "Messages received per cell.");
        metric(
            "malformed_total",
            "counter",
            "Undecodable messages per cell.",
        );
        metric(
            "rejected_total",
            "counter",
            "Refused messages per cell (rate, NaN, size, time).",
        );
        metric(
            "input_gaps_total",
            "counter",
            "Holes in a cell's audio or F/T sample indices.",
        );
        metric(
            "estimates_total",
            "counter",
            "Height estimates published per cell.",
        );
        metric(
            "latency_ms",
            "gauge",
            "Acquisition-to-estimate latency per cell.",
        );
        let _ = writeln!(s, "pour_cells {}", self.cells.len());
        let _ = writeln!(s, "pour_batches_total {}", self.batches);
        let _ = writeln!(s, "pour_batch_size_mean {:.3}", self.mean_batch);
        let _ = writeln!(s, "pour_batch_size_max {}", self.largest_batch);
        let _ = writeln!(s, "pour_unroutable_total {}", self.unroutable);
        let _ = writeln!(s, "pour_worker_restarts_total {}", self.worker_restarts);
        let _ = writeln!(s, "pour_cells_refused_total {}", self.cells_refused);
        let _ = writeln!(s, "pour_log_failures_total {}", self.pour_log_failures);
        for c in &self.cells {
            let l = format!("cell=\"{}\"", c.cell.replace('"', ""));
            let _ = writeln!(s, "pour_cell_fault{{{l}}} {}", u8::from(c.state == "Fault"));
            let _ = writeln!(s, "pour_messages_total{{{l}}} {}", c.messages);
            let _ = writeln!(s, "pour_malformed_total{{{l}}} {}", c.malformed);
            let _ = writeln!(s, "pour_rejected_total{{{l}}} {}", c.rejected);
            let _ = writeln!(s, "pour_estimates_total{{{l}}} {}", c.estimates);
            let _ = writeln!(s, "pour_input_gaps_total{{{l}}} {}", c.gaps);
            for (q, v) in [("0.5", c.latency_p50_ms), ("0.99", c.latency_p99_ms)] {
                if let Some(v) = v {
                    let _ = writeln!(s, "pour_latency_ms{{{l},quantile=\"{q}\"}} {v:.3}");
                }
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_and_prometheus_text() {
        let mut c = CellStats::default();
        for ms in 1..=100 {
            c.estimate(ms * 1_000_000);
        }
        assert_eq!(c.latency_ms(50.0), Some(51.0));
        assert_eq!(c.latency_ms(99.0), Some(99.0));
        assert_eq!(c.latency_p50_p99_ms(), (Some(51.0), Some(99.0)));
        let snap = ServiceSnapshot {
            cells: vec![CellSnapshot {
                cell: "lab/c1".into(),
                messages: 5,
                malformed: 1,
                rejected: 2,
                estimates: 100,
                gaps: 0,
                latency_p50_ms: c.latency_ms(50.0),
                latency_p99_ms: c.latency_ms(99.0),
                state: "Pouring".into(),
            }],
            ..ServiceSnapshot::default()
        };
        let text = snap.prometheus();
        assert!(
            text.contains("pour_malformed_total{cell=\"lab/c1\"} 1"),
            "{text}"
        );
        assert!(text.contains("pour_latency_ms{cell=\"lab/c1\",quantile=\"0.99\"} 99.000"));
    }

    #[test]
    fn merged_snapshots_weigh_each_workers_mean_by_its_batches() {
        let part =
            |cell: &str, batches: u64, mean_batch: f64, largest_batch: usize| ServiceSnapshot {
                cells: vec![CellSnapshot {
                    cell: cell.into(),
                    messages: 1,
                    malformed: 0,
                    rejected: 0,
                    estimates: 0,
                    gaps: 0,
                    latency_p50_ms: None,
                    latency_p99_ms: None,
                    state: String::new(),
                }],
                batches,
                mean_batch,
                largest_batch,
                ..ServiceSnapshot::default()
            };
        let mut total = ServiceSnapshot::default();
        total.merge(&[part("lab/c2", 10, 1.0, 1), part("lab/c1", 30, 3.0, 4)]);
        let cells: Vec<&str> = total.cells.iter().map(|c| c.cell.as_str()).collect();
        assert_eq!(cells, ["lab/c1", "lab/c2"]);
        assert_eq!((total.batches, total.largest_batch), (40, 4));
        assert!(
            (total.mean_batch - 2.5).abs() < 1e-12,
            "{}",
            total.mean_batch
        );
        let mut empty = ServiceSnapshot::default();
        empty.merge(&[]);
        assert_eq!(empty.mean_batch, 0.0);
    }

    #[test]
    fn repeated_drops_are_counted_but_logged_once_per_interval() {
        let mut c = CellStats::default();
        for i in 0..100 {
            c.drop(Drop::Malformed, &"lab/c1", "bad", i * 1_000_000);
        }
        assert_eq!(c.malformed, 100);
        assert_eq!(c.suppressed[0], 99);
    }
}
