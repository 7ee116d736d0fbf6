//! Agent restarts (issue 26, point 8). A microphone or Net F/T agent that
//! restarts counts its samples from 0 again; the service recognises the new
//! epoch, its estimates resume within 2 s, and the next pour reaches its
//! target. A hostile index near 2^64 is refused without a panic.

use pour_e2e::inproc::{Bench, MS};
use pour_proto::v1::PourState;
use pour_sim::wire::WireMessage;

/// Runs a cell whose `audio` (else F/T) agent restarts 3 s in; returns the
/// longest silence of the estimates after the restart and the pour's miss.
fn restart(audio: bool) -> (i64, PourState, f32) {
    let mut bench = Bench::new(1, 21);
    let restart_at = bench.t + 3_000 * MS;
    let start = restart_at + 4_000 * MS;
    let mut offset: Option<u64> = None;
    let mut longest = 0;
    while bench.t < start + 60_000 * MS && !(bench.t > start && bench.ended()) {
        let t = bench.t;
        bench.step(
            |m| {
                let index = match m {
                    WireMessage::Audio(a) if audio => &mut a.first_sample_index,
                    WireMessage::Ft(f) if !audio => &mut f.first_sample_index,
                    _ => return true,
                };
                if t >= restart_at {
                    // The restarted agent's first message is its sample 0.
                    let base = *offset.get_or_insert(*index);
                    *index -= base;
                }
                true
            },
            |_, _| true,
        );
        if bench.t > restart_at && bench.t < start {
            let silent = bench.t - bench.last_estimate_ns.unwrap_or(0);
            longest = longest.max(silent);
        }
        if bench.t == start {
            bench.start(50.0);
        }
    }
    let miss = bench.truth.map_or(f32::NAN, |g| g.h_air_mm) - 50.0;
    (longest, bench.state(), miss)
}

#[test]
fn a_restarted_agents_samples_are_taken_from_its_new_epoch() {
    for audio in [true, false] {
        let (silent, state, miss) = restart(audio);
        let who = if audio { "microphone" } else { "Net F/T" };
        println!(
            "{who} restarted: estimates silent at most {} ms; next pour {state:?}, {miss:+.1} mm",
            silent / MS
        );
        assert!(silent <= 2_000 * MS, "{who}: {} ms", silent / MS);
        assert_eq!(state, PourState::Done, "{who}");
        assert!(miss.abs() <= 5.0, "{who}: {miss} mm");
    }
}

#[test]
fn an_index_near_the_end_of_u64_is_refused_and_the_cell_goes_on() {
    let mut bench = Bench::new(2, 5);
    let hostile_at = bench.t + 1_000 * MS;
    for _ in 0..1_000 {
        let t = bench.t;
        bench.step(
            |m| {
                if t == hostile_at {
                    match m {
                        WireMessage::Audio(a) => a.first_sample_index = u64::MAX - 10,
                        WireMessage::Ft(f) => f.first_sample_index = u64::MAX - 3,
                        _ => {}
                    }
                }
                true
            },
            |_, _| true,
        );
    }
    let last = bench.last_estimate_ns.expect("estimates");
    assert!(bench.t - last < 100 * MS, "estimates go on");
}
