//! A stop that cannot be lost. Sans-IO.
//!
//! A STOP or ABORT is sent again every `stop_repeat_ns` until the cell's
//! robot bridge reports the arm still (`RobotState.moving == false`, heard
//! after the first of them), or for at most `stop_repeat_for_ns` for a
//! bridge that never reports. No heartbeat follows a stop, so even if every
//! repetition is lost the bridge's deadman halts the arm.

use pour_proto::v1::CommandKind;

use super::{Action, Controller};

/// A halt being repeated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Halt {
    kind: CommandKind,
    since_ns: i64,
    last_sent_ns: i64,
}

impl Controller {
    /// Orders the robot to stop (or abort), and keeps ordering it until its
    /// bridge reports it still.
    pub(super) fn order_halt(&mut self, kind: CommandKind, now_ns: i64, actions: &mut Vec<Action>) {
        actions.push(Action::Robot(kind));
        // An abort already being repeated outranks a stop.
        let kind = match self.halt {
            Some(h) if h.kind == CommandKind::Abort => CommandKind::Abort,
            _ => kind,
        };
        self.halt = Some(Halt {
            kind,
            since_ns: self.halt.map_or(now_ns, |h| h.since_ns),
            last_sent_ns: now_ns,
        });
    }

    /// Liquid moved between pours (`crate::cell`'s watch): the cell faults
    /// and the robot is told to stop. No pour ended, so none is logged.
    pub fn uncommanded(&mut self, reason: String, now_ns: i64, actions: &mut Vec<Action>) {
        self.order_halt(CommandKind::Stop, now_ns, actions);
        self.status.fault_reason = reason;
        self.status.state = pour_proto::v1::PourState::Fault as i32;
        self.status.time_ns = now_ns;
        actions.push(Action::Status);
    }

    /// The cell's robot bridge reported the arm `moving` or still, as
    /// received at `now_ns` (the service's clock).
    pub fn robot_reported(&mut self, moving: bool, now_ns: i64) {
        if !moving && self.halt.is_some_and(|h| now_ns >= h.since_ns) {
            self.halt = None;
        }
    }

    /// A stop or abort is still being repeated (no report of the arm still).
    pub fn halt_pending(&self) -> bool {
        self.halt.is_some()
    }

    /// Sends the pending halt again when it is due.
    pub(super) fn repeat_halt(&mut self, now_ns: i64, actions: &mut Vec<Action>) {
        let Some(h) = self.halt.as_mut() else {
            return;
        };
        if now_ns - h.since_ns > self.cfg.stop_repeat_for_ns {
            tracing::warn!(
                kind = ?h.kind,
                "the robot bridge never reported the arm still; its deadman stopped it"
            );
            self.halt = None;
        } else if now_ns - h.last_sent_ns >= self.cfg.stop_repeat_ns {
            h.last_sent_ns = now_ns;
            actions.push(Action::Robot(h.kind));
        }
    }
}
