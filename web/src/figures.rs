//! The site's figures over a window an operator chooses
//! (`GET /api/site/figures?window_s=..`): pours, how many the scale puts
//! within 5 mm, mean |error|, faults, pours per hour. Computed from the
//! pour log's rows; sans-IO apart from the handler.

use axum::Json;
use axum::extract::{Query, State};
use axum::http::HeaderMap;
use pour_zenoh::now_ns;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use utoipa::{IntoParams, ToSchema};

use crate::api::{Shared, authorize, link_error};
use crate::auth::Role;
use crate::error::{ApiError, ErrorBody};

/// A pour is on target when the scale puts its final air column this close.
pub const WITHIN_MM: f64 = 5.0;
/// Rows read for one answer (the log's most per query).
const MAX_ROWS: usize = 1000;

/// The figures of one window.
#[derive(Debug, Clone, Serialize, ToSchema, PartialEq, Default)]
pub struct Figures {
    pub window_s: u32,
    /// Pours that ended in the window (at most 1000 are read: see `capped`).
    pub pours: usize,
    pub done: usize,
    pub faults: usize,
    pub aborted: usize,
    /// Pours the scale could judge (a scale and a known shape).
    pub judged: usize,
    /// Share of the judged pours within 5 mm of the scale's air column.
    pub within_5mm: Option<f64>,
    /// Mean |final estimate - scale's air column| of the judged pours, mm.
    pub mean_abs_error_mm: Option<f64>,
    pub pours_per_hour: f64,
    /// More pours ended in the window than were read.
    pub capped: bool,
}

/// The figures of `rows` (pour-log rows) over a window of `window_s`.
pub fn figures(rows: &Value, window_s: u32) -> Figures {
    let rows: Vec<&Value> = rows.as_array().into_iter().flatten().collect();
    let outcome = |o: &str| {
        rows.iter()
            .filter(|r| r.get("outcome").and_then(Value::as_str) == Some(o))
            .count()
    };
    let errors: Vec<f64> = rows
        .iter()
        .filter(|r| r.get("outcome").and_then(Value::as_str) == Some("done"))
        .filter_map(|r| r.get("h_air_error_mm")?.as_f64())
        .filter(|e| e.is_finite())
        .map(f64::abs)
        .collect();
    let judged = errors.len();
    let share = |n: usize| (judged > 0).then(|| n as f64 / judged as f64);
    Figures {
        window_s,
        pours: rows.len(),
        done: outcome("done"),
        faults: outcome("fault"),
        aborted: outcome("aborted"),
        judged,
        within_5mm: share(errors.iter().filter(|e| **e <= WITHIN_MM).count()),
        mean_abs_error_mm: (judged > 0).then(|| errors.iter().sum::<f64>() / judged as f64),
        pours_per_hour: rows.len() as f64 * 3600.0 / f64::from(window_s.max(1)),
        capped: rows.len() >= MAX_ROWS,
    }
}

/// The window.
#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
pub struct FiguresQuery {
    /// Seconds back from now (60 to 30 days; default 3600).
    pub window_s: Option<u32>,
}

#[utoipa::path(get, path = "/api/site/figures", params(FiguresQuery),
    responses((status = 200, body = Figures), (status = 400, body = ErrorBody), (status = 503, body = ErrorBody)))]
pub(crate) async fn site_figures(
    State(s): State<Shared>,
    headers: HeaderMap,
    q: Result<Query<FiguresQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<Figures>, ApiError> {
    authorize(&s, &headers, Role::Viewer)?;
    let Query(q) = q.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let window_s = q.window_s.unwrap_or(3600);
    if !(60..=30 * 86_400).contains(&window_s) {
        return Err(ApiError::bad_request(
            "window_s: from 60 s to 30 days (2592000 s)",
        ));
    }
    let from = now_ns() - i64::from(window_s) * 1_000_000_000;
    let rows = s
        .link
        .pours(&format!("from_ns={from};limit={MAX_ROWS}"), MAX_ROWS)
        .await
        .map_err(link_error)?;
    Ok(Json(figures(&rows, window_s)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn figures_count_outcomes_and_judge_done_pours_by_the_scale() {
        let rows = json!([
            {"outcome": "done", "h_air_error_mm": 2.0},
            {"outcome": "done", "h_air_error_mm": -7.0},
            {"outcome": "done", "h_air_error_mm": null},
            {"outcome": "fault", "h_air_error_mm": 40.0},
            {"outcome": "aborted"},
        ]);
        let f = figures(&rows, 1800);
        assert_eq!(
            (f.pours, f.done, f.faults, f.aborted, f.judged),
            (5, 3, 1, 1, 2)
        );
        assert_eq!(f.within_5mm, Some(0.5));
        assert_eq!(f.mean_abs_error_mm, Some(4.5));
        assert_eq!(f.pours_per_hour, 10.0);
        assert!(!f.capped);
        let none = figures(&json!([]), 3600);
        assert_eq!((none.within_5mm, none.mean_abs_error_mm), (None, None));
    }
}
