//! One cell's pipeline around the model: aligned frames in, published
//! estimates, controller actions and profiles out. Sans-IO: the model step
//! happens outside (batched across cells), and time is an argument.

use std::collections::VecDeque;
use std::sync::Arc;

use pour_features::contract::{AUDIO_BINS, FT_VALUES, Normalization};
use pour_geometry::ContainerShape;
use pour_proto::v1::{
    CommandKind, HeightEstimate, PourState, PourStatus, ScaleReading, SourceWeights, Target,
    WrenchBatch,
};

use crate::align::{AlignConfig, AlignStats, Aligner, Frame, Reject};
use crate::controller::{
    Action, CommandError, Controller, ControllerConfig, Observation, TargetError, loudness,
};
use crate::height::{HeightConfig, HeightFilter};
use crate::model::LstmState;
use crate::profile::{ProfileBuilder, ProfileConfig};

mod calibration;
mod clock;
mod estimate;
mod onset;
mod profile_feed;
mod quiet;
mod rate;
mod rising;
mod start_weight;
mod uncommanded;
mod weigh;
mod witness;
pub use calibration::{Calibrations, EndCorrection, SharedCalibrations};
pub use estimate::Estimate;
use quiet::Quiet;
use rate::{keep_recent, slope_per_s};
use start_weight::StartWeight;
use witness::Resonance;

const GRAVITY: f64 = 9.80665;
/// Frames in a 4 s window (window mode).
pub const WINDOW_FRAMES: usize = 251;

/// How the model is run for this cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// One step per hop, state kept between calls.
    Streaming,
    /// The latest 4 s re-run from a zero state every `every_hops` hops.
    Window { every_hops: u32 },
}

/// Settings of one cell's pipeline.
#[derive(Debug, Clone, Copy)]
pub struct CellConfig {
    pub mode: Mode,
    pub align: AlignConfig,
    pub controller: ControllerConfig,
    pub profile: ProfileConfig,
    /// The filter between the model's raw estimates and the stop rule.
    pub height: HeightConfig,
    /// The smoothed estimate may only fall once this much liquid has left
    /// the source (F/T): before the flow, estimates are guesses.
    pub flow_onset_g: f64,
    /// How long the onset must hold before the flow counts as established.
    pub onset_hold_ns: i64,
    /// Span of the dH/dt regression.
    pub rate_span_ns: i64,
    /// Liquid density for profiles, g/ml.
    pub density_g_ml: f64,
    /// Air temperature at a cell that does not report its own, C (the
    /// speed of sound of the resonance's air column).
    pub temperature_c: f64,
}

impl Default for CellConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Streaming,
            align: AlignConfig::default(),
            controller: ControllerConfig::default(),
            profile: ProfileConfig::default(),
            height: HeightConfig::default(),
            flow_onset_g: 15.0,
            onset_hold_ns: 250_000_000,
            rate_span_ns: 500_000_000,
            density_g_ml: 1.0,
            temperature_c: pour_features::resonance::physics::DEFAULT_TEMP_C,
        }
    }
}

/// What one estimate produced.
#[derive(Debug, Clone, Default)]
pub struct Outputs {
    pub estimate: Option<Estimate>,
    pub actions: Vec<Action>,
}

