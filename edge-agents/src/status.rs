//! Each agent's counters and state as JSON on
//! `pour/v1/{site}/{cell}/agents/{agent}`, once a second, so what it counted
//! (malformed records, lost samples, reconnects, deadman stops) is visible to
//! the rest of the system, not only in its log.

use pour_proto::keys::CellId;
use pour_zenoh::zenoh::{Session, Wait};
use serde::Serialize;

use pour_zenoh::now_ns;

const PERIOD_NS: i64 = 1_000_000_000;

#[derive(Debug)]
pub struct StatusPublisher {
    key: String,
    cell: String,
    agent: &'static str,
    last_ns: i64,
}

impl StatusPublisher {
    pub fn new(cell: &CellId, agent: &'static str) -> Result<Self, pour_proto::keys::KeyError> {
        Ok(Self {
            key: cell.agent_status(agent)?,
            cell: cell.to_string(),
            agent,
            last_ns: i64::MIN,
        })
    }

    /// Publishes `counters` with `state` if a second has passed since the last time.
    pub fn maybe_publish(&mut self, session: &Session, state: &str, counters: &impl Serialize) {
        let now = now_ns();
        if now.saturating_sub(self.last_ns) < PERIOD_NS {
            return;
        }
        self.last_ns = now;
        self.publish(session, state, counters);
    }

    pub fn publish(&self, session: &Session, state: &str, counters: &impl Serialize) {
        let body = serde_json::json!({
            "agent": self.agent,
            "cell": self.cell,
            "state": state,
            "time_ns": now_ns(),
            "counters": counters,
        });
        if let Ok(bytes) = serde_json::to_vec(&body) {
            let _ = session.put(&self.key, bytes).wait();
        }
    }
}
