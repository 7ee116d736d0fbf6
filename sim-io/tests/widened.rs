//! The widened acoustic randomisation (`AcousticRanges::Widened`) makes
//! what `docs/results/sim-vs-real.md` found real pours to have and the
//! original simulator to lack: distinct transients in the flow.

use pour_features::contract::SAMPLE_RATE_HZ;
use pour_features::resample::resample;
use pour_sim::params::AcousticRanges;
use pour_sim::{Cell, Container, OpenLoop, Scenario, StepOutput};
use pour_sim_io::sound_stats::{ClipStats, StatsConfig, clip_stats};

/// The first `seconds` of a clean open-loop pour into container 1.
fn pour(seed: u64, acoustics: AcousticRanges, seconds: f64) -> (ClipStats, f64) {
    let s = Scenario {
        acoustics,
        ..Scenario::new(Container::builtin(1).unwrap(), seed).fill_the_bottle()
    };
    let rate = s.mic_rate_hz;
    let mut cell = Cell::new(s).unwrap();
    let mut driver = OpenLoop::new(0.5, 0.85);
    let (mut out, mut audio) = (StepOutput::default(), Vec::new());
    while cell.time_s() < seconds {
        driver.drive(&mut cell);
        cell.step(0.016, &mut out);
        audio.extend_from_slice(&out.audio);
    }
    let signal = resample(&audio, rate, SAMPLE_RATE_HZ).unwrap();
    let stats = clip_stats(&signal, &StatsConfig::default()).unwrap();
    (stats, cell.params().acoustic.transient_rate_hz)
}

#[test]
fn widened_pours_have_the_distinct_transients_of_real_flow() {
    // A seed that draws many transients (the rate is the pour's own).
    let seed = (1..200)
        .find(|&s| {
            let mut rng = pour_sim::rng::Rng::new(s).fork("params");
            let p = pour_sim::params::PourParams::draw_in(&mut rng, AcousticRanges::Widened);
            p.acoustic.transient_rate_hz > 35.0
        })
        .expect("a seed with many transients");
    let (original, none) = pour(seed, AcousticRanges::Original, 14.0);
    let (widened, rate) = pour(seed, AcousticRanges::Widened, 14.0);
    assert_eq!(none, 0.0);
    eprintln!(
        "seed {seed}: {rate:.0} transients/s drawn; clicks {:.1} -> {:.1} /s",
        original.clicks_per_s, widened.clicks_per_s
    );
    // The real recordings of sim-vs-real.md: 14-38 clicks/s.
    assert!(original.clicks_per_s < 3.0, "{original:?}");
    assert!(widened.clicks_per_s > 12.0, "{widened:?}");
    // The resonance is still there to hear.
    assert!(
        widened.salience_median_db.is_some_and(|s| s > 12.0),
        "{widened:?}"
    );
}
