//! A recording replayed through the inference service gives the estimates
//! the live run gave. Live: a simulated cell pours (commands from this test,
//! so the controller never resets the model) while the service estimates and
//! the recorder, started before the cell, writes everything. Replay: the
//! file's sensor streams, rebased to now under another site, into a second
//! service. The k-th estimates of the two runs match. And the training
//! pipeline reads the live recording as it reads dataset pours. And the training
//! pipeline reads the live recording as it reads dataset pours.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use pour_edge::bridge::BridgeConfig;
use pour_edge::load;
use pour_edge::record_agent::{self, RecordConfig};
use pour_edge::replay::Timeline;
use pour_edge::sim_agent;
use pour_edge::simcell::{SimCell, SimCellConfig, container, noise_config};
use pour_inference::service::{self, ServiceConfig};
use pour_proto::keys::{self, CellId, Stream};
use pour_proto::v1::HeightEstimate;
use pour_recording::Recording;
use pour_zenoh::decode;
use pour_zenoh::now_ns;

mod common;

fn model() -> std::path::PathBuf {
    concat!(env!("CARGO_MANIFEST_DIR"), "/../models/mpnet.onnx").into()
}

#[tokio::test(flavor = "multi_thread")]
async fn replay_through_the_service_gives_the_live_estimates() {
    let (session, other) = pour_zenoh::loopback_pair().await.unwrap();
    let _live = service::start(
        other.clone(),
        ServiceConfig {
            site: Some("lab".into()),
            model: model(),
            ..ServiceConfig::default()
        },
    )
    .await
    .expect("the service starts (ORT_DYLIB_PATH set by make test)");
    let dir = tempfile::tempdir().unwrap();
    let stop_rec = Arc::new(AtomicBool::new(false));
    let recorder = {
        let (s, stop) = (session.clone(), stop_rec.clone());
        let cfg = RecordConfig {
            keys: vec![keys::everything_of_site("lab").unwrap()],
            dir: dir.path().to_owned(),
            prefix: "lab".into(),
            rotation: Default::default(),
        };
        std::thread::spawn(move || record_agent::run(&s, &cfg, &stop))
    };
    tokio::time::sleep(Duration::from_millis(500)).await;

    let id = CellId::new("lab", "c1").unwrap();
    let sim = SimCell::new(
        SimCellConfig {
            container: container("1").unwrap(),
            liquid: pour_sim::material::Liquid::WATER,
            noise: noise_config("ego", 5.0).unwrap(),
            seed: 8,
            repeat_after_s: None,
            bridge: BridgeConfig::default(),
        },
        now_ns(),
    )
    .unwrap();
    let stop_sim = Arc::new(AtomicBool::new(false));
    let agent = {
        let (s, stop, id) = (session.clone(), stop_sim.clone(), id.clone());
        std::thread::spawn(move || sim_agent::run(&s, vec![(id, sim)], &stop))
    };
    tokio::time::sleep(Duration::from_millis(500)).await;
    for seq in 1..150u64 {
        session
            .put(id.stream(Stream::Cmd), common::start_then_heartbeat(seq))
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(40)).await;
    }
    stop_sim.store(true, Ordering::Relaxed);
    agent.join().unwrap().unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    stop_rec.store(true, Ordering::Relaxed);
    let report = recorder.join().unwrap().unwrap();
    assert_eq!(report.dropped, 0);
    let rec = Recording::read(&report.files[0]).unwrap();
    let live = &rec.cells[&id];
    assert!(
        live.estimates.len() > 300,
        "{} live estimates",
        live.estimates.len()
    );
    // One format: the training pipeline reads the live recording like a
    // simulated dataset pour (frames with air-column labels from the truth).
    let pour = pour_model::data::load_pour(&report.files[0]).expect("training data");
    println!("as training data: {} frames", pour.h_air_mm.len());
    assert!(pour.h_air_mm.len() > 300);
    assert!(pour.h_air_mm.iter().all(|h| (0.0..=130.0).contains(h)));

    // The replay, under site "replay", into a service of its own.
    let _replay_service = service::start(
        other.clone(),
        ServiceConfig {
            site: Some("replay".into()),
            model: model(),
            ..ServiceConfig::default()
        },
    )
    .await
    .unwrap();
    let replayed = CellId::new("replay", "c1").unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let _sub = other
        .declare_subscriber(replayed.stream(Stream::EstHeight))
        .callback(move |x| {
            let _ = tx.send(decode::<HeightEstimate>("est", x.payload()).unwrap());
        })
        .await
        .unwrap();
    let timeline = Arc::new(Timeline::from_recording(live).unwrap());
    let s = session.clone();
    let played = tokio::task::spawn_blocking(move || {
        load::replay(
            &s,
            &[replayed],
            &[timeline],
            false,
            false,
            1.0,
            &AtomicBool::new(false),
        )
    })
    .await
    .unwrap()
    .unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let again: Vec<HeightEstimate> = rx.try_iter().collect();
    println!(
        "live {} estimates, replay {} ({} messages replayed)",
        live.estimates.len(),
        again.len(),
        played.messages
    );
    let n = live.estimates.len().min(again.len());
    assert!(
        n + 2 >= live.estimates.len(),
        "replay gave {} of {}",
        again.len(),
        live.estimates.len()
    );
    let mut worst = 0f32;
    for (a, b) in live.estimates.iter().zip(&again) {
        worst = worst.max((a.h_air_mm - b.h_air_mm).abs());
    }
    // A run whose F/T came later than the reorder window (a loaded machine)
    // held a sample for some frame, and says so (`degraded`); the LSTM then
    // carries that frame's slightly different input on. Without one, the two
    // runs must agree to float noise; with one, still far below any error
    // that a wrong rebasing or ordering would make (millimetres).
    let degraded = |e: &[HeightEstimate]| e.iter().filter(|e| e.degraded).count();
    let (held_live, held_again) = (degraded(&live.estimates), degraded(&again));
    println!(
        "largest difference over {n} estimates: {worst:.2e} mm \
         (degraded estimates: live {held_live}, replay {held_again})"
    );
    let bound = if held_live + held_again == 0 {
        1e-3
    } else {
        5e-2
    };
    assert!(worst < bound, "{worst} mm (bound {bound} mm)");
}
