//! The HTTP API: routes, handlers and the layers around them (tracing,
//! timeouts, body limit, CORS, compression and caching of the UI). Handlers
//! validate everything before anything reaches Zenoh.

use std::sync::Arc;
use std::time::Duration;

use axum::extract::{FromRequest, Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::response::IntoResponse;
use axum::routing::{get, post, put};
use axum::{Json, Router};
use pour_proto::keys::CellId;
use pour_proto::v1::{CommandKind, PourCommand, Target, TargetReply, TargetRequest, target};
use serde::{Deserialize, Serialize};
use tower_http::compression::CompressionLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::services::ServeDir;
use tower_http::set_header::SetResponseHeaderLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;
use utoipa::{IntoParams, OpenApi, ToSchema};

use crate::auth::{Auth, Denied, RateLimiter, Role};
use crate::catalogue::{ContainerView, catalogue};
use crate::error::{ApiError, ErrorBody};
use crate::guard::{self, Guards};
use crate::link::{Link, LinkError};
use crate::openapi::LayerRefusals;
use crate::view::{CellDetail, CellSummary};
use crate::{alarms, calibration, figures, metrics, report, session, sse};
use axum::middleware::from_fn_with_state;
use pour_zenoh::now_ns;

/// Largest accepted request body.
pub const BODY_LIMIT: usize = 16 * 1024;

/// Everything a handler needs.
#[derive(Debug)]
pub struct AppState {
    pub link: Link,
    pub auth: Auth,
    pub limiter: RateLimiter,
}

pub type Shared = Arc<AppState>;

/// Settings of the HTTP side.
#[derive(Debug, Clone)]
pub struct HttpConfig {
    /// Origins allowed by CORS (none: same origin only); mutating calls
    /// from a page of any other origin are refused.
    pub cors_origins: Vec<String>,
    /// Directory of the dashboard's static files.
    pub ui_dir: Option<std::path::PathBuf>,
    /// Live event streams served at once (503 beyond).
    pub max_streams: usize,
}

impl Default for HttpConfig {
    fn default() -> Self {
        Self {
            cors_origins: Vec::new(),
            ui_dir: None,
            max_streams: 256,
        }
    }
}

/// JSON body extractor whose rejections are JSON errors.
#[derive(Debug)]
pub struct JsonBody<T>(pub T);

impl<S, T> FromRequest<S> for JsonBody<T>
where
    S: Send + Sync,
    T: serde::de::DeserializeOwned,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let Json(v) = Json::<T>::from_request(req, state).await?;
        Ok(Self(v))
    }
}

pub(crate) fn authorize(
    state: &AppState,
    headers: &HeaderMap,
    role: Role,
) -> Result<String, ApiError> {
    let caller = authenticate(state, headers, role)?;
    if role == Role::Operator && !state.limiter.allow(&caller, now_ns()) {
        return Err(ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            "too many requests; slow down",
        ));
    }
    Ok(caller)
}

/// The caller's name if their token carries `role`; no rate limit (an
/// operator's stop and abort are never limited).
fn authenticate(state: &AppState, headers: &HeaderMap, role: Role) -> Result<String, ApiError> {
    let caller = state
        .auth
        .check_headers(headers, role, now_ns())
        .map_err(|d| match d {
            Denied::Unauthenticated => ApiError::new(
                StatusCode::UNAUTHORIZED,
                "a valid bearer token is required (Authorization: Bearer TOKEN)",
            ),
            Denied::Forbidden => {
                ApiError::new(StatusCode::FORBIDDEN, "this needs the operator role")
            }
        })?;
    Ok(caller.name)
}

/// A cell id from the path: validated (no wildcards, no `/`), and known.
fn known_cell(state: &AppState, cell: &str) -> Result<CellId, ApiError> {
    let id = CellId::new(&state.link.site, cell)
        .map_err(|e| ApiError::bad_request(format!("cell {cell:?}: {e}")))?;
    let known = state.link.view.lock().contains(&id);
    if known {
        Ok(id)
    } else {
        Err(ApiError::not_found(format!(
            "no cell {cell:?} in site {:?}",
            state.link.site
        )))
    }
}

pub(crate) fn link_error(e: LinkError) -> ApiError {
    match e {
        LinkError::NoAnswer(_) | LinkError::Zenoh(_) => ApiError::unavailable(e.to_string()),
        LinkError::Decode(d) => ApiError::unavailable(format!("bad answer: {d}")),
    }
}

/// The outcome of a target or command.
#[derive(Debug, Serialize, ToSchema)]
pub struct Accepted {
    pub accepted: bool,
    pub target_h_air_mm: f32,
    pub state: String,
}

