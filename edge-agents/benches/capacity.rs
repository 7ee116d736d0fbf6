//! Capacity, latency and cost of the inference service, fed by a separate
//! generator process (`pour-edge load`) over Zenoh on loopback: the service
//! runs in the bench's process with the committed MP-Net, a subscriber there
//! receives its height estimates and measures acquisition-to-estimate
//! latency at arrival. One table row per cell count: the cost curve of
//! issue 29 (docs/benchmarks.md).
//!
//! `make bench`, or
//! `ORT_DYLIB_PATH=$(scripts/setup.sh) cargo bench -p pour-edge --bench capacity -- 100 500 1000 2000`
//! (those four are the default); `scripts/cost-curve.sh` runs it and writes
//! docs/results/cost-curve.md and .png.
//!
//! With several counts, each is measured in a fresh process (this bench
//! again, `POUR_CAPACITY_CELLS=N`), so that one count's resident memory
//! does not carry over into the next; with one count it runs in this
//! process. The rows also go to a CSV file: `POUR_COST_CURVE_CSV`, or
//! `cost-curve.csv` in the target directory. `POUR_COST_CURVE_PNG=<path>`
//! plots them there.
//!
//! `POUR_BENCH_PERF_CTL=<fifo>`: the control FIFO of a
//! `perf record --control fifo:<fifo> --delay=-1` running this bench (one
//! count); sampling is enabled for the measured phase only
//! (`scripts/profile.sh`).

#[path = "capacity/curve.rs"]
mod curve;

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use curve::{Histogram, Row};
use pour_inference::engine::EngineConfig;
use pour_inference::service::{self, ServiceConfig};
use pour_proto::keys::{self, Key, Stream};
use pour_proto::v1::HeightEstimate;
use pour_zenoh::{ZenohArgs, decode, free_loopback_endpoint};

const HOPS_PER_S: f64 = 62.5;
/// Before the warm-up, the generator's cells must all have been heard: at
/// most this long after the ramp.
const FIRST_ESTIMATES: Duration = Duration::from_secs(30);
/// The generator brings its cells in at this rate (`--ramp-s`): a service
/// that hears a thousand new cells at once never catches up (its Zenoh
/// receive thread is held up matching keys, `Resource::get_matches`).
const RAMP_CELLS_PER_S: f64 = 50.0;
const WARM_UP: Duration = Duration::from_secs(10);
const MEASURE: Duration = Duration::from_secs(20);
const DEFAULT_COUNTS: [usize; 4] = [100, 500, 1000, 2000];
const ONE_COUNT_ENV: &str = "POUR_CAPACITY_CELLS";
const CELL_PREFIX: &str = "load";

/// What the estimate subscriber counts. Sized before the base memory is
/// read: nothing in it grows with the run.
struct Tally {
    /// Estimates per cell, by the cell's number (`load-0042`).
    per_cell: Vec<u64>,
    latency: Histogram,
}

impl Tally {
    fn new(cells: usize) -> Self {
        Tally {
            per_cell: vec![0; cells],
            latency: Histogram::default(),
        }
    }

    fn reset(&mut self) {
        self.per_cell.iter_mut().for_each(|n| *n = 0);
        self.latency.clear();
    }
}

/// CPU seconds (user + system) of a process so far.
fn cpu_seconds(pid: &str) -> f64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return 0.0;
    };
    // Fields after the parenthesised command name; utime and stime are 14 and 15.
    let rest = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

/// This process's resident memory (VmRSS), KiB.
fn rss_kib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.split_whitespace().next()?.parse().ok())
        })
        .unwrap_or(f64::NAN)
}

/// Sends `enable` or `disable` to perf's control FIFO, if there is one.
fn perf_ctl(command: &str) {
    use std::io::Write;
    if let Ok(fifo) = std::env::var("POUR_BENCH_PERF_CTL") {
        let sent = std::fs::OpenOptions::new()
            .write(true)
            .open(&fifo)
            .and_then(|mut f| f.write_all(format!("{command}\n").as_bytes()));
        if let Err(e) = sent {
            eprintln!("perf control {fifo}: {e}");
        }
    }
}

struct Generator(Child);