/// One cell.
#[derive(Debug)]
pub struct CellPipeline {
    cfg: CellConfig,
    aligner: Aligner,
    pub controller: Controller,
    pub state: LstmState,
    profile: ProfileBuilder,
    frames: VecDeque<Frame>,
    /// What the aligner completed on one input, on its way to `frames`
    /// (kept: no allocation per message).
    completed: Vec<Frame>,
    window: VecDeque<Frame>,
    hops_since_window: u32,
    height: HeightFilter,
    /// The first resonance's witness of the air column.
    resonance: Resonance,
    /// The air's temperature (C), as reported or configured.
    air_temperature_c: f64,
    /// Whether a pour heard only has fallen quiet.
    quiet: Quiet,
    clock: clock::SenderClock,
    uncommanded: uncommanded::Uncommanded,
    /// The container's end correction learnt in earlier pours, as the
    /// engine's book told it (for the next Start).
    calibration: Option<EndCorrection>,
    /// What the container held when the flow was established (ml, by the
    /// filter) and the scale's reading then (g): the scale's gains since
    /// become air columns for the filter.
    scale_ref: Option<(f64, f64)>,
    /// Since when the F/T has shown the flow onset without a break (ns).
    onset_since_ns: Option<i64>,
    recent: VecDeque<(i64, f32)>,
    /// Mean |F| (N) of the newest F/T batch, and at the start of the pour.
    force_now: Option<f64>,
    force_at_start: Option<f64>,
    /// The newest batch's mean force (N, the sensor's frame): its turning
    /// is the arm's.
    force_vector_now: Option<[f64; 3]>,
    last_scale: Option<ScaleReading>,
    /// The readings (time on the cell's clock, gross g) since the pour
    /// started, until the flow is established: those that weighed liquid
    /// go to the filter then, with their ages.
    scale_in_pour: VecDeque<(i64, f64)>,
    /// The scale's reading when the current pour started.
    start_weight: StartWeight,
    /// The scale reading the profile has reached (time, poured g), and the
    /// estimates since, waiting for the next reading to interpolate to.
    profiled_reading: Option<(i64, f64)>,
    profile_pending: Vec<(i64, f32)>,
    sequence: u64,
    pub last_seen_ns: i64,
    pub degraded: bool,
    model_id: Arc<str>,
    /// A recording of one pour from its start to its end: the flow is
    /// judged without a controller's Start (see [`Self::pour_throughout`]).
    pour_throughout: bool,
}

impl CellPipeline {
    pub fn new(
        cfg: CellConfig,
        norm: Normalization,
        shape: Option<ContainerShape>,
        initial: LstmState,
        model_id: impl Into<Arc<str>>,
    ) -> Self {
        let height = shape.as_ref().map(|s| s.height_mm);
        let resonance = Resonance::new(shape.as_ref(), cfg.temperature_c);
        Self {
            aligner: Aligner::new(norm, cfg.align),
            controller: Controller::new(cfg.controller, shape),
            state: initial,
            profile: ProfileBuilder::new(cfg.profile, cfg.density_g_ml, height),
            frames: VecDeque::new(),
            completed: Vec::new(),
            // Only window mode fills it (then reserved whole, below).
            window: VecDeque::new(),
            hops_since_window: 0,
            height: HeightFilter::new(cfg.height),
            resonance,
            air_temperature_c: cfg.temperature_c,
            quiet: Quiet::default(),
            clock: clock::SenderClock::default(),
            uncommanded: uncommanded::Uncommanded::default(),
            calibration: None,
            scale_ref: None,
            onset_since_ns: None,
            recent: VecDeque::new(),
            force_now: None,
            force_vector_now: None,
            force_at_start: None,
            last_scale: None,
            scale_in_pour: VecDeque::new(),
            start_weight: StartWeight::default(),
            profiled_reading: None,
            profile_pending: Vec::new(),
            sequence: 0,
            last_seen_ns: 0,
            degraded: false,
            model_id: model_id.into(),
            pour_throughout: false,
            cfg,
        }
    }

    /// Treats everything from now on as one pour, with no controller to
    /// start it: an offline recording (`pour-model track`). The F/T's
    /// reference is its first sample.
    pub fn pour_throughout(&mut self) {
        self.pour_throughout = true;
    }

    pub fn mode(&self) -> Mode {
        self.cfg.mode
    }

    /// The state of the cell's pour (the controller's).
    pub fn pour_state(&self) -> PourState {
        self.controller.state()
    }

    /// The cell's status as the controller keeps it.
    pub fn status(&self) -> &PourStatus {
        self.controller.status()
    }

    /// The container in the cell, if known.
    pub fn shape(&self) -> Option<&ContainerShape> {
        self.controller.shape()
    }

    /// A target is armed or a pour under way: the container may not change
    /// and the cell is kept however long it is silent.
    pub fn busy(&self) -> bool {
        matches!(
            self.pour_state(),
            PourState::Armed | PourState::Pouring | PourState::Stopping | PourState::Settling
        )
    }

    /// The robot pours, or has been told to stop and the flow has not ended.
    pub fn pouring(&self) -> bool {
        matches!(self.pour_state(), PourState::Pouring | PourState::Stopping)
    }

