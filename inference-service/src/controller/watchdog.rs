//! The model's watchdog. Sans-IO.
//!
//! While pouring, the estimate must keep coming and stay finite: a model
//! that errors, or answers NaN, would otherwise leave the last estimate
//! standing while heartbeats go on. `estimate_timeout_ns` (200 ms) without a
//! finite estimate, by this service's clock, faults the pour. (Silent
//! sensors stop the estimates too; their stall fault comes first, at 150 ms.)

use super::{Action, Controller};
use pour_proto::v1::PourState;

impl Controller {
    /// The model answered at `now_ns` (an observation's time): `finite` or not.
    pub(super) fn estimated(&mut self, finite: bool, now_ns: i64) {
        if finite {
            self.last_finite_estimate_ns = Some(now_ns);
        }
    }

    pub(super) fn watch_estimates(&mut self, now_ns: i64, actions: &mut Vec<Action>) {
        if self.state() != PourState::Pouring {
            return;
        }
        let since = self
            .last_finite_estimate_ns
            .unwrap_or(self.status.pour_started_ns)
            .max(self.status.pour_started_ns);
        if now_ns - since > self.cfg.estimate_timeout_ns {
            let ms = self.cfg.estimate_timeout_ns / 1_000_000;
            self.fault(
                format!("no finite estimate for {ms} ms while pouring: the model failed"),
                now_ns,
                actions,
            );
        }
    }
}
