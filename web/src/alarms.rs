//! The site's alarms: every pour that faulted or was aborted, newest first,
//! with its acknowledgement (`GET /api/alarms`), and an operator's
//! acknowledgement of one (`POST /api/cells/{cell}/pours/{pour_id}/ack`),
//! stored with the pour in every service's log.
//!
//! The log is the truth (so every gateway shows the same acknowledgements);
//! a pour the log has not recorded yet comes from the cell's live status, so
//! a fault is listed the moment it happens.

use axum::Json;
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, Query, State};
use axum::http::HeaderMap;
use pour_proto::v1::{PourAck, PourState, PourStatus};
use pour_zenoh::now_ns;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use utoipa::{IntoParams, ToSchema};

use crate::api::{JsonBody, Shared, authorize, link_error};
use crate::auth::Role;
use crate::error::{ApiError, ErrorBody};
use crate::report::pour_path;

/// Most alarms listed.
pub const MAX_ALARMS: usize = 200;

/// One fault or abort.
#[derive(Debug, Clone, Serialize, ToSchema, PartialEq)]
pub struct Alarm {
    /// `site/cell`.
    pub cell: String,
    pub pour_id: u64,
    pub started_ns: i64,
    /// `fault` or `aborted`.
    pub outcome: String,
    pub reason: String,
    /// When it ended (the log's time), or when the gateway heard it.
    pub time_ns: i64,
    /// The pour log has it (so it can be acknowledged and has a report).
    pub logged: bool,
    pub acked_by: Option<String>,
    pub acked_ns: Option<i64>,
    pub ack_note: Option<String>,
}

fn is_alarm(outcome: &str) -> bool {
    matches!(outcome, "fault" | "aborted")
}

fn of_row(r: &Value) -> Option<Alarm> {
    let outcome = r.get("outcome")?.as_str()?;
    if !is_alarm(outcome) {
        return None;
    }
    let text = |k: &str| r.get(k).and_then(Value::as_str).map(str::to_owned);
    Some(Alarm {
        cell: text("cell")?,
        pour_id: r.get("pour_id")?.as_u64()?,
        started_ns: r.get("started_ns")?.as_i64()?,
        outcome: outcome.to_owned(),
        reason: text("fault_reason").unwrap_or_default(),
        time_ns: r.get("ended_ns")?.as_i64()?,
        logged: true,
        acked_by: text("acked_by"),
        acked_ns: r.get("acked_ns").and_then(Value::as_i64),
        ack_note: text("ack_note"),
    })
}

fn of_status(cell: String, s: &PourStatus) -> Option<Alarm> {
    let outcome = match PourState::try_from(s.state).ok()? {
        PourState::Fault => "fault",
        PourState::Aborted => "aborted",
        _ => return None,
    };
    Some(Alarm {
        cell,
        pour_id: s.pour_id,
        started_ns: s.pour_started_ns,
        outcome: outcome.into(),
        reason: s.fault_reason.clone(),
        time_ns: s.time_ns,
        logged: false,
        acked_by: None,
        acked_ns: None,
        ack_note: None,
    })
}

/// The alarms of the log's `rows` and of the cells' live statuses, each
/// pour once (the log's version first), newest first, at most `limit`.
pub fn merge<'a>(
    rows: &Value,
    live: impl IntoIterator<Item = (String, &'a PourStatus)>,
    limit: usize,
) -> Vec<Alarm> {
    let mut out: Vec<Alarm> = rows
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(of_row)
        .collect();
    for (cell, s) in live {
        let known = out
            .iter()
            .any(|a| a.cell == cell && a.pour_id == s.pour_id && a.started_ns == s.pour_started_ns);
        if !known && let Some(a) = of_status(cell, s) {
            out.push(a);
        }
    }
    out.sort_by_key(|a| std::cmp::Reverse(a.time_ns));
    out.truncate(limit);
    out
}

/// Which alarms to list.
#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
pub struct AlarmsQuery {
    /// Alarms of pours that ended within this many seconds (default 86400).
    pub window_s: Option<u32>,
}

#[utoipa::path(get, path = "/api/alarms", params(AlarmsQuery),
    responses((status = 200, body = [Alarm]), (status = 503, body = ErrorBody)))]
