//! The gateway's API against a real site on loopback Zenoh: a cell's agent
//! (publishing an estimate, answering `info`) and the real inference service
//! with the committed model. Requests go through the whole router with
//! tower's `oneshot`: reading, auth, every 4xx path, targets and commands
//! relayed to the service, pour history, the OpenAPI document, SSE.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use http_body_util::BodyExt;
use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::{CommandKind, PourCommand};
use pour_web::auth::RateLimiter;
use tower::ServiceExt;

mod common;
use common::*;

#[tokio::test(flavor = "multi_thread")]
async fn reading_auth_targets_commands_and_every_refusal() {
    let s = site(tokens(true), RateLimiter::new(10, 5.0)).await;
    let app = &s.app;

    // Reading is open.
    let (st, cells) = call(app, "GET", "/api/cells", None, None).await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(cells[0]["id"], "lab/c1", "{cells}");
    assert_eq!(cells[0]["h_air_mm"], 60.0);
    assert_eq!(
        cells[0]["container_id"], "c3",
        "the info came through Zenoh"
    );
    let (st, d) = call(app, "GET", "/api/cells/c1", None, None).await;
    assert_eq!(st, StatusCode::OK);
    assert!(d["container_profile"].as_array().unwrap().len() > 2);
    let (st, e) = call(app, "GET", "/api/cells/nope", None, None).await;
    assert_eq!((st, e["error"].is_string()), (StatusCode::NOT_FOUND, true));
    let (st, e) = call(app, "GET", "/api/cells/a%2Ab", None, None).await;
    assert_eq!(st, StatusCode::BAD_REQUEST, "{e}");
    assert!(e["error"].as_str().unwrap().contains("cell"), "{e}");
    let (st, _) = call(app, "GET", "/api/nothing-here", None, None).await;
    assert_eq!(st, StatusCode::NOT_FOUND);
    let (st, c) = call(app, "GET", "/api/containers", None, None).await;
    assert_eq!((st, c.as_array().unwrap().len()), (StatusCode::OK, 9));

    // Acting needs an operator's token.
    let target = r#"{"h_air_mm": 40.0}"#;
    let uri = "/api/cells/c1/target";
    let (st, e) = call(app, "PUT", uri, None, Some(target)).await;
    assert_eq!(st, StatusCode::UNAUTHORIZED, "{e}");
    let (st, _) = call(app, "PUT", uri, Some("wrong"), Some(target)).await;
    assert_eq!(st, StatusCode::UNAUTHORIZED);
    let (st, e) = call(app, "PUT", uri, Some("v-token"), Some(target)).await;
    assert_eq!(st, StatusCode::FORBIDDEN, "{e}");

    // Bad bodies.
    let op = Some("o-token");
    for (body, want) in [
        ("{not json", StatusCode::BAD_REQUEST),
        (
            r#"{"h_air_mm": 40, "colour": "red"}"#,
            StatusCode::BAD_REQUEST,
        ),
        (r#"{"h_air_mm": "forty"}"#, StatusCode::BAD_REQUEST),
        (
            r#"{"h_air_mm": 40, "volume_ml": 100}"#,
            StatusCode::UNPROCESSABLE_ENTITY,
        ),
        (r#"{}"#, StatusCode::UNPROCESSABLE_ENTITY),
        (r#"{"h_air_mm": -3}"#, StatusCode::UNPROCESSABLE_ENTITY),
    ] {
        let (st, e) = call(app, "PUT", uri, op, Some(body)).await;
        assert_eq!(st, want, "{body}: {e}");
        assert!(e["error"].is_string(), "{body}: {e}");
    }
    let big = format!(r#"{{"h_air_mm": 40, "pad": "{}"}}"#, "x".repeat(20_000));
    let (st, _) = call(app, "PUT", uri, op, Some(&big)).await;
    assert_eq!(st, StatusCode::PAYLOAD_TOO_LARGE);
    let req = Request::builder()
        .method("PUT")
        .uri(uri)
        .header(header::AUTHORIZATION, "Bearer o-token")
        .body(Body::from(target))
        .unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    assert_eq!(resp.status(), StatusCode::UNSUPPORTED_MEDIA_TYPE);

    // The service decides: a target outside the container is refused with its reason.
    let (st, e) = call(app, "PUT", uri, op, Some(r#"{"h_air_mm": 5000}"#)).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    assert!(e["error"].as_str().unwrap().contains("outside"), "{e}");
    let (st, ok) = call(app, "PUT", uri, op, Some(r#"{"h_air_mm": 50}"#)).await;
    assert_eq!(st, StatusCode::OK, "{ok}");
    assert_eq!(ok["state"], "Armed");
    assert!(ok["target_h_air_mm"].as_f64().unwrap() > 0.0);

    // Commands.
    let (st, _) = call(app, "POST", "/api/cells/c1/dance", op, None).await;
    assert_eq!(st, StatusCode::NOT_FOUND);
    let (st, r) = call(app, "POST", "/api/cells/c1/stop", None, None).await;
    assert_eq!(st, StatusCode::UNAUTHORIZED, "{r}");
    // The container can change only between pours: not while armed.
    let curi = "/api/cells/c1/container";
    let (st, e) = call(app, "PUT", curi, op, Some(r#"{"container": "c5"}"#)).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    assert!(
        e["error"].as_str().unwrap().contains("between pours"),
        "{e}"
    );
    let (st, r) = call(app, "POST", "/api/cells/c1/abort", op, None).await;
    assert_eq!(
        (st, r["state"].as_str()),
        (StatusCode::OK, Some("Aborted")),
        "{r}"
    );

    // Choosing the container: refusals, then the choice through the service.
    for (token, body, want) in [
        (None, r#"{"container": "c5"}"#, StatusCode::UNAUTHORIZED),
        (
            Some("v-token"),
            r#"{"container": "c5"}"#,
            StatusCode::FORBIDDEN,
        ),
        (
            op,
            r#"{"container": "c42"}"#,
            StatusCode::UNPROCESSABLE_ENTITY,
        ),
        (
            op,
            r#"{"container": "../x.json"}"#,
            StatusCode::UNPROCESSABLE_ENTITY,
        ),
        (op, r#"{"container": 5}"#, StatusCode::BAD_REQUEST),
        (
            op,
            r#"{"container": "c5", "lid": true}"#,
            StatusCode::BAD_REQUEST,
        ),
    ] {
        let (st, e) = call(app, "PUT", curi, token, Some(body)).await;
        assert_eq!(st, want, "{body}: {e}");
        assert!(e["error"].is_string(), "{body}: {e}");
    }
    let (st, ok) = call(app, "PUT", curi, op, Some(r#"{"container": "c5"}"#)).await;
    assert_eq!(st, StatusCode::OK, "{ok}");
    // The service's status names it; the gateway follows with the catalogue's shape.
    let mut detail = serde_json::Value::Null;
    for _ in 0..30 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        detail = call(app, "GET", "/api/cells/c1", None, None).await.1;
        if detail["container_id"] == "c5" {
            break;
        }
    }
    assert_eq!(detail["container_id"], "c5", "{detail}");
    let c5 = pour_sim::container::Container::builtin(5).unwrap();
    let h = detail["container_height_mm"].as_f64().unwrap();
    assert!((h - c5.height_mm()).abs() < 0.01, "{detail}");
    // Targets in ml now go through container 5's shape.
    let (st, ok) = call(app, "PUT", uri, op, Some(r#"{"volume_ml": 100}"#)).await;
    assert_eq!(st, StatusCode::OK, "{ok}");
    let want = c5.air_column_at_volume(100.0);
    let got = ok["target_h_air_mm"].as_f64().unwrap();
    assert!((got - want).abs() < 1.0, "{got} vs {want}");

    // History and model info through the service's queryables.
    let (st, rows) = call(app, "GET", "/api/cells/c1/pours?limit=5", None, None).await;
    assert_eq!(st, StatusCode::OK, "{rows}");
    assert!(rows.is_array());
    let (st, e) = call(app, "GET", "/api/cells/c1/pours?limit=lots", None, None).await;
    assert_eq!(st, StatusCode::BAD_REQUEST, "{e}");

    // The OpenAPI document matches the routes.
    let (st, doc) = call(app, "GET", "/api/openapi.json", None, None).await;
    assert_eq!(st, StatusCode::OK);
    for path in [
        "/api/cells",
        "/api/cells/{cell}",
        "/api/cells/{cell}/target",
        "/api/cells/{cell}/container",
        "/api/events",
    ] {
        assert!(
            doc["paths"][path].is_object(),
            "{path} missing from the OpenAPI document"
        );
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn closed_reading_rate_limits_and_live_events() {
    let s = site(tokens(false), RateLimiter::new(2, 0.01)).await;
    let app = &s.app;
    let (st, _) = call(app, "GET", "/api/cells", None, None).await;
    assert_eq!(st, StatusCode::UNAUTHORIZED);
    let (st, _) = call(app, "GET", "/api/cells", Some("v-token"), None).await;
    assert_eq!(st, StatusCode::OK);

    // Two mutating calls pass, the third within the same second is refused.
    let op = Some("o-token");
    let body = Some(r#"{"h_air_mm": 40}"#);
    let mut statuses = Vec::new();
    for _ in 0..3 {
        statuses.push(call(app, "PUT", "/api/cells/c1/target", op, body).await.0);
    }
    assert_eq!(statuses[2], StatusCode::TOO_MANY_REQUESTS, "{statuses:?}");
    // Stop and abort are never limited, nor are they refused in any state,
    // and each reaches the robot's `cmd` within 100 ms of the request.
    let sent: Arc<Mutex<Vec<(Instant, i32)>>> = Arc::default();
    let heard = sent.clone();
    let _robot = s
        .cell
        .declare_subscriber(CellId::new("lab", "c1").unwrap().stream(Stream::Cmd))
        .callback(move |sample| {
            if let Ok(cmd) = pour_zenoh::decode::<PourCommand>("cmd", sample.payload()) {
                heard.lock().unwrap().push((Instant::now(), cmd.kind));
            }
        })
        .await
        .unwrap();
    let mut delays = Vec::new();
    for action in ["stop", "abort", "stop", "abort", "stop"] {
        let kind = if action == "stop" {
            CommandKind::Stop
        } else {
            CommandKind::Abort
        };
        let asked = Instant::now();
        let (st, v) = call(app, "POST", &format!("/api/cells/c1/{action}"), op, None).await;
        assert_eq!(st, StatusCode::OK, "{action}: {v}");
        let reached = poll(|| {
            let sent = sent.lock().unwrap();
            sent.iter()
                .find(|(t, k)| *t > asked && *k == kind as i32)
                .map(|(t, _)| *t - asked)
        })
        .await;
        delays.push(reached.unwrap_or_else(|| panic!("{action} never reached cmd")));
    }
    println!("operator's stop and abort, request to cmd: {delays:?}");
    assert!(
        delays.iter().all(|d| *d < Duration::from_millis(100)),
        "{delays:?}"
    );
    let (st, _) = call(app, "POST", "/api/cells/c1/start", op, None).await;
    assert_eq!(st, StatusCode::TOO_MANY_REQUESTS);

    // SSE: the overview's first event carries the cell.
    let req = Request::builder()
        .uri("/api/events")
        .header(header::AUTHORIZATION, "Bearer v-token")
        .body(Body::empty())
        .unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    assert_eq!(resp.headers()[header::CONTENT_TYPE], "text/event-stream");
    let mut body = resp.into_body();
    let frame = tokio::time::timeout(Duration::from_secs(3), body.frame())
        .await
        .expect("an event within 3 s")
        .unwrap()
        .unwrap();
    let text = String::from_utf8(frame.into_data().unwrap().to_vec()).unwrap();
    assert!(text.starts_with("event: cells"), "{text}");
    assert!(text.contains("lab/c1"), "{text}");
    let (st, _) = call(app, "GET", "/api/cells/ghost/events", Some("v-token"), None).await;
    assert_eq!(st, StatusCode::NOT_FOUND);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_containers_calibration_is_read_and_reset_by_an_operator() {
    use pour_inference::engine::PourSummary;
    use pour_inference::pourlog::PourLog;
    use pour_proto::v1::{PourState, PourStatus};
    // A log in which a pour of container 3 heard its resonance 2 mm long.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pours.db");
    let pour = PourSummary {
        status: PourStatus {
            state: PourState::Done as i32,
            pour_id: 1,
            container_id: "c3".into(),
            ..PourStatus::default()
        },
        profile: None,
        scale_volume_ml: None,
        estimated_volume_ml: None,
        scale_h_air_mm: None,
        end_correction_fit: Some((2.0, 1.0)),
        course: Vec::new(),
    };
    PourLog::open(&path)
        .unwrap()
        .record("lab/c1", &pour, 5)
        .unwrap();
    let s = site_with_log(tokens(true), RateLimiter::new(10, 5.0), Some(path)).await;
    let app = &s.app;
    let uri = "/api/containers/c3/calibration";

    let (st, c) = call(app, "GET", uri, None, None).await;
    assert_eq!(st, StatusCode::OK, "{c}");
    assert_eq!(c["calibration"]["pours"], 1, "{c}");
    assert_eq!(c["calibration"]["offset_mm"], 2.0);
    let beta = c["calibration"]["beta"].as_f64().unwrap();
    assert!(
        (0.62..0.7).contains(&beta),
        "2 mm on a rim of 30-40 mm: {beta}"
    );

    let (st, _) = call(app, "DELETE", uri, None, None).await;
    assert_eq!(st, StatusCode::UNAUTHORIZED);
    let (st, _) = call(app, "DELETE", uri, Some("v-token"), None).await;
    assert_eq!(st, StatusCode::FORBIDDEN);
    let (st, r) = call(app, "DELETE", uri, Some("o-token"), None).await;
    assert_eq!(
        (st, r["reset"].clone()),
        (StatusCode::OK, true.into()),
        "{r}"
    );
    let (st, c) = call(app, "GET", uri, None, None).await;
    assert_eq!(
        (st, c["calibration"].clone()),
        (StatusCode::OK, serde_json::Value::Null)
    );
    let (st, r) = call(app, "DELETE", uri, Some("o-token"), None).await;
    assert_eq!(
        (st, r["reset"].clone()),
        (StatusCode::OK, false.into()),
        "{r}"
    );

    let (st, e) = call(
        app,
        "GET",
        "/api/containers/c1;reset=true/calibration",
        None,
        None,
    )
    .await;
    assert_eq!(st, StatusCode::BAD_REQUEST, "{e}");
}

/// One request over its own connection from `from`: the status and the
/// time to the answer's head.
async fn over_tcp(
    from: std::net::IpAddr,
    to: std::net::SocketAddr,
    request: &str,
) -> std::io::Result<(u16, Duration)> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let asked = Instant::now();
    let socket = tokio::net::TcpSocket::new_v4()?;
    socket.bind(std::net::SocketAddr::new(from, 0))?;
    let mut stream = socket.connect(to).await?;
    stream.write_all(request.as_bytes()).await?;
    let mut head = [0u8; 12];
    stream.read_exact(&mut head).await?;
    let status = std::str::from_utf8(&head[9..12])
        .ok()
        .and_then(|s| s.parse().ok());
    Ok((status.unwrap_or(0), asked.elapsed()))
}

/// 200 requests/s with bad bearer tokens, from four addresses, against a
/// gateway of 10 configured tokens (issue 26, point 13): the operator's
/// stop, every 100 ms from its own address, never gets 429 and answers with
/// p99 under 200 ms. `POUR_FLOOD_S` sets the flood's length (CI: 10 s).
#[tokio::test(flavor = "multi_thread")]
async fn an_operators_stop_answers_through_a_flood_of_bad_tokens() {
    let seconds: u64 = std::env::var("POUR_FLOOD_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let s = site(tokens_and_viewers(false, 8), RateLimiter::new(10, 5.0)).await;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let limits = pour_web::serve::ConnectionLimits::default();
    tokio::spawn(pour_web::serve::serve(
        listener,
        s.app.clone(),
        limits,
        std::future::pending(),
    ));
    let stop = "POST /api/cells/c1/stop HTTP/1.1\r\nhost: gw\r\nauthorization: Bearer o-token\r\n\
                content-length: 0\r\nconnection: close\r\n\r\n";
    let operator: std::net::IpAddr = "127.0.0.1".parse().unwrap();
    let (st, _) = over_tcp(operator, addr, stop).await.unwrap();
    assert_eq!(
        st, 200,
        "the operator's token verified once before the flood"
    );
    let until = Instant::now() + Duration::from_secs(seconds);
    let attackers: Vec<_> = (2..6u8)
        .map(|a| {
            tokio::spawn(async move {
                let from = std::net::IpAddr::from([127, 0, 0, a]);
                let mut tick = tokio::time::interval(Duration::from_millis(20));
                let mut requests = Vec::new();
                while Instant::now() < until {
                    tick.tick().await;
                    let n = requests.len();
                    let req = format!(
                        "GET /api/cells HTTP/1.1\r\nhost: gw\r\n\
                         authorization: Bearer guess-{a}-{n}\r\nconnection: close\r\n\r\n"
                    );
                    requests.push(tokio::spawn(
                        async move { over_tcp(from, addr, &req).await },
                    ));
                }
                let mut statuses = std::collections::BTreeMap::<u16, usize>::new();
                for r in requests {
                    if let Ok(Ok((st, _))) = r.await {
                        *statuses.entry(st).or_default() += 1;
                    }
                }
                statuses
            })
        })
        .collect();
    let mut answers = Vec::new();
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    while Instant::now() < until {
        tick.tick().await;
        answers.push(over_tcp(operator, addr, stop).await.unwrap());
    }
    let mut refused = std::collections::BTreeMap::<u16, usize>::new();
    for a in attackers {
        for (st, n) in a.await.unwrap() {
            *refused.entry(st).or_default() += n;
        }
    }
    let mut took: Vec<Duration> = answers.iter().map(|(_, t)| *t).collect();
    took.sort();
    let p99 = took[(took.len() * 99 / 100).min(took.len() - 1)];
    let statuses: std::collections::BTreeSet<u16> = answers.iter().map(|(s, _)| *s).collect();
    println!(
        "bad-token requests in {seconds} s, by status: {refused:?}; the operator's {} stops: statuses {statuses:?}, p99 {p99:?}, worst {:?}",
        answers.len(),
        took.last().unwrap()
    );
    assert_eq!(statuses, [200].into(), "never 429");
    assert!(p99 < Duration::from_millis(200), "{p99:?}");
    let answered: usize = refused.values().sum();
    assert!(answered >= 190 * seconds as usize, "{refused:?}");
    assert!(
        refused.keys().all(|s| [401, 429].contains(s)),
        "{refused:?}"
    );
}
