//! The engine without Zenoh: cells appear on first data, bad bytes are
//! counted per cell, idle cells are dropped, several cells' frames go
//! through the model in one batch, and an operator's container choice holds.

mod common;

use std::path::PathBuf;

use pour_inference::engine::{Engine, EngineConfig, Inbound, Outbound};
use pour_inference::runner::OnnxModel;
use pour_proto::keys::CellId;
use pour_sim::cell::Scenario;
use pour_sim::container::Container;

const T0: i64 = 1_700_000_000_000_000_000;

fn engine() -> Engine {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/mpnet.onnx");
    Engine::new(EngineConfig::default(), OnnxModel::load(&path).unwrap())
}

/// One second of a simulated cell, as encoded (is_audio, bytes, arrival) messages.
fn second_of_cell() -> Vec<(bool, Vec<u8>, i64)> {
    common::encoded_pour(Scenario::new(Container::builtin(2).unwrap(), 9), T0, 1.0)
}

#[test]
fn cells_come_batch_and_go() {
    let mut e = engine();
    let cells: Vec<CellId> = (0..3)
        .map(|i| CellId::new("lab", &format!("c{i}")).unwrap())
        .collect();
    let mut out = Vec::new();
    let msgs = second_of_cell();
    let mut last = T0;
    for (is_audio, bytes, t) in &msgs {
        for c in &cells {
            let m = if *is_audio {
                Inbound::Audio(bytes.clone())
            } else {
                Inbound::Ft(bytes.clone())
            };
            e.handle(c, m, *t, &mut out);
        }
        e.run_due(*t, &mut out).unwrap();
        last = *t;
    }
    assert_eq!(e.cell_count(), 3);
    let estimates = out
        .iter()
        .filter(|(_, o)| matches!(o, Outbound::Estimate(_)))
        .count();
    assert!(estimates >= 3 * 55, "{estimates} estimates");
    // All three cells were stepped together.
    assert_eq!(e.stats.largest_batch, 3);
    assert!(e.stats.batched_frames as f64 / e.stats.batches as f64 > 2.9);

    // Garbage for one cell is counted against that cell only.
    e.handle(&cells[1], Inbound::Ft(vec![0x0a, 0xff]), last, &mut out);
    let malformed: Vec<u64> = cells
        .iter()
        .map(|c| e.cells().find(|(id, _)| *id == c).unwrap().1.malformed)
        .collect();
    assert_eq!(malformed, vec![0, 1, 0]);

    // Thirty silent seconds later, idle cells are dropped.
    e.tick(last + 29_000_000_000, &mut out);
    assert_eq!(e.cell_count(), 3);
    e.tick(last + 31_000_000_000, &mut out);
    assert_eq!(e.cell_count(), 0);
}

/// The reply to a choice of container `n`, and what the engine published.
fn choose(
    e: &mut Engine,
    cell: &CellId,
    n: usize,
    now: i64,
) -> (pour_proto::v1::TargetReply, Vec<(CellId, Outbound)>) {
    let (tx, mut rx) = tokio::sync::oneshot::channel();
    let spec = Container::builtin(n).unwrap().to_spec();
    let mut out = Vec::new();
    e.handle(cell, Inbound::Container(spec, tx), now, &mut out);
    (rx.try_recv().unwrap(), out)
}

fn status_container(out: &[(CellId, Outbound)]) -> Option<String> {
    out.iter().rev().find_map(|(_, o)| match o {
        Outbound::Status(s) => Some(s.container_id.clone()),
        _ => None,
    })
}

#[test]
fn an_impossible_air_temperature_is_refused_and_the_rest_of_the_info_kept() {
    use pour_proto::v1::CellInfo;
    let mut e = engine();
    let cell = CellId::new("lab", "c1").unwrap();
    let mut out = Vec::new();
    for (t, rejected) in [
        (Some(f32::NAN), 1),
        (Some(400.0), 2),
        (Some(24.5), 2),
        (None, 2),
    ] {
        let info = CellInfo {
            container: Some(Container::builtin(2).unwrap().to_spec()),
            air_temperature_c: t,
            ..CellInfo::default()
        };
        e.handle(&cell, Inbound::Info(info), T0, &mut out);
        let (_, stats) = e.cells().find(|(id, _)| **id == cell).unwrap();
        assert_eq!(stats.rejected, rejected, "{t:?}");
        assert_eq!(e.status(&cell).unwrap().container_id, "c2");
    }
}