    /// Takes the cell over from another worker, whose last status was `previous`.
    pub fn adopt(&mut self, previous: &PourStatus, now_ns: i64, actions: &mut Vec<Action>) {
        self.controller.adopt(previous, now_ns, actions);
    }

    pub fn align_stats(&self) -> AlignStats {
        self.aligner.stats()
    }

    /// The air temperature the cell reports (None: it measures none, the
    /// configured default holds). It takes effect at once between pours and
    /// at the next start during one, so an estimate does not jump mid-pour.
    pub fn set_air_temperature(&mut self, reported_c: Option<f32>) -> Result<(), String> {
        self.air_temperature_c = witness::air_temperature_c(reported_c, self.cfg.temperature_c)?;
        if !self.busy() {
            self.resonance.set_temperature(self.air_temperature_c);
        }
        Ok(())
    }

    pub fn set_shape(&mut self, shape: Option<ContainerShape>) {
        self.profile = ProfileBuilder::new(
            self.cfg.profile,
            self.cfg.density_g_ml,
            shape.as_ref().map(|s| s.height_mm),
        );
        self.resonance.set_shape(shape.as_ref());
        self.controller.set_shape(shape);
    }

    pub fn push_audio(
        &mut self,
        msg: &pour_proto::v1::AudioFrame,
        now_ns: i64,
    ) -> Result<(), Reject> {
        self.push_audio_view(&msg.into(), now_ns)
    }

    /// [`Self::push_audio`] of a message read in place.
    pub fn push_audio_view(
        &mut self,
        msg: &pour_proto::view::AudioFrameView<'_>,
        now_ns: i64,
    ) -> Result<(), Reject> {
        let mut out = std::mem::take(&mut self.completed);
        let gaps = self.aligner.stats().audio_gaps;
        let r = self.aligner.push_audio_view(msg, now_ns, &mut out);
        if r.is_ok() {
            self.last_seen_ns = now_ns;
            // By this service's clock: a sender's clock that runs ahead
            // would hide a stall for as long.
            self.controller.saw_audio(now_ns);
        }
        self.degraded |= self.aligner.stats().audio_gaps > gaps;
        self.frames.extend(out.drain(..));
        self.completed = out;
        r
    }

    pub fn push_ft(&mut self, msg: &WrenchBatch, now_ns: i64) -> Result<(), Reject> {
        let mut out = std::mem::take(&mut self.completed);
        let gaps = self.aligner.stats().ft_gaps;
        let r = self.aligner.push_ft(msg, now_ns, &mut out);
        if r.is_ok() {
            self.last_seen_ns = now_ns;
            let n = msg.samples.len() as f64;
            let (mut mean, mut vector) = (0.0, [0.0; 3]);
            for w in &msg.samples {
                let f = [w.force_x_n, w.force_y_n, w.force_z_n].map(f64::from);
                mean += f.iter().map(|v| v * v).sum::<f64>().sqrt() / n;
                vector.iter_mut().zip(f).for_each(|(v, f)| *v += f / n);
            }
            self.force_vector_now = Some(vector);
            self.force_now = Some(mean);
            if self.pour_throughout && self.force_at_start.is_none() {
                self.force_at_start = Some(mean);
            }
            self.controller.saw_ft(now_ns);
        }
        self.degraded |= self.aligner.stats().ft_gaps > gaps;
        self.frames.extend(out.drain(..));
        self.completed = out;
        r
    }

    pub fn last_scale(&self) -> Option<&ScaleReading> {
        self.last_scale.as_ref()
    }

    /// Timers: overdue F/T, controller heartbeats and stalls.
    pub fn tick(&mut self, now_ns: i64, actions: &mut Vec<Action>) {
        let mut out = std::mem::take(&mut self.completed);
        self.aligner.poll(now_ns, &mut out);
        self.frames.extend(out.drain(..));
        self.completed = out;
        self.controller.tick(now_ns, actions);
        self.watch_uncommanded(now_ns, actions);
    }

    /// The oldest frame waiting for the model, if any.
    pub fn next_frame(&mut self) -> Option<Frame> {
        self.frames.pop_front()
    }

    pub fn frames_waiting(&self) -> usize {
        self.frames.len()
    }

