//! The simulator's quality bar: durations, mass conservation, loudness with
//! pouring height, noise masking, the stop motion, determinism.

mod common;

use common::{STEP_S, record};
use pour_features::stft::Stft;
use pour_sim::analysis::{Spectrogram, stft_for_rate};
use pour_sim::{Cell, Container, NoiseConfig, NoiseKind, Scenario, ScenarioError, StepOutput};

fn scenario(n: usize, seed: u64) -> Scenario {
    Scenario::new(Container::builtin(n).unwrap(), seed)
}

#[test]
fn a_pour_flows_at_the_rate_its_tilt_was_planned_for() {
    for n in 1..=3 {
        for seed in [1, 2] {
            let rec = record(scenario(n, seed).fill_the_bottle(), 0.9, 80.0);
            let (t0, t1) = rec.flow_span();
            let poured = rec.truth.last().unwrap().target_volume_ml - rec.truth[0].target_volume_ml;
            let mean_flow = poured / (t1 - t0);
            let planned = rec.cell.nominal_flow_ml_s();
            println!(
                "container {n} seed {seed}: {mean_flow:.1} ml/s planned {planned:.1}, {:.1} s",
                t1 - t0
            );
            assert!((12.0..=24.0).contains(&planned), "{planned}");
            assert!(
                (mean_flow / planned - 1.0).abs() < 0.2,
                "container {n} seed {seed}: {mean_flow:.1} ml/s for {planned:.1} planned"
            );
        }
    }
}

#[test]
fn outflow_seen_by_the_ft_sensor_matches_the_scale_within_2_percent() {
    for (n, seed) in [(1, 3), (2, 4), (3, 5)] {
        let rec = record(scenario(n, seed).fill_the_bottle(), 0.85, 80.0);
        // Both ends upright and at rest: the change of the force vector is the
        // weight that left the bottle (bias and holder cancel).
        let mean = |range: std::ops::Range<usize>| {
            let mut m = [0.0f64; 3];
            for w in &rec.ft[range.clone()] {
                for k in 0..3 {
                    m[k] += f64::from(w[k]) / range.len() as f64;
                }
            }
            m
        };
        let start = mean(0..200);
        let end = mean(rec.ft.len() - 500..rec.ft.len());
        let df = ((0..3).map(|k| (end[k] - start[k]).powi(2)).sum::<f64>()).sqrt();
        let ft_mass_g = df / 9.81 * 1000.0;
        let scale_gain = rec.scale.last().unwrap().1 - rec.scale[0].1;
        let err = (ft_mass_g - scale_gain).abs() / scale_gain;
        assert!(
            err < 0.02,
            "container {n}: F/T {ft_mass_g:.1} g vs scale {scale_gain} g"
        );
        let truth = rec.truth.last().unwrap();
        assert!((scale_gain - truth.target_liquid_mass_g).abs() < 4.0);
    }
}

#[test]
fn a_160_mm_pour_is_at_least_10_db_quieter_than_310_mm() {
    let loudness = |height| {
        let mut s = scenario(2, 9);
        s.pour_height_mm = height;
        let rec = record(s, 0.8, 45.0);
        let (t0, t1) = rec.flow_span();
        rec.rms_between(t0, t1)
    };
    let (high, low) = (loudness(310.0), loudness(160.0));
    let db = 20.0 * (high / low).log10();
    assert!(db >= 10.0, "310 mm is only {db:.1} dB louder");
}

#[test]
fn stopping_decelerates_tilts_back_and_the_extra_outflow_is_real() {
    let mut cell = Cell::new(scenario(1, 12)).unwrap();
    let mut out = StepOutput::default();
    cell.command(pour_sim::RobotCommand::Start);
    while cell.truth().target_volume_ml < 200.0 {
        cell.step(STEP_S, &mut out);
        assert!(cell.time_s() < 60.0, "never reached 200 ml");
    }
    let at_stop = cell.poured_ml();
    cell.command(pour_sim::RobotCommand::Stop);
    let stop_t = cell.time_s();
    let mut flow_end = None;
    for _ in 0..(8.0 / STEP_S) as usize {
        cell.step(STEP_S, &mut out);
        if flow_end.is_none() && out.truth.flow_ml_s == 0.0 {
            flow_end = Some(cell.time_s());
        }
    }
    let extra = cell.poured_ml() - at_stop;
    let latency = flow_end.expect("flow never ended") - stop_t;
    assert!(extra > 1.0 && extra < 40.0, "extra outflow {extra:.1} ml");
    assert!(
        (0.05..3.0).contains(&latency),
        "stop latency {latency:.2} s"
    );
    assert_eq!(cell.robot_phase(), pour_sim::RobotPhase::Upright);
    assert!(cell.truth().tilt_deg.abs() < 1e-9);
    let truth = cell.truth();
    assert!((truth.target_volume_ml + truth.in_flight_ml - cell.poured_ml()).abs() < 1e-6);
}

#[test]
fn the_same_seed_gives_the_same_pour_and_another_seed_does_not() {
    let a = record(scenario(3, 21), 0.5, 12.0);
    let b = record(scenario(3, 21), 0.5, 12.0);
    let c = record(scenario(3, 22), 0.5, 12.0);
    assert_eq!(a.audio, b.audio);
    assert_eq!(a.ft, b.ft);
    assert_ne!(a.audio, c.audio);
}

