//! The demo's loop without Zenoh or clocks, faster than real time: a
//! simulated cell (the edge agent's `SimCell`, robot bridge included), the
//! inference engine with the committed model, and the autopilot. A cell that
//! pours again and again must reach every target, not only the first.

use std::path::PathBuf;

use pour_demo::autopilot::{Autopilot, AutopilotConfig, FinishedPour};
use pour_edge::bridge::BridgeConfig;
use pour_edge::simcell::{SimCell, SimCellConfig, container, noise_config};
use pour_inference::engine::{Engine, EngineConfig, Inbound, Outbound};
use pour_inference::runner::OnnxModel;
use pour_proto::keys::CellId;
use pour_proto::v1::{CellInfo, TargetRequest};
use pour_sim::wire::WireMessage;
use prost::Message;

const T0: i64 = 1_700_000_000_000_000_000;
const STEP_NS: i64 = 4_000_000;

/// Runs one cell for `seconds` of simulated time; returns the ended pours.
fn run(container_spec: &str, seed: u64, seconds: i64) -> Vec<FinishedPour> {
    let model = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/mpnet.onnx");
    let mut engine = Engine::new(EngineConfig::default(), OnnxModel::load(&model).unwrap());
    let id = CellId::new("demo", "c1").unwrap();
    let mut sim = SimCell::new(
        SimCellConfig {
            container: container(container_spec).unwrap(),
            liquid: pour_sim::material::Liquid::WATER,
            noise: noise_config("ego", 5.0).unwrap(),
            seed,
            repeat_after_s: Some(2.0),
            bridge: BridgeConfig::default(),
        },
        T0,
    )
    .unwrap();
    let info: CellInfo = sim.info(&id, &[]);
    let mut out = Vec::new();
    engine.handle(&id, Inbound::Info(info), T0, &mut out);
    let mut pilot = Autopilot::new(AutopilotConfig {
        rest_ns: 1_000_000_000,
    });
    let mut ended = Vec::new();
    let mut t = T0;
    while t < T0 + seconds * 1_000_000_000 {
        t += STEP_NS;
        let mut msgs = Vec::new();
        sim.advance_to(t, |m| msgs.push(m)).unwrap();
        let arrival = t + 2_000_000;
        for m in msgs {
            let inbound = match m {
                WireMessage::Audio(a) => Inbound::Audio(a.encode_to_vec()),
                WireMessage::Ft(f) => Inbound::Ft(f.encode_to_vec()),
                WireMessage::Scale(s) => Inbound::Scale(s.encode_to_vec()),
                WireMessage::Truth(g) => {
                    pilot.on_truth(&id, g);
                    continue;
                }
            };
            engine.handle(&id, inbound, arrival, &mut out);
        }
        engine.run_due(arrival, &mut out).unwrap();
        engine.tick(arrival, &mut out);
        for (_, o) in out.drain(..) {
            match o {
                Outbound::Robot(cmd) => sim.command(&cmd, arrival),
                Outbound::Status(s) => ended.extend(pilot.on_status(&id, s)),
                _ => {}
            }
        }
        for (cell, h) in pilot.due(t) {
            let (tx, _rx) = tokio::sync::oneshot::channel();
            let req = TargetRequest::start_at_h_air_mm(h);
            engine.handle(&cell, Inbound::Target(req, tx), arrival, &mut out);
        }
    }
    ended
}

#[test]
fn every_pour_of_a_repeating_cell_reaches_its_target() {
    // Containers 1-3 were trained on; 6 is unseen (its pours may miss more).
    for (container, seed, bound) in [
        ("1", 11, 5.0),
        ("2", 13, 5.0),
        ("3", 12, 5.0),
        ("6", 2, 8.0),
    ] {
        let pours = run(container, seed, 100);
        for p in &pours {
            println!("{p}");
        }
        assert!(
            pours.len() >= 3,
            "container {container}: {} pours",
            pours.len()
        );
        for p in &pours {
            let e = p.error_mm().unwrap();
            assert!(e.abs() <= bound, "container {container}: {p}");
        }
    }
}
