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
#[path = "capacity/probe.rs"]
mod probe;
#[path = "capacity/served.rs"]
mod served;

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
use pour_zenoh::zenoh::Session;
use pour_zenoh::{ZenohArgs, decode, free_loopback_endpoint};
use probe::{Probe, StopRow};
use served::{Served, cpu_seconds};

const HOPS_PER_S: f64 = 62.5;
/// Before the warm-up, the generator's cells must all have been heard: at
/// most this long after the ramp.
const FIRST_ESTIMATES: Duration = Duration::from_secs(30);
/// The generator brings its cells in at this rate (`--ramp-s`): a service
/// that hears a thousand new cells at once never catches up (its Zenoh
/// receive thread is held up matching keys, `Resource::get_matches`).
const RAMP_CELLS_PER_S: f64 = 50.0;
const WARM_UP: Duration = Duration::from_secs(10);
/// The measured phase, unless `POUR_CAPACITY_MEASURE_S` says otherwise.
const MEASURE: Duration = Duration::from_secs(20);
/// Closed-loop probe cells pouring among the load cells, for the
/// sensor-to-stop legs: none unless `POUR_CAPACITY_PROBES` asks (8 in the
/// scripts), so that the cost curve's rows measure the load cells alone,
/// as before the probes existed.
const PROBES: usize = 0;
const DEFAULT_COUNTS: [usize; 4] = [100, 500, 1000, 2000];
const ONE_COUNT_ENV: &str = "POUR_CAPACITY_CELLS";
/// A Zenoh configuration file for the service's session and the generator's
/// (the wire bench's transport settings, `scripts/wire.sh`).
const ZENOH_CONFIG_ENV: &str = "POUR_CAPACITY_ZENOH_CONFIG";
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

/// The service in this process, listening on a fresh loopback endpoint.
async fn serve_here(site: &str, cells: usize, workers: usize) -> Result<(Session, String, Served)> {
    let endpoint = free_loopback_endpoint()?;
    let session = pour_zenoh::open(&ZenohArgs {
        listen: vec![endpoint.clone()],
        config: zenoh_config(),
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
            site: Some(site.to_owned()),
            model,
            workers,
            engine,
            ..ServiceConfig::default()
        },
    )
    .await
    .context("starting the service (is ORT_DYLIB_PATH set? `make bench` sets it)")?;
    Ok((session, endpoint, Served::Here(svc)))
}

/// The service elsewhere, behind the router at `router`.
async fn serve_elsewhere(site: &str, router: &str) -> Result<(Session, String, Served)> {
    let session = pour_zenoh::open(&ZenohArgs {
        mode: Some("client".into()),
        connect: vec![router.to_owned()],
        no_multicast_scouting: true,
        ..ZenohArgs::default()
    })
    .await?;
    let svc = Served::elsewhere(&session, site).await?;
    Ok((session, router.to_owned(), svc))
}

