//! A cell's spectrogram and F/T on open (issue 28, point 1), against a real
//! site on loopback Zenoh: a simulated cell pouring in real time, the real
//! inference service, the gateway's router. A view opened 3 s into a pour
//! gets the pour's columns and F/T from its start in its first event, then
//! only what is new, with no gap and no duplicate; a second view shares the
//! record; after the pour, a view opened later gets the finished pour and
//! then the live signals.

mod common;
use common::call;
use common::sim::SimSite;

use std::time::{Duration, Instant};

use axum::Router;
use axum::body::Body;
use axum::http::{Request, StatusCode};
use http_body_util::BodyExt;
use pour_web::signals::{COLUMNS_PER_S, FT_SLOT_NS};
use pour_zenoh::now_ns;
use tower::ServiceExt;

/// One open `/api/cells/{cell}/events` stream, read event by event.
struct Events {
    body: Body,
    buf: Vec<u8>,
}

impl Events {
    async fn open(app: &Router, cell: &str) -> Self {
        let req = Request::builder()
            .uri(format!("/api/cells/{cell}/events"))
            .body(Body::empty())
            .unwrap();
        let resp = app.clone().oneshot(req).await.unwrap();
        assert_eq!(resp.status(), StatusCode::OK);
        Self {
            body: resp.into_body(),
            buf: Vec::new(),
        }
    }

    /// The next `cell` event's data.
    async fn next(&mut self) -> serde_json::Value {
        loop {
            if let Some(end) = self.buf.windows(2).position(|w| w == b"\n\n") {
                let event: Vec<u8> = self.buf.drain(..end + 2).collect();
                let text = String::from_utf8(event).unwrap();
                let data: String = text
                    .lines()
                    .filter_map(|l| l.strip_prefix("data:"))
                    .map(str::trim_start)
                    .collect();
                if text.starts_with("event: cell") {
                    return serde_json::from_str(&data).unwrap();
                }
                continue;
            }
            let frame = tokio::time::timeout(Duration::from_secs(5), self.body.frame())
                .await
                .expect("an event within 5 s")
                .expect("the stream goes on")
                .unwrap();
            if let Ok(data) = frame.into_data() {
                self.buf.extend_from_slice(&data);
            }
        }
    }
}

