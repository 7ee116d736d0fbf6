//! `pour-edge`: the agents of a robot cell. See `pour-edge --help`.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Result;
use clap::{Parser, Subcommand};
mod recording_commands;

use pour_edge::args::{SiteArgs, numbered_cells};
use pour_edge::bridge::BridgeConfig;
use pour_edge::emulators::netft::NetFtEmulator;
use pour_edge::mic_agent::{self, MicConfig};
use pour_edge::netft::Calibration;
use pour_edge::netft_agent::{self, NetFtConfig};
use pour_edge::robot_agent::{self, RobotConfig};
use pour_edge::scale::ScaleFormat;
use pour_edge::scale_agent::{self, ScaleConfig};
use pour_edge::sim_agent::Hardware;
use pour_edge::simcell::{SimCell, SimCellConfig};
use pour_edge::ur::UrMotion;
use pour_edge::{load, shutdown, sim_agent};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Agents of a robot cell: they publish audio, F/T and scale samples over Zenoh and execute pour commands"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Simulated cells in real time: audio, F/T, scale and ground truth from
    /// the physics simulator; the robot obeys the pour commands on each
    /// cell's `cmd` key and stops by itself 250 ms after the last heartbeat.
    Sim {
        #[command(flatten)]
        site: SiteArgs,
        /// Cell ids, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "c1")]
        cells: Vec<String>,
        /// Target containers, one per cell (cycled): built-in 1-9, a
        /// built-in name, or a container JSON file (docs/sim.md).
        #[arg(long, value_delimiter = ',', default_value = "1")]
        containers: Vec<String>,
        /// Liquid: water, orange_juice or milk.
        #[arg(long, default_value = "water")]
        liquid: String,
        /// Interfering noise: none, ego, pr2, babble, music or wav:PATH.
        #[arg(long, default_value = "none")]
        noise: String,
        /// Simulated seconds per second. Above 1, timestamps run ahead of the
        /// clock (for recorders and tests; the inference service refuses data
        /// more than 10 s ahead).
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Signal-to-noise ratio of that noise, dB.
        #[arg(long, default_value_t = 5.0)]
        snr: f64,
        /// Empty the target and start over this many seconds after a pour ends.
        #[arg(long)]
        repeat_after: Option<f64>,
        /// Seed of the first pour (each cell and each new pour draws its own).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Send the first cell's F/T to an emulated Net F/T box and its scale
        /// to a pseudo-terminal instead of Zenoh, and print where they are, so
        /// `pour-edge netft` and `pour-edge scale` can read them.
        #[arg(long)]
        emulate_hardware: bool,
    },
    /// Robot bridge for a Universal Robots arm: executes the cell's pour
    /// commands as URScript on the secondary interface (TCP 30002); stops the
    /// arm 250 ms after the last heartbeat, and every speedj expires on the
    /// controller by itself.
    Robot {
        #[command(flatten)]
        site: SiteArgs,
        /// Cell id.
        #[arg(long)]
        cell: String,
        /// The robot's secondary client interface, host:port.
        #[arg(long, default_value = "192.168.1.10:30002")]
        robot: String,
        /// Joint that tilts the bottle (0-5; 5 is wrist 3).
        #[arg(long, default_value_t = 5)]
        joint: usize,
        /// Tilt speed while pouring, rad/s.
        #[arg(long, default_value_t = 0.15)]
        tilt_speed: f64,
        /// Deceleration of stopj, rad/s^2.
        #[arg(long, default_value_t = 2.0)]
        stop_decel: f64,
    },
    /// ATI Net F/T box: its RDT stream (UDP) as the cell's F/T key, in
    /// batches of 8 samples at 500 Hz; restarts the stream when the box goes
    /// quiet; counts lost and malformed records.
    Netft {
        #[command(flatten)]
        site: SiteArgs,
        /// Cell id.
        #[arg(long)]
        cell: String,
        /// The box's address (RDT on UDP 49152).
        #[arg(long, default_value = "192.168.1.1:49152")]
        netft: std::net::SocketAddr,
        /// The box's web server for /netftapi2.xml (default: the box's IP, port 80).
        #[arg(long)]
        http: Option<String>,
        /// Counts per N (skips reading the calibration XML; give with --counts-per-torque).
        #[arg(long, requires = "counts_per_torque")]
        counts_per_force: Option<f64>,
        /// Counts per N·m.
        #[arg(long, requires = "counts_per_force")]
        counts_per_torque: Option<f64>,
        /// The box's streaming rate, Hz.
        #[arg(long, default_value_t = 500.0)]
        rate: f64,
        /// Tare the sensor when streaming starts.
        #[arg(long)]
        bias: bool,
    },
    /// Serial bench scale: one ASCII line per reading (e.g. "ST,GS,+  123.4 g")
    /// as the cell's scale key; survives garbage, partial lines and unplugging.
    Scale {
        #[command(flatten)]
        site: SiteArgs,
        /// Cell id.
        #[arg(long)]
        cell: String,
        /// Serial device.
        #[arg(long, default_value = "/dev/ttyUSB0")]
        device: String,
        #[arg(long, default_value_t = 9600)]
        baud: u32,
        /// Token marking a stable reading.
        #[arg(long, default_value = "ST")]
        stable_token: String,
        /// Token marking a reading in motion.
        #[arg(long, default_value = "US")]
        unstable_token: String,
        /// Token marking a net (tared) reading.
        #[arg(long, default_value = "NT")]
        net_token: String,
        /// Unit when a line has none (g, kg, mg, oz, lb).
        #[arg(long, default_value = "g")]
        unit: String,
        /// The scale's display lag, ms (subtracted from arrival times).
        #[arg(long, default_value_t = 0.0)]
        delay_ms: f64,
    },
    /// Microphone (ALSA through cpal): mono 16 kHz frames of one hop on the
    /// cell's audio key, timed by sample count; reconnects when unplugged.
    Mic {
        #[command(flatten)]
        site: SiteArgs,
        /// Cell id.
        #[arg(long, default_value = "c1")]
        cell: String,
        /// Part of the input device's name (see --list); default: the default input.
        #[arg(long)]
        device: Option<String>,
        /// List input devices and exit.
        #[arg(long)]
        list: bool,
    },
    /// Records a site's pour.v1 streams (or some cells') into rotating MCAP
    /// files: protobuf schemas embedded (Foxglove opens them), chunks
    /// flushed every second so a killed recorder loses at most the last
    /// second (read such a file with `pour_recording::Recording::recover`).
    Record {
        #[command(flatten)]
        site: SiteArgs,
        /// Only these cells (comma-separated; default: every cell of the site).
        #[arg(long, value_delimiter = ',')]
        cells: Vec<String>,
        /// Directory of the files (`{site}-NNNN.mcap`).
        #[arg(long, default_value = "recordings")]
        out: PathBuf,
        /// Start a new file after this many MiB of messages.
        #[arg(long, default_value_t = 512)]
        rotate_mb: u64,
        /// Start a new file after this many seconds.
        #[arg(long, default_value_t = 600.0)]
        rotate_s: f64,
    },
    /// Plays a recording (`pour-edge record`, or a dataset pour) back onto
    /// Zenoh in real time, every cell it holds, timestamps rebased to now
    /// with sample indices and sequences continuous: to the inference
    /// service and the dashboard it is a live cell. Files cut short by a
    /// crash are read up to where they end.
    Replay {
        #[command(flatten)]
        site: SiteArgs,
        /// The recording.
        file: PathBuf,
        /// Play again and again (default: once, as long as the longest cell).
        #[arg(long = "loop")]
        repeat: bool,
        /// Stream seconds per second (timestamps then run ahead of the
        /// clock; the inference service refuses data 10 s ahead).
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Also publish the simulator's ground truth, if recorded.
        #[arg(long)]
        truth: bool,
    },
    /// Many live cells replayed from a few pours, to load an inference service
    /// (capacity and latency measurements). Cells are named `{prefix}-0000`...
    Load {
        #[command(flatten)]
        site: SiteArgs,
        /// Number of cells to publish.
        #[arg(long, default_value_t = 100)]
        cells: usize,
        /// Cell id prefix.
        #[arg(long, default_value = "load")]
        prefix: String,
        /// Distinct pours to replay (simulated at start-up, ~0.3 s each).
        #[arg(long, default_value_t = 4)]
        pours: usize,
        /// Replay these recordings (a directory of `.mcap` pours) instead.
        #[arg(long)]
        from: Option<PathBuf>,
        /// Also publish the simulator's ground truth.
        #[arg(long)]
        truth: bool,
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long)]
        seconds: Option<f64>,
        /// Seed of the simulated pours.
        #[arg(long, default_value_t = 7)]
        seed: u64,
    },
}

