//! `pour-edge sim`: simulated cells in real time over Zenoh. Each cell
//! publishes audio, F/T, scale and ground truth, answers its `info`
//! queryable, holds a liveliness token, and obeys the pour commands on its
//! `cmd` key through the robot bridge (deadman included). One thread runs
//! every cell; commands reach it through a channel from Zenoh's callbacks.
//! A cell follows the container the service's status names (an operator's
//! choice), placing it empty once the robot is at rest.
//! With [`Hardware`], F/T and scale go to emulated devices instead, for the
//! real Net F/T and scale agents to read.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

use anyhow::Result;
use pour_proto::keys::{CellId, Queryable, Stream};
use pour_proto::v1::{PourCommand, PourStatus};
use pour_sim::wire::WireMessage;
use pour_zenoh::zenoh::{Session, Wait};
use pour_zenoh::{decode, encode};

use crate::args::SiteArgs;
use crate::bridge::{BridgeConfig, CommandAuth};
use crate::emulators::netft::{Feed, NetFtEmulator};
use crate::netft::Calibration;
use crate::publisher::StreamPublishers;
use crate::shutdown;
use crate::simcell::{SimCell, SimCellConfig};
use pour_zenoh::keyfile::CommandKeyArgs;
use pour_zenoh::now_ns;

/// Agent name in liveliness tokens and `CellInfo.agents`.
pub const AGENT: &str = "sim";
/// Loop period: physics and publication catch up with the clock this often.
const PERIOD: Duration = Duration::from_millis(2);

fn zerr(what: &'static str) -> impl Fn(pour_zenoh::zenoh::Error) -> anyhow::Error {
    move |e| anyhow::anyhow!("{what}: {e}")
}

/// The flags of `pour-edge sim`.
#[derive(clap::Args, Debug)]
pub struct SimArgs {
    #[command(flatten)]
    pub site: SiteArgs,
    #[command(flatten)]
    pub keys: CommandKeyArgs,
    /// Cell ids, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "c1")]
    pub cells: Vec<String>,
    /// Target containers, one per cell (cycled): built-in 1-9, a
    /// built-in name, or a container JSON file (docs/sim.md).
    #[arg(long, value_delimiter = ',', default_value = "1")]
    pub containers: Vec<String>,
    /// Liquid: water, orange_juice or milk.
    #[arg(long, default_value = "water")]
    pub liquid: String,
    /// Interfering noise: none, ego, pr2, babble, music or wav:PATH.
    #[arg(long, default_value = "none")]
    pub noise: String,
    /// Simulated seconds per second. Above 1, timestamps run ahead of the
    /// clock (for recorders and tests; the inference service refuses data
    /// more than 10 s ahead).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Signal-to-noise ratio of that noise, dB.
    #[arg(long, default_value_t = 5.0)]
    pub snr: f64,
    /// Empty the target and start over this many seconds after a pour ends.
    #[arg(long)]
    pub repeat_after: Option<f64>,
    /// Seed of the first pour (each cell and each new pour draws its own).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Send the first cell's F/T to an emulated Net F/T box and its scale
    /// to a pseudo-terminal instead of Zenoh, and print where they are, so
    /// `pour-edge netft` and `pour-edge scale` can read them.
    #[arg(long)]
    pub emulate_hardware: bool,
}

impl SimArgs {
    /// The simulated cells, their clocks starting now.
    pub fn cells(&self) -> Result<Vec<(CellId, SimCell)>> {
        self.site.validate()?;
        anyhow::ensure!(
            self.speed.is_finite() && (0.01..=100.0).contains(&self.speed),
            "--speed must be within 0.01-100"
        );
        let noise = crate::simcell::noise_config(&self.noise, self.snr)?;
        let liquid = pour_sim::material::Liquid::by_name(&self.liquid)?;
        let ring = self.keys.keyring()?;
        let mut sims = Vec::new();
        for (i, cell) in self.cells.iter().enumerate() {
            let id = self.site.cell(cell)?;
            let spec = &self.containers[i % self.containers.len().max(1)];
            let cfg = SimCellConfig {
                container: crate::simcell::container(spec)?,
                liquid,
                noise: noise.clone(),
                seed: self.seed.wrapping_add(i as u64 * 1_000_003),
                repeat_after_s: self.repeat_after,
                bridge: BridgeConfig {
                    auth: CommandAuth::for_cell(ring.as_ref(), &id)?,
                    ..BridgeConfig::default()
                },
            };
            sims.push((id, SimCell::new(cfg, now_ns())?));
        }
        Ok(sims)
    }

