//! `pour-edge record` and `pour-edge replay`: the shells around
//! [`pour_edge::record_agent`] and [`pour_edge::load::replay`].

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;
use pour_edge::args::SiteArgs;
use pour_edge::{load, shutdown};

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
        vec![format!("pour/v1/{}/**", site.site)]
    } else {
        cells
            .iter()
            .map(|c| Ok(format!("pour/v1/{}/**", site.cell(c)?)))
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
    let report = shutdown::on_thread("recording", move |stop| {
        pour_edge::record_agent::run(&session, &cfg, stop)
    })
    .await?;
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
    let report = shutdown::on_thread("replay", move |stop| {
        load::replay(&session, &ids, &timelines, truth, repeat, speed, stop)
    })
    .await?;
    println!(
        "replayed {} messages in {:.1} s",
        report.messages, report.seconds
    );
    Ok(())
}
