//! A sensor stream that stalls mid-pour stops the pour: the inference
//! service (in process, its own Zenoh session) and a simulated cell whose
//! microphone goes silent while liquid flows. The service faults the pour
//! and sends a stop, which the cell's robot bridge obeys.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pour_edge::bridge::{BridgeConfig, Motion, Reason};
use pour_edge::simcell::{SimCell, SimCellConfig, container, noise_config};
use pour_inference::service::{self, ServiceConfig};
use pour_proto::keys::{CellId, Queryable, Stream};
use pour_proto::v1::{PourCommand, PourState, TargetReply, TargetRequest};
use pour_sim::wire::WireMessage;
use pour_zenoh::now_ns;
use pour_zenoh::zenoh::Wait;
use pour_zenoh::{decode, encode};

#[tokio::test(flavor = "multi_thread")]
async fn a_microphone_that_stalls_mid_pour_stops_the_pour() {
    let (service_session, cell_session) = pour_zenoh::loopback_pair().await.unwrap();
    let _svc = service::start(
        service_session,
        ServiceConfig {
            site: Some("lab".into()),
            model: pour_e2e::repo().join("models/mpnet.onnx"),
            ..ServiceConfig::default()
        },
    )
    .await
    .expect("the service starts (ORT_DYLIB_PATH set by make test)");
    let id = CellId::new("lab", "c1").unwrap();
    let watch = pour_e2e::Watch::start(&cell_session, &id).await.unwrap();

    // The cell: the edge agent's simulated cell, published by hand so the
    // microphone can be cut.
    let sim = SimCell::new(
        SimCellConfig {
            container: container("3").unwrap(),
            liquid: pour_sim::material::Liquid::WATER,
            noise: noise_config("ego", 5.0).unwrap(),
            seed: 5,
            repeat_after_s: None,
            bridge: BridgeConfig::default(),
        },
        now_ns(),
    )
    .unwrap();
    let sim = Arc::new(Mutex::new(sim));
    let mic_on = Arc::new(AtomicBool::new(true));
    let stop = Arc::new(AtomicBool::new(false));
    let s = sim.clone();
    let _cmd = cell_session
        .declare_subscriber(id.stream(Stream::Cmd))
        .callback(move |x| {
            if let (Ok(cmd), Ok(mut sim)) = (decode::<PourCommand>("cmd", x.payload()), s.lock()) {
                sim.command(&cmd, now_ns());
            }
        })
        .await
        .unwrap();
    let cell = {
        let (sim, mic_on, stop, session, id) = (
            sim.clone(),
            mic_on.clone(),
            stop.clone(),
            cell_session.clone(),
            id.clone(),
        );
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                let mut msgs = Vec::new();
                if let Ok(mut sim) = sim.lock() {
                    sim.advance_to(now_ns(), |m| msgs.push(m)).unwrap();
                }
                for m in msgs {
                    let (stream, bytes) = match m {
                        WireMessage::Audio(a) if mic_on.load(Ordering::Relaxed) => {
                            (Stream::Audio, encode(&a))
                        }
                        WireMessage::Audio(_) => continue,
                        WireMessage::Ft(f) => (Stream::Ft, encode(&f)),
                        WireMessage::Scale(x) => (Stream::Scale, encode(&x)),
                        WireMessage::Truth(t) => (Stream::Truth, encode(&t)),
                    };
                    let _ = session.put(id.stream(stream), bytes).wait();
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        })
    };
    tokio::time::sleep(Duration::from_secs(1)).await;

    // Pour to 40 mm (far off), and cut the microphone once liquid flows.
    let req = TargetRequest::start_at_h_air_mm(40.0);
    let replies = cell_session
        .get(id.queryable(Queryable::Target))
        .payload(encode(&req))
        .timeout(Duration::from_secs(3))
        .await
        .unwrap();
    let reply: TargetReply = decode(
        "reply",
        replies
            .recv_async()
            .await
            .unwrap()
            .result()
            .unwrap()
            .payload(),
    )
    .unwrap();
    assert!(reply.accepted, "{reply:?}");
    pour_e2e::wait_for(Duration::from_secs(20), || {
        watch
            .truth()
            .filter(|t| t.flow_ml_s > 5.0 && t.h_air_mm < 140.0)
    })
    .await
    .expect("liquid flows");
    mic_on.store(false, Ordering::Relaxed);
    let cut = Instant::now();
    let cut_ns = now_ns();

    // The service faults the pour, naming the stalled stream ...
    let fault = pour_e2e::wait_for(Duration::from_secs(2), || {
        watch
            .status()
            .filter(|s| s.state == PourState::Fault as i32)
    })
    .await
    .expect("the pour faults");
    println!(
        "fault after {} ms: {}",
        cut.elapsed().as_millis(),
        fault.fault_reason
    );
    assert!(
        fault.fault_reason.contains("audio"),
        "{}",
        fault.fault_reason
    );
    // ... and the robot was told to stop (not stopped by its own deadman).
    let stopped = pour_e2e::wait_for(Duration::from_secs(2), || {
        let sim = sim.lock().ok()?;
        sim.motions
            .iter()
            .find(|m| m.motion == Motion::Stop && m.host_ns > cut_ns)
            .map(|m| (m.reason, (m.host_ns - cut_ns) / 1_000_000))
    })
    .await
    .expect("a stop reaches the robot");
    println!("stop {} ms after the cut ({:?})", stopped.1, stopped.0);
    assert_eq!(stopped.0, Reason::Commanded);
    assert!(stopped.1 < 600, "{} ms", stopped.1);
    let upright = pour_e2e::wait_for(Duration::from_secs(6), || {
        watch
            .truth()
            .filter(|t| t.flow_ml_s == 0.0 && t.tilt_deg < 5.0)
    })
    .await;
    let left = upright.expect("the flow ends").h_air_mm;
    assert!(
        left > 45.0,
        "stopped well before the target: {left:.1} mm of air"
    );
    stop.store(true, Ordering::Relaxed);
    cell.join().unwrap();
}