fn columns(ev: &serde_json::Value) -> Vec<String> {
    ev["columns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap().to_owned())
        .collect()
}

fn ft_times(ev: &serde_json::Value) -> Vec<f64> {
    ev["ft"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p[0].as_f64().unwrap())
        .collect()
}

fn seq(ev: &serde_json::Value) -> [u64; 2] {
    [
        ev["signals_seq"][0].as_u64().unwrap(),
        ev["signals_seq"][1].as_u64().unwrap(),
    ]
}

/// Reads `watching` for `d`: every event continues the last exactly (its
/// first column and point numbered where the last ended), none resets,
/// F/T times only grow with no hole of more than two slots. Returns the
/// columns and points received.
async fn follow(
    ev: &mut Events,
    mut last: [u64; 2],
    mut t: Option<f64>,
    d: Duration,
) -> (usize, usize) {
    let (mut cols, mut pts) = (0, 0);
    let until = Instant::now() + d;
    while Instant::now() < until {
        let e = ev.next().await;
        assert!(
            e.get("signals_from").is_none(),
            "no reset: {}",
            e["signals_from"]
        );
        let (c, times) = (columns(&e), ft_times(&e));
        let now = seq(&e);
        assert_eq!(
            now[0] - c.len() as u64,
            last[0],
            "columns go on where they ended"
        );
        assert_eq!(
            now[1] - times.len() as u64,
            last[1],
            "F/T goes on where it ended"
        );
        for x in times {
            if let Some(t) = t {
                assert!(x > t, "no duplicate: {x} after {t}");
                assert!(
                    x - t < 3.0 * FT_SLOT_NS as f64 / 1e9,
                    "no gap: {x} after {t}"
                );
            }
            t = Some(x);
        }
        (cols, pts, last) = (
            cols + c.len(),
            pts + now[1] as usize - last[1] as usize,
            now,
        );
    }
    (cols, pts)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_view_opened_mid_pour_gets_its_signals_from_the_start_then_live() {
    let site = SimSite::start(5, None).await;
    let app = site.app(false).await;
    let mut known = false;
    for _ in 0..100 {
        let (st, d) = call(&app, "GET", "/api/cells/c1", None, None).await;
        if st == StatusCode::OK && d["state"] == "Idle" && d["container_id"] == "c1" {
            known = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(known, "the simulated cell is heard and idle");

    // A long pour (almost to the brim), opened 3 s after its start.
    let (st, r) = call(
        &app,
        "PUT",
        "/api/cells/c1/target",
        None,
        Some(r#"{"h_air_mm": 15, "start": true}"#),
    )
    .await;
    let started = now_ns();
    assert_eq!(
        (st, r["state"].as_str()),
        (StatusCode::OK, Some("Pouring")),
        "{r}"
    );
    tokio::time::sleep(Duration::from_secs(3)).await;
    let mut a = Events::open(&app, "c1").await;
    let first = a.next().await;
    let since = (now_ns() - started) as f64 / 1e9;
    assert_eq!(
        first["signals_from"], "pour_start",
        "{}",
        first["signals_from"]
    );
    assert!(first["course"].as_array().is_some_and(|c| !c.is_empty()));
    let (cols, times) = (columns(&first), ft_times(&first));
    let covered = cols.len() as f64 / COLUMNS_PER_S;
    let ft_from = times[0] - started as f64 / 1e9;
    println!(
        "opened {since:.2} s into the pour: {} columns ({covered:.2} s at 31.25/s), {} F/T points, \
         the first {ft_from:+.3} s from the start",
        cols.len(),
        times.len()
    );
    assert!(
        covered > since - 0.5 && covered < since + 0.2,
        "{covered} s of {since} s"
    );
    assert!(ft_from.abs() < 0.3, "F/T from the start: {ft_from:+.3} s");
    let rate = times.len() as f64 / (times[times.len() - 1] - times[0]);
    assert!(rate > 15.0 && rate <= 26.0, "F/T points a second: {rate}");
    assert!(cols.iter().all(|c| c.len() == 172), "128 bytes in base64");

    // A second view shares the record: the same pour from the same start.
    let mut b = Events::open(&app, "c1").await;
    let other = b.next().await;
    assert_eq!(other["signals_from"], "pour_start");
    assert_eq!(columns(&other)[..cols.len()], cols[..], "the same columns");
    drop(b);

    // Then live: no gap, no duplicate, at the audio's pace.
    let t_last = times[times.len() - 1];
    let t0 = Instant::now();
    let (live, pts) = follow(&mut a, seq(&first), Some(t_last), Duration::from_secs(2)).await;
    let per_s = live as f64 / t0.elapsed().as_secs_f64();
    println!(
        "then live: {live} columns ({per_s:.1}/s) and {pts} F/T points in {:?}",
        t0.elapsed()
    );
    assert!((26.0..36.0).contains(&per_s), "{per_s} columns/s");
    drop(a);

    // The pour ends; opened 5 s later, the view shows it, then goes live.
    let (st, r) = call(&app, "POST", "/api/cells/c1/abort", None, None).await;
    let ended = now_ns();
    assert_eq!(st, StatusCode::OK, "{r}");
    tokio::time::sleep(Duration::from_secs(5)).await;
    let mut c = Events::open(&app, "c1").await;
    let last = c.next().await;
    assert_eq!(last["signals_from"], "pour_start");
    let kept = columns(&last).len() as f64 / COLUMNS_PER_S;
    let pour = (ended - started) as f64 / 1e9;
    println!(
        "the last pour ({pour:.2} s, then 3 s of linger) opened 5 s after its end: {kept:.2} s of columns"
    );
    assert!(
        kept > pour + 2.5 && kept < pour + 5.0,
        "{kept} s kept of {pour} s + 3 s"
    );
    assert_eq!(
        columns(&last)[..cols.len()],
        cols[..],
        "from the same start"
    );
    let t_last = *ft_times(&last).last().unwrap();
    let (live, _) = follow(&mut c, seq(&last), None, Duration::from_secs(2)).await;
    println!("then live again: {live} columns in 2 s");
    assert!(live > 40, "{live} live columns after the kept pour");
    assert!(
        t_last < ended as f64 / 1e9 + 5.0,
        "F/T kept to the linger's end"
    );
}
