//! The pour controller: a pure state machine per cell.
//!
//! ```text
//! Idle --target--> Armed --start--> Pouring --stop rule / stop--> Stopping
//!   Stopping --flow ended--> Settling --stable--> Done --target--> Armed ...
//!   any active state --abort--> Aborted;  Pouring --sensor stall--> Fault
//! ```
//! (A pour started without F/T runs on the sound and the scale: only a
//! sensor lost while pouring is a stall.)
//! The stop rule fires when the smoothed air column, advanced by the measured
//! stopping latency times dH/dt, reaches the target with the configured
//! probability under the filter's sigma (`stop_rule`), and only on estimates
//! that pass the outlier check (the paper's: no more than 8 mm away from the
//! estimate ~160 ms earlier; here it must also hold on 3 consecutive hops).
//! While pouring the robot gets a heartbeat at least every 50 ms (its agent
//! stops on its own without one), and a stalled audio or F/T stream stops the
//! pour within one tick. A known container under a scale adds a guard: once
//! the scale has gained more than the target's whole volume the pour is past
//! its target whatever the container held at the start, and it is stopped
//! however late the estimate is. Time is always an argument.

mod adopt;
mod dry;
mod flow_end;
mod halt;
mod stop_rule;
mod watchdog;

use pour_geometry::ContainerShape;
use pour_proto::v1::{CommandKind, PourState, PourStatus, StopCause, Target, target};

use dry::FlowWatch;
use flow_end::FlowEnd;
pub use flow_end::loudness;
pub use stop_rule::{Predicted, normal_quantile};

const MS: i64 = 1_000_000;

