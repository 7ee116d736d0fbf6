//! `pour-demo`: the whole site in one process (four simulated cells, the
//! inference service, the dashboard), pouring by itself; or, with
//! `autopilot`, only the operator that sets targets, for a site run as
//! separate processes.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};
use pour_demo::autopilot::{AutopilotConfig, FinishedPour};
use pour_demo::embedded::{self, DemoConfig};
use pour_web::foxglove::{Listen, parse_listen};
use pour_zenoh::ZenohArgs;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "The embedded demo: simulated cells pour to varied targets while MP-Net listens; watch them in the browser",
    after_help = "Join from outside with --connect tcp/127.0.0.1:7447 (e.g. pour-edge load, a Python client)."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Site of the demo's cells.
    #[arg(long, default_value = "demo")]
    site: String,
    /// Dashboard address.
    #[arg(long, default_value = "127.0.0.1:8080")]
    http: SocketAddr,
    /// Cells as id=container (built-in 1-9, a name, or a JSON file); the
    /// model was trained on containers 1-3, 6 is unseen.
    #[arg(long, value_delimiter = ',', default_value = "c1=1,c2=2,c3=3,c6=6")]
    cells: Vec<String>,
    /// Interfering noise: none, ego, pr2, babble, music or wav:PATH.
    #[arg(long, default_value = "ego")]
    noise: String,
    /// Signal-to-noise ratio of that noise, dB.
    #[arg(long, default_value_t = 5.0)]
    snr: f64,
    /// Liquid: water, orange_juice or milk.
    #[arg(long, default_value = "water")]
    liquid: String,
    /// Seconds a filled container stands before it is emptied for the next pour.
    #[arg(long, default_value_t = 3.0)]
    repeat_after: f64,
    /// Leave the targets to the operator (the dashboard) instead of pouring by itself.
    #[arg(long)]
    no_autopilot: bool,
    /// ONNX model.
    #[arg(long, default_value = "models/mpnet.onnx")]
    model: PathBuf,
    /// Dashboard files.
    #[arg(long, default_value = "web/ui")]
    ui: PathBuf,
    /// SQLite pour log (in memory when absent).
    #[arg(long)]
    pour_log: Option<PathBuf>,
    /// Seed of the simulated pours.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Foxglove WebSocket address, or `off`. Without the flag,
    /// 127.0.0.1:8765 is tried and the demo goes on without Foxglove (with a
    /// warning) when it is taken (docs/foxglove.md).
    #[arg(long, value_name = "ADDR|off", value_parser = parse_listen)]
    foxglove: Option<Listen>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Only the operator: sets targets and starts pours on every simulated
    /// cell of --site as they come to rest, prints each ended pour.
    Autopilot,
}

fn print_pour(p: &FinishedPour, tally: &mut (usize, usize, f32)) {
    println!("{p}");
    if let Some(e) = p.error_mm() {
        tally.0 += 1;
        tally.1 += usize::from(e.abs() <= 5.0);
        tally.2 += e.abs();
    }
}

fn print_tally(tally: (usize, usize, f32)) {
    if tally.0 > 0 {
        println!(
            "{} pours: {} within 5 mm of the target, mean |error| {:.1} mm",
            tally.0,
            tally.1,
            tally.2 / tally.0 as f32
        );
    }
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> Result<()> {
    // The terminal is for the pour lines; the autopilot's INFO logs come
    // with RUST_LOG=pour_demo=info.
    // ...and a Foxglove client's malformed messages are told to it, not here.
    pour_zenoh::init_logging("warn,foxglove::websocket::connected_client=off");
    let cli = Cli::parse();
    pour_proto::keys::validate_id(pour_proto::keys::IdKind::Site, &cli.site)?;
    let mut tally = (0, 0, 0.0);
    if let Some(Command::Autopilot) = cli.command {
        let session = pour_zenoh::open(&cli.zenoh).await?;
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
        let _pilot =
            pour_demo::pilot::start(session, &cli.site, AutopilotConfig::default(), tx).await?;
        println!("autopilot on site {:?}: one line per ended pour", cli.site);
        loop {
            tokio::select! {
                Some(p) = rx.recv() => print_pour(&p, &mut tally),
                _ = tokio::signal::ctrl_c() => break,
            }
        }
        print_tally(tally);
        return Ok(());
    }

    let mut cells = Vec::new();
    for c in &cli.cells {
        let (id, container) = c
            .split_once('=')
            .ok_or_else(|| anyhow::anyhow!("--cells: {c:?} is not id=container"))?;
        cells.push((id.to_owned(), container.to_owned()));
    }
    let mut zenoh = cli.zenoh.clone();
    if zenoh.listen.is_empty() {
        zenoh.listen.push("tcp/127.0.0.1:7447".into());
    }
    let cfg = DemoConfig {
        site: cli.site.clone(),
        cells,
        noise: cli.noise.clone(),
        snr_db: cli.snr,
        liquid: cli.liquid.clone(),
        seed: cli.seed,
        repeat_after_s: cli.repeat_after,
        autopilot: (!cli.no_autopilot).then(AutopilotConfig::default),
        zenoh,
        http: cli.http,
        model: cli.model.clone(),
        ui: cli.ui.clone(),
        pour_log: cli.pour_log.clone(),
        foxglove: cli.foxglove.unwrap_or_default(),
    };
    let mut demo = embedded::start(cfg).await?;
    println!("mpnet-pour demo: open {}", demo.url);
    println!(
        "cells {} on site {:?} ({} noise at {} dB); Zenoh at {}; Ctrl-C stops",
        demo.cells
            .iter()
            .map(|c| c.cell().to_owned())
            .collect::<Vec<_>>()
            .join(", "),
        cli.site,
        cli.noise,
        cli.snr,
        demo.zenoh_endpoint
    );
    if let Some(f) = &demo.foxglove {
        println!(
            "Foxglove: open ws://{} in Foxglove, layout deploy/foxglove/cell-layout.json",
            f.addr
        );
    }
    if cli.no_autopilot {
        println!("no autopilot: set targets in the dashboard");
    } else {
        println!("pours start within a few seconds; one line per finished pour:");
    }
    loop {
        tokio::select! {
            Some(p) = demo.pours.recv() => print_pour(&p, &mut tally),
            _ = tokio::signal::ctrl_c() => break,
        }
    }
    demo.shutdown().await?;
    print_tally(tally);
    Ok(())
}
