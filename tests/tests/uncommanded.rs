//! Uncommanded motion is an alarm (issue 26, point 3a). A robot bridge left
//! open (`--insecure-lab`) obeys a peer's START while the service has no
//! pour running: the service sees the arm turn on the F/T and faults the
//! cell within 1 s of the START, before any liquid has left the bottle, and
//! its stop halts the robot. A cell that pours again and again, its bottle
//! refilled between pours, is not faulted.

use pour_e2e::inproc::{Bench, MS};
use pour_edge::bridge::Motion;
use pour_proto::v1::{CommandKind, PourCommand, PourState};

#[test]
fn an_arm_that_moves_with_no_pour_commanded_faults_the_cell_within_1_s() {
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
    let fault_at = fault_at.expect("the service noticed");
    let status = bench.status.clone().unwrap();
    let took = (fault_at - intrude_at) / MS;
    println!(
        "uncommanded motion: fault {took} ms after the intruder's start, {}: {}",
        if flow_from.is_some() {
            "after liquid began to flow"
        } else {
            "before any liquid flowed"
        },
        status.fault_reason
    );
    assert!(took <= 1_000, "{took} ms");
    assert!(flow_from.is_none(), "liquid flowed before the fault");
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

/// The demo's cells: pour, return upright, the target emptied and the
/// bottle refilled (its F/T's bias turns the force as the weight grows),
/// pour again. Neither the refill nor the still arm is an uncommanded
/// motion. (Before the simulator kept a cell's sensors across its pours, a
/// refill drew a new F/T bias; the service faulted such cells seven times
/// in five minutes of the live demo.)
#[test]
fn cells_that_pour_again_after_a_refill_are_not_faulted() {
    for (container, seed) in [(1, 31), (2, 32), (3, 33), (6, 34), (1, 35), (2, 36)] {
        pours_twice_unfaulted(container, seed);
    }
}

fn pours_twice_unfaulted(container: usize, seed: u64) {
    let mut bench = Bench::repeating(container, seed, Some(2.0));
    let mut done = 0;
    let mut pouring = false;
    let from = bench.t;
    let until = from + 120_000 * MS;
    let mut empty_since = None;
    while done < 2 && bench.t < until {
        // An empty target (the first pour, or after the refill), left so for
        // 3 s as an operator would: then a start.
        let empty = bench.truth.is_none_or(|g| g.target_volume_ml < 1.0);
        if pouring || !empty {
            empty_since = None;
        } else if bench.t - *empty_since.get_or_insert(bench.t) >= 3_000 * MS
            && bench.t % (500 * MS) == 0
        {
            bench.start(55.0);
        }
        let before = bench.state();
        bench.step(|_| true, |_, _| true);
        if before != bench.state() {
            eprintln!(
                "{:.2} s: {before:?} -> {:?}",
                (bench.t - from) as f64 / 1e9,
                bench.state()
            );
        }
        match bench.state() {
            PourState::Pouring => pouring = true,
            PourState::Done if pouring => {
                pouring = false;
                done += 1;
                let truth = bench.truth.expect("the simulator's truth");
                println!(
                    "pour {done} Done at {:.1} s: air column {:.1} mm",
                    (bench.t - from) as f64 / 1e9,
                    truth.h_air_mm
                );
            }
            PourState::Fault => panic!(
                "container {container}, seed {seed}, at {:.1} s: {}",
                (bench.t - from) as f64 / 1e9,
                bench.status.as_ref().unwrap().fault_reason
            ),
            _ => {}
        }
    }
    assert_eq!(
        done, 2,
        "container {container}, seed {seed}: two pours Done in 120 s"
    );
    // And 10 s still after the second, its bottle about to be refilled.
    for _ in 0..2_500 {
        bench.step(|_| true, |_, _| true);
        let status = bench.status.as_ref();
        assert_ne!(
            bench.state(),
            PourState::Fault,
            "container {container}, seed {seed}: {status:?}"
        );
    }
}