/// Tunables of the controller.
#[derive(Debug, Clone, Copy)]
pub struct ControllerConfig {
    /// A sensor silent this long while pouring is a stall.
    pub stall_ns: i64,
    /// A pour still going this long is stopped as a fault: the bottle ran
    /// dry or the estimate never reached the target (a planned pour fills
    /// a container in 24-40 s).
    pub max_pour_ns: i64,
    /// Heartbeat period while pouring (never after a stop).
    pub heartbeat_ns: i64,
    /// A stop or abort is sent again this often until the robot reports
    /// itself still, for at most `stop_repeat_for_ns`.
    pub stop_repeat_ns: i64,
    pub stop_repeat_for_ns: i64,
    /// Pouring this long without a finite estimate is a model fault.
    pub estimate_timeout_ns: i64,
    /// Stopping latency assumed before one was measured.
    pub default_stop_latency_ns: i64,
    /// Largest jump against the estimate `outlier_lag_ns` earlier.
    pub outlier_mm: f32,
    pub outlier_lag_ns: i64,
    /// Consecutive estimates that must agree before stopping.
    pub confirm: u32,
    /// Before the flow is established the estimates are guesses (nothing
    /// to hear yet; a model state from an earlier pour): they count toward
    /// the stop only this long after the pour started.
    pub guess_grace_ns: i64,
    /// The rate term of the stop rule waits this long after the flow is
    /// established: until then dH/dt spans the guesses before it.
    pub rate_trust_ns: i64,
    /// The stop leads the estimate by at most this (mm): a faster-looking
    /// fall is the estimate converging, not the liquid (tens of ml/s into
    /// a cup move the surface by about 10 mm/s).
    pub max_lead_mm: f32,
    /// The stop goes out once the air column a stopping latency ahead is
    /// at or below the target with this probability (the filter's sigma;
    /// [`stop_rule`]). 0.5: where the predicted level meets it.
    pub stop_probability: f32,
    /// ...and also once it is within this of the target (mm) with 95 %
    /// assurance: a stop on an estimate this unsure is a guess.
    pub stop_tolerance_mm: f32,
    /// A pour whose estimate (a stopping latency ahead) stays this unsure
    /// (sigma, mm) for `uncertain_for_ns` once the flow is established is
    /// stopped as a fault: no sensor left tells its level.
    pub max_sigma_mm: f32,
    pub uncertain_for_ns: i64,
    /// The flow counts as ended when the mass out of the bottle (F/T) grows
    /// by less than this...
    pub settled_mass_g: f32,
    /// While pouring, the flow has stopped on its own (the bottle is
    /// empty) once neither the F/T's nor the scale's mass has grown by
    /// `dry_mass_g` for `dry_for_ns`.
    pub dry_mass_g: f32,
    pub dry_for_ns: i64,
    /// ...or, without F/T mass, when |dH/dt| stays below this...
    pub settled_rate_mm_s: f32,
    /// ...for this long.
    pub settled_for_ns: i64,
    /// Settling lasts this long before Done.
    pub settle_ns: i64,
    /// Stopping gives up waiting for the flow to end after this long.
    pub stopping_timeout_ns: i64,
    /// Air-column targets when the container is unknown: at most this.
    pub max_unknown_target_mm: f32,
    /// The overfill guard stops a pour once the scale has gained the
    /// target's volume plus `overfill_margin_ml` plus `overfill_margin_frac`
    /// of that volume: the falling stream's impact weighs on the scale
    /// (about 7 g at 30 ml/s from 310 mm), and juice or milk weigh up to
    /// 5 % more than water per ml.
    pub overfill_margin_ml: f32,
    pub overfill_margin_frac: f32,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            stall_ns: 150 * MS,
            heartbeat_ns: 40 * MS,
            stop_repeat_ns: 50 * MS,
            stop_repeat_for_ns: 5_000_000_000,
            estimate_timeout_ns: 200 * MS,
            default_stop_latency_ns: 400 * MS,
            outlier_mm: 8.0,
            outlier_lag_ns: 160 * MS,
            confirm: 3,
            guess_grace_ns: 10_000_000_000,
            max_pour_ns: 75_000_000_000,
            rate_trust_ns: 1_000_000_000,
            max_lead_mm: 10.0,
            stop_probability: 0.5,
            stop_tolerance_mm: 10.0,
            max_sigma_mm: 15.0,
            uncertain_for_ns: 3_000_000_000,
            settled_mass_g: 3.0,
            dry_mass_g: 3.0,
            dry_for_ns: 2_000_000_000,
            settled_rate_mm_s: 1.5,
            settled_for_ns: 400 * MS,
            settle_ns: 1000 * MS,
            stopping_timeout_ns: 4000 * MS,
            max_unknown_target_mm: 300.0,
            overfill_margin_ml: 10.0,
            overfill_margin_frac: 0.05,
        }
    }
}

/// Why a target was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TargetError {
    #[error("no target value given")]
    Missing,
    #[error("target {0} is not a finite positive number")]
    NotFinite(f32),
    #[error("air column {value} mm is outside the container (0..{max} mm)")]
    OutsideContainer { value: f32, max: f32 },
    #[error("volume {value} ml is outside the container (0..{max} ml)")]
    OutsideVolume { value: f32, max: f32 },
    #[error("a target in ml needs the container's shape, and this cell's is unknown")]
    UnknownContainer,
    #[error("cannot change the target while {0:?}")]
    Busy(PourState),
}

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    #[error("start needs an armed cell (set a target first); the cell is {0:?}")]
    NotArmed(PourState),
    #[error("{0:?} is not a command for the controller")]
    Unsupported(CommandKind),
}

/// One published height estimate, as the controller sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub t_ns: i64,
    pub h_air_mm: f32,
    pub h_air_smoothed_mm: f32,
    pub dh_dt_mm_s: f32,
    /// The flow into the container is established (F/T onset held).
    pub flowing: bool,
    /// Mass out of the source bottle since the pour started (F/T), g.
    pub poured_g: Option<f32>,
    /// Mass the scale under the target gained since the pour started, g;
    /// `None` in a cell without a scale.
    pub arrived_g: Option<f32>,
    /// How loud the frame is (the mean of the model's normalised audio
    /// bins; NaN when unknown): the flow's end is heard.
    pub loudness: f32,
    /// The standard deviation of the air column a stopping latency ahead,
    /// mm (0: the estimate states none).
    pub sigma_ahead_mm: f32,
}

