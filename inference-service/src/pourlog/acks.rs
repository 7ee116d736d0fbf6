//! What the log keeps for a pour's report: its course, and an operator's
//! acknowledgement of its fault or abort, stored with the pour.

use prost::Message;
use rusqlite::{OptionalExtension, params};

use super::{LogError, PourLog, PourRow, ROW_COLUMNS, row_of};
use pour_proto::v1::{CoursePoint, PourAck};

/// One course point as the pour's row carries it: [t_s, estimate, sigma,
/// raw, scale air column or null].
pub type CourseRow = (f32, f32, f32, f32, Option<f32>);

/// Longest note an operator may store with an acknowledgement, characters.
pub const MAX_NOTE_CHARS: usize = 500;

/// Why an acknowledgement was not stored.
#[derive(Debug, thiserror::Error)]
pub enum AckError {
    #[error("no pour {pour_id} of {cell} started at {started_ns} in this log")]
    NoSuchPour {
        cell: String,
        pour_id: u64,
        started_ns: i64,
    },
    #[error("pour {0} ended {1}: only faults and aborts are acknowledged")]
    NothingToAcknowledge(u64, String),
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Log(#[from] LogError),
}

/// The course as stored: its points, each length-delimited.
pub(super) fn encode_course(points: &[CoursePoint]) -> Option<Vec<u8>> {
    if points.is_empty() {
        return None;
    }
    let mut buf = Vec::with_capacity(points.len() * 24);
    for p in points {
        // Writing into a Vec cannot run out of room.
        let _ = p.encode_length_delimited(&mut buf);
    }
    Some(buf)
}

/// The stored course back; a damaged tail is dropped, not an error.
pub(super) fn decode_course(mut bytes: &[u8]) -> Vec<CourseRow> {
    let mut out = Vec::new();
    while !bytes.is_empty() {
        let Ok(p) = CoursePoint::decode_length_delimited(&mut bytes) else {
            break;
        };
        out.push((p.t_s, p.h_air_mm, p.sigma_mm, p.raw_mm, p.scale_h_air_mm));
    }
    out
}

impl PourLog {
    /// Pour `pour_id` of `cell` with its course: the one that started at
    /// `started_ns` (to the microsecond: a client that reads JSON numbers
    /// as doubles loses the last digits of a time in ns), or the newest of
    /// that id when `None`.
    pub fn pour(
        &self,
        cell: &str,
        pour_id: u64,
        started_ns: Option<i64>,
    ) -> Result<Option<PourRow>, LogError> {
        let row = self
            .conn
            .query_row(
                &format!(
                    "SELECT {ROW_COLUMNS}, course FROM pours
                     WHERE cell = ?1 AND pour_id = ?2
                       AND (?3 IS NULL OR abs(started_ns - ?3) <= 1000)
                     ORDER BY ended_ns DESC LIMIT 1"
                ),
                params![cell, pour_id as i64, started_ns],
                row_of,
            )
            .optional()?;
        Ok(row.map(|mut r| {
            r.course.get_or_insert_with(Vec::new);
            r
        }))
    }

