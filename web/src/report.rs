//! A finished pour's report: its row of the pour log with its course, the
//! container's known profile beside the one the pour reconstructed, and its
//! errors (`GET /api/cells/{cell}/pours/{pour_id}`), and its course as CSV
//! (`.../course.csv`). The page is `report.html?cell=..&pour=..`.

use axum::Json;
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::{Value, json};
use utoipa::IntoParams;

use crate::api::{Shared, authorize, link_error};
use crate::auth::Role;
use crate::error::{ApiError, ErrorBody};

/// Which pour of that id (ids start again when a cell's service is new).
#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
pub struct PourSelector {
    /// The pour's start, ns; the newest pour of the id when absent.
    pub started_ns: Option<i64>,
}

/// The cell and pour id of a pour's path; a pour id that is not a number
/// is a JSON 400 like every other refusal.
pub(crate) fn pour_path(
    path: Result<Path<(String, u64)>, PathRejection>,
) -> Result<Path<(String, u64)>, ApiError> {
    path.map_err(|e| ApiError::bad_request(format!("the path: {}", e.body_text())))
}

/// Points of the reconstructed profile drawn over its valid range.
const PROFILE_STEPS: usize = 40;

/// `r(h) = sum c_i h^i` over `[from, to]`, as (height, radius) points.
fn reconstructed(coefficients: &[f64], from: f64, to: f64) -> Vec<[f64; 2]> {
    if coefficients.is_empty() || !from.is_finite() || !to.is_finite() || to <= from {
        return Vec::new();
    }
    (0..=PROFILE_STEPS)
        .map(|i| {
            let h = from + (to - from) * i as f64 / PROFILE_STEPS as f64;
            let r = coefficients.iter().rev().fold(0.0, |acc, c| acc * h + c);
            [h, r]
        })
        .collect()
}

/// The report of one pour-log row (with its course).
pub fn report(row: Value) -> Value {
    let known: Vec<[f32; 2]> = row
        .get("container_id")
        .and_then(Value::as_str)
        .and_then(crate::catalogue::spec)
        .map(|s| {
            s.profile
                .iter()
                .map(|p| [p.height_mm, p.radius_mm])
                .collect()
        })
        .unwrap_or_default();
    let coefficients: Vec<f64> = row
        .get("profile_coefficients")
        .and_then(Value::as_array)
        .map(|c| c.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default();
    let range = row.get("profile_valid_mm").and_then(Value::as_array);
    let bound = |i: usize| range.and_then(|r| r.get(i)?.as_f64());
    let fit = match (bound(0), bound(1)) {
        (Some(a), Some(b)) => reconstructed(&coefficients, a, b),
        _ => Vec::new(),
    };
    json!({
        "pour": row,
        "known_profile": known,
        "reconstructed_profile": fit,
    })
}

/// The course as CSV, one row a point.
pub fn course_csv(row: &Value) -> String {
    let mut out = String::from("t_s,h_air_mm,sigma_mm,raw_mm,scale_h_air_mm,target_h_air_mm\n");
    let target = row
        .get("target_h_air_mm")
        .and_then(Value::as_f64)
        .map(|t| format!("{t:.1}"))
        .unwrap_or_default();
    let points = row.get("course").and_then(Value::as_array);
    for p in points.into_iter().flatten() {
        let Some(p) = p.as_array() else { continue };
        let cell = |i: usize, digits: usize| {
            p.get(i)
                .and_then(Value::as_f64)
                .map(|v| format!("{v:.digits$}"))
                .unwrap_or_default()
        };
        out.push_str(&format!(
            "{},{},{},{},{},{target}\n",
            cell(0, 3),
            cell(1, 2),
            cell(2, 2),
            cell(3, 2),
            cell(4, 2)
        ));
    }
    out
}

async fn one_pour(
    s: &Shared,
    headers: &HeaderMap,
    cell: &str,
    pour_id: u64,
    q: Result<Query<PourSelector>, axum::extract::rejection::QueryRejection>,
) -> Result<Value, ApiError> {
    authorize(s, headers, Role::Viewer)?;
    let Query(q) = q.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let id = pour_proto::keys::CellId::new(&s.link.site, cell)
        .map_err(|e| ApiError::bad_request(format!("cell {cell:?}: {e}")))?;
    let mut params = format!("cell={id};pour_id={pour_id}");
    if let Some(t) = q.started_ns {
        params.push_str(&format!(";started_ns={t}"));
    }
    let rows = s.link.pours(&params, 1).await.map_err(link_error)?;
    if let Some(e) = rows.get("error").and_then(Value::as_str) {
        return Err(ApiError::bad_request(e.to_owned()));
    }
    rows.as_array()
        .and_then(|r| r.first().cloned())
        .ok_or_else(|| ApiError::not_found(format!("no pour {pour_id} of {cell:?} in the log")))
}

#[utoipa::path(get, path = "/api/cells/{cell}/pours/{pour_id}",
    params(("cell" = String, Path, description = "a cell id of the site", example = "c1"),
        ("pour_id" = u64, Path, description = "the pour's id", example = 1), PourSelector),
    responses((status = 200, description = "the pour's report: `pour` (its row, with `course` as [t_s, estimate, sigma, raw, scale air column], mm), `known_profile` and `reconstructed_profile` as [height, radius] mm"),
        (status = 404, body = ErrorBody), (status = 503, body = ErrorBody)))]