fn init_tracing() {
    pour_zenoh::init_logging("info,zenoh=warn");
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> Result<()> {
    init_tracing();
    match Cli::parse().command {
        Command::Mic {
            site,
            cell,
            device,
            list,
        } => {
            if list {
                for d in mic_agent::list_devices()? {
                    println!("{d}");
                }
                return Ok(());
            }
            let cfg = MicConfig {
                cell: site.cell(&cell)?,
                device,
            };
            let session = pour_zenoh::open(&site.zenoh).await?;
            let report =
                shutdown::on_thread("microphone", move |stop| mic_agent::run(&session, &cfg, stop))
                    .await?;
            println!("{report:?}");
            Ok(())
        }
        Command::Scale {
            site,
            cell,
            device,
            baud,
            stable_token,
            unstable_token,
            net_token,
            unit,
            delay_ms,
        } => {
            let cfg = ScaleConfig {
                cell: site.cell(&cell)?,
                device,
                baud,
                format: ScaleFormat {
                    stable_token,
                    unstable_token,
                    net_token,
                    stable_by_default: false,
                    default_unit: unit,
                },
                delay_ns: (delay_ms * 1e6) as i64,
            };
            let session = pour_zenoh::open(&site.zenoh).await?;
            let report =
                shutdown::on_thread("scale", move |stop| scale_agent::run(&session, &cfg, stop))
                    .await?;
            println!("{report:?}");
            Ok(())
        }
        Command::Netft {
            site,
            cell,
            netft,
            http,
            counts_per_force,
            counts_per_torque,
            rate,
            bias,
        } => {
            anyhow::ensure!(rate.is_finite() && rate > 0.0, "--rate must be positive");
            let calibration = match (counts_per_force, counts_per_torque) {
                (Some(f), Some(t)) => {
                    anyhow::ensure!(f > 0.0 && t > 0.0, "counts per unit must be positive");
                    Some(Calibration {
                        counts_per_force: f,
                        counts_per_torque: t,
                    })
                }
                _ => None,
            };
            let cfg = NetFtConfig {
                cell: site.cell(&cell)?,
                box_addr: netft,
                calibration,
                http_addr: http.unwrap_or_else(|| format!("{}:80", netft.ip())),
                rate_hz: rate,
                bias,
            };
            let session = pour_zenoh::open(&site.zenoh).await?;
            let report = netft_agent::run(session, cfg, shutdown::ctrl_c()).await?;
            println!("{report:?}");
            Ok(())
        }
        Command::Robot {
            site,
            cell,
            robot,
            joint,
            tilt_speed,
            stop_decel,
        } => {
            anyhow::ensure!(joint < 6, "--joint must be 0-5, not {joint}");
            anyhow::ensure!(
                tilt_speed.is_finite() && tilt_speed.abs() <= 1.0,
                "--tilt-speed must be within +-1 rad/s"
            );
            let cfg = RobotConfig {
                cell: site.cell(&cell)?,
                robot_addr: robot,
                motion: UrMotion {
                    joint,
                    speed_rad_s: tilt_speed,
                    stop_decel_rad_s2: stop_decel,
                    ..UrMotion::default()
                },
                bridge: BridgeConfig::default(),
            };
            let session = pour_zenoh::open(&site.zenoh).await?;
            let report = robot_agent::run(session, cfg, shutdown::ctrl_c()).await?;
            println!("{report:?}");
            Ok(())
        }
        Command::Sim {
            site,
            cells,
            containers,
            liquid,
            noise,
            speed,
            snr,
            repeat_after,
            seed,
            emulate_hardware,
        } => {
            site.validate()?;
            anyhow::ensure!(
                speed.is_finite() && (0.01..=100.0).contains(&speed),
                "--speed must be within 0.01-100"
            );
            let noise = pour_edge::simcell::noise_config(&noise, snr)?;
            let liquid = pour_sim::material::Liquid::by_name(&liquid)?;
            let mut sims = Vec::new();
            for (i, cell) in cells.iter().enumerate() {
                let id = site.cell(cell)?;
                let spec = &containers[i % containers.len().max(1)];
                let cfg = SimCellConfig {
                    container: pour_edge::simcell::container(spec)?,
                    liquid,
                    noise: noise.clone(),
                    seed: seed.wrapping_add(i as u64 * 1_000_003),
                    repeat_after_s: repeat_after,
                    bridge: BridgeConfig::default(),
                };
                sims.push((id, SimCell::new(cfg, pour_zenoh::now_ns())?));
            }
            let mut cells: Vec<_> = sims
                .into_iter()
                .map(|(id, sim)| (id, sim, Hardware::default()))
                .collect();
            // Kept alive while the simulation runs.
            let mut _devices = None;
            if emulate_hardware && let Some(first) = cells.first_mut() {
                let emulator = NetFtEmulator::start(Calibration::default(), 500.0).await?;
                let (master, slave) = serialport::TTYPort::pair()
                    .map_err(|e| anyhow::anyhow!("opening a pseudo-terminal: {e}"))?;
                println!(
                    "{}: Net F/T box at {} (calibration: http://{}/netftapi2.xml), scale at {}",
                    first.0,
                    emulator.rdt_addr,
                    emulator.http_addr,
                    serialport::SerialPort::name(&slave).unwrap_or_default()
                );
                first.2 = Hardware {
                    netft: Some(emulator.feed.clone()),
                    scale: Some(Box::new(master)),
                };
                _devices = Some((emulator, slave));
            }
            let session = pour_zenoh::open(&site.zenoh).await?;
            let done = shutdown::on_thread("simulation", move |stop| {
                let pace = sim_agent::Pace {
                    start_ns: pour_zenoh::now_ns(),
                    speed,
                };
                sim_agent::run_with_hardware(&session, cells, pace, stop)
            })
            .await?;
            for f in done {
                println!("{}: {} pours", f.id, f.sim.pours());
            }
            Ok(())
        }
        Command::Record {
            site,
            cells,
            out,
            rotate_mb,
            rotate_s,
        } => recording_commands::record(site, cells, out, rotate_mb, rotate_s).await,
        Command::Replay {
            site,
            file,
            repeat,
            speed,
            truth,
        } => recording_commands::replay(site, file, repeat, speed, truth).await,
        Command::Load {
            site,
            cells,
            prefix,
            pours,
            from,
            truth,
            seconds,
            seed,
        } => {
            site.validate()?;
            let ids = numbered_cells(&site.site, &prefix, cells)?;
            let timelines: Vec<_> = match &from {
                Some(dir) => load::recorded_timelines(dir, pours)?,
                None => load::simulated_timelines(pours, seed)?,
            }
            .into_iter()
            .map(Arc::new)
            .collect();
            tracing::info!(cells, pours = timelines.len(), "replaying");
            let session = pour_zenoh::open(&site.zenoh).await?;
            let duration = seconds.map(Duration::from_secs_f64);
            let report = shutdown::on_thread("load", move |stop| {
                load::run(&session, &ids, &timelines, truth, duration, stop)
            })
            .await?;
            println!(
                "published {} messages in {:.1} s ({} failed); lateness p50 {:.2} ms, p99 {:.2} ms",
                report.messages,
                report.seconds,
                report.failed,
                report.lateness_p50_ms,
                report.lateness_p99_ms
            );
            Ok(())
        }
    }
}
