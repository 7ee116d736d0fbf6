//! A pour started as the cell comes up, before its scale has read once (an
//! operator who presses start at once, a line that starts a cell as it
//! registers). The scale's first reading is the pour's start weight; before,
//! such a pour was never weighed and ran on the model and the resonance
//! alone: the steel cup of seed 40 here ended 3.7 mm past its target.

use pour_e2e::inproc::Bench;
use pour_proto::v1::PourState;

const TARGET_MM: f32 = 50.0;

/// The air column (mm) at the end of a pour started at once, and its state.
fn pour_started_at_once(container: usize, seed: u64) -> (f32, PourState) {
    let mut bench = Bench::new(container, seed);
    bench.start(TARGET_MM);
    for _ in 0..22_500 {
        bench.step(|_| true, |_, _| true);
        if bench.ended() {
            break;
        }
    }
    let truth = bench.truth.expect("the simulator's truth");
    (truth.h_air_mm, bench.state())
}

#[test]
fn a_pour_started_before_the_scale_has_read_ends_at_its_target() {
    for (container, seed) in [(3, 40), (3, 41), (3, 42), (1, 42)] {
        let (h, state) = pour_started_at_once(container, seed);
        println!(
            "container {container}, seed {seed}: {state:?} at {h:.1} mm of air (target {TARGET_MM})"
        );
        assert_eq!(state, PourState::Done, "container {container}, seed {seed}");
        assert!(
            (h - TARGET_MM).abs() <= 3.0,
            "container {container}, seed {seed}: {h:.1} mm"
        );
    }
}