/// What the controller asks of the world.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Send this command to the robot agent.
    Robot(CommandKind),
    /// The status changed: publish it.
    Status,
    /// A pour ended (Done, Aborted or Fault): log it.
    PourEnded,
}

/// The controller of one cell.
#[derive(Debug, Clone)]
pub struct Controller {
    cfg: ControllerConfig,
    shape: Option<ContainerShape>,
    status: PourStatus,
    last_heartbeat_ns: i64,
    /// A stop or abort repeated until the robot reports itself still.
    halt: Option<halt::Halt>,
    last_finite_estimate_ns: Option<i64>,
    last_audio_ns: Option<i64>,
    last_ft_ns: Option<i64>,
    /// The pour started without F/T (unplugged before it): it runs on the
    /// sound and the scale, and a silent F/T is no stall.
    without_ft: bool,
    /// Since when the estimate has been too unsure to pour on.
    unsure_since: Option<i64>,
    /// Recent (t, smoothed estimate), for the outlier check.
    history: std::collections::VecDeque<(i64, f32)>,
    agreeing: u32,
    /// Since when the observations have said the flow is established.
    flowing_since: Option<i64>,
    quiet_since: Option<i64>,
    /// While stopping: since when, and from what mass, the bottle has not
    /// lost more than `settled_mass_g`.
    mass_quiet: Option<(i64, f32)>,
    /// The pour's loudness, which hears when the flow ended after the stop.
    flow_end: FlowEnd,
    /// Whether the flow goes on while pouring.
    flow_watch: FlowWatch,
    last_observation: Option<Observation>,
    /// Measured stopping latencies (stop sent to flow ended), newest last.
    latencies_ns: Vec<i64>,
    next_pour_id: u64,
    /// The overfill guard's limit for the current pour (g on the scale);
    /// `None` when the container is unknown.
    overfill_limit_g: Option<f32>,
}

impl Controller {
    pub fn new(cfg: ControllerConfig, shape: Option<ContainerShape>) -> Self {
        let status = PourStatus {
            state: PourState::Idle as i32,
            container_id: shape.as_ref().map(|s| s.id.clone()).unwrap_or_default(),
            stop_latency_ms: (cfg.default_stop_latency_ns / MS) as f32,
            ..PourStatus::default()
        };
        Self {
            cfg,
            shape,
            status,
            last_heartbeat_ns: i64::MIN,
            halt: None,
            last_finite_estimate_ns: None,
            last_audio_ns: None,
            last_ft_ns: None,
            without_ft: false,
            unsure_since: None,
            history: Default::default(),
            agreeing: 0,
            flowing_since: None,
            quiet_since: None,
            mass_quiet: None,
            flow_end: FlowEnd::default(),
            flow_watch: FlowWatch::default(),
            last_observation: None,
            latencies_ns: Vec::new(),
            next_pour_id: 1,
            overfill_limit_g: None,
        }
    }

    pub fn state(&self) -> PourState {
        PourState::try_from(self.status.state).unwrap_or(PourState::Unspecified)
    }

    pub fn status(&self) -> &PourStatus {
        &self.status
    }

    pub fn shape(&self) -> Option<&ContainerShape> {
        self.shape.as_ref()
    }

    /// The container became known (or changed) between pours.
    pub fn set_shape(&mut self, shape: Option<ContainerShape>) {
        self.status.container_id = shape.as_ref().map(|s| s.id.clone()).unwrap_or_default();
        self.shape = shape;
    }

    /// When the flow was heard to end after the stop, if it was.
    pub fn flow_ended_ns(&self) -> Option<i64> {
        self.flow_end.ended_ns()
    }

