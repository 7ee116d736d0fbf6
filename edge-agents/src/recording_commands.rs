//! `pour-edge record` and `pour-edge replay`: the shells around
//! [`pour_edge::record_agent`] and [`pour_edge::load::replay`].

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Result;
use pour_edge::args::SiteArgs;
use pour_edge::load;

pub async fn record(
    site: SiteArgs,
    cells: Vec<String>,
    out: PathBuf,
    rotate_mb: u64,
    rotate_s: f64,
) -> Result<()> {
    site.validate()?;
    anyhow::ensure!(
        rotate_s.is_finite() && rotate_s >= 1.0 && rotate_mb >= 1,
        "--rotate-s must be at least 1 and --rotate-mb at least 1"
    );
    let keys = if cells.is_empty() {
        vec![pour_proto::keys::everything_of_site(&site.site)?]
    } else {
        cells
            .iter()
            .map(|c| Ok(site.cell(c)?.everything()))
            .collect::<Result<Vec<_>>>()?
    };
    let cfg = pour_edge::record_agent::RecordConfig {
        keys,
        dir: out,
        prefix: site.site.clone(),
        rotation: pour_recording::live::Rotation {
            max_bytes: rotate_mb << 20,
            max_ns: (rotate_s * 1e9) as i64,
        },
    };
    let session = pour_zenoh::open(&site.zenoh).await?;
    let stop = Arc::new(AtomicBool::new(false));
    let worker = {
        let (stop, session) = (stop.clone(), session.clone());
        std::thread::spawn(move || pour_edge::record_agent::run(&session, &cfg, &stop))
    };
    tokio::signal::ctrl_c().await?;
    stop.store(true, Ordering::Relaxed);
    let report = tokio::task::spawn_blocking(move || worker.join())
        .await?
        .map_err(|_| anyhow::anyhow!("the recording thread panicked"))??;
    for f in &report.files {
        println!("{}", f.display());
    }
    println!("{:?}, dropped {}", report.stats, report.dropped);
    Ok(())
}

pub async fn replay(
    site: SiteArgs,
    file: PathBuf,
    repeat: bool,
    speed: f64,
    truth: bool,
) -> Result<()> {
    anyhow::ensure!(
        speed.is_finite() && (0.01..=100.0).contains(&speed),
        "--speed must be within 0.01-100"
    );
    site.validate()?;
    let rec = pour_recording::Recording::recover(&file)?;
    if let Some(why) = &rec.truncated {
        tracing::warn!(
            "{} ends early ({why}); playing what it holds",
            file.display()
        );
    }
    let mut ids = Vec::new();
    let mut timelines = Vec::new();
    for (id, cell) in &rec.cells {
        match pour_edge::replay::Timeline::from_recording(cell) {
            Ok(t) => {
                ids.push(site.cell(id.cell())?);
                timelines.push(Arc::new(t));
            }
            Err(e) => tracing::warn!(cell = %id, "not replayed: {e}"),
        }
    }
    anyhow::ensure!(!ids.is_empty(), "no cell with audio in {}", file.display());
    let session = pour_zenoh::open(&site.zenoh).await?;
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let worker = std::thread::spawn(move || {
        load::replay(&session, &ids, &timelines, truth, repeat, speed, &s)
    });
    let waiter = tokio::task::spawn_blocking(move || worker.join());
    tokio::pin!(waiter);
    let joined = tokio::select! {
        j = &mut waiter => j,
        _ = tokio::signal::ctrl_c() => {
            stop.store(true, Ordering::Relaxed);
            waiter.await
        }
    };
    let report = joined?.map_err(|_| anyhow::anyhow!("the replay thread panicked"))??;
    println!(
        "replayed {} messages in {:.1} s",
        report.messages, report.seconds
    );
    Ok(())
}
