//! `pour-edge record`: a site's (or some cells') `pour.v1` streams from
//! Zenoh into rotating MCAP files, through the sans-IO
//! [`pour_recording::live::LiveRecorder`]. Samples reach the writing thread
//! through a bounded channel; when the disk falls behind, samples are
//! dropped and counted rather than queued without end.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::time::Duration;

use anyhow::{Context, Result};
use pour_recording::live::{LiveRecorder, LiveStats, Rotation};
use pour_zenoh::zenoh::{Session, Wait};

use pour_zenoh::now_ns;

use crate::args::SiteArgs;
use crate::shutdown;

/// Samples waiting for the writer at most (about 10 s of one busy cell).
const QUEUE: usize = 8192;

/// The flags of `pour-edge record`.
#[derive(clap::Args, Debug)]
pub struct RecordArgs {
    #[command(flatten)]
    pub site: SiteArgs,
    /// Only these cells (comma-separated; default: every cell of the site).
    #[arg(long, value_delimiter = ',')]
    pub cells: Vec<String>,
    /// Directory of the files (`{site}-NNNN.mcap`).
    #[arg(long, default_value = "recordings")]
    pub out: PathBuf,
    /// Start a new file after this many MiB of messages.
    #[arg(long, default_value_t = 512)]
    pub rotate_mb: u64,
    /// Start a new file after this many seconds.
    #[arg(long, default_value_t = 600.0)]
    pub rotate_s: f64,
}

impl RecordArgs {
    pub fn config(&self) -> Result<RecordConfig> {
        let site = &self.site;
        site.validate()?;
        let (rotate_mb, rotate_s) = (self.rotate_mb, self.rotate_s);
        anyhow::ensure!(
            rotate_s.is_finite() && rotate_s >= 1.0 && rotate_mb >= 1,
            "--rotate-s must be at least 1 and --rotate-mb at least 1"
        );
        let keys = if self.cells.is_empty() {
            vec![pour_proto::keys::everything_of_site(&site.site)?]
        } else {
            self.cells
                .iter()
                .map(|c| Ok(site.cell(c)?.everything()))
                .collect::<Result<Vec<_>>>()?
        };
        Ok(RecordConfig {
            keys,
            dir: self.out.clone(),
            prefix: site.site.clone(),
            rotation: Rotation {
                max_bytes: rotate_mb << 20,
                max_ns: (rotate_s * 1e9) as i64,
            },
        })
    }

    /// `pour-edge record`: records until Ctrl-C, then prints the files
    /// written and the counts.
    pub async fn execute(self) -> Result<()> {
        let cfg = self.config()?;
        let session = pour_zenoh::open(&self.site.zenoh).await?;
        let report =
            shutdown::on_thread("recording", move |stop| run(&session, &cfg, stop)).await?;
        for f in &report.files {
            println!("{}", f.display());
        }
        println!("{:?}, dropped {}", report.stats, report.dropped);
        Ok(())
    }
}

#[derive(Debug, Clone)]
pub struct RecordConfig {
    /// Key expressions to record (e.g. `pour/v1/lab/**`).
    pub keys: Vec<String>,
    pub dir: PathBuf,
    pub prefix: String,
    pub rotation: Rotation,
}

/// What a recording session produced.
#[derive(Debug)]
pub struct RecordReport {
    pub files: Vec<PathBuf>,
    pub stats: LiveStats,
    /// Samples dropped because the writer fell behind.
    pub dropped: u64,
}

/// Records until `stop` is set. Blocking: give it its own thread
/// ([`crate::shutdown::on_thread`]).
pub fn run(session: &Session, cfg: &RecordConfig, stop: &AtomicBool) -> Result<RecordReport> {
    std::fs::create_dir_all(&cfg.dir).with_context(|| format!("creating {}", cfg.dir.display()))?;
    let (tx, rx) = mpsc::sync_channel::<(String, Vec<u8>, i64)>(QUEUE);
    let dropped = Arc::new(AtomicU64::new(0));
    let mut subs = Vec::new();
    for key in &cfg.keys {
        let (tx, dropped) = (tx.clone(), dropped.clone());
        let sub = session
            .declare_subscriber(key.as_str())
            .callback(move |s| {
                let sample = (
                    s.key_expr().as_str().to_owned(),
                    s.payload().to_bytes().to_vec(),
                    now_ns(),
                );
                if tx.try_send(sample).is_err() {
                    dropped.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
        subs.push(sub);
    }
    drop(tx);
    tracing::info!(keys = ?cfg.keys, dir = %cfg.dir.display(), "recording");
    let mut rec = LiveRecorder::new(&cfg.dir, &cfg.prefix, cfg.rotation);
    let mut last_log = now_ns();
    while !stop.load(Ordering::Relaxed) {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok((key, data, t)) => rec.push(&key, &data, t)?,
            Err(mpsc::RecvTimeoutError::Timeout) => rec.tick(now_ns())?,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        if now_ns() - last_log > 10_000_000_000 {
            last_log = now_ns();
            tracing::info!(stats = ?rec.stats, file = ?rec.current(), "recording");
        }
    }
    drop(subs);
    while let Ok((key, data, t)) = rx.try_recv() {
        rec.push(&key, &data, t)?;
    }
    let stats = rec.stats.clone();
    let files = rec.finish()?;
    Ok(RecordReport {
        files,
        stats,
        dropped: dropped.load(Ordering::Relaxed),
    })
}
