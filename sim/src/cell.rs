//! A simulated pouring cell and its step API.
//!
//! Physics runs on a 1 kHz tick; audio is synthesised sample by sample at the
//! microphone's native rate and F/T at 500 Hz, both on exact sample-count
//! clocks, so `step` may be called with any dt (rounded to whole ticks).

use std::collections::VecDeque;

use crate::acoustics::{PourSound, SoundDrive};
use crate::container::Container;
use crate::dsp::{Biquad, OnePole, Room, white};
use crate::material::Liquid;
use crate::noise::{NoiseConfig, NoiseSource, measure_rms, mixing_gain};
use crate::params::{AcousticRanges, PourParams};
use crate::rng::Rng;
use crate::robot::{Robot, RobotCommand, RobotPhase};
use crate::sensors::{FtLoad, FtSensor, Scale, ScaleSample};
use crate::source::{G, LipTable, SourceBottle, SourceKind, weir_flow_ml_s};

/// Physics tick, s.
pub const TICK_S: f64 = 0.001;
/// F/T streaming rate, Hz.
pub const FT_RATE_HZ: f64 = pour_features::contract::FT_RATE_HZ as f64;

/// Share of its capacity a source bottle holds at the start when the
/// scenario does not say (an operator fills it to anywhere in this range).
pub const SOURCE_FILL_SHARE: (f64, f64) = (0.40, 0.92);
/// Flow the robot's tilt profile is planned for when the scenario does not
/// say, ml/s.
pub const NOMINAL_FLOW_ML_S: (f64, f64) = (12.0, 24.0);

/// A real container's empty mass about the one its catalogue entry
/// declares, as a share (1 sd, drawn within 2.5 sd): glasses and mugs of
/// one make differ by a few per cent. The scale weighs the real one; the
/// service knows only the declared one.
pub const CONTAINER_MASS_TOLERANCE: f64 = 0.02;

/// What the user chooses about a pour; everything else is drawn from the seed.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub container: Container,
    pub liquid: Liquid,
    pub source: SourceKind,
    pub spout: bool,
    /// Bottle mouth above the scale plane, mm (160-310).
    pub pour_height_mm: f64,
    /// Liquid already in the target, mm of height.
    pub initial_fill_mm: f64,
    /// Liquid in the source at the start, ml; `None`: drawn from the
    /// bottle's own range ([`SOURCE_FILL_SHARE`] of its capacity), never
    /// from the target's room: the bottle's mass is on the F/T channel, and
    /// a fill chosen to suit the target would tell a model how much room
    /// the target has.
    pub source_fill_ml: Option<f64>,
    /// Flow the trajectory is planned for, ml/s; `None`: drawn from
    /// [`NOMINAL_FLOW_ML_S`], the robot's tilt profile, for the same reason.
    pub nominal_flow_ml_s: Option<f64>,
    /// Microphone rate, Hz (44100 or 48000).
    pub mic_rate_hz: u32,
    /// Interfering noise; `None` for a clean recording.
    pub noise: Option<NoiseConfig>,
    pub seed: u64,
    /// The cell's hardware, when it pours again and again: its F/T sensor
    /// (bias, mounting, noise), scale, microphone, room and air temperature
    /// are drawn from this seed instead of the pour's, as a real cell keeps
    /// its sensors from one pour to the next, and so is the resonance of
    /// each container it pours into (from this seed and the container's
    /// id: a rim keeps its end correction). `None`: every pour a new cell.
    pub station_seed: Option<u64>,
    /// The acoustic randomisation drawn from ([`AcousticRanges`]).
    pub acoustics: AcousticRanges,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    #[error("pouring height {0} mm is outside 160-310 mm")]
    PourHeight(f64),
    #[error("initial fill {fill} mm is outside the container (0-{height} mm)")]
    InitialFill { fill: f64, height: f64 },
    #[error("microphone rate {0} Hz is not 44100 or 48000")]
    MicRate(u32),
    #[error("source fill {fill} ml exceeds the bottle's {capacity:.0} ml")]
    SourceFill { fill: f64, capacity: f64 },
    #[error("nominal flow {0} ml/s is outside 2-60 ml/s")]
    Flow(f64),
}

impl Scenario {
    /// Container, water, S1 without spout, 310 mm, empty, 44.1 kHz, clean.
    pub fn new(container: Container, seed: u64) -> Self {
        Self {
            container,
            liquid: Liquid::WATER,
            source: SourceKind::S1,
            spout: false,
            pour_height_mm: 310.0,
            initial_fill_mm: 0.0,
            source_fill_ml: None,
            nominal_flow_ml_s: None,
            mic_rate_hz: 44_100,
            noise: None,
            seed,
            station_seed: None,
            acoustics: AcousticRanges::Original,
        }
    }

