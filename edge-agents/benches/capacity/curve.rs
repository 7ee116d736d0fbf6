//! The capacity bench's rows: a latency histogram of fixed size, the row
//! as markdown and CSV, and the cost curve's plot.

use std::path::Path;

use anyhow::{Context, Result};
use pour_model::plots::{Chart, Series, panels};

/// Latencies in logarithmic buckets, 1 % wide from 10 µs to 100 s, and
/// the largest exactly: a fixed size whatever the count, so the bench's
/// own tally does not add to the service's resident memory.
#[derive(Debug, Clone)]
pub struct Histogram {
    counts: Vec<u64>,
    total: u64,
    max_ns: i64,
}

const FLOOR_NS: f64 = 10_000.0;
const RATIO: f64 = 1.01;
const BUCKETS: usize = 1 + 1620; // ln(1e7) / ln(1.01) = 1620

impl Default for Histogram {
    fn default() -> Self {
        Histogram {
            counts: vec![0; BUCKETS + 1],
            total: 0,
            max_ns: 0,
        }
    }
}

impl Histogram {
    fn bucket(ns: i64) -> usize {
        let ns = ns as f64;
        if ns <= FLOOR_NS {
            return 0;
        }
        (1 + ((ns / FLOOR_NS).ln() / RATIO.ln()) as usize).min(BUCKETS)
    }

    /// The upper edge of bucket `i`, ns.
    fn edge_ns(i: usize) -> f64 {
        FLOOR_NS * RATIO.powi(i as i32)
    }

    pub fn record(&mut self, latency_ns: i64) {
        self.counts[Self::bucket(latency_ns)] += 1;
        self.total += 1;
        self.max_ns = self.max_ns.max(latency_ns);
    }

    pub fn clear(&mut self) {
        self.counts.iter_mut().for_each(|c| *c = 0);
        self.total = 0;
        self.max_ns = 0;
    }

    /// The `p`th percentile (nearest rank), ms, to within 1 %.
    pub fn percentile_ms(&self, p: f64) -> f64 {
        if self.total == 0 {
            return f64::NAN;
        }
        let rank = ((p / 100.0) * self.total as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Self::edge_ns(i).min(self.max_ns as f64) / 1e6;
            }
        }
        self.max_ns as f64 / 1e6
    }

    pub fn count(&self) -> u64 {
        self.total
    }

    pub fn max_ms(&self) -> f64 {
        match self.total {
            0 => f64::NAN,
            _ => self.max_ns as f64 / 1e6,
        }
    }
}

/// One cell count's measured phase.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub cells: usize,
    /// Estimates per second received, and needed (62.5 Hz per cell).
    pub rate: f64,
    pub needed: f64,
    /// Cells that had at least 95 % of 62.5 estimates a second.
    pub cells_in_real_time: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    /// Cores: the bench process (service and estimate subscriber), and the
    /// generator process.
    pub service_cpu: f64,
    pub generator_cpu: f64,
    /// Resident memory of the bench process before the generator
    /// connected, and at the end of the measured phase.
    pub rss_base_mib: f64,
    pub rss_mib: f64,
    /// (end - base) / cells.
    pub kib_per_cell: f64,
    pub dropped: u64,
}

pub const TABLE_HEADER: &str = "| cells | estimates/s (needed) | cells at >= 95 % of 62.5 Hz | latency p50 / p99 / max (ms) | service CPU (cores) | generator CPU (cores) | service RSS (MiB) | RSS per cell beyond the base (KiB) | dropped |\n|---|---|---|---|---|---|---|---|---|";

const CSV_HEADER: &str = "cells,estimates_per_s,needed_per_s,cells_in_real_time,p50_ms,p99_ms,max_ms,service_cpu_cores,generator_cpu_cores,rss_base_mib,rss_mib,rss_kib_per_cell,dropped";

impl Row {
    pub fn to_markdown(&self) -> String {
        format!(
            "| {} | {:.0} ({:.0}) | {} of {} | {:.2} / {:.2} / {:.1} | {:.2} | {:.2} | {:.0} (base {:.0}) | {:.1} | {} |",
            self.cells,
            self.rate,
            self.needed,
            self.cells_in_real_time,
            self.cells,
            self.p50_ms,
            self.p99_ms,
            self.max_ms,
            self.service_cpu,
            self.generator_cpu,
            self.rss_mib,
            self.rss_base_mib,
            self.kib_per_cell,
            self.dropped
        )
    }