async fn measure(cells: usize, workers: usize) -> Result<(Row, Option<StopRow>)> {
    let site = format!("cap{cells}");
    let (session, endpoint, svc) = match std::env::var("POUR_CAPACITY_CONNECT") {
        Ok(router) => serve_elsewhere(&site, &router).await?,
        Err(_) => serve_here(&site, cells, workers).await?,
    };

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
    let probe = match env_number("POUR_CAPACITY_PROBES").unwrap_or(PROBES) {
        0 => None,
        n => Some(Probe::start(&session, &site, &endpoint, n).await?),
    };
    // The base: the service (and the probe's bridges) started, no load yet.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let rss_base = svc.rss_kib();

    let ramp = Duration::from_secs_f64(cells as f64 / RAMP_CELLS_PER_S);
    // One session stands for a process of many cells, a peer; one per cell
    // for as many agents, each a client as on a cell's machine (peers would
    // link with each other, every pair).
    let sessions = env_number("POUR_CAPACITY_SESSIONS").unwrap_or(1);
    let mode = if sessions > 1 { "client" } else { "peer" };
    let mut generator = Command::new(env!("CARGO_BIN_EXE_pour-edge"));
    generator
        .args(["load", "--site", &site, "--cells", &cells.to_string()])
        .args(["--sessions", &sessions.to_string()])
        .args(["--prefix", CELL_PREFIX, "--seconds", "600"])
        .args(["--ramp-s", &ramp.as_secs_f64().to_string()])
        .args(["--mode", mode, "--no-multicast-scouting"])
        .args(["--connect", &endpoint]);
    if let Some(config) = zenoh_config() {
        generator.arg("--config").arg(config);
    }
    let child = generator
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
    let before = svc.counts();
    if let Ok(mut t) = tally.lock() {
        t.reset();
    }
    let (svc_cpu0, gen_cpu0) = (svc.cpu_seconds(), cpu_seconds(&gen_pid));
    perf_ctl("enable");
    let (began, began_ns) = (Instant::now(), pour_zenoh::now_ns());
    let measure =
        env_number("POUR_CAPACITY_MEASURE_S").map_or(MEASURE, |s| Duration::from_secs(s as u64));
    tokio::time::sleep(measure).await;
    let elapsed = began.elapsed().as_secs_f64();
    perf_ctl("disable");
    let stops = probe.as_ref().map(|p| {
        let legs = p.legs(began_ns, pour_zenoh::now_ns());
        eprintln!(
            "capacity: {} stops timed on {} probe cells ({} without a match)",
            legs.stops,
            p.cells(),
            legs.unmatched
        );
        StopRow::new(cells, &legs)
    });
    let (svc_cpu1, gen_cpu1) = (svc.cpu_seconds(), cpu_seconds(&gen_pid));
    let rss_end = svc.rss_kib();
    let (per_cell, latency) = {
        let t = tally.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
        (t.per_cell.clone(), t.latency.clone())
    };
    // Saturating: the per-cell counts are of the cells the service holds,
    // and a cell it forgets (idle, or its worker restarted) takes its own.
    let after = svc.counts();
    let dropped = after.dropped().saturating_sub(before.dropped());
    let calls = after.batches.saturating_sub(before.batches);
    eprintln!(
        "capacity: {calls} model calls in the measured phase, {:.1} cells per call",
        (after.frames - before.frames) / calls.max(1) as f64
    );
    drop(generator);
    drop(probe);
    drop(svc);
    let _ = session.close().await;

    let total: u64 = per_cell.iter().sum();
    let in_real_time = per_cell
        .iter()
        .filter(|&&n| n as f64 >= 0.95 * HOPS_PER_S * elapsed)
        .count();
    let row = Row {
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
    };
    Ok((row, stops))
}

/// What the service's snapshots say of its cells.
fn served(svc: &Served) -> String {
    let c = svc.counts();
    format!(
        "the service has {} cells, {} messages, {} estimates, {} lost, {} refused",
        c.cells, c.messages, c.estimates, c.lost, c.refused
    )
}

fn zenoh_config() -> Option<PathBuf> {
    std::env::var_os(ZENOH_CONFIG_ENV)
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
}

fn env_number(name: &str) -> Option<usize> {
    std::env::var(name).ok().and_then(|w| w.parse().ok())
}

fn workers() -> usize {
    env_number("POUR_WORKERS").unwrap_or(2)
}

fn measure_here(cells: usize) -> Result<(Row, Option<StopRow>)> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(measure(cells, workers()))
}

/// One count in a fresh process: this bench again, which prints its rows
/// as CSV lines.
fn measure_apart(cells: usize) -> Result<(Row, Option<StopRow>)> {
    let out = Command::new(std::env::current_exe()?)
        .env(ONE_COUNT_ENV, cells.to_string())
        .stderr(Stdio::inherit())
        .output()
        .context("running the bench for one count")?;
    anyhow::ensure!(out.status.success(), "the run of {cells} cells failed");
    let text = String::from_utf8_lossy(&out.stdout);
    let (stops, rows): (Vec<&str>, Vec<&str>) = text.lines().partition(|l| l.starts_with("stops,"));
    let line = rows.last().context("the run printed no row")?;
    let stops = stops.last().map(|l| StopRow::from_csv(l)).transpose()?;
    Ok((Row::from_csv(line)?, stops))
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
        let (row, stops) = measure_here(cells)?;
        println!("{}", row.to_csv());
        if let Some(s) = stops {
            println!("{}", s.to_csv());
        }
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
    let (mut rows, mut stop_rows) = (Vec::new(), Vec::new());
    for &cells in &counts {
        let (row, stops) = match counts.len() {
            1 => measure_here(cells)?,
            _ => measure_apart(cells)?,
        };
        println!("{}", row.to_markdown());
        rows.push(row);
        stop_rows.extend(stops);
    }
    if !stop_rows.is_empty() {
        println!("\nSensor to stop, p50 / p99 (ms), over the stops of the probe cells:\n");
        println!("{}", probe::STOP_TABLE_HEADER);
        stop_rows
            .iter()
            .for_each(|s| println!("{}", s.to_markdown()));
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
