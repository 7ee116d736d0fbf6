//! A container's end correction through the engine and the pour log: a pour
//! that hears its resonance teaches the book, the log keeps it across a
//! restart, the next pour's status shows it (for the dashboard), and a
//! reset forgets it in both.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use pour_inference::cell::Calibrations;
use pour_inference::engine::{Engine, EngineConfig, Inbound, Outbound, PourSummary};
use pour_inference::pourlog::PourLog;
use pour_inference::runner::OnnxModel;
use pour_proto::keys::CellId;
use pour_proto::v1::{CellInfo, CommandKind, PourState, Target, TargetRequest};
use pour_sim::cell::{Cell, Scenario, StepOutput};
use pour_sim::container::Container;
use pour_sim::robot::RobotCommand;
use pour_sim::wire::{WireEncoder, WireMessage};
use prost::Message;

const T0: i64 = 1_700_000_000_000_000_000;

fn engine(book: &Arc<Mutex<Calibrations>>) -> Engine {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/mpnet.onnx");
    Engine::new(EngineConfig::default(), OnnxModel::load(&path).unwrap())
        .with_calibrations(book.clone())
}

/// One simulated pour of container 3 in `cell` to a 60 mm air column,
/// through the engine; its summary and every status published.
fn pour(
    e: &mut Engine,
    cell: &CellId,
    seed: u64,
) -> (PourSummary, Vec<pour_proto::v1::PourStatus>) {
    let c = Container::builtin(3).unwrap();
    let info = CellInfo {
        container: Some(c.to_spec()),
        ..CellInfo::default()
    };
    let scenario = Scenario::new(c, seed).fill_the_bottle();
    let mut sim = Cell::new(scenario.clone()).unwrap();
    let mut enc = WireEncoder::new(scenario.mic_rate_hz, T0).unwrap();
    let mut step = StepOutput::default();
    let mut out = Vec::new();
    let mut statuses = Vec::new();
    e.handle(cell, Inbound::Info(info), T0, &mut out);
    let mut started = false;
    while sim.time_s() < 70.0 {
        sim.step(0.001, &mut step);
        let now = T0 + (sim.time_s() * 1e9) as i64 + 2_000_000;
        let mut msgs = Vec::new();
        enc.encode(&step, |m| msgs.push(m)).unwrap();
        for m in msgs {
            let inbound = match m {
                WireMessage::Audio(a) => Inbound::Audio(a.encode_to_vec()),
                WireMessage::Ft(f) => Inbound::Ft(f.encode_to_vec()),
                WireMessage::Scale(s) => Inbound::Scale(s.encode_to_vec()),
                WireMessage::Truth(_) => continue,
            };
            e.handle(cell, inbound, now, &mut out);
        }
        if !started && sim.time_s() > 1.0 {
            let (tx, _rx) = tokio::sync::oneshot::channel();
            let req = TargetRequest {
                target: Some(Target::h_air_mm(60.0)),
                start: true,
            };
            e.handle(cell, Inbound::Target(req, tx), now, &mut out);
            started = true;
        }
        e.run_due(now, &mut out).unwrap();
        e.tick(now, &mut out);
        for (_, o) in out.drain(..) {
            match o {
                Outbound::Robot(c) if c.kind == CommandKind::Start as i32 => {
                    sim.command(RobotCommand::Start)
                }
                Outbound::Robot(c) if c.kind != CommandKind::Heartbeat as i32 => {
                    sim.command(RobotCommand::Stop)
                }
                Outbound::Status(s) => statuses.push(s),
                Outbound::PourEnded(summary) => return (summary, statuses),
                _ => {}
            }
        }
    }
    panic!("the pour did not end");
}

#[test]
fn a_heard_pour_teaches_its_container_and_the_log_keeps_it_across_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pours.db");
    let cell = CellId::new("lab", "a").unwrap();
    {
        let log = PourLog::open(&path).unwrap();
        let book = Arc::new(Mutex::new(Calibrations::from_learnt(
            log.calibrations().unwrap(),
        )));
        let mut e = engine(&book);
        let (summary, statuses) = pour(&mut e, &cell, 41);
        assert_eq!(summary.status.state, PourState::Done as i32);
        let (offset, std) = summary
            .end_correction_fit
            .expect("the pour heard its resonance");
        eprintln!("pour 1 fitted the offset {offset:.2} ± {std:.2} mm");
        assert!(statuses.iter().all(|s| s.end_correction.is_none()));
        let learnt = book
            .lock()
            .unwrap()
            .get("c3")
            .cloned()
            .expect("the book learnt c3");
        assert_eq!(learnt.pours, 1);
        assert!(log.record(&cell.to_string(), &summary, T0).unwrap());
        assert_eq!(log.calibration("c3").unwrap(), Some(learnt));
    }
    // A restart: the book comes back from the log, and the next pour of the
    // container, in another cell, starts from it and shows it.
    let log = PourLog::open(&path).unwrap();
    let book = Arc::new(Mutex::new(Calibrations::from_learnt(
        log.calibrations().unwrap(),
    )));
    let mut e = engine(&book);
    let other = CellId::new("lab", "b").unwrap();
    let (summary, statuses) = pour(&mut e, &other, 42);
    let shown = statuses
        .iter()
        .find_map(|s| s.end_correction.clone())
        .expect("the status shows the calibration");
    assert_eq!((shown.container_id.as_str(), shown.pours), ("c3", 1));
    let rim = Container::builtin(3)
        .unwrap()
        .to_spec()
        .profile
        .last()
        .unwrap()
        .radius_mm;
    assert!(
        (shown.beta - (0.6 + shown.offset_mm / rim)).abs() < 1e-4,
        "{shown:?}"
    );
    log.record(&other.to_string(), &summary, T0 + 1).unwrap();
    let pours = log.calibration("c3").unwrap().map(|c| c.pours);
    let expected = if summary.end_correction_fit.is_some() {
        2
    } else {
        1
    };
    assert_eq!(pours, Some(expected));
    assert_eq!(
        book.lock().unwrap().get("c3").map(|c| c.pours),
        Some(expected)
    );
    // The operator's reset.
    assert!(log.reset_calibration("c3").unwrap());
    assert!(book.lock().unwrap().reset("c3"));
    assert_eq!(
        PourLog::open(&path).unwrap().calibration("c3").unwrap(),
        None
    );
}
