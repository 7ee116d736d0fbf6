//! The Grafana dashboard in deploy/grafana names only gateway metrics that
//! `pour-web` exports at `/metrics` (the service's own are checked by
//! inference-service/tests/grafana.rs), and they count what happens.

mod common;
use common::*;

use std::collections::BTreeSet;

use axum::http::StatusCode;
use pour_web::auth::RateLimiter;

fn gateway_metrics_in_dashboard() -> BTreeSet<String> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/grafana/pour-service.json"
    );
    let text = std::fs::read_to_string(path).expect("the dashboard");
    let dash: serde_json::Value = serde_json::from_str(&text).expect("the dashboard is JSON");
    let mut names = BTreeSet::new();
    for panel in dash["panels"].as_array().expect("panels") {
        for target in panel["targets"].as_array().expect("targets") {
            let mut rest = target["expr"].as_str().expect("an expression");
            while let Some(at) = rest.find("pour_gateway_") {
                let name: String = rest[at..]
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                    .collect();
                rest = &rest[at + name.len()..];
                names.insert(name);
            }
        }
    }
    names
}

fn value(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .find(|l| l.starts_with(series) && l[series.len()..].starts_with(' '))
        .and_then(|l| l.rsplit(' ').next()?.parse().ok())
}

#[tokio::test(flavor = "multi_thread")]
async fn every_gateway_metric_the_dashboard_names_is_exported_and_counts() {
    let s = site(tokens(false), RateLimiter::new(10, 5.0)).await;
    let app = &s.app;
    let (st, _) = call(app, "GET", "/api/cells", Some("v-token"), None).await;
    assert_eq!(st, StatusCode::OK);
    let (st, _) = call(app, "GET", "/api/cells", Some("not-a-token"), None).await;
    assert_eq!(st, StatusCode::UNAUTHORIZED);
    let (st, _) = text(app, "/metrics", None).await;
    assert_eq!(
        st,
        StatusCode::UNAUTHORIZED,
        "closed reads: the metrics too"
    );
    let (st, body) = text(app, "/metrics", Some("v-token")).await;
    assert_eq!(st, StatusCode::OK, "{body}");
    let exported: BTreeSet<String> = body
        .lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| l.split(['{', ' ']).next())
        .map(str::to_owned)
        .collect();
    let named = gateway_metrics_in_dashboard();
    assert!(named.len() >= 4, "{named:?}");
    let missing: Vec<_> = named.difference(&exported).collect();
    assert!(
        missing.is_empty(),
        "named but not exported: {missing:?}\n{body}"
    );
    assert_eq!(value(&body, "pour_gateway_cells"), Some(1.0), "{body}");
    assert!(value(&body, "pour_gateway_http_responses_total{class=\"2xx\"}").unwrap() >= 1.0);
    assert!(value(&body, "pour_gateway_refused_credentials_total").unwrap() >= 2.0);
}
