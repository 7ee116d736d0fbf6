//! Uncommanded flow is an alarm (issue 26, point 3a). A robot bridge left
//! open (`--insecure-lab`) obeys a peer's START while the service has no
//! pour running: the service sees the bottle lighten on the F/T, faults the
//! cell within 1 s of the flow's start, and its stop halts the robot.

use pour_e2e::inproc::{Bench, MS};
use pour_edge::bridge::Motion;
use pour_proto::v1::{CommandKind, PourCommand, PourState};

#[test]
fn liquid_that_moves_with_no_pour_commanded_faults_the_cell_within_1_s() {
    let mut bench = Bench::new(2, 11);
    let intrude_at = bench.t + 4_000 * MS;
    let mut seq = 0;
    let mut flow_from = None;
    let mut fault_at = None;
    while bench.t < intrude_at + 10_000 * MS && fault_at.is_none() {
        bench.step(|_| true, |_, _| true);
        let t = bench.t;
        // The intruder: a start, then heartbeats every 40 ms.
        if t >= intrude_at && (t - intrude_at) % (40 * MS) == 0 {
            seq += 1;
            let kind = if seq == 1 {
                CommandKind::Start
            } else {
                CommandKind::Heartbeat
            };
            let cmd = PourCommand {
                kind: kind as i32,
                issued_time_ns: t,
                deadline_ns: t + 250 * MS,
                sequence: seq,
                issuer: "intruder".into(),
                ..PourCommand::default()
            };
            bench.sim.command(&cmd, t);
        }
        if flow_from.is_none() && bench.truth.is_some_and(|g| g.flow_ml_s > 0.0) {
            flow_from = Some(t);
        }
        if bench.state() == PourState::Fault {
            fault_at = Some(t);
        }
    }
    let flow_from = flow_from.expect("the intruder made it pour");
    let fault_at = fault_at.expect("the service noticed");
    let status = bench.status.clone().unwrap();
    let took = (fault_at - flow_from) / MS;
    println!(
        "uncommanded flow: fault {took} ms after the flow began: {}",
        status.fault_reason
    );
    assert!(took <= 1_000, "{took} ms");
    assert!(
        status.fault_reason.contains("no pour commanded"),
        "{}",
        status.fault_reason
    );
    // The service's stop halts the robot.
    for _ in 0..100 {
        bench.step(|_| true, |_, _| true);
    }
    let halted = bench
        .sim
        .motions
        .iter()
        .any(|m| m.motion == Motion::Stop && m.host_ns >= fault_at);
    assert!(halted, "{:?}", bench.sim.motions);
}
