//! A stop that cannot be lost. The service (its engine, with MP-Net) pours
//! into a simulated cell whose robot bridge signs nothing off: the first STOP
//! of the pour is dropped on its way. The stop the controller repeats halts
//! the arm within 300 ms of the stop decision, no heartbeat follows the
//! stop, and the repetition ends once the bridge reports the arm still. With
//! every stop dropped, the bridge's deadman halts it within the same bound.

use pour_e2e::repo;
use pour_edge::bridge::{BridgeConfig, Motion, Reason};
use pour_edge::simcell::{SimCell, SimCellConfig};
use pour_inference::engine::{Engine, EngineConfig, Inbound, Outbound};
use pour_inference::runner::OnnxModel;
use pour_proto::keys::CellId;
use pour_proto::v1::{CommandKind, TargetRequest};
use pour_sim::container::Container;
use pour_sim::wire::WireMessage;
use prost::Message;

const T0: i64 = 1_700_000_000_000_000_000;
const MS: i64 = 1_000_000;
const STEP: i64 = 4 * MS;

/// What happened after the stop decision.
#[derive(Debug)]
struct Outcome {
    decided_ns: i64,
    halted_ns: i64,
    reason: Reason,
    after_stop: Vec<(i64, CommandKind)>,
}

/// Pours to 60 mm of air into container 1; `drop` says which STOPs of the
/// pour never reach the bridge (by their number, from 0).
fn pour(drop: impl Fn(usize) -> bool) -> Outcome {
    let model = OnnxModel::load(&repo().join("models/mpnet.onnx"))
        .expect("the model loads (ORT_DYLIB_PATH set by make test)");
    let mut engine = Engine::new(EngineConfig::default(), model);
    let cfg = SimCellConfig {
        container: Container::builtin(1).unwrap(),
        liquid: pour_sim::material::Liquid::WATER,
        noise: None,
        seed: 3,
        repeat_after_s: None,
        bridge: BridgeConfig::default(),
    };
    let mut sim = SimCell::new(cfg, T0).unwrap();
    let id = CellId::new("lab", "c1").unwrap();
    let mut out = Vec::new();
    engine.handle(&id, Inbound::Info(sim.info(&id, &[])), T0, &mut out);
    let (mut stops, mut decided, mut after_stop) = (0, None, Vec::new());
    let mut t = T0;
    while t < T0 + 60_000 * MS {
        t += STEP;
        let mut msgs = Vec::new();
        sim.advance_to(t, |m| msgs.push(m)).unwrap();
        for m in msgs {
            let inbound = match m {
                WireMessage::Audio(a) => Inbound::Audio(a.encode_to_vec()),
                WireMessage::Ft(f) => Inbound::Ft(f.encode_to_vec()),
                WireMessage::Scale(s) => Inbound::Scale(s.encode_to_vec()),
                WireMessage::Truth(_) => continue,
            };
            engine.handle(&id, inbound, t, &mut out);
        }
        engine.run_due(t, &mut out).unwrap();
        engine.tick(t, &mut out);
        for (_, o) in out.drain(..) {
            let Outbound::Robot(cmd) = o else { continue };
            let kind = CommandKind::try_from(cmd.kind).unwrap();
            if decided.is_some() {
                after_stop.push((t, kind));
            }
            if kind == CommandKind::Stop {
                decided.get_or_insert(t);
                stops += 1;
                if drop(stops - 1) {
                    continue;
                }
            }
            sim.command(&cmd, t);
        }
        if let Some(report) = sim.bridge.report(t, false) {
            engine.handle(&id, Inbound::Robot(report.encode_to_vec()), t, &mut out);
        }
        if t == T0 + 1_000 * MS {
            let (tx, _rx) = tokio::sync::oneshot::channel();
            let req = TargetRequest::start_at_h_air_mm(60.0);
            engine.handle(&id, Inbound::Target(req, tx), t, &mut out);
        }
        if let Some(d) = decided
            && t > d + 2_000 * MS
        {
            break;
        }
    }
    let decided_ns = decided.expect("the pour was stopped");
    let halt = sim
        .motions
        .iter()
        .find(|m| m.motion == Motion::Stop && m.host_ns >= decided_ns)
        .expect("the robot halted");
    Outcome {
        decided_ns,
        halted_ns: halt.host_ns,
        reason: halt.reason,
        after_stop,
    }
}

#[test]
fn the_first_stop_lost_the_robot_halts_within_300_ms() {
    let lost_first = pour(|n| n == 0);
    let took = (lost_first.halted_ns - lost_first.decided_ns) / MS;
    println!("first stop dropped: halted {took} ms after the decision ({:?})", lost_first.reason);
    assert!(took <= 300, "{took} ms");
    assert_eq!(lost_first.reason, Reason::Commanded, "the repeated stop halted it");
    assert!(
        lost_first.after_stop.iter().all(|(_, k)| *k == CommandKind::Stop),
        "only stops follow the stop: {:?}",
        lost_first.after_stop
    );
    // Acknowledged: the repetition ended long before its 5 s bound.
    let last = lost_first.after_stop.last().map_or(0, |(t, _)| *t);
    assert!(last - lost_first.decided_ns < 500 * MS, "{:?}", lost_first.after_stop);

    let all_lost = pour(|_| true);
    let took = (all_lost.halted_ns - all_lost.decided_ns) / MS;
    println!("every stop dropped: halted {took} ms after the decision ({:?})", all_lost.reason);
    assert!(took <= 300, "{took} ms");
    assert_eq!(all_lost.reason, Reason::Deadman);
}