pub(crate) async fn list(
    State(s): State<Shared>,
    headers: HeaderMap,
    q: Result<Query<AlarmsQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<Vec<Alarm>>, ApiError> {
    authorize(&s, &headers, Role::Viewer)?;
    let Query(q) = q.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let window_ns = i64::from(q.window_s.unwrap_or(86_400)) * 1_000_000_000;
    let from = now_ns() - window_ns;
    let rows = s
        .link
        .pours(&format!("from_ns={from};limit=1000"), 1000)
        .await
        .map_err(link_error)?;
    let view = s.link.view.lock();
    let live = view.statuses().map(|(id, st)| (id.to_string(), st));
    Ok(Json(merge(&rows, live, MAX_ALARMS)))
}

/// An operator's acknowledgement.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AckBody {
    /// The pour's start, ns (its `started_ns`): with the id, the pour.
    pub started_ns: i64,
    /// What the operator noted (at most 500 characters).
    #[serde(default)]
    pub note: String,
}

#[utoipa::path(post, path = "/api/cells/{cell}/pours/{pour_id}/ack",
    params(("cell" = String, Path, description = "a cell id of the site", example = "c1"),
        ("pour_id" = u64, Path, description = "the pour's id", example = 1)),
    request_body = AckBody,
    responses((status = 200, description = "the pour's row with its acknowledgement"),
        (status = 404, body = ErrorBody), (status = 422, body = ErrorBody), (status = 503, body = ErrorBody)))]
pub(crate) async fn acknowledge(
    State(s): State<Shared>,
    headers: HeaderMap,
    path: Result<Path<(String, u64)>, PathRejection>,
    JsonBody(body): JsonBody<AckBody>,
) -> Result<Json<Value>, ApiError> {
    let Path((cell, pour_id)) = pour_path(path)?;
    let who = authorize(&s, &headers, Role::Operator)?;
    let id = pour_proto::keys::CellId::new(&s.link.site, &cell)
        .map_err(|e| ApiError::bad_request(format!("cell {cell:?}: {e}")))?;
    if body.note.chars().count() > 500 {
        return Err(ApiError::unprocessable(
            "the note is longer than 500 characters",
        ));
    }
    let ack = PourAck {
        pour_id,
        pour_started_ns: body.started_ns,
        by: who.clone(),
        note: body.note,
        time_ns: now_ns(),
    };
    tracing::info!(cell = %id, %who, pour_id, "acknowledge");
    let answers = s.link.acknowledge(&id, &ack).await.map_err(link_error)?;
    // Stored if any service stored it; otherwise the first service's reason.
    if let Some(row) = answers.iter().find(|a| a.get("acked_by").is_some()) {
        return Ok(Json(row.clone()));
    }
    let error = answers
        .iter()
        .find_map(|a| a.get("error").and_then(Value::as_str))
        .unwrap_or("no service stored it");
    if error.starts_with("no pour") {
        Err(ApiError::not_found(error.to_owned()))
    } else {
        Err(ApiError::unprocessable(error.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn status(pour_id: u64, state: PourState, t: i64) -> PourStatus {
        PourStatus {
            state: state as i32,
            pour_id,
            pour_started_ns: 10 * pour_id as i64,
            time_ns: t,
            fault_reason: "ft stalled".into(),
            ..PourStatus::default()
        }
    }

    #[test]
    fn the_log_and_the_live_statuses_list_each_fault_once_newest_first() {
        let rows = json!([
            {"cell": "lab/c1", "pour_id": 2, "started_ns": 20, "ended_ns": 500,
             "outcome": "fault", "fault_reason": "ft stalled", "acked_by": "ana", "acked_ns": 600},
            {"cell": "lab/c1", "pour_id": 1, "started_ns": 10, "ended_ns": 300, "outcome": "done"},
            {"cell": "lab/c2", "pour_id": 1, "started_ns": 10, "ended_ns": 400, "outcome": "aborted"},
        ]);
        let c1 = status(2, PourState::Fault, 490);
        let c3 = status(5, PourState::Fault, 700);
        let c4 = status(1, PourState::Pouring, 800);
        let live = [
            ("lab/c1".to_owned(), &c1),
            ("lab/c3".to_owned(), &c3),
            ("lab/c4".to_owned(), &c4),
        ];
        let a = merge(&rows, live, 10);
        let got: Vec<_> = a
            .iter()
            .map(|a| (a.cell.as_str(), a.pour_id, a.logged))
            .collect();
        assert_eq!(
            got,
            [
                ("lab/c3", 5, false),
                ("lab/c1", 2, true),
                ("lab/c2", 1, true)
            ]
        );
        assert_eq!(a[1].acked_by.as_deref(), Some("ana"));
        assert_eq!(merge(&rows, [], 1).len(), 1);
        assert!(merge(&json!({"error": "x"}), [], 5).is_empty());
    }
}
