//! The Grafana dashboard shipped in deploy/grafana (issue 28, point 6) names
//! only metrics that the service's `/metrics` endpoint exports: served over
//! TCP from a snapshot with a cell, and read back as Prometheus text.

use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};

use pour_inference::stats::{CellSnapshot, ServiceSnapshot};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Every `pour_*` name in the dashboard's queries.
fn named_in_dashboard() -> BTreeSet<String> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/grafana/pour-service.json"
    );
    let text = std::fs::read_to_string(path).expect("the dashboard");
    let dash: serde_json::Value = serde_json::from_str(&text).expect("the dashboard is JSON");
    let mut names = BTreeSet::new();
    for panel in dash["panels"].as_array().expect("panels") {
        for target in panel["targets"].as_array().expect("targets") {
            let expr = target["expr"].as_str().expect("an expression");
            let mut rest = expr;
            while let Some(at) = rest.find("pour_") {
                let name: String = rest[at..]
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                    .collect();
                rest = &rest[at + name.len()..];
                // The gateway's own are checked by web/tests/grafana.rs.
                if !name.starts_with("pour_gateway_") {
                    names.insert(name);
                }
            }
        }
    }
    names
}

#[tokio::test(flavor = "multi_thread")]
async fn every_metric_the_dashboard_names_is_exported() {
    let snapshot = ServiceSnapshot {
        cells: vec![CellSnapshot {
            cell: "lab/c1".into(),
            messages: 10,
            malformed: 0,
            rejected: 0,
            estimates: 9,
            gaps: 0,
            latency_p50_ms: Some(3.0),
            latency_p99_ms: Some(9.0),
            state: "Pouring".into(),
        }],
        ..ServiceSnapshot::default()
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(pour_inference::metrics::serve(
        listener,
        Arc::new(Mutex::new(snapshot)),
    ));
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\nconnection: close\r\n\r\n")
        .await
        .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).await.unwrap();
    let exported: BTreeSet<String> = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| l.split(['{', ' ']).next())
        .map(str::to_owned)
        .collect();
    let named = named_in_dashboard();
    assert!(named.len() >= 10, "{named:?}");
    let missing: Vec<&String> = named.difference(&exported).collect();
    assert!(
        missing.is_empty(),
        "named but not exported: {missing:?}\n{text}"
    );
}