#[test]
fn a_container_no_arm_could_fill_is_refused_and_the_cell_keeps_its_own() {
    use pour_proto::v1::CellInfo;
    let mut e = engine();
    let cell = CellId::new("lab", "c1").unwrap();
    let mut out = Vec::new();
    let info = |spec| CellInfo {
        container: Some(spec),
        ..CellInfo::default()
    };
    e.handle(
        &cell,
        Inbound::Info(info(Container::builtin(2).unwrap().to_spec())),
        T0,
        &mut out,
    );
    // A peer's description a kilometre tall: its resonance table alone
    // would have held the worker for hours.
    let mut tall = Container::builtin(1).unwrap().to_spec();
    tall.height_mm = 1e6;
    if let Some(rim) = tall.profile.last_mut() {
        rim.height_mm = 1e6;
    }
    e.handle(&cell, Inbound::Info(info(tall)), T0, &mut out);
    let (_, stats) = e.cells().find(|(id, _)| **id == cell).unwrap();
    assert_eq!(stats.rejected, 1);
    assert_eq!(e.status(&cell).unwrap().container_id, "c2");
}

#[test]
fn an_operators_container_outranks_the_info_and_outlives_silence() {
    use pour_proto::v1::{CellInfo, Target, TargetRequest};
    let mut e = engine();
    let cell = CellId::new("lab", "c1").unwrap();
    let mut out = Vec::new();
    let info = CellInfo {
        container: Some(Container::builtin(1).unwrap().to_spec()),
        ..CellInfo::default()
    };
    e.handle(&cell, Inbound::Info(info.clone()), T0, &mut out);
    assert_eq!(e.status(&cell).unwrap().container_id, "c1");

    let (reply, published) = choose(&mut e, &cell, 4, T0);
    assert!(reply.accepted, "{reply:?}");
    assert_eq!(status_container(&published).as_deref(), Some("c4"));
    e.handle(&cell, Inbound::Info(info), T0, &mut out);
    e.tick(T0 + 1, &mut out);
    assert_eq!(e.status(&cell).unwrap().container_id, "c4");

    // Armed: the container stays until the pour is over.
    let (tx, mut rx) = tokio::sync::oneshot::channel();
    let req = TargetRequest {
        target: Some(Target::h_air_mm(40.0)),
        start: false,
    };
    e.handle(&cell, Inbound::Target(req, tx), T0, &mut out);
    assert!(rx.try_recv().unwrap().accepted);
    let (reply, _) = choose(&mut e, &cell, 2, T0);
    assert!(!reply.accepted);
    assert!(reply.error.contains("armed"), "{}", reply.error);

    // Silence drops an idle cell, not what it was told about its container.
    let (tx, _rx) = tokio::sync::oneshot::channel();
    e.handle(
        &cell,
        Inbound::Command(pour_proto::v1::CommandKind::Abort, tx),
        T0,
        &mut out,
    );
    e.tick(T0 + 31_000_000_000, &mut out);
    assert_eq!(e.cell_count(), 0);
    out.clear();
    for (is_audio, bytes, t) in second_of_cell().into_iter().take(20) {
        let m = if is_audio {
            Inbound::Audio(bytes)
        } else {
            Inbound::Ft(bytes)
        };
        e.handle(&cell, m, t + 40_000_000_000, &mut out);
    }
    assert_eq!(e.status(&cell).unwrap().container_id, "c4");
}

#[test]
fn only_a_well_formed_payload_makes_a_cell_and_no_more_than_the_limit() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/mpnet.onnx");
    let cfg = EngineConfig {
        max_cells: 3,
        ..EngineConfig::default()
    };
    let mut e = Engine::new(cfg, OnnxModel::load(&path).unwrap());
    let mut out = Vec::new();
    let (_, good, t) = second_of_cell().into_iter().find(|m| m.0).unwrap();
    // Garbage and robot reports for invented cells make none.
    for i in 0..100 {
        let id = CellId::new("lab", &format!("ghost-{i}")).unwrap();
        e.handle(&id, Inbound::Audio(vec![0x0a, 0xff, 0x01]), t, &mut out);
        e.handle(&id, Inbound::Robot(vec![0x08, 0x01]), t, &mut out);
    }
    assert_eq!(e.cell_count(), 0);
    assert_eq!(e.stats.unadmitted, 100);
    // Well-formed payloads make cells, up to the limit; beyond it, refused.
    for i in 0..10 {
        let id = CellId::new("lab", &format!("c{i}")).unwrap();
        e.handle(&id, Inbound::Audio(good.clone()), t, &mut out);
    }
    assert_eq!(e.cell_count(), 3);
    assert_eq!(e.stats.cells_refused, 7);
    // A kept cell goes on taking data.
    let kept = CellId::new("lab", "c0").unwrap();
    e.handle(&kept, Inbound::Audio(good), t, &mut out);
    assert_eq!(
        e.cells().find(|(id, _)| **id == kept).unwrap().1.messages,
        2
    );
}

