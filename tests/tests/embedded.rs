//! The embedded demo over real Zenoh (its components on separate loopback
//! sessions): simulated pours into containers 1-3 at SNR 5 dB reach their
//! targets within 5 mm by the simulator's ground truth, and a Python client
//! (PyPI eclipse-zenoh + protobuf, classes generated from the project's
//! .proto files) decodes the live estimates.

use std::collections::BTreeMap;
use std::time::Duration;

use pour_demo::autopilot::AutopilotConfig;
use pour_demo::embedded::{self, DemoConfig};
use pour_e2e::repo;
use pour_proto::keys::{self, Key, Stream};
use pour_zenoh::ZenohArgs;

#[tokio::test(flavor = "multi_thread")]
async fn demo_pours_reach_their_targets_and_python_reads_the_estimates() {
    let cfg = DemoConfig {
        cells: [("c1", "1"), ("c2", "2"), ("c3", "3")]
            .map(|(c, k)| (c.to_owned(), k.to_owned()))
            .to_vec(),
        noise: "ego".into(),
        snr_db: 5.0,
        autopilot: Some(AutopilotConfig {
            rest_ns: 500_000_000,
        }),
        zenoh: ZenohArgs::loopback(),
        http: "127.0.0.1:0".parse().unwrap(),
        model: repo().join("models/mpnet.onnx"),
        ui: repo().join("web/ui"),
        ..DemoConfig::default()
    };
    let mut demo = embedded::start(cfg)
        .await
        .expect("the demo starts (ORT_DYLIB_PATH set by make test)");

    // An independent client on the demo's Zenoh endpoint.
    let pythonpath = std::env::var("POUR_PYTHONPATH")
        .expect("POUR_PYTHONPATH (scripts/setup-python.sh, set by make test)");
    let python = tokio::process::Command::new("python3")
        .arg(repo().join("tests/python/estimates.py"))
        .args([&demo.zenoh_endpoint, "demo"])
        .arg(repo().join("proto/proto"))
        .args(["30", "30"])
        .env("PYTHONPATH", pythonpath)
        .output();

    // One finished pour per cell, collected while the client runs.
    let pours = async {
        let mut first = BTreeMap::new();
        while first.len() < 3 {
            match tokio::time::timeout(Duration::from_secs(120), demo.pours.recv()).await {
                Ok(Some(p)) => {
                    println!("{p}");
                    first.entry(p.cell.to_string()).or_insert(p);
                }
                _ => break,
            }
        }
        first
    };
    let (python, first) = tokio::join!(python, pours);

    let python = python.expect("python3 runs");
    let out = String::from_utf8_lossy(&python.stdout);
    assert!(
        python.status.success(),
        "the Python client: {out}\n{}",
        String::from_utf8_lossy(&python.stderr)
    );
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    assert!(lines.len() >= 30, "{} estimates", lines.len());
    for l in &lines {
        let key = l["key"].as_str().unwrap();
        assert!(
            matches!(keys::parse(key), Ok(Key::Stream { cell, stream: Stream::EstHeight })
                if cell.site() == "demo" && cell.cell().starts_with('c')),
            "{key}"
        );
        let h = l["h_air_mm"].as_f64().unwrap();
        assert!((0.0..=200.0).contains(&h), "{l}");
        assert!(!l["model_id"].as_str().unwrap().is_empty(), "{l}");
        assert!(l["acquisition_time_ns"].as_i64().unwrap() > 1_700_000_000_000_000_000);
    }

    assert_eq!(first.len(), 3, "a finished pour from every cell: {first:?}");
    for p in first.values() {
        let e = p.error_mm().expect("ground truth");
        assert!(e.abs() <= 5.0, "{p}");
    }
    let finished = demo.shutdown().await.unwrap();
    assert_eq!(finished.len(), 3);
}
