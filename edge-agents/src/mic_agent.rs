//! `pour-edge mic`: a microphone (cpal, ALSA on Linux) as the cell's `audio`
//! key. The device is chosen by name; when it is missing, fails or goes
//! silent (unplugged), the agent withdraws its liveliness token, says what it
//! looked for and what exists, and tries again every second.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::time::Duration;

use anyhow::{Context, Result};
use cpal::traits::{DeviceTrait, HostTrait, StreamTrait};
use pour_proto::keys::{CellId, Stream};
use pour_zenoh::encode;
use pour_zenoh::zenoh::{Session, Wait};

use crate::args::SiteArgs;
use crate::mic::{MicFramer, MicStats};
use crate::publisher::declared_publisher;
use crate::shutdown;
use pour_zenoh::now_ns;

pub const AGENT: &str = "mic";
const RETRY: Duration = Duration::from_secs(1);
/// No buffer for this long means the device is gone.
const SILENT: Duration = Duration::from_secs(1);

/// The flags of `pour-edge mic`.
#[derive(clap::Args, Debug)]
pub struct MicArgs {
    #[command(flatten)]
    pub site: SiteArgs,
    /// Cell id.
    #[arg(long, default_value = "c1")]
    pub cell: String,
    /// Part of the input device's name (see --list); default: the default input.
    #[arg(long)]
    pub device: Option<String>,
    /// List input devices and exit.
    #[arg(long)]
    pub list: bool,
}

impl MicArgs {
    pub fn config(&self) -> Result<MicConfig> {
        Ok(MicConfig {
            cell: self.site.cell(&self.cell)?,
            device: self.device.clone(),
        })
    }

    /// `pour-edge mic`: lists the devices, or captures until Ctrl-C and
    /// prints the report.
    pub async fn execute(self) -> Result<()> {
        if self.list {
            for d in list_devices()? {
                println!("{d}");
            }
            return Ok(());
        }
        let cfg = self.config()?;
        let session = pour_zenoh::open(&self.site.zenoh).await?;
        let report =
            shutdown::on_thread("microphone", move |stop| run(&session, &cfg, stop)).await?;
        println!("{report:?}");
        Ok(())
    }
}

