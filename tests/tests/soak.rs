//! Soak (issue 26, point 13): a site of cells served by one
//! `pour-inference` process with a pour log, while a stranger publishes
//! well-formed audio for cell ids it invents, a new one each time. Some
//! cells are simulated in closed loop (`pour-edge sim`, kept pouring by the
//! autopilot); the rest replay recorded pours (`pour-edge load`), which
//! costs the generator far less (one simulator thread keeps up with about a
//! dozen closed-loop cells here). Over the whole run:
//! - no cell's audio or F/T has a hole at the service (`gaps` 0);
//! - every pour the autopilot saw end is in the pour log;
//! - the service's resident memory is flat over the run's second half
//!   (under 5 MB of growth) and grows under 50 MB in all;
//! - a real cell's estimates leave the service with a latency p99 under
//!   100 ms: from the arrival here of the audio frame an estimate is of
//!   (the cell's own lateness, a simulator sharing two cores with the rest in
//!   a debug build, is not the service's) to the estimate's arrival here;
//!   the whole latency from the sample's acquisition is reported beside it.
//!
//! CI: 8 cells (all simulated) for 60 s and 10^4 invented ids. `make soak`
//! sets `POUR_SOAK_CELLS=100 POUR_SOAK_S=600 POUR_SOAK_IDS=100000` (8 of the
//! 100 simulated, `POUR_SOAK_SIM`) and runs the release build.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pour_demo::autopilot::FinishedPour;
use pour_e2e::{Child, CommandKeys};
use pour_inference::pourlog::PourLog;
use pour_proto::keys::{self, CellId, Stream};
use pour_proto::v1::{AudioFrame, HeightEstimate};
use pour_zenoh::{decode, encode, now_ns};

