//! A container's end correction as the site's inference services learnt it
//! (`GET`), and an operator's reset of it (`DELETE`), at
//! `/api/containers/{id}/calibration`.

use axum::Json;
use axum::extract::{Path, State};
use axum::http::HeaderMap;
use pour_features::resonance::physics::OPEN_RIM_BETA;
use serde::Serialize;
use utoipa::ToSchema;

use crate::api::{Shared, authorize, link_error};
use crate::auth::Role;
use crate::error::ApiError;
use crate::view::EndCorrectionView;

/// A container's calibration; `calibration` is absent until a pour of it
/// has heard its resonance, and after a reset.
#[derive(Debug, Serialize, ToSchema, PartialEq)]
pub struct CalibrationBody {
    pub container_id: String,
    pub calibration: Option<EndCorrectionView>,
}

/// The outcome of a reset: whether any service had something to forget.
#[derive(Debug, Serialize, ToSchema, PartialEq)]
pub struct ResetBody {
    pub container_id: String,
    pub reset: bool,
}

/// A container id from the path: what a `ContainerSpec` may carry, and
/// nothing that could reach into a Zenoh selector's parameters.
fn container_id(id: &str) -> Result<&str, ApiError> {
    let ok = !id.is_empty()
        && id.len() <= 64
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if ok {
        Ok(id)
    } else {
        Err(ApiError::bad_request(format!(
            "container id {id:?}: 1-64 letters, digits, '-', '_' or '.'"
        )))
    }
}

/// The catalogue's rim radius of `id`, mm, for the end correction in radii.
fn rim_radius_mm(id: &str) -> Option<f32> {
    crate::catalogue::spec(id)?
        .profile
        .last()
        .map(|p| p.radius_mm)
}

/// The most-learnt calibration among the services' answers.
fn best(id: &str, answers: Vec<serde_json::Value>) -> Option<EndCorrectionView> {
    let rows = answers
        .into_iter()
        .filter_map(|a| a.as_array().cloned())
        .flatten();
    let row = rows
        .filter(|r| r["container_id"] == id)
        .max_by_key(|r| r["pours"].as_u64().unwrap_or(0))?;
    let offset_mm = row["offset_mm"].as_f64()? as f32;
    Some(EndCorrectionView {
        container_id: id.to_owned(),
        beta: rim_radius_mm(id).map_or(0.0, |r| OPEN_RIM_BETA as f32 + offset_mm / r.max(1.0)),
        offset_mm,
        std_mm: row["std_mm"].as_f64()? as f32,
        pours: row["pours"].as_u64()? as u32,
    })
}

#[utoipa::path(get, path = "/api/containers/{id}/calibration", params(("id" = String, Path, description = "a container id", example = "c1")),
    responses((status = 200, body = CalibrationBody), (status = 400, body = crate::error::ErrorBody),
        (status = 401, body = crate::error::ErrorBody), (status = 503, body = crate::error::ErrorBody)))]
pub(crate) async fn get_calibration(
    State(s): State<Shared>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Result<Json<CalibrationBody>, ApiError> {
    authorize(&s, &headers, Role::Viewer)?;
    let id = container_id(&id)?;
    let answers = s
        .link
        .calibrations(Some(id), false)
        .await
        .map_err(link_error)?;
    Ok(Json(CalibrationBody {
        container_id: id.to_owned(),
        calibration: best(id, answers),
    }))
}

#[utoipa::path(delete, path = "/api/containers/{id}/calibration", params(("id" = String, Path, description = "a container id", example = "c1")),
    responses((status = 200, body = ResetBody), (status = 400, body = crate::error::ErrorBody),
        (status = 401, body = crate::error::ErrorBody), (status = 403, body = crate::error::ErrorBody),
        (status = 503, body = crate::error::ErrorBody)))]
pub(crate) async fn reset_calibration(
    State(s): State<Shared>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Result<Json<ResetBody>, ApiError> {
    let who = authorize(&s, &headers, Role::Operator)?;
    let id = container_id(&id)?;
    tracing::info!(container = %id, %who, "reset end correction");
    let answers = s
        .link
        .calibrations(Some(id), true)
        .await
        .map_err(link_error)?;
    if let Some(e) = answers.iter().find_map(|a| a["error"].as_str()) {
        return Err(ApiError::bad_request(e.to_owned()));
    }
    Ok(Json(ResetBody {
        container_id: id.to_owned(),
        reset: answers.iter().any(|a| a["reset"] == true),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_that_could_reach_a_selector_are_refused() {
        assert!(container_id("c3").is_ok());
        assert!(container_id("my-mug_2.v1").is_ok());
        for bad in ["", "c1;reset=true", "a/b", "c*", &"x".repeat(65)] {
            assert!(container_id(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_most_learnt_answer_wins_and_reads_in_rim_radii() {
        let answers = vec![
            serde_json::json!([{"container_id": "c1", "offset_mm": 1.0, "std_mm": 0.9, "pours": 2}]),
            serde_json::json!([{"container_id": "c1", "offset_mm": 2.0, "std_mm": 0.7, "pours": 5}]),
            serde_json::json!({"error": "pour log unavailable"}),
        ];
        let b = best("c1", answers).unwrap();
        assert_eq!((b.pours, b.offset_mm), (5, 2.0));
        let r = rim_radius_mm("c1").unwrap();
        assert!((b.beta - (OPEN_RIM_BETA as f32 + 2.0 / r)).abs() < 1e-6);
        assert_eq!(best("c1", vec![serde_json::json!([])]), None);
    }
}