    /// Keeps `frame` for window mode; returns the window to run now, if due.
    pub fn window_due(&mut self, frame: &Frame) -> Option<(Vec<f32>, Vec<f32>, usize)> {
        let Mode::Window { every_hops } = self.cfg.mode else {
            return None;
        };
        if self.window.capacity() == 0 {
            self.window.reserve_exact(WINDOW_FRAMES + 1);
        }
        self.window.push_back(frame.clone());
        while self.window.len() > WINDOW_FRAMES {
            self.window.pop_front();
        }
        self.hops_since_window += 1;
        if self.hops_since_window < every_hops {
            return None;
        }
        self.hops_since_window = 0;
        let n = self.window.len();
        let mut audio = Vec::with_capacity(n * AUDIO_BINS);
        let mut ft = Vec::with_capacity(n * FT_VALUES);
        for f in &self.window {
            audio.extend_from_slice(&f.audio);
            ft.extend_from_slice(&f.ft);
        }
        Some((audio, ft, n))
    }

    /// The model's estimate for `frame` is `h_raw_mm`: smooth, publish, control.
    pub fn on_estimate(&mut self, frame: &Frame, h_raw_mm: f32, now_ns: i64) -> Outputs {
        let mut actions = Vec::new();
        let estimate = self.on_estimate_into(frame, h_raw_mm, now_ns, &mut actions);
        Outputs { estimate, actions }
    }

    /// [`Self::on_estimate`], its actions appended to the caller's list
    /// (the engine's, kept from hop to hop).
    pub fn on_estimate_into(
        &mut self,
        frame: &Frame,
        h_raw_mm: f32,
        now_ns: i64,
        actions: &mut Vec<Action>,
    ) -> Option<Estimate> {
        self.clock.frame(frame.t_ns, frame.received_ns);
        let h_raw = if h_raw_mm.is_finite() {
            h_raw_mm
        } else {
            self.height.value().unwrap_or(0.0)
        };
        let established = self.observe_onset(frame);
        self.height.model_without_ft(frame.ft_held);
        // Heard only, a quiet pour is not filling (and its model hears
        // silence): the level holds until the jet is heard again.
        let quiet = self.quiet.observe(established);
        self.height
            .pause(quiet && frame.ft_held && self.last_scale.is_none());
        if let witness::Heard::Air(air, sigma) = self.resonance.reading(frame, established) {
            self.height.physics_air_mm(air, sigma);
        }
        let smoothed = self
            .height
            .update(frame.t_ns, h_raw_mm, established)
            .unwrap_or(h_raw);
        // An air column lies between a full container and an empty one: a
        // guess beyond them (an unseen container's, before the flow) is
        // served at the bound it passed.
        let smoothed = match self.controller.shape().map(|s| s.height_mm as f32) {
            Some(full) if full > 0.0 => smoothed.max(0.0).min(full),
            _ => smoothed,
        };
        let band = self
            .resonance
            .band_hz(self.height.value(), self.height.std_mm());
        self.aligner.set_resonance_band(band);
        let status = self.controller.status();
        // The level holds still once the flow is heard to end, or a
        // stopping latency after the stop.
        if status.stop_sent_ns > 0
            && (self.controller.flow_ended_ns().is_some()
                || frame.received_ns - status.stop_sent_ns >= self.controller.stop_latency_ns())
        {
            self.height.hold_still();
        }
        let weighing = self.scale_ref.is_some();
        self.scale_ref = match (established, self.scale_ref) {
            (false, _) => None,
            (true, Some(r)) => Some(r),
            (true, None) => self
                .controller
                .shape()
                .zip(self.last_scale)
                .map(|(shape, s)| {
                    (
                        shape.volume_at(shape.liquid_height(f64::from(smoothed))),
                        s.mass_g,
                    )
                }),
        };
        if !weighing && self.scale_ref.is_some() {
            self.weigh_at_onset(frame.received_ns);
        }
        keep_recent(&mut self.recent, (frame.t_ns, h_raw), self.cfg.rate_span_ns);
        // The filter's rate once the flow is established; a regression over
        // the raw estimates before it (or without the filter).
        let rate = self
            .height
            .rate_mm_s()
            .unwrap_or_else(|| slope_per_s(&self.recent));
        self.controller.observe(
            Observation {
                t_ns: frame.received_ns,
                // The model's own answer: a NaN is the watchdog's business.
                h_air_mm: h_raw_mm,
                h_air_smoothed_mm: smoothed,
                dh_dt_mm_s: rate,
                flowing: established,
                poured_g: self.poured_g().map(|g| g as f32),
                arrived_g: self.scale_poured_g().map(|g| g as f32),
                loudness: loudness(&frame.audio),
                sigma_ahead_mm: self
                    .height
                    .std_ahead_mm(self.controller.stop_latency_ns() as f32 / 1e9)
                    .unwrap_or(0.0),
            },
            actions,
        );
        self.track_pour(frame.t_ns, smoothed, actions);
        let shape = self.controller.shape();
        let liquid = shape.map_or(0.0, |s| s.liquid_height(f64::from(smoothed)) as f32);
        let volume = shape.map(|s| s.volume_at(f64::from(liquid)) as f32);
        self.sequence += 1;
        let message = HeightEstimate {
            h_air_mm: h_raw,
            h_air_smoothed_mm: smoothed,
            liquid_height_mm: liquid,
            volume_ml: volume,
            dh_air_dt_mm_s: rate,
            model_id: String::new(),
            acquisition_time_ns: frame.t_ns,
            published_time_ns: now_ns,
            sequence: self.sequence,
            degraded: self.degraded || frame.ft_held,
            pour_id: self.controller.status().pour_id,
            sigma_mm: self.height.std_mm().unwrap_or(0.0),
            weights: self.height.std_mm().map(|_| {
                let w = self.height.weights();
                SourceWeights {
                    model: w.model,
                    scale: w.scale,
                    physics: w.physics,
                }
            }),
            model_outvoted: self.height.model_outvoted(),
            resonance_hz: frame.resonance.and_then(|r| r.f1_hz).unwrap_or(0.0),
        };
        Some(Estimate {
            message,
            model_id: self.model_id.clone(),
        })
    }

