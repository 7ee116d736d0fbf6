//! One simulated cell as its agents would run it: the simulator's physics,
//! the wire encoding of its sensors, and the robot bridge (with its
//! deadman) driving the simulated robot. Sans-IO: the host time is an
//! argument, messages go to a callback; [`crate::sim_agent`] publishes them.
//!
//! With `repeat_after_s`, a finished pour is followed, once the robot has been
//! upright that long, by a fresh one (the target emptied, the bottle refilled,
//! a new seed), so a demo cell pours again and again; its streams go on
//! without a jump in time, sample index or sequence, and its sensors, room
//! and air stay those of its first pour (`Scenario::station_seed`).

use pour_proto::keys::CellId;
use pour_proto::v1::{CellInfo, PourCommand};
use pour_sim::cell::{Cell, FT_RATE_HZ, Scenario, ScenarioError, StepOutput};
use pour_sim::container::Container;
use pour_sim::noise::NoiseConfig;
use pour_sim::robot::{RobotCommand, RobotPhase};
use pour_sim::wire::{WireEncoder, WireMessage};
use pour_sim_io::container_file::read_container;
use pour_sim_io::noise_file::parse_noise;

use crate::bridge::{Bridge, BridgeConfig, Motion, Reason};

/// Largest physics step, s (the bridge is checked between steps).
const MAX_STEP_S: f64 = 0.004;

/// What the user chooses about a simulated cell.
#[derive(Debug, Clone)]
pub struct SimCellConfig {
    pub container: Container,
    pub liquid: pour_sim::material::Liquid,
    pub noise: Option<NoiseConfig>,
    pub seed: u64,
    /// Start a fresh pour this long after the last one ended (None: never).
    pub repeat_after_s: Option<f64>,
    pub bridge: BridgeConfig,
}

#[derive(Debug, thiserror::Error)]
pub enum SimCellError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Resample(#[from] pour_features::resample::ResampleError),
}

/// A container from the command line: a built-in number (1-9) or name, or a
/// JSON file.
pub fn container(spec: &str) -> Result<Container, pour_sim::container::ContainerError> {
    match spec.parse::<usize>() {
        Ok(n) => Container::builtin(n),
        Err(_) if spec.ends_with(".json") => read_container(std::path::Path::new(spec)),
        Err(_) => Container::builtin_by_name(spec),
    }
}

/// Noise from the command line (`none` for a clean cell), one loudspeaker at 1 m.
pub fn noise_config(
    kind: &str,
    snr_db: f64,
) -> Result<Option<NoiseConfig>, pour_sim::noise::NoiseError> {
    if kind == "none" {
        return Ok(None);
    }
    Ok(Some(NoiseConfig {
        kind: parse_noise(kind)?,
        snr_db,
        speaker_distances_m: vec![1.0],
    }))
}

/// A motion the bridge ordered, with when and why (for logs and tests).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionEvent {
    pub host_ns: i64,
    pub motion: Motion,
    pub reason: Reason,
}

#[derive(Debug)]
pub struct SimCell {
    cfg: SimCellConfig,
    template: Scenario,
    cell: Cell,
    encoder: WireEncoder,
    pub bridge: Bridge,
    /// Host time of simulated time zero of the first pour.
    t0_ns: i64,
    /// Simulated time of all earlier pours, s.
    earlier_s: f64,
    pours: u64,
    started: bool,
    upright_since_s: Option<f64>,
    out: StepOutput,
    pub motions: Vec<MotionEvent>,
}

/// The scenario of pour number `pour`: the template's staging (source bottle,
/// pouring height, initial fill, microphone rate) with the config's
/// container, liquid, noise and a seed of its own.
fn scenario(cfg: &SimCellConfig, template: &Scenario, pour: u64) -> Scenario {
    let mut s = template.clone();
    s.container = cfg.container.clone();
    s.seed = cfg.seed.wrapping_add(pour * 7919);
    // Its first pour's sensors, room and air, at every pour.
    s.station_seed = Some(cfg.seed);
    s.noise = cfg.noise.clone();
    s.liquid = cfg.liquid;
    s
}

impl SimCell {
    /// A cell staged as [`Scenario::new`] has it (S1, 310 mm, empty
    /// target), its bottle filled before every pour so that it cannot run
    /// dry before the target is full.
    pub fn new(cfg: SimCellConfig, t0_ns: i64) -> Result<Self, SimCellError> {
        let template = Scenario::new(cfg.container.clone(), cfg.seed).fill_the_bottle();
        Self::staged(cfg, template, t0_ns)
    }

    /// A cell staged as `template` says (source bottle, spout, pouring
    /// height, initial fill, microphone rate); its container, liquid, noise
    /// and seed are ignored in favour of `cfg`'s.
    pub fn staged(
        cfg: SimCellConfig,
        template: Scenario,
        t0_ns: i64,
    ) -> Result<Self, SimCellError> {
        let sc = scenario(&cfg, &template, 0);
        let encoder = WireEncoder::new(sc.mic_rate_hz, t0_ns)?;
        Ok(Self {
            template,
            cell: Cell::new(sc)?,
            encoder,
            bridge: Bridge::new(cfg.bridge.clone()),
            cfg,
            t0_ns,
            earlier_s: 0.0,
            pours: 0,
            started: false,
            upright_since_s: None,
            out: StepOutput::default(),
            motions: Vec::new(),
        })
    }