    /// `pour-edge sim`: simulates until Ctrl-C, then prints each cell's pours.
    pub async fn execute(self) -> Result<()> {
        let mut cells: Vec<_> = self
            .cells()?
            .into_iter()
            .map(|(id, sim)| (id, sim, Hardware::default()))
            .collect();
        // Kept alive while the simulation runs.
        let _devices = match cells.first_mut() {
            Some(first) if self.emulate_hardware => Some(emulate_hardware(first).await?),
            _ => None,
        };
        let session = pour_zenoh::open(&self.site.zenoh).await?;
        let speed = self.speed;
        let done = shutdown::on_thread("simulation", move |stop| {
            let pace = Pace {
                start_ns: now_ns(),
                speed,
            };
            run_with_hardware(&session, cells, pace, stop)
        })
        .await?;
        for f in done {
            println!("{}: {} pours", f.id, f.sim.pours());
        }
        Ok(())
    }
}

/// Points `cell`'s F/T at an emulated Net F/T box and its scale at a
/// pseudo-terminal, and prints where they are. The devices returned must
/// outlive the simulation.
async fn emulate_hardware(
    cell: &mut (CellId, SimCell, Hardware),
) -> Result<(NetFtEmulator, serialport::TTYPort)> {
    let emulator = NetFtEmulator::start(
        Calibration::default(),
        f64::from(pour_features::contract::FT_RATE_HZ),
    )
    .await?;
    let (master, slave) = serialport::TTYPort::pair()
        .map_err(|e| anyhow::anyhow!("opening a pseudo-terminal: {e}"))?;
    println!(
        "{}: Net F/T box at {} (calibration: http://{}/netftapi2.xml), scale at {}",
        cell.0,
        emulator.rdt_addr,
        emulator.http_addr,
        serialport::SerialPort::name(&slave).unwrap_or_default()
    );
    cell.2 = Hardware {
        netft: Some(emulator.feed.clone()),
        scale: Some(Box::new(master)),
    };
    Ok((emulator, slave))
}

/// Where a cell's F/T and scale go instead of Zenoh, so the real agents can
/// read them from emulated hardware: a Net F/T emulator's feed and a serial
/// line (the master side of a pseudo-terminal).
#[derive(Default)]
pub struct Hardware {
    pub netft: Option<Arc<Mutex<Feed>>>,
    pub scale: Option<Box<dyn Write + Send>>,
}

impl std::fmt::Debug for Hardware {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hardware")
            .field("netft", &self.netft.is_some())
            .field("scale", &self.scale.is_some())
            .finish()
    }
}

/// A scale line in the common "ST,GS,+  123.4 g" form.
pub fn scale_line(r: &pour_proto::v1::ScaleReading) -> String {
    let sign = if r.mass_g < 0.0 { '-' } else { '+' };
    let status = if r.stable { "ST" } else { "US" };
    format!("{status},GS,{sign}{:7.1} g\r\n", r.mass_g.abs())
}

struct Running {
    id: CellId,
    sim: SimCell,
    publishers: StreamPublishers,
    hardware: Hardware,
    bad_commands: u64,
    status: crate::status::StatusPublisher,
    robot_reported_ns: i64,
    /// The cell's `info` answer, renewed when the container changes.
    info: Arc<Mutex<Vec<u8>>>,
    /// A container the service named that is not yet in place.
    wanted: Option<pour_sim::container::Container>,
    /// The last name that is no built-in container.
    unplaceable: String,
}

/// What Zenoh's callbacks hand the simulation thread.
enum Event {
    Command(Result<PourCommand, String>, i64),
    /// The service's status named this container.
    Container(String),
}