fn reply(r: TargetReply) -> Result<Json<Accepted>, ApiError> {
    if !r.accepted {
        return Err(ApiError::unprocessable(r.error));
    }
    let state = pour_proto::v1::PourState::try_from(r.state)
        .map(|s| format!("{s:?}"))
        .unwrap_or_default();
    Ok(Json(Accepted {
        accepted: true,
        target_h_air_mm: r.target_h_air_mm,
        state,
    }))
}

/// A target: exactly one of `h_air_mm` (air column) and `volume_ml`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TargetBody {
    pub h_air_mm: Option<f32>,
    pub volume_ml: Option<f32>,
    /// Start pouring once the target is accepted.
    #[serde(default)]
    pub start: bool,
}

impl TargetBody {
    fn to_request(&self) -> Result<TargetRequest, ApiError> {
        let value = match (self.h_air_mm, self.volume_ml) {
            (Some(h), None) => target::Value::HAirMm(h),
            (None, Some(v)) => target::Value::VolumeMl(v),
            _ => {
                return Err(ApiError::unprocessable(
                    "give exactly one of h_air_mm and volume_ml",
                ));
            }
        };
        let x = match value {
            target::Value::HAirMm(x) | target::Value::VolumeMl(x) => x,
        };
        if !x.is_finite() || x <= 0.0 {
            return Err(ApiError::unprocessable(
                "the target must be a positive number",
            ));
        }
        Ok(TargetRequest {
            target: Some(Target { value: Some(value) }),
            start: self.start,
        })
    }
}

#[utoipa::path(get, path = "/api/cells", responses((status = 200, body = [CellSummary])))]
async fn list_cells(
    State(s): State<Shared>,
    headers: HeaderMap,
) -> Result<Json<Vec<CellSummary>>, ApiError> {
    authorize(&s, &headers, Role::Viewer)?;
    let list = s.link.view.lock().list(now_ns());
    Ok(Json(list))
}

#[utoipa::path(get, path = "/api/cells/{cell}", params(("cell" = String, Path, description = "a cell id of the site", example = "c1")),
    responses((status = 200, body = CellDetail), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
async fn cell_detail(
    State(s): State<Shared>,
    headers: HeaderMap,
    Path(cell): Path<String>,
) -> Result<Json<CellDetail>, ApiError> {
    authorize(&s, &headers, Role::Viewer)?;
    let id = known_cell(&s, &cell)?;
    s.link
        .view
        .lock()
        .detail(&id, now_ns())
        .map(Json)
        .ok_or_else(|| ApiError::not_found(format!("no cell {cell:?}")))
}

#[utoipa::path(put, path = "/api/cells/{cell}/target", params(("cell" = String, Path, description = "a cell id of the site", example = "c1")), request_body = TargetBody,
    responses((status = 200, body = Accepted), (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody), (status = 404, body = ErrorBody), (status = 422, body = ErrorBody),
        (status = 429, body = ErrorBody), (status = 503, body = ErrorBody)))]
async fn set_target(
    State(s): State<Shared>,
    headers: HeaderMap,
    Path(cell): Path<String>,
    JsonBody(body): JsonBody<TargetBody>,
) -> Result<Json<Accepted>, ApiError> {
    let who = authorize(&s, &headers, Role::Operator)?;
    let id = known_cell(&s, &cell)?;
    let req = body.to_request()?;
    tracing::info!(cell = %id, %who, ?req, "set target");
    reply(s.link.set_target(&id, &req).await.map_err(link_error)?)
}

/// The container now in the cell, by catalogue id.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ContainerBody {
    /// A catalogue id, e.g. "c3" (see /api/containers).
    pub container: String,
}

#[utoipa::path(put, path = "/api/cells/{cell}/container", params(("cell" = String, Path, description = "a cell id of the site", example = "c1")), request_body = ContainerBody,
    responses((status = 200, body = Accepted), (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody), (status = 404, body = ErrorBody), (status = 422, body = ErrorBody),
        (status = 429, body = ErrorBody), (status = 503, body = ErrorBody)))]
async fn choose_container(
    State(s): State<Shared>,
    headers: HeaderMap,
    Path(cell): Path<String>,
    JsonBody(body): JsonBody<ContainerBody>,
) -> Result<Json<Accepted>, ApiError> {
    let who = authorize(&s, &headers, Role::Operator)?;
    let id = known_cell(&s, &cell)?;
    let spec = crate::catalogue::spec(&body.container).ok_or_else(|| {
        ApiError::unprocessable(format!(
            "no container {:?} in the catalogue; see /api/containers",
            body.container
        ))
    })?;
    tracing::info!(cell = %id, %who, container = %spec.id, "choose container");
    reply(
        s.link
            .choose_container(&id, &spec)
            .await
            .map_err(link_error)?,
    )
}

