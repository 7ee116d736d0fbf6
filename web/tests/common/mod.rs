//! What the gateway's API tests share: a site with the real inference
//! service, a cell that describes itself, tokens, and calls through the
//! router without a socket.
#![allow(dead_code)]

pub mod browser;
pub mod sim;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use http_body_util::BodyExt;
use pour_inference::service::{self, ServiceConfig};
use pour_proto::keys::{CellId, Queryable, Stream};
use pour_proto::v1::{CellInfo, HeightEstimate};
use pour_web::api::{AppState, HttpConfig, router};
use pour_web::auth::{Auth, RateLimiter, Role, TokenEntry, TokensFile, hash_token};
use pour_web::link::Link;
use pour_zenoh::encode;
use pour_zenoh::now_ns;
use tower::ServiceExt;

pub struct Site {
    pub app: Router,
    pub _svc: service::Service,
    pub cell: pour_zenoh::zenoh::Session,
}

pub fn tokens(open_read: bool) -> Auth {
    tokens_and_viewers(open_read, 0)
}

/// A viewer `v-token`, an operator `o-token`, and `more` viewers besides.
pub fn tokens_and_viewers(open_read: bool, more: usize) -> Auth {
    let entry = |name: String, role, token: &str| TokenEntry {
        name,
        role,
        hash: hash_token(token).unwrap(),
    };
    let mut tokens = vec![
        entry("viewer".into(), Role::Viewer, "v-token"),
        entry("operator".into(), Role::Operator, "o-token"),
    ];
    for i in 0..more {
        tokens.push(entry(
            format!("viewer-{i}"),
            Role::Viewer,
            &format!("v-{i}"),
        ));
    }
    Auth::new(TokensFile { open_read, tokens }).unwrap()
}

pub async fn site(auth: Auth, limiter: RateLimiter) -> Site {
    site_with_log(auth, limiter, None).await
}

pub async fn site_with_log(auth: Auth, limiter: RateLimiter, pour_log: Option<PathBuf>) -> Site {
    let (gw_session, cell_session) = pour_zenoh::loopback_pair().await.unwrap();
    let model = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/mpnet.onnx");
    let svc = service::start(
        cell_session.clone(),
        ServiceConfig {
            site: Some("lab".into()),
            model,
            pour_log,
            ..ServiceConfig::default()
        },
    )
    .await
    .expect("the inference service starts (ORT_DYLIB_PATH set by make test)");
    let cell = CellId::new("lab", "c1").unwrap();
    let info = encode(&CellInfo {
        site: "lab".into(),
        cell: "c1".into(),
        container: Some(
            pour_sim::container::Container::builtin(3)
                .unwrap()
                .to_spec(),
        ),
        simulated: true,
        ..CellInfo::default()
    });
    cell_session
        .declare_queryable(cell.queryable(Queryable::Info))
        .callback(move |q| {
            use pour_zenoh::zenoh::Wait;
            let _ = q.reply(q.key_expr().clone(), info.clone()).wait();
        })
        .background()
        .await
        .unwrap();
    let link = Link::start(gw_session, "lab").await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let now = now_ns();
    cell_session
        .put(
            cell.stream(Stream::EstHeight),
            encode(&HeightEstimate {
                h_air_mm: 61.0,
                h_air_smoothed_mm: 60.0,
                liquid_height_mm: 60.0,
                acquisition_time_ns: now - 2_000_000,
                published_time_ns: now,
                ..HeightEstimate::default()
            }),
        )
        .await
        .unwrap();
    // The estimate arrives and the gateway asks the cell for its info.
    tokio::time::sleep(Duration::from_millis(800)).await;
    let state = Arc::new(AppState {
        link,
        auth,
        limiter,
    });
    Site {
        app: router(state, &HttpConfig::default()),
        _svc: svc,
        cell: cell_session,
    }
}

/// Polls `f` every 5 ms for up to a second.
pub async fn poll<T>(mut f: impl FnMut() -> Option<T>) -> Option<T> {
    for _ in 0..200 {
        if let Some(v) = f() {
            return Some(v);
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    None
}

pub async fn call(
    app: &Router,
    method: &str,
    uri: &str,
    token: Option<&str>,
    body: Option<&str>,
) -> (StatusCode, serde_json::Value) {
    let mut req = Request::builder().method(method).uri(uri);
    if let Some(t) = token {
        req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    let req = match body {
        Some(b) => req
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(b.to_owned())),
        None => req.body(Body::empty()),
    }
    .unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    let status = resp.status();
    let bytes = resp.into_body().collect().await.unwrap().to_bytes();
    let json = serde_json::from_slice(&bytes).unwrap_or(serde_json::Value::Null);
    (status, json)
}

/// A GET answered in text (CSV, metrics), with `token` as the bearer.
pub async fn text(app: &Router, uri: &str, token: Option<&str>) -> (StatusCode, String) {
    let mut req = Request::builder().uri(uri);
    if let Some(t) = token {
        req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    let req = req.body(Body::empty()).unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    let status = resp.status();
    let bytes = resp.into_body().collect().await.unwrap().to_bytes();
    (status, String::from_utf8_lossy(&bytes).into_owned())
}