fn halts(o: &(CellId, Outbound)) -> bool {
    use pour_proto::v1::CommandKind;
    matches!(&o.1, Outbound::Robot(c) if c.kind == CommandKind::Stop as i32)
}

fn inbound(is_audio: bool, bytes: &[u8]) -> Inbound {
    match is_audio {
        true => Inbound::Audio(bytes.to_vec()),
        false => Inbound::Ft(bytes.to_vec()),
    }
}

/// A pour toward a target whose last seconds arrive at once (a worker
/// that fell behind): the round that decides the stop ends the call, so
/// that the worker sends the stop before the next model call, and the next
/// calls do the rest: the same estimates and the same stop as one call
/// that runs every round.
#[test]
fn a_round_that_stops_a_robot_ends_the_call() {
    let cell = CellId::new("lab", "c0").unwrap();
    let msgs = common::encoded_pour(Scenario::new(Container::builtin(1).unwrap(), 4), T0, 14.0);
    let (head, tail) = msgs.split_at(msgs.len() / 4);
    let start = |e: &mut Engine| {
        let mut out = Vec::new();
        choose(e, &cell, 1, T0);
        let (tx, _rx) = tokio::sync::oneshot::channel();
        let req = pour_proto::v1::TargetRequest::start_at_h_air_mm(105.0);
        e.handle(&cell, Inbound::Target(req, tx), T0, &mut out);
        for (is_audio, bytes, t) in head {
            e.handle(&cell, inbound(*is_audio, bytes), *t, &mut out);
            e.run_due(*t, &mut out).unwrap();
        }
        for (is_audio, bytes, t) in tail {
            e.handle(&cell, inbound(*is_audio, bytes), *t, &mut out);
        }
        assert!(!out.iter().any(halts), "no stop before the tail");
    };
    let now = tail.last().unwrap().2;
    let (mut whole, mut stepwise) = (engine(), engine());
    start(&mut whole);
    start(&mut stepwise);
    let mut all = Vec::new();
    whole.run_due(now, &mut all).unwrap();
    assert_eq!(all.iter().filter(|o| halts(o)).count(), 1, "one stop");

    let mut out = Vec::new();
    assert!(
        stepwise.run_due_until_stop(now, &mut out).unwrap(),
        "it stopped early"
    );
    assert!(
        out.iter().rev().take(8).any(halts),
        "the stop is among the last outputs"
    );
    assert!(stepwise.due() > 0, "frames were left for the next call");
    let left = out.len();
    while stepwise.run_due_until_stop(now, &mut out).unwrap() {}
    assert!(out.len() > left);
    let estimates = |o: &[(CellId, Outbound)]| {
        o.iter()
            .filter_map(|(_, o)| match o {
                Outbound::Estimate(e) => Some(e.sequence),
                _ => None,
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(estimates(&out), estimates(&all));
    assert_eq!(out.iter().filter(|o| halts(o)).count(), 1);
}

#[test]
fn a_guess_beyond_the_container_is_served_at_its_rim_or_bottom() {
    // Container 8 is 78 mm deep and the model never saw it: before the
    // flow it guesses air columns no mug of that depth can hold.
    let mut e = engine();
    let cell = CellId::new("lab", "c8").unwrap();
    let (_, _) = choose(&mut e, &cell, 8, T0);
    let mut out = Vec::new();
    let scenario = Scenario::new(Container::builtin(8).unwrap(), 3);
    for (is_audio, bytes, t) in common::encoded_pour(scenario, T0, 2.0) {
        e.handle(&cell, inbound(is_audio, &bytes), t, &mut out);
        e.run_due(t, &mut out).unwrap();
    }
    let served: Vec<(f32, f32)> = out
        .iter()
        .filter_map(|(_, o)| match o {
            Outbound::Estimate(est) => Some((est.message.h_air_mm, est.message.h_air_smoothed_mm)),
            _ => None,
        })
        .collect();
    assert!(served.len() > 100, "{} estimates", served.len());
    assert!(
        served.iter().any(|(raw, _)| !(0.0..=78.0).contains(raw)),
        "the model guessed within the mug: nothing to bound"
    );
    let beyond: Vec<f32> = served
        .iter()
        .map(|(_, s)| *s)
        .filter(|s| !(0.0..=78.0).contains(s))
        .collect();
    assert!(beyond.is_empty(), "served beyond the mug: {beyond:?}");
}
