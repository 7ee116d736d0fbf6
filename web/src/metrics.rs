//! The gateway's Prometheus metrics at `GET /metrics` (text format; the same
//! read access as the API): cells heard, stale cells, open event streams,
//! answers by class, and requests refused for their credentials. Counted by a layer around
//! every route.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use pour_zenoh::now_ns;

use crate::api::authorize;
use crate::auth::Role;
use crate::error::ApiError;
use crate::guard::Guards;

/// Answers by status class: 2xx, 3xx, 4xx, 5xx.
#[derive(Debug, Default)]
pub struct Counters {
    by_class: [AtomicU64; 4],
}

impl Counters {
    fn count(&self, status: u16) {
        let class = match status {
            200..=299 => 0,
            300..=399 => 1,
            400..=499 => 2,
            _ => 3,
        };
        self.by_class[class].fetch_add(1, Ordering::Relaxed);
    }
}

/// The layer that counts every answer.
pub async fn count(State(g): State<Arc<Guards>>, req: Request, next: Next) -> Response {
    let response = next.run(req).await;
    g.counters.count(response.status().as_u16());
    response
}

/// The exposition text of the gateway's figures.
pub fn exposition(g: &Guards) -> String {
    let cells = g.state.link.view.lock().list(now_ns());
    let stale = cells.iter().filter(|c| c.health.stale).count();
    let mut out = String::new();
    let mut metric = |name: &str, kind: &str, help: &str, lines: Vec<(String, u64)>| {
        out.push_str(&format!("# HELP {name} {help}\n# TYPE {name} {kind}\n"));
        for (labels, v) in lines {
            out.push_str(&format!("{name}{labels} {v}\n"));
        }
    };
    metric(
        "pour_gateway_cells",
        "gauge",
        "Cells the gateway has heard of.",
        vec![(String::new(), cells.len() as u64)],
    );
    metric(
        "pour_gateway_cells_stale",
        "gauge",
        "Cells not heard from for 2 s.",
        vec![(String::new(), stale as u64)],
    );
    metric(
        "pour_gateway_event_streams",
        "gauge",
        "Live event streams open.",
        vec![(String::new(), g.live_streams() as u64)],
    );
    let classes = ["2xx", "3xx", "4xx", "5xx"];
    metric(
        "pour_gateway_http_responses_total",
        "counter",
        "HTTP answers by status class.",
        classes
            .iter()
            .zip(&g.counters.by_class)
            .map(|(c, n)| (format!("{{class=\"{c}\"}}"), n.load(Ordering::Relaxed)))
            .collect(),
    );
    metric(
        "pour_gateway_refused_credentials_total",
        "counter",
        "Requests refused for their credentials (401, and 429 to addresses flooding bad tokens).",
        vec![(String::new(), g.refused_credentials())],
    );
    out
}

pub(crate) async fn serve(
    State(g): State<Arc<Guards>>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    authorize(&g.state, &headers, Role::Viewer)?;
    let mut resp = exposition(&g).into_response();
    resp.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/plain; version=0.0.4"),
    );
    Ok(resp)
}
