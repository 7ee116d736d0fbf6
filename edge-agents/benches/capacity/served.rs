//! The service under the capacity bench: in the bench's own process, or
//! elsewhere (`POUR_CAPACITY_CONNECT`, a site's router, with sharded
//! workers in processes of their own whose pids `POUR_CAPACITY_SERVICE_PIDS`
//! lists, as `scripts/scale-out.sh` runs them). The rest of the bench does
//! not tell the two apart: it reads the counts, the CPU and the memory here.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use anyhow::Result;
use pour_inference::service::Service;
use pour_inference::stats::ServiceSnapshot;
use pour_proto::keys;
use pour_zenoh::zenoh::Session;
use pour_zenoh::zenoh::pubsub::Subscriber;
use serde_json::Value;

/// What the service's snapshots say, summed over its workers.
#[derive(Debug, Clone, Copy, Default)]
pub struct Counts {
    pub cells: usize,
    pub messages: u64,
    pub estimates: u64,
    /// Lost before a worker (unroutable, full queues).
    pub lost: u64,
    /// Cells refused beyond the engines' limit.
    pub refused: u64,
    /// Malformed or rejected messages.
    pub unusable: u64,
    pub batches: u64,
    /// Frames stepped in those batches.
    pub frames: f64,
}

impl Counts {
    fn of(s: &ServiceSnapshot) -> Counts {
        let sum = |f: fn(&pour_inference::stats::CellSnapshot) -> u64| s.cells.iter().map(f).sum();
        Counts {
            cells: s.cells.len(),
            messages: sum(|c| c.messages),
            estimates: sum(|c| c.estimates),
            lost: s.unroutable,
            refused: s.cells_refused,
            unusable: sum(|c| c.malformed + c.rejected),
            batches: s.batches,
            frames: s.mean_batch * s.batches as f64,
        }
    }

    /// The same from a worker's published snapshot (JSON).
    fn of_json(v: &Value) -> Counts {
        let n = |v: &Value, k: &str| v.get(k).and_then(Value::as_u64).unwrap_or(0);
        let cells = v.get("cells").and_then(Value::as_array);
        let sum = |k: &str| cells.map_or(0, |c| c.iter().map(|c| n(c, k)).sum());
        let batches = n(v, "batches");
        Counts {
            cells: cells.map_or(0, Vec::len),
            messages: sum("messages"),
            estimates: sum("estimates"),
            lost: n(v, "unroutable"),
            refused: n(v, "cells_refused"),
            unusable: sum("malformed") + sum("rejected"),
            batches,
            frames: v.get("mean_batch").and_then(Value::as_f64).unwrap_or(0.0) * batches as f64,
        }
    }

    fn add(mut self, o: Counts) -> Counts {
        self.cells += o.cells;
        self.messages += o.messages;
        self.estimates += o.estimates;
        self.lost += o.lost;
        self.refused += o.refused;
        self.unusable += o.unusable;
        self.batches += o.batches;
        self.frames += o.frames;
        self
    }

    /// Messages dropped or unusable.
    pub fn dropped(&self) -> u64 {
        self.lost + self.refused + self.unusable
    }
}

pub enum Served {
    Here(Service),
    Elsewhere {
        pids: Vec<String>,
        /// The latest snapshot of each worker, by its id.
        workers: Arc<Mutex<BTreeMap<String, Counts>>>,
        _sub: Subscriber<()>,
    },
}

impl Served {
    /// The workers of `site` listed in `POUR_CAPACITY_SERVICE_PIDS`
    /// (comma-separated), heard on the site's stats key.
    pub async fn elsewhere(session: &Session, site: &str) -> Result<Served> {
        let pids: Vec<String> = std::env::var("POUR_CAPACITY_SERVICE_PIDS")
            .unwrap_or_default()
            .split(',')
            .filter(|p| !p.is_empty())
            .map(str::to_owned)
            .collect();
        anyhow::ensure!(
            !pids.is_empty(),
            "POUR_CAPACITY_SERVICE_PIDS names no process"
        );
        let workers: Arc<Mutex<BTreeMap<String, Counts>>> = Arc::default();
        let w = workers.clone();
        let sub = session
            .declare_subscriber(keys::service_stats(site)?)
            .callback(move |sample| {
                let Ok(v) = serde_json::from_slice::<Value>(&sample.payload().to_bytes()) else {
                    return;
                };
                let id = v
                    .get("worker")
                    .and_then(Value::as_str)
                    .unwrap_or("")
                    .to_owned();
                if let Ok(mut w) = w.lock() {
                    w.insert(id, Counts::of_json(&v));
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(Served::Elsewhere {
            pids,
            workers,
            _sub: sub,
        })
    }

    pub fn counts(&self) -> Counts {
        match self {
            Served::Here(svc) => svc
                .snapshot
                .lock()
                .map(|s| Counts::of(&s))
                .unwrap_or_default(),
            Served::Elsewhere { workers, .. } => workers
                .lock()
                .map(|w| w.values().fold(Counts::default(), |a, c| a.add(*c)))
                .unwrap_or_default(),
        }
    }

    fn pids(&self) -> Vec<&str> {
        match self {
            Served::Here(_) => vec!["self"],
            Served::Elsewhere { pids, .. } => pids.iter().map(String::as_str).collect(),
        }
    }

    /// CPU seconds of the service's processes so far.
    pub fn cpu_seconds(&self) -> f64 {
        self.pids().into_iter().map(cpu_seconds).sum()
    }

    /// Resident memory of the service's processes, KiB.
    pub fn rss_kib(&self) -> f64 {
        self.pids().into_iter().map(rss_kib).sum()
    }
}

/// CPU seconds (user + system) of a process so far.
pub fn cpu_seconds(pid: &str) -> f64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return 0.0;
    };
    // Fields after the parenthesised command name; utime and stime are 14 and 15.
    let rest = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

/// A process's resident memory (VmRSS), KiB.
pub fn rss_kib(pid: &str) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.split_whitespace().next()?.parse().ok())
        })
        .unwrap_or(f64::NAN)
}
