//! `pour-edge netft`: an ATI Net F/T box's RDT stream as the cell's `ft`
//! key. Calibration comes from flags or from the box's XML over HTTP; the
//! stream is (re)started whenever the box goes quiet, so a power-cycled or
//! re-plugged box comes back by itself; malformed datagrams and lost records
//! are counted and reported.

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::{Context, Result};
use pour_proto::keys::{CellId, Stream};
use pour_zenoh::encode;
use pour_zenoh::zenoh::Session;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpStream, UdpSocket};

use crate::args::SiteArgs;
use crate::netft::{Batcher, Calibration, RdtCommand, RdtStats, request};
use crate::publisher::declared_publisher;
use crate::shutdown;
use pour_zenoh::now_ns;

pub const AGENT: &str = "netft";
/// Samples per published batch (one 16 ms hop at 500 Hz).
pub const BATCH: usize = pour_features::contract::FT_PER_FRAME;
/// Silence after which the stream is requested again.
const QUIET: Duration = Duration::from_millis(500);

/// The flags of `pour-edge netft`.
#[derive(clap::Args, Debug)]
pub struct NetFtArgs {
    #[command(flatten)]
    pub site: SiteArgs,
    /// Cell id.
    #[arg(long)]
    pub cell: String,
    /// The box's address (RDT on UDP 49152).
    #[arg(long, default_value = "192.168.1.1:49152")]
    pub netft: SocketAddr,
    /// The box's web server for /netftapi2.xml (default: the box's IP, port 80).
    #[arg(long)]
    pub http: Option<String>,
    /// Counts per N (skips reading the calibration XML; give with --counts-per-torque).
    #[arg(long, requires = "counts_per_torque")]
    pub counts_per_force: Option<f64>,
    /// Counts per N·m.
    #[arg(long, requires = "counts_per_force")]
    pub counts_per_torque: Option<f64>,
    /// The box's streaming rate, Hz.
    #[arg(long, default_value_t = f64::from(pour_features::contract::FT_RATE_HZ))]
    pub rate: f64,
    /// Tare the sensor when streaming starts.
    #[arg(long)]
    pub bias: bool,
}

impl NetFtArgs {
    pub fn config(&self) -> Result<NetFtConfig> {
        let rate = self.rate;
        anyhow::ensure!(rate.is_finite() && rate > 0.0, "--rate must be positive");
        let calibration = match (self.counts_per_force, self.counts_per_torque) {
            (Some(f), Some(t)) => {
                anyhow::ensure!(f > 0.0 && t > 0.0, "counts per unit must be positive");
                Some(Calibration {
                    counts_per_force: f,
                    counts_per_torque: t,
                })
            }
            _ => None,
        };
        Ok(NetFtConfig {
            cell: self.site.cell(&self.cell)?,
            box_addr: self.netft,
            calibration,
            http_addr: self
                .http
                .clone()
                .unwrap_or_else(|| format!("{}:80", self.netft.ip())),
            rate_hz: rate,
            bias: self.bias,
        })
    }

    /// `pour-edge netft`: streams until Ctrl-C, then prints the report.
    pub async fn execute(self) -> Result<()> {
        let cfg = self.config()?;
        let session = pour_zenoh::open(&self.site.zenoh).await?;
        let report = run(session, cfg, shutdown::ctrl_c()).await?;
        println!("{report:?}");
        Ok(())
    }
}