impl Running {
    /// The bridge's state when due (a change, a stop to acknowledge), and
    /// once a second.
    fn report_robot(&mut self, session: &Session) {
        let now = now_ns();
        let periodic = now.saturating_sub(self.robot_reported_ns) >= 1_000_000_000;
        if let Some(state) = self.sim.bridge.report(now, periodic) {
            self.robot_reported_ns = now;
            let _ = session
                .put(self.id.stream(Stream::Robot), encode(&state))
                .wait();
        }
    }

    fn want_container(&mut self, name: &str) {
        let current = &self.sim.container().id;
        if name == current
            || name == self.unplaceable
            || self.wanted.as_ref().is_some_and(|w| w.id == name)
        {
            return;
        }
        match pour_sim::container::Container::builtin_by_name(name) {
            Ok(c) => self.wanted = Some(c),
            // Only built-ins can be placed; said once per name.
            Err(e) => {
                tracing::warn!(cell = %self.id, "cannot place container {name:?}: {e}");
                name.clone_into(&mut self.unplaceable);
            }
        }
    }

    fn place_wanted(&mut self) -> Result<()> {
        let Some(c) = self.wanted.clone() else {
            return Ok(());
        };
        if self.sim.place_container(c)? {
            self.wanted = None;
            if let Ok(mut info) = self.info.lock() {
                *info = encode(&self.sim.info(&self.id, &[AGENT.to_owned()]));
            }
        }
        Ok(())
    }
}

/// What a cell went through, returned when the agent stops.
#[derive(Debug)]
pub struct Finished {
    pub id: CellId,
    pub sim: SimCell,
    /// Payloads on the `cmd` key that were not a `PourCommand`.
    pub bad_commands: u64,
}

/// How fast simulated time runs against the host clock. Timestamps always
/// follow the sample count from the start, so at `speed` above 1 they run
/// ahead of the host clock: for recorders and tests, not for the inference
/// service (which refuses data more than 10 s away from its clock).
#[derive(Debug, Clone, Copy)]
pub struct Pace {
    pub start_ns: i64,
    pub speed: f64,
}

impl Pace {
    pub fn real_time(start_ns: i64) -> Self {
        Self {
            start_ns,
            speed: 1.0,
        }
    }

    /// The simulated cell's clock at host time `now_ns`.
    pub fn sim_now(&self, now_ns: i64) -> i64 {
        self.start_ns + ((now_ns - self.start_ns) as f64 * self.speed) as i64
    }
}

/// Runs `cells` until `stop` is set. Blocking: give it its own thread
/// ([`crate::shutdown::on_thread`]).
pub fn run(
    session: &Session,
    cells: Vec<(CellId, SimCell)>,
    stop: &AtomicBool,
) -> Result<Vec<Finished>> {
    let cells = cells
        .into_iter()
        .map(|(id, sim)| (id, sim, Hardware::default()))
        .collect();
    run_with_hardware(session, cells, Pace::real_time(now_ns()), stop)
}

