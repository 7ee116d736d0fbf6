//! `pour-edge scale`: a serial bench scale as the cell's `scale` key. One
//! blocking thread reads the port; a missing or unplugged device is reported
//! by name and retried every second; garbage and partial lines are counted.

use std::io::Read;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Result;
use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::ScaleReading;
use pour_zenoh::encode;
use pour_zenoh::zenoh::{Session, Wait};

use crate::args::SiteArgs;
use crate::publisher::declared_publisher;
use crate::scale::{LineAssembler, ScaleFormat, parse_line};
use crate::shutdown;
use pour_zenoh::now_ns;

pub const AGENT: &str = "scale";
const RETRY: Duration = Duration::from_secs(1);

/// The flags of `pour-edge scale`.
#[derive(clap::Args, Debug)]
pub struct ScaleArgs {
    #[command(flatten)]
    pub site: SiteArgs,
    /// Cell id.
    #[arg(long)]
    pub cell: String,
    /// Serial device.
    #[arg(long, default_value = "/dev/ttyUSB0")]
    pub device: String,
    #[arg(long, default_value_t = 9600)]
    pub baud: u32,
    /// Token marking a stable reading.
    #[arg(long, default_value = "ST")]
    pub stable_token: String,
    /// Token marking a reading in motion.
    #[arg(long, default_value = "US")]
    pub unstable_token: String,
    /// Token marking a net (tared) reading.
    #[arg(long, default_value = "NT")]
    pub net_token: String,
    /// Unit when a line has none (g, kg, mg, oz, lb).
    #[arg(long, default_value = "g")]
    pub unit: String,
    /// The scale's display lag, ms (subtracted from arrival times).
    #[arg(long, default_value_t = 0.0)]
    pub delay_ms: f64,
}

impl ScaleArgs {
    pub fn config(&self) -> Result<ScaleConfig> {
        Ok(ScaleConfig {
            cell: self.site.cell(&self.cell)?,
            device: self.device.clone(),
            baud: self.baud,
            format: ScaleFormat {
                stable_token: self.stable_token.clone(),
                unstable_token: self.unstable_token.clone(),
                net_token: self.net_token.clone(),
                stable_by_default: false,
                default_unit: self.unit.clone(),
            },
            delay_ns: (self.delay_ms * 1e6) as i64,
        })
    }

    /// `pour-edge scale`: reads until Ctrl-C, then prints the report.
    pub async fn execute(self) -> Result<()> {
        let cfg = self.config()?;
        let session = pour_zenoh::open(&self.site.zenoh).await?;
        let report = shutdown::on_thread("scale", move |stop| run(&session, &cfg, stop)).await?;
        println!("{report:?}");
        Ok(())
    }
}

#[derive(Debug, Clone)]
pub struct ScaleConfig {
    pub cell: CellId,
    /// Serial device, e.g. /dev/ttyUSB0.
    pub device: String,
    pub baud: u32,
    pub format: ScaleFormat,
    /// The scale's display lag: acquisition time = line arrival minus this.
    pub delay_ns: i64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ScaleReport {
    pub readings: u64,
    pub bad_lines: u64,
    pub disconnects: u64,
    pub open_failures: u64,
}

/// Reads until `stop` is set. Blocking: give it its own thread
/// ([`crate::shutdown::on_thread`]).
pub fn run(session: &Session, cfg: &ScaleConfig, stop: &AtomicBool) -> Result<ScaleReport> {
    let publisher = declared_publisher(session, cfg.cell.stream(Stream::Scale))?;
    let _token = session
        .liveliness()
        .declare_token(cfg.cell.liveliness(AGENT)?)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring a liveliness token: {e}"))?;
    let mut report = ScaleReport::default();
    let mut status = crate::status::StatusPublisher::new(&cfg.cell, AGENT)?;
    let mut sequence = 0u64;
    let mut buf = [0u8; 256];
    while !stop.load(Ordering::Relaxed) {
        let port = serialport::new(&cfg.device, cfg.baud)
            .timeout(Duration::from_millis(100))
            .open();
        let mut port = match port {
            Ok(p) => p,
            Err(e) => {
                report.open_failures += 1;
                status.maybe_publish(session, "reconnecting", &report);
                if report.open_failures.is_power_of_two() {
                    tracing::error!(
                        device = %cfg.device,
                        attempts = report.open_failures,
                        "cannot open the scale's serial port {}: {e}; retrying",
                        cfg.device
                    );
                }
                std::thread::sleep(RETRY);
                continue;
            }
        };
        tracing::info!(device = %cfg.device, baud = cfg.baud, "reading the scale");
        let mut lines = LineAssembler::new(128);
        while !stop.load(Ordering::Relaxed) {
            let n = match port.read(&mut buf) {
                Ok(0) => {
                    std::thread::sleep(Duration::from_millis(20));
                    continue;
                }
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                Err(e) => {
                    report.disconnects += 1;
                    tracing::warn!(device = %cfg.device, "scale disconnected: {e}");
                    break;
                }
            };
            status.maybe_publish(session, "running", &report);
            let arrived = now_ns();
            lines.push(&buf[..n], |line| {
                match line.and_then(|l| parse_line(&l, &cfg.format)) {
                    Ok(r) => {
                        let msg = ScaleReading {
                            mass_g: r.mass_g,
                            stable: r.stable,
                            time_ns: arrived - cfg.delay_ns,
                            sequence,
                            net: r.net,
                        };
                        sequence += 1;
                        report.readings += 1;
                        if let Err(e) = publisher.put(encode(&msg)).wait() {
                            tracing::warn!("publishing a scale reading: {e}");
                        }
                    }
                    Err(e) => {
                        report.bad_lines += 1;
                        if report.bad_lines.is_power_of_two() {
                            tracing::warn!(count = report.bad_lines, "scale line dropped: {e}");
                        }
                    }
                }
            });
        }
        std::thread::sleep(RETRY.min(Duration::from_millis(200)));
    }
    Ok(report)
}
