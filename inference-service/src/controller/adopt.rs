//! Taking a cell over from a worker that was lost. Sans-IO.

use pour_proto::v1::{CommandKind, PourState, PourStatus};

use super::{Action, Controller};

impl Controller {
    /// Takes a cell over from another worker, whose last status for it was
    /// `previous`: pour ids go on from it, and a pour it left in the air is
    /// ended as Aborted (the robot's deadman has stopped it; an abort is sent
    /// too). An armed target is kept armed.
    pub fn adopt(&mut self, previous: &PourStatus, now_ns: i64, actions: &mut Vec<Action>) {
        self.next_pour_id = self.next_pour_id.max(previous.pour_id + 1);
        let state = PourState::try_from(previous.state).unwrap_or(PourState::Unspecified);
        match state {
            PourState::Armed => {
                if let Some(t) = previous.target {
                    let _ = self.set_target(t, now_ns, actions);
                }
            }
            PourState::Pouring | PourState::Stopping | PourState::Settling => {
                let worker = if previous.worker.is_empty() {
                    "its inference worker"
                } else {
                    previous.worker.as_str()
                };
                self.status.pour_id = previous.pour_id;
                self.status.target = previous.target;
                self.status.target_h_air_mm = previous.target_h_air_mm;
                self.status.pour_started_ns = previous.pour_started_ns;
                self.status.stop_sent_ns = previous.stop_sent_ns;
                self.status.final_h_air_mm = 0.0;
                self.status.fault_reason = format!(
                    "{worker} was lost while the cell was {}: the robot's deadman stopped it",
                    format!("{state:?}").to_lowercase()
                );
                self.order_halt(CommandKind::Abort, now_ns, actions);
                self.set_state(PourState::Aborted, now_ns, actions);
            }
            _ => {}
        }
    }
}
