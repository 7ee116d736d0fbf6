//! The robot's tilt trajectory: a fast approach until liquid nears the lip,
//! a planned slow tilt that releases the nominal flow, and on stop a
//! deceleration and a return to upright. The plan depends only on the tilt
//! angle and the bottle, never on feedback, as in the paper's fixed trajectory.

use crate::params::RobotParams;
use crate::source::{LipTable, MAX_TILT_DEG};

/// A command to the simulated robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotCommand {
    /// Begin the pouring motion (ignored unless upright).
    Start,
    /// Decelerate and tilt back upright.
    Stop,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotPhase {
    Upright,
    /// Tilting fast towards the flow onset.
    Approach,
    /// Tilting slowly along the planned trajectory.
    Pouring,
    /// Slowing down after a stop.
    Decelerating,
    /// Rotating back to upright.
    Returning,
}

/// Slowest and fastest planned pouring tilt rates, deg/s.
const MIN_POUR_DEG_S: f64 = 0.3;
const MAX_POUR_DEG_S: f64 = 15.0;
/// Furthest the robot tilts, deg.
const TILT_LIMIT_DEG: f64 = 150.0;

#[derive(Debug, Clone)]
pub struct Robot {
    params: RobotParams,
    phase: RobotPhase,
    theta: f64,
    omega: f64,
    /// Acceleration of the last tick, rad/s^2 (drives slosh).
    alpha: f64,
    /// Tilt at which the planned slow tilt begins, rad.
    slow_from: f64,
    nominal_flow_ml_s: f64,
    /// Command waiting out the controller's reaction time: (time due, command).
    pending: Option<(f64, RobotCommand)>,
}

impl Robot {
    /// `planned_fill_ml` is how much the trajectory assumes the bottle holds.
    pub fn new(
        params: RobotParams,
        lip: &LipTable,
        planned_fill_ml: f64,
        nominal_flow_ml_s: f64,
    ) -> Self {
        // Overshooting the onset a little starts the stream with a short gush.
        let slow_from = lip.onset_tilt(planned_fill_ml) + 1f64.to_radians();
        Self {
            params,
            phase: RobotPhase::Upright,
            theta: 0.0,
            omega: 0.0,
            alpha: 0.0,
            slow_from,
            nominal_flow_ml_s,
            pending: None,
        }
    }

    pub fn phase(&self) -> RobotPhase {
        self.phase
    }

    /// The flow the slow tilt is planned to release, ml/s.
    pub fn nominal_flow_ml_s(&self) -> f64 {
        self.nominal_flow_ml_s
    }

    /// Tilt from upright, rad.
    pub fn tilt(&self) -> f64 {
        self.theta
    }

    /// Tilt rate, rad/s.
    pub fn rate(&self) -> f64 {
        self.omega
    }

    pub fn angular_accel(&self) -> f64 {
        self.alpha
    }

    /// Accepts a command at time `now_s`; it takes effect after the reaction time.
    pub fn command(&mut self, cmd: RobotCommand, now_s: f64) {
        self.pending = Some((now_s + self.params.reaction_s, cmd));
    }

    /// Advances by `dt` seconds at time `now_s`.
    pub fn step(&mut self, dt: f64, now_s: f64, lip: &LipTable) {
        if let Some((due, cmd)) = self.pending
            && now_s >= due
        {
            self.pending = None;
            match (cmd, self.phase) {
                (RobotCommand::Start, RobotPhase::Upright) => self.phase = RobotPhase::Approach,
                (RobotCommand::Stop, RobotPhase::Approach | RobotPhase::Pouring) => {
                    self.phase = RobotPhase::Decelerating
                }
                _ => {}
            }
        }
        let decel = self.params.stop_decel_deg_s2.to_radians();
        let old_omega = self.omega;
        match self.phase {
            RobotPhase::Upright => self.omega = 0.0,
            RobotPhase::Approach => {
                self.omega = self.params.approach_deg_s.to_radians();
                if self.theta >= self.slow_from {
                    self.phase = RobotPhase::Pouring;
                }
            }
            RobotPhase::Pouring => {
                let release = lip.release_rate(self.theta).max(1e-6);
                let planned = (self.nominal_flow_ml_s / release)
                    .clamp(MIN_POUR_DEG_S.to_radians(), MAX_POUR_DEG_S.to_radians());
                // Rate changes are smooth: the arm cannot jump in speed.
                let max_change = decel * dt;
                self.omega += (planned - self.omega).clamp(-max_change, max_change);
                if self.theta >= TILT_LIMIT_DEG.min(MAX_TILT_DEG).to_radians() {
                    self.omega = 0.0;
                }
            }
            RobotPhase::Decelerating => {
                self.omega -= decel * dt;
                if self.omega <= 0.0 {
                    self.omega = 0.0;
                    self.phase = RobotPhase::Returning;
                }
            }
            RobotPhase::Returning => {
                let target = -self.params.return_deg_s.to_radians();
                self.omega = (self.omega - decel * dt).max(target);
                // Brake into upright without overshoot.
                let brake = (2.0 * decel * self.theta.max(0.0)).sqrt();
                self.omega = self.omega.max(-brake.max(0.02));
            }
        }
        self.theta += self.omega * dt;
        if self.phase == RobotPhase::Returning && self.theta <= 0.0 {
            self.theta = 0.0;
            self.omega = 0.0;
            self.phase = RobotPhase::Upright;
        }
        self.alpha = (self.omega - old_omega) / dt;
    }
}