    /// Liquid that has left the source since the start (F/T), g.
    pub(super) fn poured_g(&self) -> Option<f64> {
        let (f0, f) = (self.force_at_start?, self.force_now?);
        Some((f0 - f) / GRAVITY * 1000.0)
    }

    /// Start, stop or abort; a start also resets the smoothing and profile.
    pub fn command(
        &mut self,
        kind: CommandKind,
        now_ns: i64,
        actions: &mut Vec<Action>,
    ) -> Result<(), CommandError> {
        self.controller.command(kind, now_ns, actions)?;
        if kind == CommandKind::Start {
            self.resonance.set_temperature(self.air_temperature_c);
            // A new pour starts from a zero model state, as every training
            // pour did: what the model remembers is an earlier container.
            self.state.h.fill(0.0);
            self.state.c.fill(0.0);
            // What earlier pours learnt of the container's end correction
            // is where this one starts.
            let container = self.controller.shape().map(|s| s.id.as_str());
            let prior = self
                .calibration
                .as_ref()
                .filter(|c| Some(c.container_id.as_str()) == container)
                .map(EndCorrection::prior);
            self.height.reset();
            self.height.set_physics_prior(prior);
            self.height.expect_scale(self.last_scale.is_some());
            self.quiet.reset();
            self.profile.clear();
            self.profiled_reading = None;
            self.profile_pending.clear();
            self.force_at_start = self.force_now;
            self.weigh_the_start(self.clock.cell_time(now_ns));
        }
        Ok(())
    }

    /// What earlier pours learnt of the container's end correction, for
    /// the next Start (the engine's book; `None`: the open rim's default).
    pub fn set_calibration(&mut self, learnt: Option<EndCorrection>) {
        self.calibration = learnt;
    }

    /// What this pour learnt of its container's resonance offset (mm,
    /// standard deviation mm), when it heard the resonance.
    pub fn end_correction_fit(&self) -> Option<(f32, f32)> {
        self.height.physics_offset()
    }

    pub fn set_target(
        &mut self,
        target: Target,
        now_ns: i64,
        actions: &mut Vec<Action>,
    ) -> Result<f32, TargetError> {
        self.controller.set_target(target, now_ns, actions)
    }
}
