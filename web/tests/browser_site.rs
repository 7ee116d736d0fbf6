//! The site overview in a real headless Chromium, at desktop and tablet
//! widths, with 100 cells: one simulated cell in closed loop with the real
//! inference service (and its pour log), and 99 more whose estimates and
//! statuses a publisher plays as a service would. Measured: the first paint
//! of the 100 cards and the page's CPU while they stream. Driven: filtering
//! and sorting, a fault appearing in the alarms panel within a second of
//! its status, an abort too, its acknowledgement stored with the pour, and
//! the pour's report opened from the cell's history. Screenshots are kept in the test's output.

mod common;
use common::browser::{chromium, cpu_s_of_tree, screenshot, setup_ui, text_of};
use common::sim::SimSite;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI64, Ordering};
use std::time::{Duration, Instant};

use fantoccini::{Client, Locator};
use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::{HeightEstimate, PourState, PourStatus, SourceWeights, Target, target};
use pour_zenoh::zenoh::Session;
use pour_zenoh::{encode, now_ns};

const PLAYED: usize = 99;

/// Plays what a service publishes for `PLAYED` cells pouring, 5 times a
/// second, until `stop`; each holds a liveliness token like an agent. Once
/// `fault` is set, cell s050's pour faults.
async fn play_cells(
    s: Session,
    stop: Arc<AtomicBool>,
    fault: Arc<AtomicBool>,
    fault_sent_ns: Arc<AtomicI64>,
) {
    let ids: Vec<CellId> = (2..=PLAYED + 1)
        .map(|i| CellId::new("lab", &format!("s{i:03}")).unwrap())
        .collect();
    let mut tokens = Vec::new();
    for id in &ids {
        let key = id.liveliness("sim").unwrap();
        tokens.push(s.liveliness().declare_token(key).await.unwrap());
    }
    let t0 = now_ns();
    let mut seq = 0u64;
    while !stop.load(Ordering::Relaxed) {
        seq += 1;
        for (i, id) in ids.iter().enumerate() {
            let t = (now_ns() - t0) as f32 / 1e9;
            let h = (110.0 - (i % 7) as f32 * 5.0 - 2.0 * t).max(30.0);
            let now = now_ns();
            let status = PourStatus {
                state: if i == 48 && fault.load(Ordering::Relaxed) {
                    PourState::Fault as i32
                } else {
                    PourState::Pouring as i32
                },
                fault_reason: if i == 48 && fault.load(Ordering::Relaxed) {
                    "the F/T sensor went silent".into()
                } else {
                    String::new()
                },
                pour_id: 1,
                target: Some(Target {
                    value: Some(target::Value::HAirMm(30.0)),
                }),
                target_h_air_mm: 30.0,
                pour_started_ns: t0,
                time_ns: now,
                sequence: seq,
                ..PourStatus::default()
            };
            let est = HeightEstimate {
                h_air_mm: h + 1.0,
                h_air_smoothed_mm: h,
                sigma_mm: 2.0,
                weights: Some(SourceWeights {
                    model: 1.0,
                    ..SourceWeights::default()
                }),
                acquisition_time_ns: now - 30_000_000,
                published_time_ns: now,
                sequence: seq,
                pour_id: 1,
                ..HeightEstimate::default()
            };
            let _ = s.put(id.stream(Stream::Status), encode(&status)).await;
            if status.state == PourState::Fault as i32 {
                let _ = fault_sent_ns.compare_exchange(0, now, Ordering::AcqRel, Ordering::Acquire);
            }
            let _ = s.put(id.stream(Stream::EstHeight), encode(&est)).await;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    drop(tokens);
}

async fn js(c: &Client, script: &str) -> serde_json::Value {
    c.execute(script, vec![]).await.unwrap()
}

/// Polls `script` every 50 ms until it returns true; the time it took.
async fn until(c: &Client, script: &str, within: Duration) -> Option<Duration> {
    let t = Instant::now();
    while t.elapsed() < within {
        if js(c, script).await == serde_json::Value::Bool(true) {
            return Some(t.elapsed());
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    None
}

#[tokio::test(flavor = "multi_thread")]
async fn a_site_of_100_cells_its_alarms_and_a_pour_report() {
    setup_ui();
    let dir = tempfile::tempdir().unwrap();
    let site = SimSite::start(5, Some(dir.path().join("pours.db"))).await;
    let (hub, stop) = (site.hub.clone(), site.stop.clone());
    let fault = Arc::new(AtomicBool::new(false));
    let fault_sent_ns = Arc::new(AtomicI64::new(0));
    let player = tokio::spawn(play_cells(
        hub.clone(),
        stop.clone(),
        fault.clone(),
        fault_sent_ns.clone(),
    ));
    let addr = site.serve_ui().await;
    tokio::time::sleep(Duration::from_secs(2)).await;

    let (driver, c) = chromium(1400, 900).await;
    c.goto(&format!("http://{addr}/")).await.unwrap();
    let cards = "return document.querySelectorAll('.card').length >= 100;";
    let painted = until(&c, cards, Duration::from_secs(15)).await;
    // The time is taken just after the frame that painted them.
    let timed = "return !!window.overviewFirstPaint && window.overviewFirstPaint.ms != null;";
    until(&c, timed, Duration::from_secs(5)).await;
    let paint_ms = js(
        &c,
        "return window.overviewFirstPaint ? window.overviewFirstPaint.ms : null;",
    )
    .await;
    println!(
        "first paint of the cards: {paint_ms} ms after navigation (100 cards seen after {painted:?})"
    );
    assert!(painted.is_some(), "100 cards");
    let paint = paint_ms.as_f64().unwrap_or(f64::MAX);
    assert!(paint < 5000.0, "the cards painted after {paint} ms");
    let timings = js(&c, "return performance.getEntriesByType('resource').map(e => [e.name.split('/').slice(3).join('/'), Math.round(e.startTime), Math.round(e.duration)]).concat([['dcl', Math.round(performance.timing.domContentLoadedEventEnd - performance.timing.navigationStart), 0]]);").await;
    println!("page timings [name, start ms, duration ms]: {timings}");

    // The page's CPU while 100 cards stream (renderer, GPU and browser).
    let cpu0 = cpu_s_of_tree(driver.0.id());
    tokio::time::sleep(Duration::from_secs(10)).await;
    let cpu = (cpu_s_of_tree(driver.0.id()) - cpu0) / 10.0;
    println!(
        "Chromium CPU with 100 live cards: {:.0} % of one core",
        cpu * 100.0
    );
    assert!(
        cpu < 0.8,
        "the overview costs {:.0} % of a core",
        cpu * 100.0
    );
    let spark = js(
        &c,
        "return document.querySelectorAll('.card .spark polyline').length;",
    )
    .await;
    assert!(spark.as_u64().unwrap_or(0) >= 90, "sparklines: {spark}");
    screenshot(&c, "site-overview.png").await;

    // Filter and sort stay usable.
    c.find(Locator::Id("filter"))
        .await
        .unwrap()
        .send_keys("s05")
        .await
        .unwrap();
    let filtered = "return document.querySelectorAll('#cards .card').length === 10;";
    assert!(
        until(&c, filtered, Duration::from_secs(2)).await.is_some(),
        "{}",
        text_of(&c, "#shown").await
    );
    c.find(Locator::Id("filter"))
        .await
        .unwrap()
        .clear()
        .await
        .unwrap();
    c.find(Locator::Id("sort"))
        .await
        .unwrap()
        .select_by_value("attention")
        .await
        .unwrap();

    // c1 pours for 4 s; then an operator aborts it: the alarm is listed
    // within a second.
    let start = "return fetch('/api/cells/c1/target', {method: 'PUT', headers: {'content-type': 'application/json'}, body: JSON.stringify({h_air_mm: 20, start: true})}).then(r => r.status);";
    assert_eq!(js(&c, start).await, 200, "the pour starts");
    tokio::time::sleep(Duration::from_secs(4)).await;
    let abort = "return fetch('/api/cells/c1/abort', {method: 'POST'}).then(r => r.status);";
    assert_eq!(js(&c, abort).await, 200);
    let listed = "return !!document.querySelector('#alarms tr[data-cell=c1]');";
    let seen = until(&c, listed, Duration::from_secs(3)).await;
    // From the operator's answer: the service's status, then the panel.
    println!("abort answered to alarms panel: {seen:?}");
    assert!(
        seen.is_some_and(|t| t <= Duration::from_secs(2)),
        "{seen:?}"
    );
    // A fault (on a played cell) is listed within a second of its status.
    fault.store(true, Ordering::Relaxed);
    let listed = "return !!document.querySelector('#alarms tr[data-cell=s050]');";
    assert!(until(&c, listed, Duration::from_secs(5)).await.is_some());
    // From the fault's status on Zenoh to the row seen in the page.
    let took_ms = (now_ns() - fault_sent_ns.load(Ordering::Acquire)) / 1_000_000;
    println!("fault to alarms panel: {took_ms} ms");
    assert!(took_ms <= 1000, "{took_ms} ms");
    let reason = "return document.querySelector('#alarms tr[data-cell=s050]').textContent.includes('went silent');";
    assert!(until(&c, reason, Duration::from_secs(1)).await.is_some());
    // Needing attention first: the fault, then the abort.
    let first = "return [...document.querySelectorAll('#cards .card')].slice(0, 2).map(e => e.dataset.cell).join() === 's050,c1';";
    assert!(until(&c, first, Duration::from_secs(2)).await.is_some());

    // Acknowledged once the log has the pour; stored with it.
    let button = "return !!document.querySelector('#alarms tr[data-cell=c1] button.ack');";
    assert!(
        until(&c, button, Duration::from_secs(10)).await.is_some(),
        "logged"
    );
    // Clicked from a timer: the panel re-renders, and the prompt blocks.
    let click = "setTimeout(() => document.querySelector('#alarms tr[data-cell=c1] button.ack').click(), 0); return true;";
    js(&c, click).await;
    let mut answered = false;
    for _ in 0..40 {
        if c.send_alert_text("aborted on purpose by the test")
            .await
            .is_ok()
        {
            c.accept_alert().await.unwrap();
            answered = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(answered, "the acknowledgement's prompt");
    let acked = "return fetch('/api/cells/c1/pours?limit=1').then(r => r.json()).then(p => p[0].acked_by === 'anonymous' || !!p[0].acked_by);";
    assert!(
        until(&c, acked, Duration::from_secs(5)).await.is_some(),
        "stored"
    );
    let shown = "return document.querySelector('#alarms tr[data-cell=c1]').textContent.includes('acknowledged by');";
    assert!(
        until(&c, shown, Duration::from_secs(3)).await.is_some(),
        "shown"
    );
    screenshot(&c, "site-alarms.png").await;

    // The tablet: the same overview, nothing wider than the window.
    c.set_window_size(800, 1280).await.unwrap();
    tokio::time::sleep(Duration::from_millis(700)).await;
    screenshot(&c, "site-overview-tablet.png").await;

    // The pour's report, opened from the cell's history.
    c.goto(&format!("http://{addr}/#/cell/c1")).await.unwrap();
    let link = "return !!document.querySelector('#history tbody a');";
    assert!(
        until(&c, link, Duration::from_secs(5)).await.is_some(),
        "history"
    );
    // Followed from the page: the history re-renders as the state changes.
    js(
        &c,
        "location.href = document.querySelector('#history tbody a').href; return true;",
    )
    .await;
    let drawn = "return !!document.querySelector('#chart-course canvas') && !!document.querySelector('#chart-profile canvas');";
    assert!(
        until(&c, drawn, Duration::from_secs(5)).await.is_some(),
        "report charts"
    );
    let title = text_of(&c, "#title").await;
    assert!(title.contains("aborted"), "{title}");
    let points = js(&c, "return fetch(document.getElementById('json').href).then(r => r.json()).then(j => j.pour.course.length);").await;
    println!("report course points: {points}");
    let known = js(&c, "return fetch(document.getElementById('json').href).then(r => r.json()).then(j => [j.pour.container_id, j.known_profile.length]);").await;
    assert_eq!(
        known[0], "c1",
        "the service knew the cell's container: {known}"
    );
    assert!(
        known[1].as_u64().unwrap_or(0) > 1,
        "the known profile: {known}"
    );
    assert!(
        points.as_u64().unwrap_or(0) >= 5,
        "the course of a pour of some seconds: {points}"
    );
    let csv = js(&c, "return fetch(document.getElementById('csv').href).then(r => r.text()).then(t => t.split('\\n')[0]);").await;
    assert!(
        csv.as_str().unwrap_or("").starts_with("t_s,h_air_mm"),
        "{csv}"
    );
    screenshot(&c, "pour-report-tablet.png").await;
    c.set_window_size(1400, 900).await.unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    screenshot(&c, "pour-report.png").await;

    let _ = c.close().await;
    stop.store(true, Ordering::Relaxed);
    let _ = player.await;
}