    /// The stopping latency used by the stop rule: the mean of the last
    /// measured ones, or the default.
    pub fn stop_latency_ns(&self) -> i64 {
        let recent = &self.latencies_ns[self.latencies_ns.len().saturating_sub(5)..];
        if recent.is_empty() {
            self.cfg.default_stop_latency_ns
        } else {
            recent.iter().sum::<i64>() / recent.len() as i64
        }
    }

    fn set_state(&mut self, state: PourState, now_ns: i64, actions: &mut Vec<Action>) {
        self.status.state = state as i32;
        self.status.time_ns = now_ns;
        actions.push(Action::Status);
        if matches!(
            state,
            PourState::Done | PourState::Aborted | PourState::Fault
        ) {
            actions.push(Action::PourEnded);
        }
    }

    /// Validates a target and converts it to mm of air column.
    pub fn validate(&self, target: &Target) -> Result<f32, TargetError> {
        match target.value {
            None => Err(TargetError::Missing),
            Some(target::Value::HAirMm(mm)) => {
                if !mm.is_finite() || mm <= 0.0 {
                    return Err(TargetError::NotFinite(mm));
                }
                let max = self
                    .shape
                    .as_ref()
                    .map_or(self.cfg.max_unknown_target_mm, |s| s.height_mm as f32);
                if mm >= max {
                    return Err(TargetError::OutsideContainer { value: mm, max });
                }
                Ok(mm)
            }
            Some(target::Value::VolumeMl(ml)) => {
                if !ml.is_finite() || ml <= 0.0 {
                    return Err(TargetError::NotFinite(ml));
                }
                let shape = self.shape.as_ref().ok_or(TargetError::UnknownContainer)?;
                let max = shape.volume_ml() as f32;
                if ml >= max {
                    return Err(TargetError::OutsideVolume { value: ml, max });
                }
                Ok(shape.air_column_at_volume(f64::from(ml)) as f32)
            }
        }
    }

    /// Sets the target (Idle, Armed, Done, Aborted or Fault -> Armed).
    pub fn set_target(
        &mut self,
        target: Target,
        now_ns: i64,
        actions: &mut Vec<Action>,
    ) -> Result<f32, TargetError> {
        let state = self.state();
        if matches!(
            state,
            PourState::Pouring | PourState::Stopping | PourState::Settling
        ) {
            return Err(TargetError::Busy(state));
        }
        let mm = self.validate(&target)?;
        self.status.target = Some(target);
        self.status.target_h_air_mm = mm;
        self.status.fault_reason.clear();
        self.set_state(PourState::Armed, now_ns, actions);
        Ok(mm)
    }