fn setting(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// One well-formed hop of silence for cell `cell`.
fn invented_audio(cell: &str) -> (String, Vec<u8>) {
    let key = CellId::new("lab", cell).map(|c| c.stream(Stream::Audio));
    let frame = AudioFrame {
        sample_rate_hz: 16_000,
        first_sample_index: 0,
        first_sample_time_ns: now_ns(),
        pcm_s16le: vec![0; 512],
        ..AudioFrame::default()
    };
    (key.unwrap_or_default(), encode(&frame).to_vec())
}

#[tokio::test(flavor = "multi_thread")]
async fn a_long_run_loses_nothing_and_holds_its_memory() {
    let cells = setting("POUR_SOAK_CELLS", 8) as usize;
    let simulated = (setting("POUR_SOAK_SIM", 8) as usize).min(cells);
    let run = Duration::from_secs(setting("POUR_SOAK_S", 60));
    let invented = setting("POUR_SOAK_IDS", 10_000);
    let names: Vec<String> = (0..simulated).map(|i| format!("c{i:03}")).collect();
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let (router, endpoint) = pour_e2e::router_here().await;
    let client = pour_e2e::client_of(&endpoint);
    let keys = CommandKeys::new("lab", &refs);
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("pours.db");
    let service = Child::spawn(
        "pour-inference",
        &[
            &client[..],
            &[
                "--site",
                "lab",
                "--unsharded",
                "--pour-log",
                db.to_str().unwrap(),
            ],
            &keys.args(),
        ]
        .concat(),
    );
    let _sim = pour_e2e::spawn_sim(&endpoint, &keys, &refs, "1,2,3");
    let replayed = (cells - simulated).to_string();
    let seconds = (run.as_secs() + 30).to_string();
    let _load = (cells > simulated).then(|| {
        let args = [
            &["load"][..],
            &pour_e2e::client_of(&endpoint),
            &["--site", "lab", "--cells", &replayed, "--prefix", "r"],
            &["--seconds", &seconds],
        ]
        .concat();
        Child::spawn("pour-edge", &args)
    });
    // A real cell's estimate latencies, as heard here.
    // (acquisition, heard), ns.
    let latencies: Arc<Mutex<Vec<(i64, i64)>>> = Arc::default();
    let l = latencies.clone();
    let _est = router
        .declare_subscriber(
            CellId::new("lab", "c000")
                .unwrap()
                .stream(Stream::EstHeight),
        )
        .callback(move |s| {
            if let Ok(e) = decode::<HeightEstimate>("estimate", s.payload()) {
                l.lock().unwrap().push((e.acquisition_time_ns, now_ns()));
            }
        })
        .await
        .unwrap();
    // ...and when its audio frames arrive, by their last sample's time.
    let arrivals: Arc<Mutex<BTreeMap<i64, i64>>> = Arc::default();
    let a = arrivals.clone();
    let _audio = router
        .declare_subscriber(CellId::new("lab", "c000").unwrap().stream(Stream::Audio))
        .callback(move |s| {
            if let Ok(f) = decode::<AudioFrame>("audio", s.payload()) {
                let samples = (f.pcm_s16le.len() / 2) as i64;
                let span_ns = samples * 1_000_000_000 / i64::from(f.sample_rate_hz.max(1));
                a.lock()
                    .unwrap()
                    .insert(f.first_sample_time_ns + span_ns, now_ns());
            }
        })
        .await
        .unwrap();
    let stats: Arc<Mutex<Option<serde_json::Value>>> = Arc::default();
    let st = stats.clone();
    let _stats = router
        .declare_subscriber(keys::service_stats("lab").unwrap())
        .callback(move |s| {
            *st.lock().unwrap() = serde_json::from_slice(&s.payload().to_bytes()).ok();
        })
        .await
        .unwrap();
    let (tx, mut ended) = tokio::sync::mpsc::unbounded_channel::<FinishedPour>();
    let pilot = pour_e2e::brisk_pilot(&router, tx).await;

    let started = Instant::now();
    let pid = service.0.id().to_string();
    let mut rss = Vec::new();
    let mut sample = tokio::time::interval(Duration::from_secs(5));
    let mut stranger = tokio::time::interval(run / invented.max(1) as u32);
    let mut sent = 0u64;
    while started.elapsed() < run {
        tokio::select! {
            _ = sample.tick() => rss.push((started.elapsed(), pour_e2e::fuzz::rss_kib_of(&pid))),
            _ = stranger.tick(), if sent < invented => {
                let (key, payload) = invented_audio(&format!("x{sent:07}"));
                let _ = router.put(key, payload).await;
                sent += 1;
            }
        }
    }
    rss.push((started.elapsed(), pour_e2e::fuzz::rss_kib_of(&pid)));
    drop(pilot);
    let mut finished = Vec::new();
    while let Ok(p) = ended.try_recv() {
        finished.push(p);
    }
    // Give the last pours' records a moment to reach the log.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let snapshot = stats.lock().unwrap().clone().expect("the service's stats");
    let gaps: BTreeMap<String, u64> = snapshot["cells"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|c| c["cell"].as_str().is_some_and(|c| !c.starts_with("lab/x")))
        .map(|c| {
            (
                c["cell"].as_str().unwrap_or("").to_owned(),
                c["gaps"].as_u64().unwrap_or(0),
            )
        })
        .collect();
    drop(service);
    let log = PourLog::open(&db).unwrap();
    let rows = log.query(None, 0, i64::MAX, 100_000).unwrap();
    let lost: Vec<String> = finished
        .iter()
        .filter(|p| {
            !rows
                .iter()
                .any(|r| r.cell == p.cell.to_string() && r.pour_id == p.pour_id)
        })
        .map(|p| format!("{} #{}", p.cell, p.pour_id))
        .collect();
    let p99 = |mut v: Vec<i64>| {
        v.sort_unstable();
        v.get(v.len() * 99 / 100).copied().unwrap_or(i64::MAX) as f64 / 1e6
    };
    let estimates = latencies.lock().unwrap().clone();
    let frames = arrivals.lock().unwrap().clone();
    let total_p99_ms = p99(estimates.iter().map(|(acq, at)| at - acq).collect());
    // The frame an estimate is of: the first to end at its acquisition (a
    // millisecond's slack for the resampler's rounding).
    let service_p99_ms = p99(estimates
        .iter()
        .filter_map(|(acq, at)| {
            let (_, heard) = frames.range(acq - 1_000_000..).next()?;
            Some(at - heard)
        })
        .collect());
    let kib = |i: usize| rss[i].1 as i64;
    let half = rss.len() / 2;
    let (first, mid, last) = (kib(1.min(rss.len() - 1)), kib(half), kib(rss.len() - 1));
    let summary = format!(
        "{cells} cells, {:?}, {sent} invented ids: {} pours ended, {} lost; gaps {:?}; \
         c000 estimates ({}) p99 {service_p99_ms:.1} ms after their frame, \
         {total_p99_ms:.1} ms after its acquisition; service RSS {} -> {} -> {} MiB",
        run,
        finished.len(),
        lost.len(),
        gaps.values().filter(|g| **g > 0).count(),
        estimates.len(),
        first / 1024,
        mid / 1024,
        last / 1024
    );
    println!("{summary}");
    // Each failure carries the summary: CI's log may keep only the panic.
    assert_eq!(
        gaps.len(),
        cells,
        "every real cell in the service's stats: {gaps:?}; {summary}"
    );
    assert!(gaps.values().all(|g| *g == 0), "{gaps:?}; {summary}");
    assert!(
        lost.is_empty(),
        "pours missing from the log: {lost:?}; {summary}"
    );
    assert!(
        finished.len() >= simulated,
        "{} pours ended; {summary}",
        finished.len()
    );
    assert!(
        service_p99_ms < 100.0,
        "c000's estimates p99 {service_p99_ms:.1} ms after their frame; {summary}"
    );
    assert!(
        last - mid < 5 * 1024,
        "RSS grew over the second half: {rss:?}; {summary}"
    );
    assert!(last - first < 50 * 1024, "RSS grew: {rss:?}; {summary}");
}