#[utoipa::path(post, path = "/api/cells/{cell}/{action}",
    params(("cell" = String, Path, description = "a cell id of the site", example = "c1"), ("action" = String, Path, description = "start, stop or abort", example = "stop")),
    responses((status = 200, body = Accepted), (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody), (status = 404, body = ErrorBody), (status = 422, body = ErrorBody),
        (status = 429, body = ErrorBody), (status = 503, body = ErrorBody)))]
async fn command(
    State(s): State<Shared>,
    headers: HeaderMap,
    Path((cell, action)): Path<(String, String)>,
) -> Result<Json<Accepted>, ApiError> {
    let kind = match action.as_str() {
        "start" => CommandKind::Start,
        "stop" => CommandKind::Stop,
        "abort" => CommandKind::Abort,
        other => {
            return Err(ApiError::not_found(format!(
                "no action {other:?}; use start, stop or abort"
            )));
        }
    };
    // A stop or an abort is never rate limited: only a start is.
    let who = match kind {
        CommandKind::Start => authorize(&s, &headers, Role::Operator)?,
        _ => authenticate(&s, &headers, Role::Operator)?,
    };
    let id = known_cell(&s, &cell)?;
    tracing::info!(cell = %id, %who, ?kind, "command");
    let cmd = PourCommand {
        kind: kind as i32,
        issued_time_ns: now_ns(),
        issuer: format!("pour-web/{who}"),
        ..PourCommand::default()
    };
    reply(s.link.command(&id, &cmd).await.map_err(link_error)?)
}

#[utoipa::path(get, path = "/api/containers", responses((status = 200, body = [ContainerView])))]
async fn containers(
    State(s): State<Shared>,
    headers: HeaderMap,
) -> Result<Json<Vec<ContainerView>>, ApiError> {
    authorize(&s, &headers, Role::Viewer)?;
    Ok(Json(catalogue()))
}

/// Pour history window.
#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
pub struct HistoryQuery {
    /// Earliest end time, ns since the epoch.
    pub from_ns: Option<i64>,
    /// Latest end time, ns since the epoch.
    pub to_ns: Option<i64>,
    /// At most this many (1-1000, default 50).
    pub limit: Option<u32>,
}

#[utoipa::path(get, path = "/api/cells/{cell}/pours", params(("cell" = String, Path, description = "a cell id of the site", example = "c1"), HistoryQuery),
    responses((status = 200, description = "pour-log rows, newest first"), (status = 404, body = ErrorBody),
        (status = 503, body = ErrorBody)))]
async fn pours(
    State(s): State<Shared>,
    headers: HeaderMap,
    Path(cell): Path<String>,
    q: Result<Query<HistoryQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<serde_json::Value>, ApiError> {
    authorize(&s, &headers, Role::Viewer)?;
    let Query(q) = q.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let id = known_cell(&s, &cell)?;
    let limit = q.limit.unwrap_or(50).clamp(1, 1000);
    let params = format!(
        "cell={id};from_ns={};to_ns={};limit={limit}",
        q.from_ns.unwrap_or(0),
        q.to_ns.unwrap_or(i64::MAX)
    );
    let rows = s
        .link
        .pours(&params, limit as usize)
        .await
        .map_err(link_error)?;
    if let Some(e) = rows.get("error").and_then(|e| e.as_str()) {
        return Err(ApiError::bad_request(e.to_owned()));
    }
    Ok(Json(rows))
}

#[utoipa::path(get, path = "/api/model", responses((status = 200, description = "model id and service counters"),
    (status = 503, body = ErrorBody)))]
async fn model(
    State(s): State<Shared>,
    headers: HeaderMap,
) -> Result<Json<serde_json::Value>, ApiError> {
    authorize(&s, &headers, Role::Viewer)?;
    let stats = s.link.service_stats.lock().ok().and_then(|v| v.clone());
    let stats =
        stats.ok_or_else(|| ApiError::unavailable("no inference service heard from yet"))?;
    Ok(Json(serde_json::json!({
        "model": stats.get("model"),
        "workers": stats.get("workers"),
        "mean_batch": stats.get("mean_batch"),
        "cells": stats.get("cells").and_then(|c| c.as_array()).map(|c| c.len()),
    })))
}

