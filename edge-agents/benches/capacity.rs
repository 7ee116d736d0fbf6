//! Capacity and latency of the inference service, fed by a separate generator
//! process (`pour-edge load`) over Zenoh on loopback: the service runs in this
//! process with the committed MP-Net, a subscriber here receives its height
//! estimates and measures acquisition-to-estimate latency at arrival.
//!
//! `make bench`, or
//! `ORT_DYLIB_PATH=$(scripts/setup.sh) cargo bench -p pour-edge --bench capacity -- 100 500`
//!
//! `POUR_BENCH_PERF_CTL=<fifo>`: the control FIFO of a
//! `perf record --control fifo:<fifo> --delay=-1` running this bench; sampling
//! is enabled for the measured phase only (`scripts/profile.sh`).

use std::collections::HashMap;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use pour_inference::service::{self, ServiceConfig};
use pour_proto::keys::{self, Key, Stream};
use pour_proto::v1::HeightEstimate;
use pour_zenoh::{ZenohArgs, decode, free_loopback_endpoint};

const HOPS_PER_S: f64 = 62.5;
const WARM_UP: Duration = Duration::from_secs(10);
const MEASURE: Duration = Duration::from_secs(20);

#[derive(Default)]
struct Tally {
    per_cell: HashMap<String, u64>,
    latencies_ns: Vec<i64>,
}

struct Row {
    cells: usize,
    rate: f64,
    cells_in_real_time: usize,
    p50_ms: f64,
    p99_ms: f64,
    service_cpu: f64,
    generator_cpu: f64,
    dropped: u64,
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

fn percentile_ms(sorted: &[i64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i] as f64 / 1e6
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
    let svc = service::start(
        session.clone(),
        ServiceConfig {
            site: Some(site.clone()),
            model,
            workers,
            ..ServiceConfig::default()
        },
    )
    .await
    .context("starting the service (is ORT_DYLIB_PATH set? `make bench` sets it)")?;

    let tally = Arc::new(Mutex::new(Tally::default()));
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
            if let Ok(mut t) = t2.lock() {
                *t.per_cell.entry(cell.to_string()).or_default() += 1;
                t.latencies_ns.push(now - e.acquisition_time_ns);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let seconds = (WARM_UP + MEASURE + Duration::from_secs(5))
        .as_secs()
        .to_string();
    let child = Command::new(env!("CARGO_BIN_EXE_pour-edge"))
        .args(["load", "--site", &site, "--cells", &cells.to_string()])
        .args([
            "--seconds",
            &seconds,
            "--mode",
            "peer",
            "--no-multicast-scouting",
        ])
        .args(["--connect", &endpoint])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .context("starting pour-edge load")?;
    let generator = Generator(child);
    let gen_pid = generator.0.id().to_string();

    tokio::time::sleep(WARM_UP).await;
    let dropped_before = dropped(&svc);
    if let Ok(mut t) = tally.lock() {
        *t = Tally::default();
    }
    let (svc_cpu0, gen_cpu0) = (cpu_seconds("self"), cpu_seconds(&gen_pid));
    perf_ctl("enable");
    let began = Instant::now();
    tokio::time::sleep(MEASURE).await;
    let elapsed = began.elapsed().as_secs_f64();
    perf_ctl("disable");
    let (svc_cpu1, gen_cpu1) = (cpu_seconds("self"), cpu_seconds(&gen_pid));
    let mut t = std::mem::take(&mut *tally.lock().map_err(|_| anyhow::anyhow!("poisoned"))?);
    let dropped = dropped(&svc) - dropped_before;
    drop(generator);
    drop(svc);
    let _ = session.close().await;

    t.latencies_ns.sort_unstable();
    let total: u64 = t.per_cell.values().sum();
    let in_real_time = t
        .per_cell
        .values()
        .filter(|&&n| n as f64 >= 0.95 * HOPS_PER_S * elapsed)
        .count();
    Ok(Row {
        cells,
        rate: total as f64 / elapsed,
        cells_in_real_time: in_real_time,
        p50_ms: percentile_ms(&t.latencies_ns, 50.0),
        p99_ms: percentile_ms(&t.latencies_ns, 99.0),
        service_cpu: (svc_cpu1 - svc_cpu0) / elapsed,
        generator_cpu: (gen_cpu1 - gen_cpu0) / elapsed,
        dropped,
    })
}

/// Messages the service dropped or could not use (all cells).
fn dropped(svc: &service::Service) -> u64 {
    svc.snapshot
        .lock()
        .map(|s| {
            s.unroutable
                + s.cells
                    .iter()
                    .map(|c| c.malformed + c.rejected)
                    .sum::<u64>()
        })
        .unwrap_or(0)
}

fn main() -> Result<()> {
    let mut counts: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    if counts.is_empty() {
        counts = vec![100, 500];
    }
    let workers = std::env::var("POUR_WORKERS")
        .ok()
        .and_then(|w| w.parse().ok())
        .unwrap_or(2);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    println!(
        "| cells | estimates/s (needed) | cells at >= 95 % of 62.5 Hz | latency p50 / p99 (ms) | service CPU (cores) | generator CPU (cores) | dropped |"
    );
    println!("|---|---|---|---|---|---|---|");
    for cells in counts {
        let r = rt.block_on(measure(cells, workers))?;
        println!(
            "| {} | {:.0} ({:.0}) | {} of {} | {:.2} / {:.2} | {:.2} | {:.2} | {} |",
            r.cells,
            r.rate,
            r.cells as f64 * HOPS_PER_S,
            r.cells_in_real_time,
            r.cells,
            r.p50_ms,
            r.p99_ms,
            r.service_cpu,
            r.generator_cpu,
            r.dropped
        );
    }
    Ok(())
}