    /// Host time the simulation has reached.
    pub fn host_time_ns(&self) -> i64 {
        self.t0_ns + ((self.earlier_s + self.cell.time_s()) * 1e9).round() as i64
    }

    /// Pours begun so far (the current one included once started).
    pub fn pours(&self) -> u64 {
        self.pours + u64::from(self.started)
    }

    pub fn robot_phase(&self) -> RobotPhase {
        self.cell.robot_phase()
    }

    /// What the cell's `info` queryable answers.
    pub fn info(&self, id: &CellId, agents: &[String]) -> CellInfo {
        let sc = self.cell.scenario();
        CellInfo {
            site: id.site().to_owned(),
            cell: id.cell().to_owned(),
            container: Some(sc.container.to_spec()),
            liquid: sc.liquid.name.to_owned(),
            pour_height_mm: sc.pour_height_mm as f32,
            audio_sample_rate_hz: pour_features::resample::MODEL_RATE_HZ,
            ft_sample_rate_hz: FT_RATE_HZ as f32,
            has_scale: true,
            simulated: true,
            description: format!(
                "simulated cell: {} ({}), {}",
                sc.container.name,
                sc.container.id,
                sc.noise.as_ref().map_or("clean".to_owned(), |n| format!(
                    "{} at {} dB",
                    n.kind.name(),
                    n.snr_db
                ))
            ),
            agents: agents.to_vec(),
            air_temperature_c: Some(thermometer_c(self.cell.params().acoustic.air_temp_c)),
        }
    }

    fn apply(&mut self, host_ns: i64, order: Option<(Motion, Reason)>) {
        let Some((motion, reason)) = order else {
            return;
        };
        match motion {
            Motion::Start => {
                self.cell.command(RobotCommand::Start);
                self.started = true;
            }
            Motion::Stop => self.cell.command(RobotCommand::Stop),
        }
        if reason != Reason::Commanded {
            tracing::warn!(?reason, "robot stopped by the bridge itself");
        }
        self.motions.push(MotionEvent {
            host_ns,
            motion,
            reason,
        });
    }

    /// A command received at host time `now_ns`.
    pub fn command(&mut self, cmd: &PourCommand, now_ns: i64) {
        let order = self.bridge.on_command(cmd, now_ns);
        self.apply(now_ns, order);
    }

    /// Runs the physics up to host time `now_ns`, emitting every message that
    /// completes on the way.
    pub fn advance_to(
        &mut self,
        now_ns: i64,
        mut emit: impl FnMut(WireMessage),
    ) -> Result<(), SimCellError> {
        loop {
            let behind_s = (now_ns - self.host_time_ns()) as f64 / 1e9;
            if behind_s < 0.001 {
                return Ok(());
            }
            let dt = behind_s.min(MAX_STEP_S);
            self.cell.step(dt, &mut self.out);
            self.encoder.encode(&self.out, &mut emit)?;
            let t = self.host_time_ns();
            let order = self.bridge.tick(t);
            self.apply(t, order);
            if self.cell.robot_phase() == RobotPhase::Upright
                && self.out.truth.in_flight_ml == 0.0
                && self.started
                && !self.bridge.moving()
            {
                let since = *self.upright_since_s.get_or_insert(self.cell.time_s());
                if let Some(after) = self.cfg.repeat_after_s
                    && self.cell.time_s() - since >= after
                {
                    self.next_pour()?;
                }
            } else {
                self.upright_since_s = None;
            }
        }
    }

    /// The container in the cell.
    pub fn container(&self) -> &Container {
        &self.cfg.container
    }

    /// Places another (empty) container, as an operator would between
    /// pours. Returns false, changing nothing, while the robot is pouring
    /// or liquid is still in the air.
    pub fn place_container(&mut self, container: Container) -> Result<bool, SimCellError> {
        if self.bridge.moving()
            || self.cell.robot_phase() != RobotPhase::Upright
            || self.out.truth.in_flight_ml > 0.0
        {
            return Ok(false);
        }
        tracing::info!(container = %container.id, "container placed");
        self.cfg.container = container;
        self.next_pour()?;
        Ok(true)
    }

    /// Empties the target, refills the bottle, draws a new seed.
    fn next_pour(&mut self) -> Result<(), SimCellError> {
        self.pours += u64::from(self.started);
        let elapsed = self.cell.time_s();
        self.cell = Cell::new(scenario(&self.cfg, &self.template, self.pours))?;
        self.encoder.next_cell(elapsed);
        self.earlier_s += elapsed;
        self.started = false;
        self.upright_since_s = None;
        tracing::info!(pour = self.pours, "target emptied, bottle refilled");
        Ok(())
    }
}

/// What the cell's thermometer reads of its air: to the nearest 0.5 C, as a
/// room thermometer does.
fn thermometer_c(air_c: f64) -> f32 {
    ((air_c * 2.0).round() / 2.0) as f32
}
