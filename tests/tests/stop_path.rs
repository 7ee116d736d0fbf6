//! A stop that cannot be lost. The service (its engine, with MP-Net) pours
//! into a simulated cell, and the first STOP of the pour is dropped on its
//! way to the robot bridge. The stop the controller repeats halts the arm
//! within 300 ms of the stop decision, no heartbeat follows the stop, and
//! the repetition ends once the bridge reports the arm still. With every
//! stop dropped, the bridge's deadman halts it within the same bound.

use pour_e2e::inproc::{Bench, MS};
use pour_edge::bridge::{Motion, Reason};
use pour_proto::v1::CommandKind;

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
    let mut bench = Bench::new(1, 3);
    let (mut stops, mut decided, mut after_stop) = (0, None::<i64>, Vec::new());
    let start = bench.t + 1_000 * MS;
    while decided.is_none_or(|d| bench.t < d + 2_000 * MS) && bench.t < start + 60_000 * MS {
        bench.step(
            |_| true,
            |t, cmd| {
                let kind = CommandKind::try_from(cmd.kind).unwrap();
                if decided.is_some() {
                    after_stop.push((t, kind));
                }
                if kind != CommandKind::Stop {
                    return true;
                }
                decided.get_or_insert(t);
                stops += 1;
                !drop(stops - 1)
            },
        );
        if bench.t == start {
            bench.start(60.0);
        }
    }
    let decided_ns = decided.expect("the pour was stopped");
    let halt = bench
        .sim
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
    println!(
        "first stop dropped: halted {took} ms after the decision ({:?})",
        lost_first.reason
    );
    assert!(took <= 300, "{took} ms");
    assert_eq!(
        lost_first.reason,
        Reason::Commanded,
        "the repeated stop halted it"
    );
    assert!(
        lost_first
            .after_stop
            .iter()
            .all(|(_, k)| *k == CommandKind::Stop),
        "only stops follow the stop: {:?}",
        lost_first.after_stop
    );
    // Acknowledged: the repetition ended long before its 5 s bound.
    let last = lost_first.after_stop.last().map_or(0, |(t, _)| *t);
    assert!(
        last - lost_first.decided_ns < 500 * MS,
        "{:?}",
        lost_first.after_stop
    );

    let all_lost = pour(|_| true);
    let took = (all_lost.halted_ns - all_lost.decided_ns) / MS;
    println!(
        "every stop dropped: halted {took} ms after the decision ({:?})",
        all_lost.reason
    );
    assert!(took <= 300, "{took} ms");
    assert_eq!(all_lost.reason, Reason::Deadman);
}