#[test]
fn step_sizes_do_not_change_the_sample_clocks() {
    let mut cell = Cell::new(scenario(1, 5)).unwrap();
    let mut out = StepOutput::default();
    let mut audio = 0;
    let mut ft = 0;
    for dt in [0.001, 0.0166, 0.25, 0.0333, 1.0] {
        cell.step(dt, &mut out);
        assert_eq!(out.audio_first_index, audio as u64);
        assert_eq!(out.ft_first_index, ft as u64);
        audio += out.audio.len();
        ft += out.ft.len();
    }
    let t = cell.time_s();
    assert_eq!(audio, (t * 44_100.0).round() as usize);
    assert_eq!(ft, (t * 500.0).round() as usize);
}

/// Mean over frames of (peak / median) power in 256-2048 Hz while pouring.
fn peak_to_median(rec: &common::Recording) -> f64 {
    let cfg = stft_for_rate(rec.sample_rate);
    let stft = Stft::new(cfg);
    let bin_hz = f64::from(rec.sample_rate) / cfg.n_fft as f64;
    let (lo, hi) = ((256.0 / bin_hz) as usize, (2048.0 / bin_hz) as usize);
    let (t0, t1) = rec.flow_span();
    let mut ratios = Vec::new();
    for (k, frame) in stft.frames(&rec.audio).iter().enumerate() {
        let t = (k * cfg.hop + cfg.n_fft / 2) as f64 / f64::from(rec.sample_rate);
        if t < t0 + 2.0 || t > t1 {
            continue;
        }
        let mut band: Vec<f64> = frame[lo..hi]
            .iter()
            .map(|m| f64::from(*m).powi(2))
            .collect();
        let peak = band.iter().copied().fold(0.0, f64::max);
        band.sort_by(f64::total_cmp);
        ratios.push(peak / band[band.len() / 2]);
    }
    ratios.iter().sum::<f64>() / ratios.len() as f64
}

#[test]
fn at_minus_5_db_snr_the_resonance_peak_is_masked() {
    let clean = record(scenario(1, 30), 0.8, 40.0);
    let mut noisy_s = scenario(1, 30);
    noisy_s.noise = Some(NoiseConfig {
        kind: NoiseKind::Pr2,
        snr_db: -5.0,
        speaker_distances_m: vec![1.0],
    });
    let noisy = record(noisy_s, 0.8, 40.0);
    let (c, n) = (peak_to_median(&clean), peak_to_median(&noisy));
    assert!(n <= 0.5 * c, "peak-to-median clean {c:.1}, at -5 dB {n:.1}");
}

#[test]
fn invalid_scenarios_are_refused_with_the_reason() {
    let mut s = scenario(1, 1);
    s.pour_height_mm = 400.0;
    assert_eq!(Cell::new(s).unwrap_err(), ScenarioError::PourHeight(400.0));
    let mut s = scenario(1, 1);
    s.initial_fill_mm = 200.0;
    assert!(matches!(
        Cell::new(s),
        Err(ScenarioError::InitialFill { .. })
    ));
    let mut s = scenario(1, 1);
    s.mic_rate_hz = 8000;
    assert!(Cell::new(s).unwrap_err().to_string().contains("8000"));
    let mut s = scenario(1, 1);
    s.source_fill_ml = Some(1e6);
    assert!(matches!(
        Cell::new(s),
        Err(ScenarioError::SourceFill { .. })
    ));
}

/// Fraction of pouring frames whose dominant peak lies within one STFT bin of
/// the pour's own c / (4 (H_a + beta r)).
///
/// "Dominant peak" is measured as a pitch tracker would: power averaged over
/// 15 hops (240 ms, H_a moves about 1 mm), divided by the pour's median
/// spectrum (the fixed colour of source and microphone), located in
/// 150-5000 Hz by `pour_sim::analysis::peak_frequency`.
fn resonance_tracking(rec: &common::Recording) -> (f64, Vec<(f64, f64, f64)>) {
    let spec = Spectrogram::new(&rec.audio, rec.sample_rate);
    let pouring: Vec<usize> = (0..spec.frames.len())
        .filter(|&k| rec.landing_at(spec.centre_s(k)))
        .collect();
    let colour = spec.median(&pouring);
    let mut hits = 0;
    let mut misses = Vec::new();
    for &k in &pouring {
        let peak = spec.peak_near(k, 7, &colour, 150.0, 5000.0).unwrap_or(0.0);
        let t = rec.truth_at(spec.centre_s(k));
        let expected = rec.cell.resonance_hz(t.h_air_mm);
        if (peak - expected).abs() <= spec.bin_hz {
            hits += 1;
        } else {
            misses.push((spec.centre_s(k), expected, peak));
        }
    }
    (hits as f64 / pouring.len() as f64, misses)
}

#[test]
fn the_dominant_peak_follows_the_quarter_wave_resonance() {
    for (n, seed) in [(1, 41), (2, 42), (3, 43), (1, 61), (2, 62), (3, 63)] {
        let mut s = scenario(n, seed);
        s.mic_rate_hz = 48_000;
        let rec = record(s, 0.9, 50.0);
        let (fraction, misses) = resonance_tracking(&rec);
        let sample: Vec<_> = misses.iter().step_by(misses.len() / 12 + 1).collect();
        assert!(
            fraction >= 0.8,
            "container {n} seed {seed}: {:.0} % of frames within one bin; misses (t, f1, peak): {sample:.0?}",
            fraction * 100.0
        );
    }
}
