//! Every HTTP route fuzzed from the OpenAPI document the gateway serves
//! (issue 26, point 13), by an independent client: schemathesis (PyPI, set
//! up by scripts/setup-schemathesis.sh) against the embedded demo, whose
//! cells pour meanwhile. It generates valid and invalid paths, queries and
//! bodies for every operation; the gateway must answer none of them 5xx,
//! and every answer with a status, content type and body its document
//! names. `POUR_SCHEMATHESIS_EXAMPLES` sets the examples per operation
//! (CI: 10; `make fuzz`: 200).

use pour_demo::autopilot::AutopilotConfig;
use pour_demo::embedded::{self, DemoConfig};
use pour_e2e::repo;
use pour_zenoh::ZenohArgs;

#[tokio::test(flavor = "multi_thread")]
async fn no_route_answers_5xx_or_outside_its_document() {
    let schemathesis = std::env::var("POUR_SCHEMATHESIS")
        .expect("POUR_SCHEMATHESIS (scripts/setup-schemathesis.sh, set by make test)");
    let examples = std::env::var("POUR_SCHEMATHESIS_EXAMPLES").unwrap_or_else(|_| "10".into());
    let cfg = DemoConfig {
        autopilot: Some(AutopilotConfig {
            rest_ns: 500_000_000,
        }),
        zenoh: ZenohArgs::loopback(),
        http: "127.0.0.1:0".parse().unwrap(),
        model: repo().join("models/mpnet.onnx"),
        ui: repo().join("web/ui"),
        ..DemoConfig::default()
    };
    let demo = embedded::start(cfg)
        .await
        .expect("the demo starts (ORT_DYLIB_PATH set by make test)");
    let spec = format!("{}api/openapi.json", demo.url);
    let checks = "not_a_server_error,status_code_conformance,\
                  content_type_conformance,response_schema_conformance";
    let out = tokio::process::Command::new(&schemathesis)
        .args([
            "run",
            &spec,
            "--checks",
            checks,
            "--max-examples",
            &examples,
        ])
        .args(["--no-color", "--request-timeout", "15"])
        .current_dir(std::env::temp_dir())
        .output()
        .await
        .expect("schemathesis runs");
    let report = String::from_utf8_lossy(&out.stdout);
    let summary: Vec<&str> = report
        .lines()
        .skip_while(|l| !l.contains("SUMMARY"))
        .collect();
    println!("{}", summary.join("\n"));
    assert!(
        out.status.success(),
        "schemathesis found failures:\n{report}"
    );
    assert!(report.contains("passed"), "{report}");
    demo.shutdown().await.expect("the demo stops");
}