    /// The same scenario with the source bottle filled to the top of its
    /// range: a cell whose operator makes sure the bottle cannot run dry
    /// before the target is full (the demo, the closed-loop experiments).
    pub fn fill_the_bottle(mut self) -> Self {
        let capacity = SourceBottle::new(self.source, self.spout).capacity_ml();
        self.source_fill_ml = Some(capacity * SOURCE_FILL_SHARE.1);
        self
    }
}

/// Ground truth at the end of a step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Truth {
    pub time_s: f64,
    pub h_air_mm: f64,
    pub liquid_height_mm: f64,
    pub target_volume_ml: f64,
    pub source_volume_ml: f64,
    pub in_flight_ml: f64,
    pub spilled_ml: f64,
    pub flow_ml_s: f64,
    pub tilt_deg: f64,
    pub target_liquid_mass_g: f64,
    pub source_liquid_mass_g: f64,
    pub f1_hz: f64,
}

/// Everything a step produced. Buffers are cleared by `step`, so one value
/// can be reused without allocating.
#[derive(Debug, Clone, Default)]
pub struct StepOutput {
    /// Microphone samples at the native rate, in [-1, 1].
    pub audio: Vec<f32>,
    /// Index of `audio[0]` on the microphone's sample clock.
    pub audio_first_index: u64,
    /// F/T samples at 500 Hz: Fx, Fy, Fz (N), Tx, Ty, Tz (N·m).
    pub ft: Vec<[f32; 6]>,
    pub ft_first_index: u64,
    /// Scale readings displayed during the step.
    pub scale: Vec<ScaleSample>,
    pub truth: Truth,
}

/// A simulated cell. Deterministic from its scenario's seed.
#[derive(Debug, Clone)]
pub struct Cell {
    scenario: Scenario,
    params: PourParams,
    bottle: SourceBottle,
    lip: LipTable,
    robot: Robot,
    sound: PourSound,
    noise: Option<(NoiseSource, f64)>,
    room: Room,
    mic_hp: Biquad,
    mic_peak: Biquad,
    mic_lp: OnePole,
    ft: FtSensor,
    scale: Scale,
    rng: Rng,
    ticks: u64,
    /// Sum of every requested dt, s: ticks follow it without drift.
    requested_s: f64,
    audio_index: u64,
    ft_index: u64,
    source_ml: f64,
    target_ml: f64,
    spilled_ml: f64,
    /// This container's real empty mass, g ([`CONTAINER_MASS_TOLERANCE`]).
    container_mass_g: f64,
    /// Parcels in flight: (arrival tick, ml).
    in_flight: VecDeque<(u64, f64)>,
    flow_ml_s: f64,
    flow_wobble: f64,
    poured_ml: f64,
}