    pub fn to_csv(&self) -> String {
        format!(
            "{},{:.1},{:.1},{},{:.3},{:.3},{:.3},{:.3},{:.3},{:.1},{:.1},{:.2},{}",
            self.cells,
            self.rate,
            self.needed,
            self.cells_in_real_time,
            self.p50_ms,
            self.p99_ms,
            self.max_ms,
            self.service_cpu,
            self.generator_cpu,
            self.rss_base_mib,
            self.rss_mib,
            self.kib_per_cell,
            self.dropped
        )
    }

    pub fn from_csv(line: &str) -> Result<Row> {
        let f: Vec<&str> = line.trim().split(',').collect();
        anyhow::ensure!(f.len() == 13, "not a row of the cost curve: {line:?}");
        let num = |i: usize| -> Result<f64> {
            f[i].parse()
                .with_context(|| format!("field {i} of {line:?}"))
        };
        Ok(Row {
            cells: num(0)? as usize,
            rate: num(1)?,
            needed: num(2)?,
            cells_in_real_time: num(3)? as usize,
            p50_ms: num(4)?,
            p99_ms: num(5)?,
            max_ms: num(6)?,
            service_cpu: num(7)?,
            generator_cpu: num(8)?,
            rss_base_mib: num(9)?,
            rss_mib: num(10)?,
            kib_per_cell: num(11)?,
            dropped: num(12)? as u64,
        })
    }
}

pub fn write_csv(path: &Path, rows: &[Row]) -> Result<()> {
    let mut text = format!("{CSV_HEADER}\n");
    for r in rows {
        text.push_str(&r.to_csv());
        text.push('\n');
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn series(label: &str, rows: &[Row], y: impl Fn(&Row) -> f64, emphasised: bool) -> Series {
    Series {
        label: label.into(),
        points: rows
            .iter()
            .map(|r| (r.cells as f64, y(r)))
            .filter(|p| p.1.is_finite())
            .collect(),
        emphasised,
    }
}

fn top(rows: &[Row], y: impl Fn(&Row) -> f64, floor: f64) -> f64 {
    let m = rows
        .iter()
        .map(y)
        .filter(|v| v.is_finite())
        .fold(floor, f64::max);
    m * 1.1
}

/// The cost curve: estimates a second achieved against needed, the cores
/// of the service and the generator, and the p99 latency, against cells.
pub fn plot(path: &Path, rows: &[Row]) -> Result<()> {
    let most = rows.iter().map(|r| r.cells).max().unwrap_or(1) as f64;
    let x = (0.0, most * 1.05);
    let rate = [
        series("received", rows, |r| r.rate / 1e3, true),
        series("needed (62.5 Hz per cell)", rows, |r| r.needed / 1e3, false),
    ];
    let cpu = [
        series("service", rows, |r| r.service_cpu, true),
        series("generator", rows, |r| r.generator_cpu, false),
        series("both", rows, |r| r.service_cpu + r.generator_cpu, false),
    ];
    let p99 = [series("p99", rows, |r| r.p99_ms, true)];
    let target = Series {
        label: "target p99 (5 ms)".into(),
        points: vec![(0.0, 5.0), (most, 5.0)],
        emphasised: false,
    };
    let charts = [
        (
            Chart {
                title: "Estimates per second",
                x_label: "cells",
                y_label: "thousands a second",
                x,
                y: (0.0, top(rows, |r| r.rate.max(r.needed) / 1e3, 1.0)),
            },
            rate.to_vec(),
        ),
        (
            Chart {
                title: "CPU (2-core machine)",
                x_label: "cells",
                y_label: "cores",
                x,
                y: (0.0, top(rows, |r| r.service_cpu + r.generator_cpu, 2.0)),
            },
            cpu.to_vec(),
        ),
        (
            Chart {
                title: "Estimate latency p99 (acquisition to arrival)",
                x_label: "cells",
                y_label: "ms",
                x,
                y: (0.0, top(rows, |r| r.p99_ms, 5.0)),
            },
            vec![p99[0].clone(), target],
        ),
    ];
    panels(path, (900, 1500), &charts)
}