    /// Start, stop or abort from an operator.
    pub fn command(
        &mut self,
        kind: CommandKind,
        now_ns: i64,
        actions: &mut Vec<Action>,
    ) -> Result<(), CommandError> {
        let state = self.state();
        match kind {
            CommandKind::Start => {
                if state != PourState::Armed {
                    return Err(CommandError::NotArmed(state));
                }
                self.status.pour_id = self.next_pour_id;
                self.next_pour_id += 1;
                self.status.pour_started_ns = now_ns;
                self.status.stop_sent_ns = 0;
                self.status.settled_ns = 0;
                self.status.final_h_air_mm = 0.0;
                self.status.stop_cause = StopCause::Unspecified as i32;
                self.overfill_limit_g = self.overfill_limit_g();
                self.history.clear();
                self.agreeing = 0;
                self.quiet_since = None;
                self.flow_end = FlowEnd::default();
                self.flow_watch = FlowWatch::default();
                self.unsure_since = None;
                self.without_ft = self
                    .last_ft_ns
                    .is_none_or(|t| now_ns - t > self.cfg.stall_ns);
                if self.without_ft {
                    tracing::warn!("pour {} starts without F/T", self.status.pour_id);
                }
                // A stall is measured from the start, not from old data.
                self.last_audio_ns = self.last_audio_ns.map(|t| t.max(now_ns));
                self.last_ft_ns = self.last_ft_ns.map(|t| t.max(now_ns));
                actions.push(Action::Robot(CommandKind::Start));
                self.halt = None;
                self.last_heartbeat_ns = now_ns;
                self.set_state(PourState::Pouring, now_ns, actions);
                Ok(())
            }
            // An operator's stop and abort reach the robot in every state,
            // however often they are sent.
            CommandKind::Stop if state == PourState::Pouring => {
                self.send_stop(StopCause::Operator, now_ns, actions);
                Ok(())
            }
            CommandKind::Stop => {
                self.order_halt(CommandKind::Stop, now_ns, actions);
                Ok(())
            }
            CommandKind::Abort => {
                self.order_halt(CommandKind::Abort, now_ns, actions);
                if matches!(
                    state,
                    PourState::Idle | PourState::Done | PourState::Aborted
                ) {
                    return Ok(());
                }
                self.status.fault_reason = "aborted by operator".into();
                self.set_state(PourState::Aborted, now_ns, actions);
                Ok(())
            }
            other => Err(CommandError::Unsupported(other)),
        }
    }

    /// The scale gain past which the current target is certainly exceeded:
    /// the target's volume (the container may have held some already, so
    /// the pour is at least that far) plus the margins.
    fn overfill_limit_g(&self) -> Option<f32> {
        let shape = self.shape.as_ref()?;
        let liquid = shape.liquid_height(f64::from(self.status.target_h_air_mm));
        let volume = shape.volume_at(liquid) as f32;
        Some(volume * (1.0 + self.cfg.overfill_margin_frac) + self.cfg.overfill_margin_ml)
    }

    fn send_stop(&mut self, cause: StopCause, now_ns: i64, actions: &mut Vec<Action>) {
        self.order_halt(CommandKind::Stop, now_ns, actions);
        self.status.stop_cause = cause as i32;
        self.status.stop_sent_ns = now_ns;
        self.quiet_since = None;
        self.mass_quiet = None;
        self.set_state(PourState::Stopping, now_ns, actions);
    }

    fn fault(&mut self, reason: String, now_ns: i64, actions: &mut Vec<Action>) {
        self.order_halt(CommandKind::Stop, now_ns, actions);
        if self.status.stop_sent_ns == 0 {
            self.status.stop_sent_ns = now_ns;
            self.status.stop_cause = StopCause::Fault as i32;
        }
        self.status.fault_reason = reason;
        self.set_state(PourState::Fault, now_ns, actions);
    }

    /// Audio (or F/T) acquired up to `t_ns` has arrived.
    pub fn saw_audio(&mut self, t_ns: i64) {
        self.last_audio_ns = Some(self.last_audio_ns.map_or(t_ns, |t| t.max(t_ns)));
    }

    pub fn saw_ft(&mut self, t_ns: i64) {
        self.last_ft_ns = Some(self.last_ft_ns.map_or(t_ns, |t| t.max(t_ns)));
    }