impl Cell {
    pub fn new(scenario: Scenario) -> Result<Self, ScenarioError> {
        let s = &scenario;
        if !(160.0..=310.0).contains(&s.pour_height_mm) {
            return Err(ScenarioError::PourHeight(s.pour_height_mm));
        }
        let height = s.container.height_mm();
        if !(0.0..height).contains(&s.initial_fill_mm) {
            return Err(ScenarioError::InitialFill {
                fill: s.initial_fill_mm,
                height,
            });
        }
        if ![44_100, 48_000].contains(&s.mic_rate_hz) {
            return Err(ScenarioError::MicRate(s.mic_rate_hz));
        }
        let root = Rng::new(s.seed);
        let draw = |rng: Rng| PourParams::draw_in(&mut rng.fork("params"), s.acoustics);
        let mut params = draw(root.clone());
        if let Some(seed) = s.station_seed {
            params.keep_station(&draw(Rng::new(seed)));
            params.keep_container(&draw(
                Rng::new(seed).fork(&format!("container {}", s.container.id)),
            ));
        }
        let bottle = SourceBottle::new(s.source, s.spout);
        let lip = LipTable::new(&bottle);
        let target_ml = s.container.volume_at(s.initial_fill_mm);
        let capacity = bottle.capacity_ml();
        let (lo, hi) = SOURCE_FILL_SHARE;
        let source_ml = s
            .source_fill_ml
            .unwrap_or_else(|| capacity * root.fork("source fill").uniform(lo, hi));
        if source_ml > capacity || source_ml < 0.0 {
            return Err(ScenarioError::SourceFill {
                fill: source_ml,
                capacity,
            });
        }
        let flow = match s.nominal_flow_ml_s {
            Some(f) if !(2.0..=60.0).contains(&f) => return Err(ScenarioError::Flow(f)),
            Some(f) => f,
            None => {
                let (lo, hi) = NOMINAL_FLOW_ML_S;
                root.fork("nominal flow").uniform(lo, hi)
            }
        };
        let fs = f64::from(s.mic_rate_hz);
        let robot = Robot::new(params.robot.clone(), &lip, source_ml, flow);
        let sound = PourSound::new(
            &params.acoustic,
            &s.container,
            s.liquid,
            fs,
            root.fork("sound"),
        );
        let noise = s.noise.as_ref().map(|cfg| {
            let src = NoiseSource::new(cfg.kind.clone(), fs, root.fork("noise"));
            let signal = reference_rms(
                &sound,
                &s.container,
                s.initial_fill_mm,
                flow,
                s.pour_height_mm,
                fs,
            );
            let mut probe = src.clone();
            let noise_rms = measure_rms(|| probe.next_sample(5.0), fs, 2.0);
            let speakers: f64 = cfg
                .speaker_distances_m
                .iter()
                .map(|d| 1.0 / d.max(0.1))
                .sum();
            let speakers = if cfg.speaker_distances_m.is_empty() {
                1.0
            } else {
                speakers
            };
            (src, mixing_gain(signal, noise_rms, cfg.snr_db) * speakers)
        });
        let a = &params.acoustic;
        let mut mic_hp = Biquad::default();
        mic_hp.set_highpass(a.mic_highpass_hz, 0.7, fs);
        let mut mic_peak = Biquad::default();
        mic_peak.set_peaking(a.mic_peak_hz, 1.0, a.mic_peak_db, fs);
        let mass_error = root.fork("container mass").normal().clamp(-2.5, 2.5);
        let container_mass_g = s.container.mass_g * (1.0 + CONTAINER_MASS_TOLERANCE * mass_error);
        let initial_load = container_mass_g + target_ml * s.liquid.density;
        Ok(Self {
            room: Room::new(a.room_rt60_s, a.room_wet, a.room_size, fs),
            mic_lp: OnePole::new(a.mic_lowpass_hz, fs),
            mic_hp,
            mic_peak,
            ft: FtSensor::new(params.ft.clone(), bottle.clone(), root.fork("ft")),
            scale: Scale::new(
                params.scale.clone(),
                initial_load,
                TICK_S,
                root.fork("scale"),
            ),
            rng: root.fork("cell"),
            robot,
            sound,
            noise,
            lip,
            bottle,
            params,
            ticks: 0,
            requested_s: 0.0,
            audio_index: 0,
            ft_index: 0,
            source_ml,
            target_ml,
            spilled_ml: 0.0,
            container_mass_g,
            in_flight: VecDeque::new(),
            flow_ml_s: 0.0,
            flow_wobble: 0.0,
            poured_ml: 0.0,
            scenario,
        })
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    pub fn params(&self) -> &PourParams {
        &self.params
    }

    pub fn bottle(&self) -> &SourceBottle {
        &self.bottle
    }

    pub fn robot_phase(&self) -> RobotPhase {
        self.robot.phase()
    }

    /// The flow the robot's tilt profile is planned for, ml/s.
    pub fn nominal_flow_ml_s(&self) -> f64 {
        self.robot.nominal_flow_ml_s()
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.ticks as f64 * TICK_S
    }

    /// Speed of sound and end correction of this pour (for checking the acoustics).
    pub fn resonance_hz(&self, h_air_mm: f64) -> f64 {
        self.sound.resonance_hz(h_air_mm)
    }

    /// Total volume that has left the source, ml.
    pub fn poured_ml(&self) -> f64 {
        self.poured_ml
    }

    /// Sends a command to the robot (applied after its reaction time).
    pub fn command(&mut self, cmd: RobotCommand) {
        self.robot.command(cmd, self.time_s());
    }

    /// Advances by `dt_s`, writing into `out`. Time moves in whole 1 ms ticks
    /// but follows the sum of the requested steps, so 64 steps of 1/64 s are
    /// exactly one second.
    pub fn step(&mut self, dt_s: f64, out: &mut StepOutput) {
        out.audio.clear();
        out.ft.clear();
        out.scale.clear();
        out.audio_first_index = self.audio_index;
        out.ft_first_index = self.ft_index;
        if dt_s.is_finite() {
            self.requested_s += dt_s.max(0.0);
        }
        let end = (self.requested_s / TICK_S).round() as u64;
        while self.ticks < end {
            self.tick(out);
        }
        out.truth = self.truth();
    }

    fn tick(&mut self, out: &mut StepOutput) {
        let now = self.time_s();
        let s = &self.scenario;
        self.robot.step(TICK_S, now, &self.lip);
        let theta = self.robot.tilt();

        // Flow over the lip from the excess above the lip volume.
        let excess = self.source_ml - self.lip.volume_at(theta);
        let head_mm = excess.max(0.0) * 1000.0 / self.lip.surface_at(theta);
        let viscous = 1.0 - 0.03 * (s.liquid.viscosity_mpas - 1.0);
        let mut q = weir_flow_ml_s(
            &self.bottle,
            head_mm,
            self.params.flow.discharge_coeff * viscous,
        );
        if q > 0.0 {
            self.flow_wobble +=
                (self.rng.normal() * self.params.flow.irregularity - self.flow_wobble) * 0.01;
            let glug = if self.bottle.glugs() {
                1.0 + self.params.flow.glug_depth
                    * (std::f64::consts::TAU * self.params.flow.glug_hz * now).sin()
            } else {
                1.0
            };
            q *= (1.0 + self.flow_wobble) * glug.max(0.0);
        }
        let dv = (q * TICK_S).min(self.source_ml.max(0.0));
        self.source_ml -= dv;
        self.poured_ml += dv;
        self.flow_ml_s = dv / TICK_S;

        // The stream falls to the target surface.
        let liquid_h = s.container.height_at_volume(self.target_ml);
        let fall_m = ((s.pour_height_mm - s.container.bottom_mm - liquid_h) / 1000.0).max(0.005);
        let exit = (2.0 * G * head_mm.max(0.0) / 1000.0).sqrt();
        let impact = (exit * exit + 2.0 * G * fall_m).sqrt();
        let fall_s = (impact - exit) / G;
        if dv > 0.0 {
            self.in_flight
                .push_back((self.ticks + (fall_s / TICK_S).round() as u64, dv));
        }
        let mut arrived = 0.0;
        while let Some(&(due, ml)) = self.in_flight.front() {
            if due > self.ticks {
                break;
            }
            self.in_flight.pop_front();
            arrived += ml;
        }
        self.target_ml += arrived;
        let capacity = s.container.volume_ml();
        if self.target_ml > capacity {
            self.spilled_ml += self.target_ml - capacity;
            self.target_ml = capacity;
        }
        let arriving_flow = arrived / TICK_S;
        let liquid_h = s.container.height_at_volume(self.target_ml);

        self.sound.set_drive(SoundDrive {
            arriving_flow_ml_s: arriving_flow,
            impact_speed_m_s: impact,
            h_air_mm: s.container.height_mm() - liquid_h,
            liquid_depth_mm: liquid_h,
            mass_ratio: self.target_ml * s.liquid.density / self.container_mass_g,
        });

        // Audio up to the end of this tick on the microphone's sample clock.
        let fs = f64::from(s.mic_rate_hz);
        let audio_end = ((self.ticks + 1) as f64 * TICK_S * fs).round() as u64;
        let joint_speed = self.robot.rate().to_degrees();
        let mic_gain = self.params.acoustic.mic_gain / self.params.acoustic.mic_distance_m * 0.4;
        let self_noise = self.params.acoustic.mic_self_noise;
        while self.audio_index < audio_end {
            let mut x = self.sound.next_sample();
            if let Some((src, alpha)) = &mut self.noise {
                x += *alpha * src.next_sample(joint_speed);
            }
            let x = self.room.process(x);
            let y = self
                .mic_lp
                .process(self.mic_peak.process(self.mic_hp.process(x)));
            let y = y * mic_gain + self_noise * white(&mut self.rng);
            out.audio.push(y.clamp(-1.0, 1.0) as f32);
            self.audio_index += 1;
        }

        // F/T at 500 Hz.
        let ft_end = ((self.ticks + 1) as f64 * TICK_S * FT_RATE_HZ).round() as u64;
        while self.ft_index < ft_end {
            let load = FtLoad {
                tilt: theta,
                angular_accel: self.robot.angular_accel(),
                liquid_ml: self.source_ml,
                density: s.liquid.density,
                outflow_ml_s: self.flow_ml_s,
                exit_speed_m_s: exit,
            };
            let w = self.ft.sample(&load, 1.0 / FT_RATE_HZ);
            out.ft.push(w.map(|v| v as f32));
            self.ft_index += 1;
        }

        // Scale: container and liquid, plus the jet's momentum while it lands.
        let impact_g = arriving_flow * s.liquid.density * impact / G;
        let load = self.container_mass_g + self.target_ml * s.liquid.density + impact_g;
        self.ticks += 1;
        if let Some(reading) = self.scale.tick(load, self.time_s(), TICK_S) {
            out.scale.push(reading);
        }
    }

    /// Ground truth now.
    pub fn truth(&self) -> Truth {
        let s = &self.scenario;
        let liquid_h = s.container.height_at_volume(self.target_ml);
        let h_air = s.container.height_mm() - liquid_h;
        Truth {
            time_s: self.time_s(),
            h_air_mm: h_air,
            liquid_height_mm: liquid_h,
            target_volume_ml: self.target_ml,
            source_volume_ml: self.source_ml,
            in_flight_ml: self.in_flight.iter().map(|p| p.1).sum(),
            spilled_ml: self.spilled_ml,
            flow_ml_s: self.flow_ml_s,
            tilt_deg: self.robot.tilt().to_degrees(),
            target_liquid_mass_g: self.target_ml * s.liquid.density,
            source_liquid_mass_g: self.source_ml * s.liquid.density,
            f1_hz: self.sound.resonance_hz(h_air),
        }
    }
}

/// RMS of this pour's sound at its nominal operating point (mid fill), for
/// setting the noise level; runs a copy so the live synthesiser is untouched.
fn reference_rms(
    sound: &PourSound,
    container: &Container,
    initial_fill_mm: f64,
    flow: f64,
    pour_height_mm: f64,
    fs: f64,
) -> f64 {
    let mut probe = sound.clone();
    let mid_h = 0.5 * (initial_fill_mm + container.height_mm());
    let fall = ((pour_height_mm - container.bottom_mm - mid_h) / 1000.0).max(0.005);
    probe.set_drive(SoundDrive {
        arriving_flow_ml_s: flow,
        impact_speed_m_s: (2.0 * G * fall).sqrt(),
        h_air_mm: container.height_mm() - mid_h,
        liquid_depth_mm: mid_h,
        mass_ratio: 0.5,
    });
    measure_rms(|| probe.next_sample(), fs, 0.5)
}

/// The scenario's robot command when run open loop: start at `start_s`,
/// stop when the target reaches `stop_at_fraction` of its volume or, for a
/// timed pour, `pour_s` after the start, whichever comes first.
#[derive(Debug, Clone, Copy)]
pub struct OpenLoop {
    pub start_s: f64,
    pub stop_at_fraction: f64,
    pub pour_s: Option<f64>,
    started: bool,
    stopped: Option<OpenLoopStop>,
}

/// Why an open-loop pour stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OpenLoopStop {
    /// The target reached the fill fraction (for a timed pour, the
    /// overflow guard).
    Full,
    /// A timed pour's time ran out.
    Timer,
}

