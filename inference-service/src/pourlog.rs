//! The pour log: one row per finished pour in SQLite (WAL), queryable by
//! cell and time range, surviving restarts.

use std::path::Path;

use pour_proto::v1::{ContainerProfile, PourRecord, PourState};
use prost::Message;
use rusqlite::{Connection, params};

use crate::cell::EndCorrection;
use crate::engine::PourSummary;

mod acks;
mod running;

pub use acks::{AckError, CourseRow};

/// The record a worker publishes for the other workers' logs.
pub fn to_record(s: &PourSummary, ended_ns: i64) -> PourRecord {
    PourRecord {
        status: Some(s.status.clone()),
        profile: s.profile.clone(),
        scale_volume_ml: s.scale_volume_ml,
        estimated_volume_ml: s.estimated_volume_ml,
        scale_h_air_mm: s.scale_h_air_mm,
        ended_ns,
        course: s.course.clone(),
        end_correction_fit: s.end_correction_fit.map(|(offset_mm, std_mm)| {
            pour_proto::v1::EndCorrection {
                container_id: s.status.container_id.clone(),
                offset_mm,
                std_mm,
                pours: 1,
                beta: 0.0,
            }
        }),
    }
}

/// A received record as a summary and its end time; `None` without a status.
pub fn from_record(r: PourRecord) -> Option<(PourSummary, i64)> {
    Some((
        PourSummary {
            status: r.status?,
            profile: r.profile,
            scale_volume_ml: r.scale_volume_ml,
            estimated_volume_ml: r.estimated_volume_ml,
            scale_h_air_mm: r.scale_h_air_mm,
            end_correction_fit: r.end_correction_fit.map(|c| (c.offset_mm, c.std_mm)),
            course: r.course,
        },
        r.ended_ns,
    ))
}

/// One logged pour.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PourRow {
    pub id: i64,
    pub cell: String,
    pub pour_id: u64,
    pub container_id: String,
    pub outcome: String,
    pub target_h_air_mm: f64,
    pub final_h_air_mm: f64,
    pub started_ns: i64,
    pub ended_ns: i64,
    pub duration_s: f64,
    pub estimated_volume_ml: Option<f64>,
    pub scale_volume_ml: Option<f64>,
    /// Estimated minus scale volume, ml (where a scale exists).
    pub volume_error_ml: Option<f64>,
    /// The air column the scale's poured mass gives through the container
    /// shape (an empty target at the start assumed), mm.
    pub scale_h_air_mm: Option<f64>,
    /// Final estimate minus that, mm: the pour's error against the scale.
    pub h_air_error_mm: Option<f64>,
    pub stop_latency_ms: f64,
    pub fault_reason: String,
    /// Why the stop was sent (`target`, `operator`, `overfill guard`,
    /// `fault`); absent when none was, and in pours logged before it was kept.
    pub stop_cause: Option<String>,
    pub profile_coefficients: Option<Vec<f64>>,
    pub profile_error_mm: Option<f64>,
    /// Who acknowledged the pour's fault or abort, when, and what they noted.
    pub acked_by: Option<String>,
    pub acked_ns: Option<i64>,
    pub ack_note: Option<String>,
    /// When the stop was sent, seconds after the pour started.
    pub stop_s: Option<f64>,
    /// The height range the reconstructed profile is supported by, mm.
    pub profile_valid_mm: Option<[f32; 2]>,
    /// The pour's course, asked for by pour (`course=true`): points
    /// [t_s, estimate, sigma, raw, scale air column or null], mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub course: Option<Vec<CourseRow>>,
}

#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("pour log {path}: {source}")]
    Open {
        path: String,
        source: rusqlite::Error,
    },
    #[error("pour log: {0}")]
    Sql(#[from] rusqlite::Error),
}

