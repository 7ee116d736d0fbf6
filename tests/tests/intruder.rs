//! A peer without the cell's command key, on the embedded demo's own Zenoh
//! port (as an outsider reaches `make demo --no-autopilot`): its START and
//! heartbeats never move the simulated robot, and commands the service
//! really signed, played again after its pour, are refused too. The robot
//! bridge counts and reports both (`pour/v1/{site}/{cell}/robot`).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use pour_demo::embedded::{self, DemoConfig};
use pour_e2e::{Watch, repo, wait_for};
use pour_proto::keys::{CellId, Queryable, Stream};
use pour_proto::v1::{CommandKind, PourCommand, RobotState, TargetReply, TargetRequest};
use pour_zenoh::zenoh::Session;
use pour_zenoh::{ZenohArgs, decode, encode, now_ns};

async fn query(session: &Session, key: &str, payload: Vec<u8>) -> TargetReply {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(Duration::from_secs(3))
        .await
        .unwrap();
    let reply = replies.recv_async().await.expect("a reply");
    decode(key, reply.result().expect("an ok reply").payload()).unwrap()
}

/// Liquid left the bottle or the arm tilted since `watch` began.
fn moved(watch: &Watch) -> bool {
    let seen = watch.seen.lock().unwrap();
    seen.truth
        .iter()
        .any(|(_, t)| t.flow_ml_s > 0.0 || t.in_flight_ml > 0.0 || t.tilt_deg > 1.0)
}

#[tokio::test(flavor = "multi_thread")]
async fn an_intruder_and_a_replay_never_move_the_robot() {
    let cfg = DemoConfig {
        cells: vec![("c1".to_owned(), "1".to_owned())],
        noise: "none".into(),
        autopilot: None,
        zenoh: ZenohArgs::loopback(),
        http: "127.0.0.1:0".parse().unwrap(),
        model: repo().join("models/mpnet.onnx"),
        ui: repo().join("web/ui"),
        ..DemoConfig::default()
    };
    let demo = embedded::start(cfg).await.expect("the demo starts");
    let outsider = pour_zenoh::open(&ZenohArgs::loopback_connecting(vec![
        demo.zenoh_endpoint.clone(),
    ]))
    .await
    .unwrap();
    let cell = CellId::new("demo", "c1").unwrap();
    let cmd_key = cell.stream(Stream::Cmd);
    let signed: Arc<Mutex<Vec<PourCommand>>> = Arc::default();
    let robot: Arc<Mutex<Option<RobotState>>> = Arc::default();
    let (s, r) = (signed.clone(), robot.clone());
    let _cmds = outsider
        .declare_subscriber(&cmd_key)
        .callback(move |x| {
            if let Ok(c) = decode::<PourCommand>("cmd", x.payload())
                && c.issuer != "intruder"
            {
                s.lock().unwrap().push(c);
            }
        })
        .await
        .unwrap();
    let _robot = outsider
        .declare_subscriber(cell.stream(Stream::Robot))
        .callback(move |x| {
            if let Ok(state) = decode::<RobotState>("robot", x.payload()) {
                *r.lock().unwrap() = Some(state);
            }
        })
        .await
        .unwrap();
    let watch = Watch::start(&outsider, &cell).await.unwrap();
    wait_for(Duration::from_secs(20), || watch.truth())
        .await
        .expect("the cell runs");
    let state = || robot.lock().unwrap().clone().unwrap_or_default();

    // The intruder: START, then heartbeats for 2 s, without a key (deadline 0
    // as in the review's attack, then with deadlines that look right).
    for seq in 1..=50u64 {
        let now = now_ns();
        let cmd = PourCommand {
            kind: if seq <= 2 {
                CommandKind::Start
            } else {
                CommandKind::Heartbeat
            } as i32,
            pour_id: 1,
            issued_time_ns: now,
            deadline_ns: if seq == 1 { 0 } else { now + 250_000_000 },
            sequence: 1_000 + seq,
            issuer: "intruder".into(),
            mac: if seq % 2 == 0 {
                vec![7; 32]
            } else {
                Vec::new()
            },
        };
        outsider.put(&cmd_key, encode(&cmd)).await.unwrap();
        tokio::time::sleep(Duration::from_millis(40)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(!moved(&watch), "the intruder moved the robot");
    let refused = wait_for(Duration::from_secs(3), || {
        let s = state();
        (s.refused_unauthenticated >= 50).then_some(s)
    })
    .await;
    assert!(refused.is_some(), "refusals reported: {:?}", state());
    assert!(!state().moving);

    // A real pour, signed by the service, aborted after a second.
    let control = cell.queryable(Queryable::Control);
    let target = TargetRequest::start_at_h_air_mm(60.0);
    let r = query(
        &outsider,
        &cell.queryable(Queryable::Target),
        encode(&target),
    )
    .await;
    assert!(r.accepted, "{r:?}");
    wait_for(Duration::from_secs(5), || moved(&watch).then_some(()))
        .await
        .expect("it pours");
    tokio::time::sleep(Duration::from_secs(1)).await;
    let abort = PourCommand {
        kind: CommandKind::Abort as i32,
        ..PourCommand::default()
    };
    assert!(query(&outsider, &control, encode(&abort)).await.accepted);
    wait_for(Duration::from_secs(3), || (!state().moving).then_some(()))
        .await
        .expect("halted");
    let recorded = signed.lock().unwrap().clone();
    assert!(
        recorded.iter().any(|c| c.kind == CommandKind::Start as i32),
        "the service's start was heard"
    );
    assert!(recorded.iter().all(|c| c.mac.len() == 32), "all signed");
    // Wait until the liquid has settled, then play every signed command again.
    tokio::time::sleep(Duration::from_secs(3)).await;
    watch.seen.lock().unwrap().truth.clear();
    let replayed_before = state().refused_replayed;
    for c in recorded
        .iter()
        .filter(|c| c.kind != CommandKind::Abort as i32)
    {
        outsider.put(&cmd_key, encode(c)).await.unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(!moved(&watch), "a replayed command moved the robot");
    let replays = recorded
        .iter()
        .filter(|c| c.kind != CommandKind::Abort as i32)
        .count() as u64;
    let after = wait_for(Duration::from_secs(3), || {
        let s = state();
        (s.refused_replayed >= replayed_before + replays).then_some(s)
    })
    .await;
    assert!(after.is_some(), "{replays} replays, reported {:?}", state());
    println!(
        "intruder: {} refused unauthenticated; {replays} replays refused; robot still",
        state().refused_unauthenticated
    );
    demo.shutdown().await.unwrap();
}