impl OpenLoop {
    pub fn new(start_s: f64, stop_at_fraction: f64) -> Self {
        Self {
            start_s,
            stop_at_fraction,
            pour_s: None,
            started: false,
            stopped: None,
        }
    }

    /// A pour of `pour_s` from the start, guarded against overflowing at
    /// `guard_fraction` full: its length says nothing about the target's room
    /// unless the guard has to act.
    pub fn timed(start_s: f64, pour_s: f64, guard_fraction: f64) -> Self {
        Self {
            pour_s: Some(pour_s),
            ..Self::new(start_s, guard_fraction)
        }
    }

    /// Issues Start and Stop at the right moments; call once per step.
    pub fn drive(&mut self, cell: &mut Cell) {
        let truth = cell.truth();
        if !self.started && truth.time_s >= self.start_s {
            cell.command(RobotCommand::Start);
            self.started = true;
        }
        if !self.started || self.stopped.is_some() {
            return;
        }
        let full = cell.scenario().container.volume_ml() * self.stop_at_fraction;
        let timed_out = self
            .pour_s
            .is_some_and(|p| truth.time_s >= self.start_s + p);
        self.stopped = if truth.target_volume_ml + truth.in_flight_ml >= full {
            Some(OpenLoopStop::Full)
        } else if timed_out {
            Some(OpenLoopStop::Timer)
        } else {
            None
        };
        if self.stopped.is_some() {
            cell.command(RobotCommand::Stop);
        }
    }

    pub fn stopped(&self) -> bool {
        self.stopped.is_some()
    }

    /// Why the pour stopped, once it has.
    pub fn stop_reason(&self) -> Option<OpenLoopStop> {
        self.stopped
    }
}
