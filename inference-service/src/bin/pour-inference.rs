//! `pour-inference`: the central service. Subscribes to every cell of a site,
//! runs MP-Net, controls pours, reconstructs profiles, logs pours.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use pour_inference::cell::Mode;
use pour_inference::controller::ControllerConfig;
use pour_inference::service::{self, ServiceConfig};
use pour_zenoh::ZenohArgs;
use pour_zenoh::keyfile::CommandKeyArgs;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "MP-Net inference service: live air-column estimates, pour control and container profiles for every cell of a site"
)]
struct Cli {
    #[command(flatten)]
    zenoh: ZenohArgs,
    #[command(flatten)]
    keys: CommandKeyArgs,
    /// Site to serve (all sites when absent).
    #[arg(long)]
    site: Option<String>,
    /// ONNX model (docs/model-contract.md).
    #[arg(long, default_value = "models/mpnet.onnx")]
    model: PathBuf,
    /// Worker threads, one ONNX session each.
    #[arg(long, default_value_t = 1)]
    workers: usize,
    /// `streaming` (state kept, one step per hop) or `window` (latest 4 s
    /// re-run from a zero state at 12.5 Hz, as in the paper).
    #[arg(long, default_value = "streaming")]
    inference: String,
    /// SQLite pour log (in memory when absent).
    #[arg(long)]
    pour_log: Option<PathBuf>,
    /// Serve Prometheus text on this address (e.g. 127.0.0.1:9464).
    #[arg(long)]
    metrics_listen: Option<SocketAddr>,
    /// This worker's id among the site's inference workers, which share the
    /// cells between them (docs/deploy.md). Default: `{hostname}-{pid}`.
    #[arg(long)]
    worker_id: Option<String>,
    /// Serve every cell heard, without sharing them with other workers
    /// (the behaviour without `--site`).
    #[arg(long)]
    unsharded: bool,
    /// Stop once the air column a stopping latency ahead is at or below the
    /// target with this probability under the estimate's sigma: 0.5 stops
    /// where the predicted level meets the target (no bias); 0.95 seldom
    /// leaves a pour short of its target but overfills by about 1.6 sigma
    /// (docs/inference.md).
    #[arg(long, default_value_t = ControllerConfig::default().stop_probability, value_parser = probability)]
    stop_probability: f32,
}

fn probability(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(p) if p > 0.0 && p < 1.0 => Ok(p),
        _ => Err(format!("{s:?} is not a probability in (0, 1)")),
    }
}

/// `{hostname}-{pid}`: unique on a site unless two machines share a name.
fn default_worker_id() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().replace(['/', '*', '$', '?', '#', ' '], "-"))
        .unwrap_or_default();
    let host = if host.is_empty() {
        "worker".into()
    } else {
        host
    };
    format!("{host}-{}", std::process::id())
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> Result<()> {
    pour_zenoh::init_logging("info,zenoh=warn");
    let cli = Cli::parse();
    let mut cfg = ServiceConfig {
        site: cli.site.clone(),
        model: cli.model.clone(),
        workers: cli.workers,
        pour_log: cli.pour_log.clone(),
        worker: match (&cli.site, cli.unsharded) {
            (Some(_), false) => Some(cli.worker_id.clone().unwrap_or_else(default_worker_id)),
            _ => None,
        },
        command_keys: cli.keys.keyring()?.map(std::sync::Arc::new),
        ..ServiceConfig::default()
    };
    cfg.engine.cell.controller.stop_probability = cli.stop_probability;
    cfg.engine.cell.mode = match cli.inference.as_str() {
        "streaming" => Mode::Streaming,
        "window" => Mode::Window { every_hops: 5 },
        other => anyhow::bail!("unknown --inference {other:?}; use streaming or window"),
    };
    let session = pour_zenoh::open(&cli.zenoh).await?;
    let cfg_worker = cfg.worker.clone();
    let svc = service::start(session, cfg).await?;
    tracing::info!(
        model = %cli.model.display(),
        threads = cli.workers,
        worker = cfg_worker.as_deref().unwrap_or("unsharded"),
        "serving"
    );
    if let Some(addr) = cli.metrics_listen {
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .with_context(|| format!("binding the metrics endpoint {addr}"))?;
        tracing::info!(%addr, "metrics at http://{addr}/metrics");
        tokio::spawn(pour_inference::metrics::serve(
            listener,
            svc.snapshot.clone(),
        ));
    }
    tokio::select! {
        signal = tokio::signal::ctrl_c() => signal?,
        why = svc.lost() => anyhow::bail!("another controller holds these cells: {why}"),
    }
    tracing::info!("shutting down");
    drop(svc);
    Ok(())
}
