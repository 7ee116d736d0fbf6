//! Pour reports, alarms and site figures through the whole router, with
//! the real inference service reading a pour log that holds a faulted pour
//! (with its course) and a finished one.

mod common;
use common::*;

use axum::http::StatusCode;
use pour_inference::engine::PourSummary;
use pour_inference::pourlog::PourLog;
use pour_proto::v1::{CoursePoint, PourState, PourStatus};
use pour_web::auth::RateLimiter;
use pour_zenoh::now_ns;

fn ended(pour_id: u64, state: PourState, started_ns: i64) -> PourSummary {
    let course = (0..50)
        .map(|i| CoursePoint {
            t_s: i as f32 * 0.2,
            h_air_mm: 120.0 - i as f32,
            sigma_mm: if i < 5 { 0.0 } else { 3.0 },
            raw_mm: 121.0 - i as f32,
            scale_h_air_mm: Some(119.0 - i as f32),
        })
        .collect();
    PourSummary {
        status: PourStatus {
            state: state as i32,
            pour_id,
            container_id: "c3".into(),
            target_h_air_mm: 60.0,
            final_h_air_mm: 71.0,
            pour_started_ns: started_ns,
            stop_sent_ns: started_ns + 9_000_000_000,
            fault_reason: if state == PourState::Fault {
                "the F/T stalled".into()
            } else {
                String::new()
            },
            ..PourStatus::default()
        },
        profile: None,
        scale_volume_ml: Some(150.0),
        estimated_volume_ml: Some(148.0),
        scale_h_air_mm: Some(68.0),
        end_correction_fit: None,
        course,
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_fault_is_listed_acknowledged_and_reported_with_its_course() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pours.db");
    let t0 = now_ns() - 600_000_000_000;
    {
        let log = PourLog::open(&path).unwrap();
        log.record(
            "lab/c1",
            &ended(1, PourState::Done, t0),
            t0 + 12_000_000_000,
        )
        .unwrap();
        let t1 = t0 + 60_000_000_000;
        log.record(
            "lab/c1",
            &ended(2, PourState::Fault, t1),
            t1 + 10_000_000_000,
        )
        .unwrap();
    }
    let s = site_with_log(tokens(false), RateLimiter::new(10, 5.0), Some(path)).await;
    let app = &s.app;

    // The alarms list the fault, not yet acknowledged.
    let (st, alarms) = call(app, "GET", "/api/alarms", Some("v-token"), None).await;
    assert_eq!(st, StatusCode::OK, "{alarms}");
    let alarms = alarms.as_array().unwrap().clone();
    assert_eq!(alarms.len(), 1, "{alarms:?}");
    assert_eq!(alarms[0]["outcome"], "fault");
    assert_eq!(alarms[0]["reason"], "the F/T stalled");
    assert!(alarms[0]["acked_by"].is_null());
    let started = alarms[0]["started_ns"].as_i64().unwrap();

    // A viewer may not acknowledge; an operator may, and it is stored.
    let ack = format!(r#"{{"started_ns": {started}, "note": "sensor cable reseated"}}"#);
    let uri = "/api/cells/c1/pours/2/ack";
    let (st, _) = call(app, "POST", uri, Some("v-token"), Some(&ack)).await;
    assert_eq!(st, StatusCode::FORBIDDEN);
    let (st, row) = call(app, "POST", uri, Some("o-token"), Some(&ack)).await;
    assert_eq!(st, StatusCode::OK, "{row}");
    assert_eq!(row["acked_by"], "operator");
    let (_, alarms) = call(app, "GET", "/api/alarms", Some("v-token"), None).await;
    assert_eq!(alarms[0]["acked_by"], "operator");
    assert_eq!(alarms[0]["ack_note"], "sensor cable reseated");
    // Nothing to acknowledge in a finished pour; no such pour: 404.
    let done = format!(r#"{{"started_ns": {t0}}}"#);
    let (st, e) = call(
        app,
        "POST",
        "/api/cells/c1/pours/1/ack",
        Some("o-token"),
        Some(&done),
    )
    .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    let (st, _) = call(
        app,
        "POST",
        "/api/cells/c1/pours/9/ack",
        Some("o-token"),
        Some(&done),
    )
    .await;
    assert_eq!(st, StatusCode::NOT_FOUND);
    let long = format!(
        r#"{{"started_ns": {started}, "note": "{}"}}"#,
        "x".repeat(501)
    );
    let (st, _) = call(app, "POST", uri, Some("o-token"), Some(&long)).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);

    // The report: the course, the stop, the errors, the known profile.
    let (st, r) = call(app, "GET", "/api/cells/c1/pours/1", Some("v-token"), None).await;
    assert_eq!(st, StatusCode::OK, "{r}");
    let course = r["pour"]["course"].as_array().unwrap();
    assert_eq!(course.len(), 50);
    assert_eq!(course[49][1].as_f64().unwrap(), 71.0);
    assert!((r["pour"]["stop_s"].as_f64().unwrap() - 9.0).abs() < 1e-6);
    assert_eq!(r["pour"]["h_air_error_mm"].as_f64().unwrap(), 3.0);
    assert!(!r["known_profile"].as_array().unwrap().is_empty());
    let (st, _) = call(app, "GET", "/api/cells/c1/pours/7", Some("v-token"), None).await;
    assert_eq!(st, StatusCode::NOT_FOUND);
    let (st, csv) = text(app, "/api/cells/c1/pours/1/course.csv", Some("v-token")).await;
    assert_eq!(st, StatusCode::OK);
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 51);
    assert!(lines[0].starts_with("t_s,h_air_mm,sigma_mm"));
    assert!(lines[1].ends_with(",60.0"), "{}", lines[1]);

    // The site's figures over the last hour: both pours, one judged.
    let (st, f) = call(
        app,
        "GET",
        "/api/site/figures?window_s=3600",
        Some("v-token"),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{f}");
    assert_eq!(
        (f["pours"].as_u64(), f["faults"].as_u64()),
        (Some(2), Some(1))
    );
    assert_eq!(f["judged"].as_u64(), Some(1));
    assert_eq!(f["within_5mm"].as_f64(), Some(1.0));
    let (st, _) = call(
        app,
        "GET",
        "/api/site/figures?window_s=5",
        Some("v-token"),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::BAD_REQUEST);
}