pub(crate) async fn get_report(
    State(s): State<Shared>,
    headers: HeaderMap,
    path: Result<Path<(String, u64)>, PathRejection>,
    q: Result<Query<PourSelector>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<Value>, ApiError> {
    let Path((cell, pour_id)) = pour_path(path)?;
    let row = one_pour(&s, &headers, &cell, pour_id, q).await?;
    Ok(Json(report(row)))
}

#[utoipa::path(get, path = "/api/cells/{cell}/pours/{pour_id}/course.csv",
    params(("cell" = String, Path, description = "a cell id of the site", example = "c1"),
        ("pour_id" = u64, Path, description = "the pour's id", example = 1), PourSelector),
    responses((status = 200, description = "the pour's course, CSV: t_s, h_air_mm, sigma_mm, raw_mm, scale_h_air_mm, target_h_air_mm", content_type = "text/csv"),
        (status = 404, body = ErrorBody), (status = 503, body = ErrorBody)))]
pub(crate) async fn get_course_csv(
    State(s): State<Shared>,
    headers: HeaderMap,
    path: Result<Path<(String, u64)>, PathRejection>,
    q: Result<Query<PourSelector>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    let Path((cell, pour_id)) = pour_path(path)?;
    let row = one_pour(&s, &headers, &cell, pour_id, q).await?;
    let name = format!("attachment; filename=\"{cell}-pour-{pour_id}.csv\"");
    let mut resp = course_csv(&row).into_response();
    let h = resp.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/csv; charset=utf-8"),
    );
    if let Ok(v) = HeaderValue::from_str(&name) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    Ok(resp)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_report_draws_the_fit_over_its_range_beside_the_known_profile() {
        let row = json!({
            "container_id": "c1", "target_h_air_mm": 40.0,
            "profile_coefficients": [30.0, 0.5], "profile_valid_mm": [10.0, 50.0],
            "course": [[0.2, 90.0, 0.0, 88.0, null], [0.4, 85.5, 2.25, 84.0, 86.0]],
        });
        let r = report(row.clone());
        let fit = r["reconstructed_profile"].as_array().unwrap();
        assert_eq!(fit.len(), PROFILE_STEPS + 1);
        assert_eq!(fit[0], json!([10.0, 35.0]));
        assert_eq!(fit[PROFILE_STEPS], json!([50.0, 55.0]));
        assert!(!r["known_profile"].as_array().unwrap().is_empty());
        let csv = course_csv(&row);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 3);
        assert_eq!(lines[1], "0.200,90.00,0.00,88.00,,40.0");
        assert_eq!(lines[2], "0.400,85.50,2.25,84.00,86.00,40.0");
        assert!(
            report(json!({}))["reconstructed_profile"]
                .as_array()
                .unwrap()
                .is_empty()
        );
    }
}