/// As [`run`], with some streams going to emulated hardware.
pub fn run_with_hardware(
    session: &Session,
    cells: Vec<(CellId, SimCell, Hardware)>,
    pace: Pace,
    stop: &AtomicBool,
) -> Result<Vec<Finished>> {
    let (tx, rx) = mpsc::channel::<(usize, Event)>();
    let mut running = Vec::new();
    let mut keep = Vec::new();
    for (i, (id, sim, hardware)) in cells.into_iter().enumerate() {
        let commands = tx.clone();
        let sub = session
            .declare_subscriber(id.stream(Stream::Cmd))
            .callback(move |sample| {
                let cmd = decode::<PourCommand>(sample.key_expr().as_str(), sample.payload())
                    .map_err(|e| e.to_string());
                let _ = commands.send((i, Event::Command(cmd, now_ns())));
            })
            .wait()
            .map_err(zerr("subscribing to commands"))?;
        let statuses = tx.clone();
        let status_sub = session
            .declare_subscriber(id.stream(Stream::Status))
            .callback(move |sample| {
                if let Ok(s) = decode::<PourStatus>(sample.key_expr().as_str(), sample.payload())
                    && !s.container_id.is_empty()
                {
                    let _ = statuses.send((i, Event::Container(s.container_id)));
                }
            })
            .wait()
            .map_err(zerr("subscribing to the pour status"))?;
        let info = Arc::new(Mutex::new(encode(&sim.info(&id, &[AGENT.to_owned()]))));
        let answer = info.clone();
        let q = session
            .declare_queryable(id.queryable(Queryable::Info))
            .callback(move |query| {
                let bytes = answer.lock().map(|b| b.clone()).unwrap_or_default();
                let _ = query.reply(query.key_expr().clone(), bytes).wait();
            })
            .wait()
            .map_err(zerr("declaring the info queryable"))?;
        let token = session
            .liveliness()
            .declare_token(id.liveliness(AGENT)?)
            .wait()
            .map_err(zerr("declaring a liveliness token"))?;
        keep.push((sub, status_sub, q, token));
        let publishers = StreamPublishers::declare(session, &id)?;
        let status = crate::status::StatusPublisher::new(&id, AGENT)?;
        tracing::info!(cell = %id, "simulated cell running");
        running.push(Running {
            id,
            sim,
            publishers,
            hardware,
            bad_commands: 0,
            status,
            robot_reported_ns: i64::MIN,
            info,
            wanted: None,
            unplaceable: String::new(),
        });
    }
    drop(tx);
    while !stop.load(Ordering::Relaxed) {
        while let Ok((i, event)) = rx.try_recv() {
            let Some(c) = running.get_mut(i) else {
                continue;
            };
            match event {
                Event::Command(Ok(cmd), at) => {
                    c.sim.command(&cmd, at);
                    if let Some(why) = c.sim.bridge.refused.take() {
                        tracing::warn!(cell = %c.id, issuer = %cmd.issuer, ?why, "command refused");
                    }
                    c.report_robot(session);
                }
                Event::Command(Err(e), _) => {
                    c.bad_commands += 1;
                    if c.bad_commands.is_power_of_two() {
                        tracing::warn!(cell = %c.id, count = c.bad_commands, "{e}");
                    }
                }
                Event::Container(name) => c.want_container(&name),
            }
        }
        let now = pace.sim_now(now_ns());
        for c in &mut running {
            c.place_wanted()?;
            let publishers = &c.publishers;
            let hw = &mut c.hardware;
            let mut failed = None;
            c.sim.advance_to(now, |m| {
                match (&m, &hw.netft, &mut hw.scale) {
                    (WireMessage::Ft(b), Some(feed), _) => {
                        if let Ok(mut f) = feed.lock() {
                            f.samples.extend(b.samples.iter().map(|w| w.to_array()));
                            // Nobody streaming: keep the last 5 s, like a box would.
                            let excess = f.samples.len().saturating_sub(2500);
                            f.samples.drain(..excess);
                        }
                        return;
                    }
                    (WireMessage::Scale(r), _, Some(line)) => {
                        if let Err(e) = line.write_all(scale_line(r).as_bytes()) {
                            failed = Some(format!("writing the scale line: {e}"));
                        }
                        return;
                    }
                    _ => {}
                }
                if let Err(e) = publishers.put(&m) {
                    failed = Some(e.to_string());
                }
            })?;
            let counters = serde_json::json!({
                "pours": c.sim.pours(),
                "bad_commands": c.bad_commands,
                "bridge": c.sim.bridge.stats,
            });
            let state = if c.sim.bridge.moving() {
                "pouring"
            } else {
                "idle"
            };
            c.status.maybe_publish(session, state, &counters);
            c.report_robot(session);
            if let Some(e) = failed {
                tracing::warn!(cell = %c.id, "publishing: {e}");
            }
        }
        std::thread::sleep(PERIOD);
    }
    drop(keep);
    Ok(running
        .into_iter()
        .map(|c| Finished {
            id: c.id,
            sim: c.sim,
            bad_commands: c.bad_commands,
        })
        .collect())
}