/// The open log.
#[derive(Debug)]
pub struct PourLog {
    conn: Connection,
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS pours (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    cell TEXT NOT NULL,
    pour_id INTEGER NOT NULL,
    container_id TEXT NOT NULL,
    outcome TEXT NOT NULL,
    target_h_air_mm REAL NOT NULL,
    final_h_air_mm REAL NOT NULL,
    started_ns INTEGER NOT NULL,
    ended_ns INTEGER NOT NULL,
    estimated_volume_ml REAL,
    scale_volume_ml REAL,
    stop_latency_ms REAL NOT NULL,
    fault_reason TEXT NOT NULL,
    profile BLOB,
    scale_h_air_mm REAL,
    stop_cause TEXT,
    course BLOB,
    acked_by TEXT,
    acked_ns INTEGER,
    ack_note TEXT,
    stop_sent_ns INTEGER
);
CREATE INDEX IF NOT EXISTS pours_by_cell_time ON pours (cell, ended_ns);
CREATE UNIQUE INDEX IF NOT EXISTS pours_once ON pours (cell, pour_id, started_ns);
CREATE TABLE IF NOT EXISTS calibrations (
    container_id TEXT PRIMARY KEY,
    offset_mm REAL NOT NULL,
    std_mm REAL NOT NULL,
    pours INTEGER NOT NULL,
    updated_ns INTEGER NOT NULL
);
";

/// Columns added after the first release, for logs written before them.
fn migrate(conn: &Connection) -> rusqlite::Result<()> {
    let mut stmt = conn.prepare("SELECT name FROM pragma_table_info('pours')")?;
    let cols: Vec<String> = stmt
        .query_map([], |r| r.get(0))?
        .collect::<rusqlite::Result<_>>()?;
    for (col, ty) in [
        ("scale_h_air_mm", "REAL"),
        ("stop_cause", "TEXT"),
        ("course", "BLOB"),
        ("acked_by", "TEXT"),
        ("acked_ns", "INTEGER"),
        ("ack_note", "TEXT"),
        ("stop_sent_ns", "INTEGER"),
    ] {
        if !cols.iter().any(|c| c == col) {
            conn.execute_batch(&format!("ALTER TABLE pours ADD COLUMN {col} {ty}"))?;
        }
    }
    Ok(())
}

impl PourLog {
    /// Opens (creating if needed) the log at `path`.
    pub fn open(path: &Path) -> Result<Self, LogError> {
        let open = |source| LogError::Open {
            path: path.display().to_string(),
            source,
        };
        let conn = Connection::open(path).map_err(open)?;
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(open)?;
        // A pour record is on the disk once written, even if the power fails.
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(open)?;
        conn.execute_batch(SCHEMA).map_err(open)?;
        conn.execute_batch(running::SCHEMA).map_err(open)?;
        migrate(&conn).map_err(open)?;
        Ok(Self { conn })
    }

    /// An in-memory log (tests, or a demo without a file).
    pub fn in_memory() -> Result<Self, LogError> {
        let conn = Connection::open_in_memory()?;
        conn.execute_batch(SCHEMA)?;
        conn.execute_batch(running::SCHEMA)?;
        Ok(Self { conn })
    }