#[derive(Debug, Clone)]
pub struct NetFtConfig {
    pub cell: CellId,
    /// The box's RDT address (port 49152 on a real box).
    pub box_addr: SocketAddr,
    /// Counts per unit; `None` reads them from `calibration_url`'s host.
    pub calibration: Option<Calibration>,
    /// `host:port` of the box's web server, for `/netftapi2.xml`.
    pub http_addr: String,
    pub rate_hz: f64,
    /// Send a software bias (tare) when streaming starts.
    pub bias: bool,
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct NetFtReport {
    pub rdt: RdtStats,
    pub batches: u64,
    pub restarts: u64,
}

/// Reads `cfgcpf`/`cfgcpt` from `http://{addr}/netftapi2.xml`.
pub async fn fetch_calibration(addr: &str) -> Result<Calibration> {
    let fetch = async {
        let mut sock = TcpStream::connect(addr).await?;
        let req =
            format!("GET /netftapi2.xml HTTP/1.1\r\nhost: {addr}\r\nconnection: close\r\n\r\n");
        sock.write_all(req.as_bytes()).await?;
        let mut body = String::new();
        sock.read_to_string(&mut body).await?;
        Ok::<_, std::io::Error>(body)
    };
    let text = tokio::time::timeout(Duration::from_secs(3), fetch)
        .await
        .with_context(|| {
            format!("reading the calibration from http://{addr}/netftapi2.xml: timed out")
        })?
        .with_context(|| format!("reading the calibration from http://{addr}/netftapi2.xml"))?;
    anyhow::ensure!(
        text.starts_with("HTTP/1.1 200") || text.starts_with("HTTP/1.0 200"),
        "http://{addr}/netftapi2.xml answered {:?}",
        text.lines().next().unwrap_or("")
    );
    Ok(Calibration::from_xml(&text)?)
}

/// Runs until `shutdown` resolves (in `pour-edge`: [`crate::shutdown::ctrl_c`]),
/// then stops the box's stream.
pub async fn run(
    session: Session,
    cfg: NetFtConfig,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<NetFtReport> {
    let cal = match cfg.calibration {
        Some(c) => c,
        None => fetch_calibration(&cfg.http_addr).await?,
    };
    let local = if cfg.box_addr.ip().is_loopback() {
        "127.0.0.1:0"
    } else {
        "0.0.0.0:0"
    };
    let sock = UdpSocket::bind(local)
        .await
        .context("binding a UDP socket")?;
    sock.connect(cfg.box_addr)
        .await
        .with_context(|| format!("addressing the Net F/T box at {}", cfg.box_addr))?;
    let publisher = declared_publisher(&session, cfg.cell.stream(Stream::Ft))?;
    let _token = session
        .liveliness()
        .declare_token(cfg.cell.liveliness(AGENT)?)
        .await
        .map_err(|e| anyhow::anyhow!("declaring a liveliness token: {e}"))?;
    let start = async |sock: &UdpSocket| {
        if cfg.bias {
            let _ = sock.send(&request(RdtCommand::Bias, 0)).await;
        }
        sock.send(&request(RdtCommand::StartRealTime, 0)).await
    };
    if let Err(e) = start(&sock).await {
        tracing::warn!(addr = %cfg.box_addr, "starting the stream: {e}");
    }
    let mut batcher = Batcher::new(cal, cfg.rate_hz, BATCH);
    let mut report = NetFtReport::default();
    let mut out = Vec::new();
    let mut buf = [0u8; 256];
    let mut status = crate::status::StatusPublisher::new(&cfg.cell, AGENT)?;
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            got = tokio::time::timeout(QUIET, sock.recv(&mut buf)) => match got {
                Ok(Ok(n)) => {
                    if let Err(e) = batcher.push(&buf[..n], now_ns(), &mut out)
                        && batcher.stats.malformed.is_power_of_two()
                    {
                        tracing::warn!(count = batcher.stats.malformed, "{e}");
                    }
                    for b in out.drain(..) {
                        if let Err(e) = publisher.put(encode(&b)).await {
                            tracing::warn!("publishing F/T: {e}");
                        }
                        report.batches += 1;
                    }
                    report.rdt = batcher.stats;
                    status.maybe_publish(&session, "running", &report);
                }
                // Quiet, or the box is unreachable (ICMP refused): ask again.
                Ok(Err(_)) | Err(_) => {
                    report.restarts += 1;
                    if report.restarts.is_power_of_two() {
                        tracing::warn!(addr = %cfg.box_addr, restarts = report.restarts, "no data from the Net F/T box; requesting the stream again");
                    }
                    let _ = start(&sock).await;
                    report.rdt = batcher.stats;
                    status.maybe_publish(&session, "no data", &report);
                }
            }
        }
    }
    let _ = sock.send(&request(RdtCommand::Stop, 0)).await;
    report.rdt = batcher.stats;
    Ok(report)
}
