//! Clocks (issue 26, point 7). The controller times stalls, stops and
//! settling by the service's own receive clock, so a cell whose clock is
//! off by 5 s either way, or steps by 5 s during a pour, still pours to its
//! target and a stream that stops still faults the pour within 200 ms.

use pour_e2e::inproc::{Bench, MS, shift};
use pour_proto::v1::PourState;
use pour_sim::wire::WireMessage;

/// The sender's clock offset, ns, `since_start_ns` into the pour.
type Offset = fn(i64) -> i64;

const AHEAD: Offset = |_| 5_000 * MS;
const BEHIND: Offset = |_| -5_000 * MS;
const STEPS_AHEAD: Offset = |t| if t > 6_000 * MS { 5_000 * MS } else { 0 };
const STEPS_BEHIND: Offset = |t| if t > 6_000 * MS { -5_000 * MS } else { 0 };

/// Pours container `container` to `target` mm of air with the cell's clock
/// `offset`; returns the final state and the true air column.
fn pour(container: usize, seed: u64, target: f32, offset: Offset) -> (PourState, f32) {
    let mut bench = Bench::new(container, seed);
    let start = bench.t + 1_000 * MS;
    while bench.t < start + 90_000 * MS {
        let since = bench.t - start;
        bench.step(
            |m| {
                shift(m, offset(since));
                true
            },
            |_, _| true,
        );
        if bench.t == start {
            bench.start(target);
        }
        if bench.t > start && bench.ended() {
            break;
        }
    }
    (bench.state(), bench.truth.map_or(f32::NAN, |g| g.h_air_mm))
}

#[test]
fn pours_reach_their_targets_whatever_the_cells_clock_says() {
    let offsets = [AHEAD, BEHIND, STEPS_AHEAD, STEPS_BEHIND];
    let mut worst = 0.0f32;
    for i in 0..20u64 {
        let container = 1 + (i % 3) as usize;
        let target = 40.0 + 10.0 * (i % 4) as f32;
        let (state, h) = pour(container, 100 + i, target, offsets[(i % 4) as usize]);
        let miss = h - target;
        println!("pour {i}: container {container}, target {target} mm: {state:?}, {miss:+.1} mm");
        assert_eq!(state, PourState::Done, "pour {i}");
        worst = worst.max(miss.abs());
    }
    println!("worst miss over 20 pours: {worst:.1} mm");
    assert!(worst <= 5.0, "{worst} mm");
}

#[test]
fn a_stream_that_stops_faults_within_200_ms_whatever_the_cells_clock_says() {
    for (offset, name) in [(AHEAD, "ahead"), (BEHIND, "behind")] {
        for audio in [true, false] {
            let mut bench = Bench::new(2, 7);
            let start = bench.t + 1_000 * MS;
            let cut = start + 5_000 * MS;
            let mut last_delivered = 0;
            while !(bench.t > start && bench.ended()) && bench.t < cut + 5_000 * MS {
                let t = bench.t;
                bench.step(
                    |m| {
                        shift(m, offset(0));
                        let lost = t >= cut
                            && match m {
                                WireMessage::Audio(_) => audio,
                                WireMessage::Ft(_) => !audio,
                                _ => false,
                            };
                        if !lost {
                            last_delivered = last_delivered.max(t);
                        }
                        !lost
                    },
                    |_, _| true,
                );
                if bench.t == start {
                    bench.start(30.0);
                }
            }
            let status = bench.status.clone().unwrap();
            assert_eq!(bench.state(), PourState::Fault, "{name}: {status:?}");
            assert!(
                status.fault_reason.contains("stalled"),
                "{}",
                status.fault_reason
            );
            let took = (status.time_ns - cut) / MS;
            let stream = if audio { "audio" } else { "F/T" };
            println!("clock {name}, {stream} cut: fault {took} ms later");
            assert!(took <= 200, "{name}, {stream}: {took} ms");
        }
    }
}