    /// Stores `ack` with the pour it names; the first acknowledgement is
    /// kept (a second, from another operator or a retry, changes nothing).
    /// Returns the pour's row as it now is.
    pub fn acknowledge(&self, cell: &str, ack: &PourAck) -> Result<PourRow, AckError> {
        validate(ack)?;
        let missing = || AckError::NoSuchPour {
            cell: cell.to_owned(),
            pour_id: ack.pour_id,
            started_ns: ack.pour_started_ns,
        };
        let row = self
            .pour(cell, ack.pour_id, Some(ack.pour_started_ns))?
            .ok_or_else(missing)?;
        if !matches!(row.outcome.as_str(), "fault" | "aborted") {
            return Err(AckError::NothingToAcknowledge(row.pour_id, row.outcome));
        }
        self.conn
            .execute(
                "UPDATE pours SET acked_by = ?4, acked_ns = ?5, ack_note = ?6
                 WHERE cell = ?1 AND pour_id = ?2 AND started_ns = ?3 AND acked_by IS NULL",
                params![
                    cell,
                    ack.pour_id as i64,
                    row.started_ns,
                    ack.by,
                    ack.time_ns,
                    ack.note
                ],
            )
            .map_err(LogError::from)?;
        self.pour(cell, ack.pour_id, Some(row.started_ns))?
            .ok_or_else(missing)
    }
}

fn validate(ack: &PourAck) -> Result<(), AckError> {
    if ack.by.is_empty() || ack.by.len() > 64 || ack.by.chars().any(char::is_control) {
        return Err(AckError::Invalid(
            "`by` must name the operator in 1 to 64 printable characters".into(),
        ));
    }
    if ack.note.chars().count() > MAX_NOTE_CHARS {
        return Err(AckError::Invalid(format!(
            "the note is longer than {MAX_NOTE_CHARS} characters"
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::PourSummary;
    use pour_proto::v1::{PourState, PourStatus};

    fn ended(pour_id: u64, state: PourState, course: Vec<CoursePoint>) -> PourSummary {
        PourSummary {
            status: PourStatus {
                state: state as i32,
                pour_id,
                pour_started_ns: 1_000,
                ..PourStatus::default()
            },
            profile: None,
            scale_volume_ml: None,
            estimated_volume_ml: None,
            scale_h_air_mm: None,
            end_correction_fit: None,
            course,
        }
    }

    fn ack(pour_id: u64, by: &str) -> PourAck {
        PourAck {
            pour_id,
            pour_started_ns: 1_000,
            by: by.into(),
            note: "spill wiped".into(),
            time_ns: 9_000,
        }
    }

    #[test]
    fn a_pours_course_comes_back_with_it_and_not_in_the_listing() {
        let log = PourLog::in_memory().unwrap();
        let course = vec![
            CoursePoint {
                t_s: 0.2,
                h_air_mm: 90.0,
                sigma_mm: 0.0,
                raw_mm: 88.0,
                scale_h_air_mm: None,
            },
            CoursePoint {
                t_s: 0.4,
                h_air_mm: 85.0,
                sigma_mm: 2.5,
                raw_mm: 84.0,
                scale_h_air_mm: Some(86.0),
            },
        ];
        log.record("lab/c1", &ended(3, PourState::Done, course), 5_000)
            .unwrap();
        let row = log.pour("lab/c1", 3, None).unwrap().unwrap();
        assert_eq!(
            row.course.unwrap(),
            [
                (0.2, 90.0, 0.0, 88.0, None),
                (0.4, 85.0, 2.5, 84.0, Some(86.0))
            ]
        );
        assert!(log.query(None, 0, i64::MAX, 5).unwrap()[0].course.is_none());
        assert!(log.pour("lab/c1", 4, None).unwrap().is_none());
        assert!(log.pour("lab/c2", 3, None).unwrap().is_none());
    }

    #[test]
    fn a_fault_is_acknowledged_once_and_a_done_pour_not_at_all() {
        let log = PourLog::in_memory().unwrap();
        log.record("lab/c1", &ended(1, PourState::Fault, Vec::new()), 5_000)
            .unwrap();
        log.record("lab/c1", &ended(2, PourState::Done, Vec::new()), 6_000)
            .unwrap();
        let row = log.acknowledge("lab/c1", &ack(1, "ana")).unwrap();
        assert_eq!(row.acked_by.as_deref(), Some("ana"));
        assert_eq!(row.acked_ns, Some(9_000));
        assert_eq!(row.ack_note.as_deref(), Some("spill wiped"));
        // A later one keeps the first; a start read as a double finds it.
        let mut rounded = ack(1, "bob");
        rounded.pour_started_ns += 300;
        let again = log.acknowledge("lab/c1", &rounded).unwrap();
        assert_eq!(again.acked_by.as_deref(), Some("ana"));
        assert!(matches!(
            log.acknowledge("lab/c1", &ack(2, "ana")),
            Err(AckError::NothingToAcknowledge(2, _))
        ));
        assert!(matches!(
            log.acknowledge("lab/c1", &ack(7, "ana")),
            Err(AckError::NoSuchPour { .. })
        ));
        let long = PourAck {
            note: "x".repeat(MAX_NOTE_CHARS + 1),
            ..ack(1, "ana")
        };
        assert!(matches!(
            log.acknowledge("lab/c1", &long),
            Err(AckError::Invalid(_))
        ));
        assert!(matches!(
            log.acknowledge("lab/c1", &ack(1, "")),
            Err(AckError::Invalid(_))
        ));
    }

    #[test]
    fn a_damaged_course_loses_its_tail_only() {
        let p = CoursePoint {
            t_s: 1.0,
            ..CoursePoint::default()
        };
        let mut b = encode_course(&[p, p]).unwrap();
        b.truncate(b.len() - 2);
        assert_eq!(decode_course(&b).len(), 1);
        assert!(encode_course(&[]).is_none());
    }
}