    /// A new estimate: the stop rule and the end of the flow are judged here.
    pub fn observe(&mut self, obs: Observation, actions: &mut Vec<Action>) {
        self.estimated(obs.h_air_mm.is_finite(), obs.t_ns);
        self.last_observation = Some(obs);
        let now = obs.t_ns;
        let stopping = self.state() == PourState::Stopping;
        if stopping || self.state() == PourState::Pouring {
            self.flow_end
                .observe(now, obs.loudness, obs.flowing, stopping);
        }
        match self.state() {
            PourState::Pouring if !self.watch_flow(&obs, actions) => {
                self.observe_pouring(obs, actions);
            }
            PourState::Stopping => {
                // The flow ended when the bottle stopped losing mass; the
                // model's estimate drifts in the silence after a pour, so
                // its rate is only the fallback without F/T mass.
                let quiet_from = match obs.poured_g {
                    Some(g) => {
                        let (since, from) = *self.mass_quiet.get_or_insert((now, g));
                        if g - from > self.cfg.settled_mass_g {
                            self.mass_quiet = Some((now, g));
                            None
                        } else {
                            Some(since)
                        }
                    }
                    None if obs.dh_dt_mm_s.abs() < self.cfg.settled_rate_mm_s => {
                        Some(*self.quiet_since.get_or_insert(now))
                    }
                    None => {
                        self.quiet_since = None;
                        None
                    }
                };
                if let Some(since) = quiet_from
                    && now - since >= self.cfg.settled_for_ns
                {
                    // The flow's end as heard, when it was: the F/T's quiet
                    // comes once the arm is still, and the level stops only
                    // once the liquid in flight has landed.
                    let ended = self.flow_end.ended_ns().unwrap_or(since);
                    self.latencies_ns.push(ended - self.status.stop_sent_ns);
                    self.status.stop_latency_ms = self.stop_latency_ns() as f32 / 1e6;
                    self.status.settled_ns = since;
                    // Once the flow stops, nothing excites the air column:
                    // the estimate as the flow ended is the pour's result.
                    self.status.final_h_air_mm = obs.h_air_smoothed_mm;
                    self.set_state(PourState::Settling, now, actions);
                }
            }
            _ => {}
        }
    }

    /// The outlier check: close to the estimate `outlier_lag` earlier.
    fn consistent(&self, obs: Observation) -> bool {
        let lag_t = obs.t_ns - self.cfg.outlier_lag_ns;
        match self.history.iter().rev().find(|(t, _)| *t <= lag_t) {
            Some((_, h)) => (obs.h_air_smoothed_mm - h).abs() < self.cfg.outlier_mm,
            None => false,
        }
    }

    /// Time passes: heartbeats, stall detection, timeouts.
    pub fn tick(&mut self, now_ns: i64, actions: &mut Vec<Action>) {
        let state = self.state();
        if state == PourState::Pouring && now_ns - self.last_heartbeat_ns >= self.cfg.heartbeat_ns {
            actions.push(Action::Robot(CommandKind::Heartbeat));
            self.last_heartbeat_ns = now_ns;
        }
        self.repeat_halt(now_ns, actions);
        self.watch_estimates(now_ns, actions);
        match state {
            PourState::Pouring => {
                let stalled =
                    |last: Option<i64>| last.is_none_or(|t| now_ns - t > self.cfg.stall_ns);
                let since_start = now_ns - self.status.pour_started_ns;
                if since_start > self.cfg.max_pour_ns {
                    let limit = self.cfg.max_pour_ns / 1_000_000_000;
                    self.fault(
                        format!("no stop after {limit} s of pouring: the target was not reached"),
                        now_ns,
                        actions,
                    );
                } else if since_start > self.cfg.stall_ns {
                    if stalled(self.last_audio_ns) {
                        self.fault("audio stalled while pouring".into(), now_ns, actions);
                    } else if !self.without_ft && stalled(self.last_ft_ns) {
                        self.fault("F/T stalled while pouring".into(), now_ns, actions);
                    }
                }
            }
            PourState::Stopping
                if now_ns - self.status.stop_sent_ns > self.cfg.stopping_timeout_ns =>
            {
                self.status.settled_ns = now_ns;
                self.set_state(PourState::Settling, now_ns, actions);
            }
            PourState::Settling if now_ns - self.status.settled_ns >= self.cfg.settle_ns => {
                if self.status.final_h_air_mm == 0.0 {
                    self.status.final_h_air_mm = self
                        .last_observation
                        .map_or(f32::NAN, |o| o.h_air_smoothed_mm);
                }
                self.set_state(PourState::Done, now_ns, actions);
            }
            _ => {}
        }
    }
}
