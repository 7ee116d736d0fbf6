//! The simulated cell agent over Zenoh on loopback: it describes itself,
//! publishes its streams at their real rates with continuous sequences,
//! places the container the service names,
//! pours on START, survives garbage on its command key, and its robot stops
//! by itself within 300 ms of the last heartbeat.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use pour_edge::bridge::{BridgeConfig, Motion, Reason};
use pour_edge::sim_agent;
use pour_edge::simcell::{SimCell, SimCellConfig, container};
use pour_proto::keys::{CellId, Queryable, Stream};
use pour_proto::v1::{
    AudioFrame, CellInfo, CommandKind, GroundTruth, PourState, PourStatus, WrenchBatch,
};
use pour_zenoh::now_ns;
use pour_zenoh::{decode, encode};

mod common;

#[tokio::test(flavor = "multi_thread")]
async fn a_simulated_cell_pours_on_command_and_its_deadman_stops_it() {
    let (agent_session, client) = pour_zenoh::loopback_pair().await.unwrap();
    let id = CellId::new("lab", "sim1").unwrap();
    let cfg = SimCellConfig {
        container: container("1").unwrap(),
        liquid: pour_sim::material::Liquid::WATER,
        noise: None,
        seed: 3,
        repeat_after_s: None,
        bridge: BridgeConfig::default(),
    };
    let sim = SimCell::new(cfg, now_ns()).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let agent = {
        let (stop, s) = (stop.clone(), agent_session.clone());
        let id = id.clone();
        std::thread::spawn(move || sim_agent::run(&s, vec![(id, sim)], &stop))
    };

    let (audio, _audio_sub) =
        common::collect::<AudioFrame>(&client, id.stream(Stream::Audio)).await;
    let (ft, _ft_sub) = common::collect::<WrenchBatch>(&client, id.stream(Stream::Ft)).await;
    let (truth, _truth_sub) =
        common::collect::<GroundTruth>(&client, id.stream(Stream::Truth)).await;
    tokio::time::sleep(Duration::from_millis(500)).await;

    // It describes itself.
    let replies = client
        .get(id.queryable(Queryable::Info))
        .timeout(Duration::from_secs(3))
        .await
        .unwrap();
    let reply = replies.recv_async().await.expect("an info reply");
    let info: CellInfo = decode("info", reply.result().unwrap().payload()).unwrap();
    assert!(info.simulated && info.has_scale);
    assert_eq!(info.container.unwrap().id, "c1");
    assert_eq!(info.agents, vec!["sim".to_owned()]);

    // Between pours it places the container the service's status names
    // (an operator's choice); names that are no built-in change nothing.
    for (named, want) in [("c6", "c6"), ("mug", "c6")] {
        let status = PourStatus {
            state: PourState::Idle as i32,
            container_id: named.into(),
            ..PourStatus::default()
        };
        client
            .put(id.stream(Stream::Status), encode(&status))
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        let replies = client
            .get(id.queryable(Queryable::Info))
            .timeout(Duration::from_secs(3))
            .await
            .unwrap();
        let reply = replies.recv_async().await.expect("an info reply");
        let info: CellInfo = decode("info", reply.result().unwrap().payload()).unwrap();
        assert_eq!(info.container.unwrap().id, want, "after {named}");
    }

    // Garbage on the command key is survived.
    client
        .put(id.stream(Stream::Cmd), vec![0xffu8; 9])
        .await
        .unwrap();

    // Start, heartbeats every 40 ms for 2.5 s, then silence.
    client
        .put(
            id.stream(Stream::Cmd),
            common::command(CommandKind::Start, 1),
        )
        .await
        .unwrap();
    let mut last_heartbeat = now_ns();
    for seq in 2..64 {
        tokio::time::sleep(Duration::from_millis(40)).await;
        last_heartbeat = now_ns();
        client
            .put(
                id.stream(Stream::Cmd),
                common::command(CommandKind::Heartbeat, seq),
            )
            .await
            .unwrap();
    }
    tokio::time::sleep(Duration::from_millis(700)).await;
    stop.store(true, Ordering::Relaxed);
    let done = agent.join().unwrap().unwrap();
    let f = &done[0];
    assert_eq!(f.bad_commands, 1);

    let motions = &f.sim.motions;
    assert_eq!(motions.len(), 2, "{motions:?}");
    assert_eq!(
        (motions[0].motion, motions[0].reason),
        (Motion::Start, Reason::Commanded)
    );
    assert_eq!(motions[1].motion, Motion::Stop);
    assert_ne!(motions[1].reason, Reason::Commanded);
    let after = motions[1].host_ns - last_heartbeat;
    assert!(
        (0..=300_000_000).contains(&after),
        "stopped {} ms after the last heartbeat",
        after / 1_000_000
    );

    // The streams: real rates, continuous sequences, the robot really tilted.
    let audio = audio.lock().unwrap();
    let ft = ft.lock().unwrap();
    let truth = truth.lock().unwrap();
    let span_s =
        (audio.last().unwrap().first_sample_time_ns - audio[0].first_sample_time_ns) as f64 / 1e9;
    let audio_rate = (audio.len() - 1) as f64 / span_s;
    assert!(
        (audio_rate - 62.5).abs() < 1.0,
        "{audio_rate} audio frames/s"
    );
    assert!(audio.windows(2).all(|w| w[1].sequence == w[0].sequence + 1));
    assert!(
        ft.windows(2)
            .all(|w| w[1].first_sample_index == w[0].first_sample_index + 8)
    );
    assert!(
        audio
            .iter()
            .all(|a| a.sample_rate_hz == 16_000 && a.pcm_s16le.len() == 512)
    );
    let max_tilt = truth.iter().map(|t| t.tilt_deg).fold(0.0f32, f32::max);
    assert!(max_tilt > 20.0, "the robot tilted to {max_tilt} deg");
}