#[derive(Debug, Clone)]
pub struct MicConfig {
    pub cell: CellId,
    /// Part of the device's name; `None`: the host's default input.
    pub device: Option<String>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct MicReport {
    pub stats: MicStats,
    pub reconnects: u64,
}

fn name_of(d: &cpal::Device) -> String {
    d.description()
        .map(|x| x.name().to_owned())
        .unwrap_or_else(|_| "(unnamed)".into())
}

/// Input devices with their default configuration, for `--list`.
pub fn list_devices() -> Result<Vec<String>> {
    let host = cpal::default_host();
    let devices = host.input_devices().context("listing input devices")?;
    Ok(devices
        .map(|d| match d.default_input_config() {
            Ok(c) => format!(
                "{}  ({} Hz, {} ch, {:?})",
                name_of(&d),
                c.sample_rate(),
                c.channels(),
                c.sample_format()
            ),
            Err(e) => format!("{}  (no input config: {e})", name_of(&d)),
        })
        .collect())
}

fn find_device(wanted: Option<&str>) -> Result<cpal::Device> {
    let host = cpal::default_host();
    match wanted {
        None => host
            .default_input_device()
            .context("no default input device"),
        Some(w) => {
            let mut names = Vec::new();
            for d in host.input_devices().context("listing input devices")? {
                let n = name_of(&d);
                if n.contains(w) {
                    return Ok(d);
                }
                names.push(n);
            }
            anyhow::bail!("no input device whose name contains {w:?}; found {names:?}")
        }
    }
}

type Buffer = (Vec<f32>, i64);

fn open_stream(
    device: &cpal::Device,
    tx: mpsc::Sender<Buffer>,
    failed: Arc<AtomicBool>,
) -> Result<(cpal::Stream, u32, usize)> {
    let supported = device
        .default_input_config()
        .context("reading the device's input configuration")?;
    let (rate, channels) = (supported.sample_rate(), usize::from(supported.channels()));
    let config = supported.config();
    let on_error = move |e: cpal::Error| {
        tracing::warn!("microphone stream error: {e}");
        failed.store(true, Ordering::Relaxed);
    };
    macro_rules! stream_of {
        ($t:ty, $conv:expr) => {
            device.build_input_stream(
                config,
                move |data: &[$t], _: &cpal::InputCallbackInfo| {
                    let buf: Vec<f32> = data.iter().map($conv).collect();
                    let _ = tx.send((buf, now_ns()));
                },
                on_error,
                None,
            )
        };
    }
    let stream = match supported.sample_format() {
        cpal::SampleFormat::F32 => stream_of!(f32, |&s| s),
        cpal::SampleFormat::I16 => stream_of!(i16, |&s| f32::from(s) / 32768.0),
        cpal::SampleFormat::I32 => stream_of!(i32, |&s| s as f32 / 2_147_483_648.0),
        cpal::SampleFormat::U8 => stream_of!(u8, |&s| (f32::from(s) - 128.0) / 128.0),
        other => anyhow::bail!("unsupported sample format {other:?}"),
    }
    .context("opening the input stream")?;
    stream.play().context("starting the input stream")?;
    Ok((stream, rate, channels))
}

/// Captures until `stop` is set. Blocking: give it its own thread
/// ([`crate::shutdown::on_thread`]).
pub fn run(session: &Session, cfg: &MicConfig, stop: &AtomicBool) -> Result<MicReport> {
    let publisher = declared_publisher(session, cfg.cell.stream(Stream::Audio))?;
    let mut report = MicReport::default();
    let mut framer: Option<MicFramer> = None;
    let mut status = crate::status::StatusPublisher::new(&cfg.cell, AGENT)?;
    while !stop.load(Ordering::Relaxed) {
        let device = match find_device(cfg.device.as_deref()) {
            Ok(d) => d,
            Err(e) => {
                report.reconnects += 1;
                status.maybe_publish(session, "no device", &report);
                if report.reconnects.is_power_of_two() {
                    tracing::error!(attempts = report.reconnects, "{e:#}; retrying");
                }
                std::thread::sleep(RETRY);
                continue;
            }
        };
        let name = name_of(&device);
        let (tx, rx) = mpsc::channel::<Buffer>();
        let failed = Arc::new(AtomicBool::new(false));
        let (stream, rate, channels) = match open_stream(&device, tx, failed.clone()) {
            Ok(s) => s,
            Err(e) => {
                report.reconnects += 1;
                tracing::error!(device = %name, "{e:#}; retrying");
                std::thread::sleep(RETRY);
                continue;
            }
        };
        // The sample clock goes on across reconnects of the same rate, so
        // the stream's index only jumps (a gap) instead of starting over.
        let mut f = match framer.take() {
            Some(f) if f.device_rate() == rate && f.channels() == channels => f,
            _ => MicFramer::new(rate, channels, &name)?,
        };
        let token = session
            .liveliness()
            .declare_token(cfg.cell.liveliness(AGENT)?)
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring a liveliness token: {e}"))?;
        tracing::info!(device = %name, rate, channels, "capturing");
        while !stop.load(Ordering::Relaxed) && !failed.load(Ordering::Relaxed) {
            match rx.recv_timeout(SILENT) {
                Ok((buf, at)) => {
                    report.stats = f.stats;
                    status.maybe_publish(session, "running", &report);
                    f.push(&buf, at, |frame| {
                        if let Err(e) = publisher.put(encode(&frame)).wait() {
                            tracing::warn!("publishing audio: {e}");
                        }
                    })?;
                }
                Err(_) => {
                    tracing::warn!(device = %name, "no audio for 1 s: device unplugged?");
                    break;
                }
            }
        }
        drop(stream);
        drop(token);
        report.stats = f.stats;
        framer = Some(f);
        if !stop.load(Ordering::Relaxed) {
            report.reconnects += 1;
            std::thread::sleep(RETRY);
        }
    }
    Ok(report)
}
