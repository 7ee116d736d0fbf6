//! Pours under way, kept in the log while they run: a worker that is
//! killed mid-pour and comes back under the same id (so that no other
//! worker adopted its cells) records each pour it left as aborted. The robot's
//! deadman stopped it; the log says so instead of forgetting the pour.

use prost::Message;
use rusqlite::params;

use super::{LogError, PourLog};
use crate::engine::PourSummary;
use pour_proto::v1::{PourState, PourStatus};

pub(super) const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS running (
    cell TEXT NOT NULL,
    pour_id INTEGER NOT NULL,
    started_ns INTEGER NOT NULL,
    status BLOB NOT NULL,
    PRIMARY KEY (cell, pour_id, started_ns)
);
";

impl PourLog {
    /// A pour of `cell` has started (its status as it began).
    pub fn note_running(&self, cell: &str, status: &PourStatus) -> Result<(), LogError> {
        self.conn.execute(
            "INSERT OR IGNORE INTO running (cell, pour_id, started_ns, status) VALUES (?1, ?2, ?3, ?4)",
            params![cell, status.pour_id as i64, status.pour_started_ns, status.encode_to_vec()],
        )?;
        Ok(())
    }

    /// The pour has ended (and been recorded): no longer running.
    pub(super) fn not_running(&self, cell: &str, status: &PourStatus) -> Result<(), LogError> {
        self.conn.execute(
            "DELETE FROM running WHERE cell = ?1 AND pour_id = ?2 AND started_ns = ?3",
            params![cell, status.pour_id as i64, status.pour_started_ns],
        )?;
        Ok(())
    }

    /// Records every pour still noted as running as aborted at `now_ns`
    /// (call at start, before any pour begins); returns how many.
    pub fn abort_left_running(&self, now_ns: i64) -> Result<usize, LogError> {
        let left: Vec<(String, Vec<u8>)> = {
            let mut stmt = self.conn.prepare("SELECT cell, status FROM running")?;
            stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?
                .collect::<rusqlite::Result<_>>()?
        };
        for (cell, bytes) in &left {
            let mut status = PourStatus::decode(bytes.as_slice()).unwrap_or_default();
            status.state = PourState::Aborted as i32;
            status.fault_reason =
                "the inference worker stopped while pouring (killed or crashed): the robot's deadman stopped it"
                    .into();
            let summary = PourSummary {
                status,
                profile: None,
                scale_volume_ml: None,
                estimated_volume_ml: None,
                scale_h_air_mm: None,
                end_correction_fit: None,
                course: Vec::new(),
            };
            self.record(cell, &summary, now_ns)?;
            tracing::warn!(%cell, pour = summary.status.pour_id, "a pour left running recorded as aborted");
        }
        Ok(left.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pour_left_running_is_recorded_as_aborted_once_and_an_ended_one_is_not() {
        let log = PourLog::in_memory().unwrap();
        let pouring = |id: u64| PourStatus {
            state: PourState::Pouring as i32,
            pour_id: id,
            pour_started_ns: 100 * id as i64,
            container_id: "c1".into(),
            ..PourStatus::default()
        };
        log.note_running("lab/c1", &pouring(1)).unwrap();
        log.note_running("lab/c1", &pouring(2)).unwrap();
        // Pour 2 ended normally.
        let mut done = pouring(2);
        done.state = PourState::Done as i32;
        let summary = PourSummary {
            status: done,
            profile: None,
            scale_volume_ml: None,
            estimated_volume_ml: None,
            scale_h_air_mm: None,
            end_correction_fit: None,
            course: Vec::new(),
        };
        log.record("lab/c1", &summary, 500).unwrap();
        assert_eq!(log.abort_left_running(900).unwrap(), 1);
        assert_eq!(log.abort_left_running(901).unwrap(), 0, "once");
        let rows = log.query(Some("lab/c1"), 0, i64::MAX, 10).unwrap();
        let outcomes: Vec<(u64, String)> = rows
            .iter()
            .map(|r| (r.pour_id, r.outcome.clone()))
            .collect();
        assert!(outcomes.contains(&(1, "aborted".into())), "{outcomes:?}");
        assert!(outcomes.contains(&(2, "done".into())), "{outcomes:?}");
    }
}
