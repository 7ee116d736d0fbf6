//! The site as separate processes over Zenoh on loopback: `pour-inference`
//! and `pour-edge sim`, this test as the operator (the demo's autopilot).
//! Pours into containers 1, 2 and 3 at SNR 5 dB reach their targets within
//! 5 mm by ground truth; then the inference process is killed mid-pour and
//! the robot stops by itself through the bridge's deadman.

use std::time::{Duration, Instant};

use pour_demo::autopilot::AutopilotConfig;
use pour_e2e::{Child, CommandKeys, Watch, wait_for};
use pour_proto::keys::CellId;
use pour_zenoh::ZenohArgs;

#[tokio::test(flavor = "multi_thread")]
async fn separate_processes_pour_to_target_and_the_deadman_stops_a_dead_service() {
    let endpoint = pour_zenoh::free_loopback_endpoint().unwrap();
    let zenoh = ["--no-multicast-scouting", "--mode", "peer"];
    let keys = CommandKeys::new("lab", &["c1", "c2", "c3"]);
    let mut service = Child::spawn(
        "pour-inference",
        &[
            &zenoh[..],
            &["--listen", &endpoint, "--site", "lab"],
            &keys.args(),
        ]
        .concat(),
    );
    tokio::time::sleep(Duration::from_millis(800)).await;
    let _sim = Child::spawn(
        "pour-edge",
        &[
            &["sim", "--connect", &endpoint][..],
            &zenoh,
            &keys.args(),
            &[
                "--site",
                "lab",
                "--cells",
                "c1,c2,c3",
                "--containers",
                "1,2,3",
            ],
            &["--noise", "ego", "--snr", "5", "--repeat-after", "2"],
        ]
        .concat(),
    );
    let session = pour_zenoh::open(&ZenohArgs::loopback_connecting(vec![endpoint.clone()]))
        .await
        .unwrap();
    let c1 = CellId::new("lab", "c1").unwrap();
    let watch = Watch::start(&session, &c1).await.unwrap();
    let (tx, mut ended) = tokio::sync::mpsc::unbounded_channel();
    let pilot = pour_demo::pilot::start(
        session.clone(),
        "lab",
        AutopilotConfig {
            rest_ns: 500_000_000,
        },
        tx,
    )
    .await
    .unwrap();

    // One pour per cell, each within 5 mm of its target.
    let mut done = std::collections::BTreeMap::new();
    while done.len() < 3 {
        let p = tokio::time::timeout(Duration::from_secs(120), ended.recv())
            .await
            .expect("pours end")
            .unwrap();
        println!("{p}");
        done.entry(p.cell.to_string()).or_insert(p);
    }
    for p in done.values() {
        let e = p.error_mm().expect("ground truth");
        assert!(e.abs() <= 5.0, "{p}");
    }

    // The next pour of c1: kill the service while liquid flows.
    let flowing = wait_for(Duration::from_secs(60), || {
        watch
            .truth()
            .filter(|t| t.flow_ml_s > 5.0 && t.tilt_deg > 30.0)
    })
    .await
    .expect("c1 pours again");
    drop(pilot);
    service.kill();
    let killed = Instant::now();
    println!("killed the service at tilt {:.1} deg", flowing.tilt_deg);

    // The bridge's deadman (250 ms) stops the robot: it tilts back and the
    // flow ends, with nobody left to say so.
    let tilting_back = wait_for(Duration::from_secs(3), || {
        let s = watch.seen.lock().ok()?;
        let after: Vec<_> = s.truth.iter().filter(|(t, _)| *t > killed).collect();
        let top = after
            .iter()
            .map(|(_, g)| g.tilt_deg)
            .fold(f32::MIN, f32::max);
        // When the bottle is 2 degrees past its highest tilt, on its way back.
        after
            .iter()
            .skip_while(|(_, g)| g.tilt_deg < top)
            .find(|(_, g)| g.tilt_deg < top - 2.0)
            .map(|(t, _)| (*t - killed).as_millis())
    })
    .await
    .expect("the robot tilts back after the kill");
    println!("tilting back {tilting_back} ms after the kill");
    assert!(tilting_back < 1500, "{tilting_back} ms");
    let stopped = wait_for(Duration::from_secs(5), || {
        watch
            .truth()
            .filter(|t| t.flow_ml_s == 0.0 && t.tilt_deg < 5.0)
    })
    .await;
    assert!(stopped.is_some(), "the flow ends and the bottle is upright");
    let deadman = wait_for(Duration::from_secs(3), || {
        let s = watch.seen.lock().ok()?;
        let n = s.agent.as_ref()?["counters"]["bridge"]["deadman_stops"].as_u64()?;
        (n >= 1).then_some(n)
    })
    .await;
    assert!(
        deadman.is_some(),
        "the agent's status counts a deadman stop: {:?}",
        watch.seen.lock().unwrap().agent
    );
}