    /// Writes one ended pour; a pour already in the log (the same cell, pour
    /// id and start, as when a record comes back from another worker) is kept
    /// once: `Ok(false)`.
    pub fn record(&self, cell: &str, s: &PourSummary, ended_ns: i64) -> Result<bool, LogError> {
        let st = &s.status;
        let outcome = PourState::try_from(st.state)
            .map(|p| {
                p.as_str_name()
                    .trim_start_matches("POUR_STATE_")
                    .to_lowercase()
            })
            .unwrap_or_else(|_| "unknown".into());
        let inserted = self.conn.execute(
            "INSERT OR IGNORE INTO pours (cell, pour_id, container_id, outcome, target_h_air_mm,
                final_h_air_mm, started_ns, ended_ns, estimated_volume_ml, scale_volume_ml,
                stop_latency_ms, fault_reason, profile, scale_h_air_mm, stop_cause, course,
                stop_sent_ns)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17)",
            params![
                cell,
                st.pour_id as i64,
                st.container_id,
                outcome,
                f64::from(st.target_h_air_mm),
                f64::from(st.final_h_air_mm),
                st.pour_started_ns,
                ended_ns,
                s.estimated_volume_ml,
                s.scale_volume_ml,
                f64::from(st.stop_latency_ms),
                st.fault_reason,
                s.profile.as_ref().map(|p| p.encode_to_vec()),
                s.scale_h_air_mm,
                st.stop_cause_label(),
                acks::encode_course(&s.course),
                (st.stop_sent_ns > 0).then_some(st.stop_sent_ns),
            ],
        )?;
        if inserted == 1
            && let Some(fit) = s.end_correction_fit
        {
            self.learn(&st.container_id, fit, ended_ns)?;
        }
        self.not_running(cell, st)?;
        Ok(inserted == 1)
    }

    /// Folds one pour's end-correction fit into its container's calibration.
    fn learn(&self, container_id: &str, fit: (f32, f32), now_ns: i64) -> Result<(), LogError> {
        let previous = self.calibration(container_id)?;
        let Some(c) = EndCorrection::fold(previous.as_ref(), container_id, fit) else {
            return Ok(());
        };
        self.conn.execute(
            "INSERT OR REPLACE INTO calibrations (container_id, offset_mm, std_mm, pours, updated_ns)
             VALUES (?1, ?2, ?3, ?4, ?5)",
            params![
                c.container_id,
                f64::from(c.offset_mm),
                f64::from(c.std_mm),
                c.pours,
                now_ns
            ],
        )?;
        Ok(())
    }

    /// What the logged pours taught of `container_id`'s end correction.
    pub fn calibration(&self, container_id: &str) -> Result<Option<EndCorrection>, LogError> {
        Ok(self
            .calibrations_where(Some(container_id))?
            .into_iter()
            .next())
    }

    /// Every container's calibration, by id.
    pub fn calibrations(&self) -> Result<Vec<EndCorrection>, LogError> {
        self.calibrations_where(None)
    }

    fn calibrations_where(&self, id: Option<&str>) -> Result<Vec<EndCorrection>, LogError> {
        let mut stmt = self.conn.prepare(
            "SELECT container_id, offset_mm, std_mm, pours FROM calibrations
             WHERE (?1 IS NULL OR container_id = ?1) ORDER BY container_id",
        )?;
        let rows = stmt.query_map(params![id], |r| {
            Ok(EndCorrection {
                container_id: r.get(0)?,
                offset_mm: r.get::<_, f64>(1)? as f32,
                std_mm: r.get::<_, f64>(2)? as f32,
                pours: r.get(3)?,
            })
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Forgets `container_id`'s calibration (an operator's reset); whether
    /// there was one.
    pub fn reset_calibration(&self, container_id: &str) -> Result<bool, LogError> {
        let n = self.conn.execute(
            "DELETE FROM calibrations WHERE container_id = ?1",
            params![container_id],
        )?;
        Ok(n > 0)
    }

    /// Pours of `cell` (all cells when `None`) that ended in `[from_ns, to_ns)`,
    /// newest first, at most `limit`.
    pub fn query(
        &self,
        cell: Option<&str>,
        from_ns: i64,
        to_ns: i64,
        limit: usize,
    ) -> Result<Vec<PourRow>, LogError> {
        let mut stmt = self.conn.prepare(&format!(
            "SELECT {ROW_COLUMNS}, NULL FROM pours
             WHERE (?1 IS NULL OR cell = ?1) AND ended_ns >= ?2 AND ended_ns < ?3
             ORDER BY ended_ns DESC LIMIT ?4"
        ))?;
        let rows = stmt.query_map(params![cell, from_ns, to_ns, limit as i64], row_of)?;
        Ok(rows.collect::<Result<_, _>>()?)
    }
}

/// The columns [`row_of`] reads, then the course (or NULL).
const ROW_COLUMNS: &str = "id, cell, pour_id, container_id, outcome, target_h_air_mm,
    final_h_air_mm, started_ns, ended_ns, estimated_volume_ml, scale_volume_ml, stop_latency_ms,
    fault_reason, profile, scale_h_air_mm, stop_cause, acked_by, acked_ns, ack_note, stop_sent_ns";

fn row_of(r: &rusqlite::Row) -> rusqlite::Result<PourRow> {
    let profile: Option<Vec<u8>> = r.get(13)?;
    let profile = profile.and_then(|b| ContainerProfile::decode(b.as_slice()).ok());
    let (started, ended): (i64, i64) = (r.get(7)?, r.get(8)?);
    let est: Option<f64> = r.get(9)?;
    let scale: Option<f64> = r.get(10)?;
    let final_h: f64 = r.get(6)?;
    let scale_h: Option<f64> = r.get(14)?;
    let stop_sent: Option<i64> = r.get(19)?;
    let course: Option<Vec<u8>> = r.get(20)?;
    Ok(PourRow {
        id: r.get(0)?,
        cell: r.get(1)?,
        pour_id: r.get::<_, i64>(2)? as u64,
        container_id: r.get(3)?,
        outcome: r.get(4)?,
        target_h_air_mm: r.get(5)?,
        final_h_air_mm: final_h,
        started_ns: started,
        ended_ns: ended,
        duration_s: (ended - started) as f64 / 1e9,
        estimated_volume_ml: est,
        scale_volume_ml: scale,
        volume_error_ml: est.zip(scale).map(|(e, s)| e - s),
        scale_h_air_mm: scale_h,
        h_air_error_mm: scale_h.map(|h| final_h - h),
        stop_latency_ms: r.get(11)?,
        fault_reason: r.get(12)?,
        stop_cause: r.get(15)?,
        profile_coefficients: profile.as_ref().map(|p| p.fit_coefficients.clone()),
        profile_error_mm: profile
            .as_ref()
            .and_then(|p| p.mean_radius_error_mm.map(f64::from)),
        acked_by: r.get(16)?,
        acked_ns: r.get(17)?,
        ack_note: r.get(18)?,
        stop_s: stop_sent.map(|t| (t - started) as f64 / 1e9),
        profile_valid_mm: profile.as_ref().map(|p| [p.valid_from_mm, p.valid_to_mm]),
        course: course.map(|b| acks::decode_course(&b)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use pour_proto::v1::{PourStatus, StopCause};

    fn summary(pour_id: u64, state: PourState) -> PourSummary {
        PourSummary {
            status: PourStatus {
                state: state as i32,
                pour_id,
                container_id: "c1".into(),
                target_h_air_mm: 50.0,
                final_h_air_mm: 51.5,
                pour_started_ns: 1_000_000_000,
                stop_latency_ms: 320.0,
                stop_cause: if state == PourState::Done {
                    StopCause::OverfillGuard as i32
                } else {
                    StopCause::Unspecified as i32
                },
                ..PourStatus::default()
            },
            profile: Some(ContainerProfile {
                fit_coefficients: vec![30.0, 0.1, 0.0],
                mean_radius_error_mm: Some(1.5),
                ..ContainerProfile::default()
            }),
            scale_volume_ml: Some(210.0),
            estimated_volume_ml: Some(205.0),
            scale_h_air_mm: Some(50.5),
            end_correction_fit: None,
            course: Vec::new(),
        }
    }

    #[test]
    fn a_log_from_before_the_scale_and_stop_columns_is_migrated() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("old.db");
        {
            let conn = Connection::open(&path).unwrap();
            let old = SCHEMA.replace(
                ",\n    scale_h_air_mm REAL,\n    stop_cause TEXT,\n    course BLOB,\n    acked_by TEXT,\n    acked_ns INTEGER,\n    ack_note TEXT,\n    stop_sent_ns INTEGER",
                "",
            );
            assert!(!old.contains("scale_h_air_mm") && !old.contains("stop_cause"));
            conn.execute_batch(&old).unwrap();
        }
        let log = PourLog::open(&path).unwrap();
        log.record("lab/c1", &summary(1, PourState::Done), 20_000_000_000)
            .unwrap();
        let rows = log.query(None, 0, i64::MAX, 10).unwrap();
        assert_eq!(rows[0].scale_h_air_mm, Some(50.5));
        assert_eq!(rows[0].stop_cause.as_deref(), Some("overfill guard"));
    }

    #[test]
    fn pours_survive_a_restart_and_filter_by_cell_and_time() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pours.db");
        {
            let log = PourLog::open(&path).unwrap();
            log.record("lab/c1", &summary(1, PourState::Done), 20_000_000_000)
                .unwrap();
            log.record("lab/c2", &summary(1, PourState::Aborted), 21_000_000_000)
                .unwrap();
            log.record("lab/c1", &summary(2, PourState::Done), 40_000_000_000)
                .unwrap();
        }
        let log = PourLog::open(&path).unwrap();
        let all = log.query(None, 0, i64::MAX, 100).unwrap();
        assert_eq!(all.len(), 3);
        // The same pour again, as another worker's record of it: kept once.
        let (again, ended) =
            from_record(to_record(&summary(2, PourState::Done), 40_000_000_000)).unwrap();
        assert!(!log.record("lab/c1", &again, ended).unwrap());
        assert_eq!(log.query(None, 0, i64::MAX, 100).unwrap().len(), 3);
        let c1 = log.query(Some("lab/c1"), 0, 30_000_000_000, 100).unwrap();
        assert_eq!(c1.len(), 1);
        let row = &c1[0];
        assert_eq!((row.pour_id, row.outcome.as_str()), (1, "done"));
        assert_eq!(row.volume_error_ml, Some(-5.0));
        assert_eq!(row.h_air_error_mm, Some(1.0));
        assert_eq!(row.profile_error_mm, Some(1.5));
        assert!((row.duration_s - 19.0).abs() < 1e-9);
        let c2 = log.query(Some("lab/c2"), 0, i64::MAX, 100).unwrap();
        assert_eq!(c2[0].outcome, "aborted");
        assert_eq!(c2[0].stop_cause, None);
    }

    #[test]
    fn a_containers_calibration_survives_a_restart_folds_each_pour_once_and_resets() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pours.db");
        let heard = |pour_id, offset| PourSummary {
            end_correction_fit: Some((offset, 1.0)),
            course: Vec::new(),
            ..summary(pour_id, PourState::Done)
        };
        {
            let log = PourLog::open(&path).unwrap();
            log.record("lab/c1", &heard(1, 4.0), 20_000_000_000)
                .unwrap();
            log.record("lab/c2", &heard(1, 2.0), 21_000_000_000)
                .unwrap();
            // Another worker's record of the second pour: folded once.
            let (again, ended) = from_record(to_record(&heard(1, 2.0), 21_000_000_000)).unwrap();
            log.record("lab/c2", &again, ended).unwrap();
        }
        let log = PourLog::open(&path).unwrap();
        let c1 = log.calibration("c1").unwrap().unwrap();
        assert_eq!(c1.pours, 2);
        // 4 (widened by a pour's drift) and 2 mm, precision-weighted.
        assert!((2.85..2.95).contains(&c1.offset_mm), "{c1:?}");
        assert_eq!(log.calibrations().unwrap(), vec![c1]);
        assert!(log.reset_calibration("c1").unwrap());
        drop(log);
        let log = PourLog::open(&path).unwrap();
        assert_eq!(log.calibration("c1").unwrap(), None);
        assert!(!log.reset_calibration("c1").unwrap());
    }

    #[test]
    fn an_unwritable_path_is_a_clear_error() {
        let e = PourLog::open(Path::new("/nonexistent/dir/pours.db")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/dir/pours.db"), "{e}");
    }
}