#[derive(OpenApi)]
#[openapi(
    modifiers(&LayerRefusals),
    info(
        title = "mpnet-pour gateway",
        description = "Cells, targets, commands and live streams of a pouring site"
    ),
    paths(
        list_cells,
        cell_detail,
        set_target,
        choose_container,
        command,
        containers,
        calibration::get_calibration,
        calibration::reset_calibration,
        pours,
        report::get_report,
        report::get_course_csv,
        alarms::list,
        alarms::acknowledge,
        figures::site_figures,
        model,
        sse::overview,
        sse::cell_events,
        session::sign_in,
        session::sign_out
    ),
    components(schemas(
        CellSummary,
        CellDetail,
        TargetBody,
        ContainerBody,
        Accepted,
        ErrorBody,
        ContainerView,
        calibration::CalibrationBody,
        calibration::ResetBody,
        session::SignedIn,
        alarms::Alarm,
        alarms::AckBody,
        figures::Figures,
        crate::auth::Role,
        crate::view::EndCorrectionView
    ))
)]
#[derive(Debug)]
pub struct ApiDoc;

async fn openapi() -> impl IntoResponse {
    Json(ApiDoc::openapi())
}

async fn no_route() -> ApiError {
    ApiError::not_found("no such route; see /api/openapi.json")
}

/// The whole application.
pub fn router(state: Shared, http: &HttpConfig) -> Router {
    let guards = Guards::new(state.clone(), http.max_streams, http.cors_origins.clone());
    let streams = Router::new()
        .route("/api/cells/{cell}/events", get(sse::cell_events))
        .route("/api/events", get(sse::overview))
        .layer(from_fn_with_state(guards.clone(), guard::stream_slots))
        .with_state(state.clone());
    let api = Router::new()
        .route("/api/cells", get(list_cells))
        .route("/api/cells/{cell}", get(cell_detail))
        .route("/api/cells/{cell}/target", put(set_target))
        .route("/api/cells/{cell}/container", put(choose_container))
        .route("/api/cells/{cell}/pours", get(pours))
        .route("/api/cells/{cell}/pours/{pour_id}", get(report::get_report))
        .route(
            "/api/cells/{cell}/pours/{pour_id}/course.csv",
            get(report::get_course_csv),
        )
        .route(
            "/api/cells/{cell}/pours/{pour_id}/ack",
            post(alarms::acknowledge),
        )
        .route("/api/alarms", get(alarms::list))
        .route("/api/site/figures", get(figures::site_figures))
        .route("/api/cells/{cell}/{action}", post(command))
        .route("/api/containers", get(containers))
        .route(
            "/api/containers/{id}/calibration",
            get(calibration::get_calibration).delete(calibration::reset_calibration),
        )
        .route("/api/model", get(model))
        .route(
            "/api/session",
            post(session::sign_in).delete(session::sign_out),
        )
        .route("/api/openapi.json", get(openapi))
        .route("/api/{*rest}", axum::routing::any(no_route))
        .with_state(state)
        .merge(streams)
        .merge(
            Router::new()
                .route("/metrics", get(metrics::serve))
                .with_state(guards.clone()),
        )
        .layer(from_fn_with_state(guards.clone(), guard::same_origin))
        .layer(from_fn_with_state(guards.clone(), guard::verify_tokens))
        .layer(from_fn_with_state(guards, metrics::count));
    let cors = if http.cors_origins.is_empty() {
        CorsLayer::new()
    } else {
        let origins: Vec<HeaderValue> = http
            .cors_origins
            .iter()
            .filter_map(|o| HeaderValue::from_str(o).ok())
            .collect();
        CorsLayer::new()
            .allow_origin(AllowOrigin::list(origins))
            .allow_methods([Method::GET, Method::PUT, Method::POST])
            .allow_headers([header::AUTHORIZATION, header::CONTENT_TYPE])
    };
    let mut app = api;
    if let Some(dir) = &http.ui_dir {
        let ui = Router::new()
            .fallback_service(ServeDir::new(dir).append_index_html_on_directories(true))
            .layer(SetResponseHeaderLayer::if_not_present(
                header::CACHE_CONTROL,
                HeaderValue::from_static("public, max-age=300"),
            ));
        app = app.merge(ui);
    }
    app.layer(CompressionLayer::new())
        .layer(axum::extract::DefaultBodyLimit::max(BODY_LIMIT))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            Duration::from_secs(10),
        ))
        .layer(cors)
        .layer(TraceLayer::new_for_http())
}
