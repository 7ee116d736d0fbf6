//! The UR robot bridge against the URScript emulator over loopback: START
//! and heartbeats become speedj lines, and when heartbeats stop the stopj
//! arrives within 300 ms of the last one. A robot that refuses connections
//! is counted, not fatal.

use std::time::Duration;

use pour_edge::bridge::BridgeConfig;
use pour_edge::emulators::ur::UrEmulator;
use pour_edge::robot_agent::{self, RobotConfig};
use pour_edge::ur::UrMotion;
use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::CommandKind;
use pour_zenoh::now_ns;

mod common;
use common::command;

fn config(cell: &CellId, addr: String) -> RobotConfig {
    RobotConfig {
        cell: cell.clone(),
        robot_addr: addr,
        motion: UrMotion::default(),
        bridge: BridgeConfig::default(),
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn heartbeats_drive_speedj_and_silence_brings_stopj_within_300_ms() {
    let emulator = UrEmulator::start().await.unwrap();
    let (agent_session, client) = pour_zenoh::loopback_pair().await.unwrap();
    let cell = CellId::new("lab", "ur1").unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let agent = tokio::spawn(robot_agent::run(
        agent_session,
        config(&cell, emulator.addr.to_string()),
        async {
            let _ = stop_rx.await;
        },
    ));
    tokio::time::sleep(Duration::from_millis(400)).await;
    let key = cell.stream(Stream::Cmd);
    client.put(&key, vec![1u8, 2, 3]).await.unwrap();
    client
        .put(&key, command(CommandKind::Start, 1))
        .await
        .unwrap();
    let mut last_heartbeat = now_ns();
    for seq in 2..27 {
        tokio::time::sleep(Duration::from_millis(40)).await;
        last_heartbeat = now_ns();
        client
            .put(&key, command(CommandKind::Heartbeat, seq))
            .await
            .unwrap();
    }
    tokio::time::sleep(Duration::from_millis(600)).await;
    let _ = stop_tx.send(());
    let report = agent.await.unwrap().unwrap();

    let lines = emulator.lines();
    assert!(lines.len() >= 20, "{} lines", lines.len());
    assert!(lines[0].line.starts_with("speedj(["), "{:?}", lines[0]);
    let speedj = lines
        .iter()
        .filter(|l| l.line.starts_with("speedj"))
        .count();
    assert_eq!(speedj, 26, "one speedj for the start and one per heartbeat");
    let stops: Vec<_> = lines
        .iter()
        .filter(|l| l.line.starts_with("stopj"))
        .collect();
    assert_eq!(stops.len(), 1, "{lines:?}");
    let after = stops[0].time_ns - last_heartbeat;
    assert!(
        (0..=300_000_000).contains(&after),
        "stopj {} ms after the last heartbeat",
        after / 1_000_000
    );
    assert_eq!(report.malformed, 1);
    assert_eq!(report.bridge.deadman_stops, 1);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_robot_that_refuses_connections_is_counted_not_fatal() {
    // A port bound but not listening: connections to it are refused, and
    // it stays ours while the test runs (a port merely free a moment ago
    // was taken by the other test's emulated robot, which then answered).
    let socket = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    let any: std::net::SocketAddr = "127.0.0.1:0".parse().unwrap();
    socket.bind(&any.into()).unwrap();
    let addr = socket
        .local_addr()
        .unwrap()
        .as_socket()
        .unwrap()
        .to_string();
    let (agent_session, client) = pour_zenoh::loopback_pair().await.unwrap();
    let cell = CellId::new("lab", "ur2").unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let agent = tokio::spawn(robot_agent::run(
        agent_session,
        config(&cell, addr),
        async {
            let _ = stop_rx.await;
        },
    ));
    tokio::time::sleep(Duration::from_millis(400)).await;
    let key = cell.stream(Stream::Cmd);
    client
        .put(&key, command(CommandKind::Start, 1))
        .await
        .unwrap();
    client
        .put(&key, command(CommandKind::Stop, 2))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let _ = stop_tx.send(());
    let report = agent.await.unwrap().unwrap();
    assert_eq!(report.scripts_sent, 0);
    assert!(report.send_failures >= 2, "{report:?}");
    assert_eq!(report.bridge.accepted, 2);
}