impl Drop for Generator {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

async fn measure(cells: usize, workers: usize) -> Result<Row> {
    let site = format!("cap{cells}");
    let endpoint = free_loopback_endpoint()?;
    let session = pour_zenoh::open(&ZenohArgs {
        listen: vec![endpoint.clone()],
        ..ZenohArgs::loopback()
    })
    .await?;
    let model = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/mpnet.onnx");
    // The engines' cell limit (1024 each by default) raised, so that an
    // uneven split of the cells over the workers does not refuse any: the
    // bench measures what the cells cost.
    let engine = EngineConfig {
        max_cells: cells.max(EngineConfig::default().max_cells),
        ..EngineConfig::default()
    };
    let svc = service::start(
        session.clone(),
        ServiceConfig {
            site: Some(site.clone()),
            model,
            workers,
            engine,
            ..ServiceConfig::default()
        },
    )
    .await
    .context("starting the service (is ORT_DYLIB_PATH set? `make bench` sets it)")?;

    let tally = Arc::new(Mutex::new(Tally::new(cells)));
    let t2 = tally.clone();
    let est_key = keys::stream_of_all_cells(Some(&site), Stream::EstHeight)?;
    let _sub = session
        .declare_subscriber(&est_key)
        .callback(move |sample| {
            let now = pour_zenoh::now_ns();
            let key = sample.key_expr().as_str();
            let Ok(e) = decode::<HeightEstimate>(key, sample.payload()) else {
                return;
            };
            let Ok(Key::Stream { cell, .. }) = keys::parse(key) else {
                return;
            };
            let number = cell
                .cell()
                .strip_prefix(CELL_PREFIX)
                .and_then(|n| n.strip_prefix('-')?.parse::<usize>().ok());
            if let (Ok(mut t), Some(i)) = (t2.lock(), number) {
                if let Some(n) = t.per_cell.get_mut(i) {
                    *n += 1;
                }
                t.latency.record(now - e.acquisition_time_ns);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    // The base: the service started, nothing heard yet.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let rss_base = rss_kib();

    let ramp = Duration::from_secs_f64(cells as f64 / RAMP_CELLS_PER_S);
    let child = Command::new(env!("CARGO_BIN_EXE_pour-edge"))
        .args(["load", "--site", &site, "--cells", &cells.to_string()])
        .args(["--prefix", CELL_PREFIX, "--seconds", "600"])
        .args(["--ramp-s", &ramp.as_secs_f64().to_string()])
        .args(["--mode", "peer", "--no-multicast-scouting"])
        .args(["--connect", &endpoint])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .context("starting pour-edge load")?;
    let generator = Generator(child);
    let gen_pid = generator.0.id().to_string();

    let spawned = Instant::now();
    let heard = || {
        tally
            .lock()
            .map(|t| t.per_cell.iter().filter(|&&n| n > 0).count())
            .unwrap_or(0)
    };
    while heard() < cells && spawned.elapsed() < ramp + FIRST_ESTIMATES {
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    eprintln!(
        "capacity: {} of {cells} cells heard {:.1} s after the generator started ({}); {} s warm-up",
        heard(),
        spawned.elapsed().as_secs_f64(),
        served(&svc),
        WARM_UP.as_secs()
    );
    tokio::time::sleep(WARM_UP).await;
    let dropped_before = dropped(&svc);
    let batches_before = batches(&svc);
    if let Ok(mut t) = tally.lock() {
        t.reset();
    }
    let (svc_cpu0, gen_cpu0) = (cpu_seconds("self"), cpu_seconds(&gen_pid));
    perf_ctl("enable");
    let began = Instant::now();
    tokio::time::sleep(MEASURE).await;
    let elapsed = began.elapsed().as_secs_f64();
    perf_ctl("disable");
    let (svc_cpu1, gen_cpu1) = (cpu_seconds("self"), cpu_seconds(&gen_pid));
    let rss_end = rss_kib();
    let (per_cell, latency) = {
        let t = tally.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
        (t.per_cell.clone(), t.latency.clone())
    };
    // Saturating: the per-cell counts are of the cells the service holds,
    // and a cell it forgets (idle, or its worker restarted) takes its own.
    let dropped = dropped(&svc).saturating_sub(dropped_before);
    let (calls, frames) = batches(&svc);
    let calls = calls.saturating_sub(batches_before.0);
    eprintln!(
        "capacity: {calls} model calls in the measured phase, {:.1} cells per call",
        (frames - batches_before.1) / calls.max(1) as f64
    );
    drop(generator);
    drop(svc);
    let _ = session.close().await;

    let total: u64 = per_cell.iter().sum();
    let in_real_time = per_cell
        .iter()
        .filter(|&&n| n as f64 >= 0.95 * HOPS_PER_S * elapsed)
        .count();
    Ok(Row {
        cells,
        rate: total as f64 / elapsed,
        needed: cells as f64 * HOPS_PER_S,
        cells_in_real_time: in_real_time,
        p50_ms: latency.percentile_ms(50.0),
        p99_ms: latency.percentile_ms(99.0),
        max_ms: latency.max_ms(),
        service_cpu: (svc_cpu1 - svc_cpu0) / elapsed,
        generator_cpu: (gen_cpu1 - gen_cpu0) / elapsed,
        rss_base_mib: rss_base / 1024.0,
        rss_mib: rss_end / 1024.0,
        kib_per_cell: (rss_end - rss_base) / cells as f64,
        dropped,
    })
}

/// What the service's snapshot says of its cells.
fn served(svc: &service::Service) -> String {
    svc.snapshot
        .lock()
        .map(|s| {
            let sum = |f: fn(&pour_inference::stats::CellSnapshot) -> u64| {
                s.cells.iter().map(f).sum::<u64>()
            };
            format!(
                "the service has {} cells, {} messages, {} estimates, {} lost, {} refused",
                s.cells.len(),
                sum(|c| c.messages),
                sum(|c| c.estimates),
                s.unroutable,
                s.cells_refused
            )
        })
        .unwrap_or_default()
}

/// Messages the service dropped or could not use (all cells): lost before
/// a worker (unroutable, full queues), malformed, rejected, and those of
/// cells refused beyond the engines' limit.
fn dropped(svc: &service::Service) -> u64 {
    svc.snapshot
        .lock()
        .map(|s| {
            s.unroutable
                + s.cells_refused
                + s.cells
                    .iter()
                    .map(|c| c.malformed + c.rejected)
                    .sum::<u64>()
        })
        .unwrap_or(0)
}

/// The service's model calls so far, and the frames they stepped.
fn batches(svc: &service::Service) -> (u64, f64) {
    svc.snapshot
        .lock()
        .map(|s| (s.batches, s.mean_batch * s.batches as f64))
        .unwrap_or_default()
}

fn workers() -> usize {
    std::env::var("POUR_WORKERS")
        .ok()
        .and_then(|w| w.parse().ok())
        .unwrap_or(2)
}

fn measure_here(cells: usize) -> Result<Row> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(measure(cells, workers()))
}

/// One count in a fresh process: this bench again, which prints its row
/// as a CSV line.
fn measure_apart(cells: usize) -> Result<Row> {
    let out = Command::new(std::env::current_exe()?)
        .env(ONE_COUNT_ENV, cells.to_string())
        .stderr(Stdio::inherit())
        .output()
        .context("running the bench for one count")?;
    anyhow::ensure!(out.status.success(), "the run of {cells} cells failed");
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().last().context("the run printed no row")?;
    Row::from_csv(line)
}

/// Where the CSV goes: `POUR_COST_CURVE_CSV`, else the target directory
/// (this executable is `target/release/deps/capacity-*`).
fn csv_path() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("POUR_COST_CURVE_CSV") {
        return Ok(p.into());
    }
    let exe = std::env::current_exe()?;
    let target = exe
        .ancestors()
        .nth(3)
        .context("the bench's executable is not in a target directory")?;
    Ok(target.join("cost-curve.csv"))
}

fn main() -> Result<()> {
    // The service's warnings (RUST_LOG to see more).
    pour_zenoh::init_logging("warn");
    if let Some(cells) = std::env::var(ONE_COUNT_ENV)
        .ok()
        .and_then(|n| n.parse().ok())
    {
        println!("{}", measure_here(cells)?.to_csv());
        return Ok(());
    }
    let mut counts: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    if counts.is_empty() {
        counts = DEFAULT_COUNTS.to_vec();
    }
    println!("{}", curve::TABLE_HEADER);
    let mut rows = Vec::new();
    for &cells in &counts {
        let row = match counts.len() {
            1 => measure_here(cells)?,
            _ => measure_apart(cells)?,
        };
        println!("{}", row.to_markdown());
        rows.push(row);
    }
    let csv = csv_path()?;
    curve::write_csv(&csv, &rows)?;
    eprintln!("capacity: wrote {}", csv.display());
    if let Some(png) = std::env::var_os("POUR_COST_CURVE_PNG") {
        let png = PathBuf::from(png);
        curve::plot(&png, &rows)?;
        eprintln!("capacity: wrote {}", png.display());
    }
    Ok(())
}
