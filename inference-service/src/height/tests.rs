//! The filter on synthetic pours: ramps, dips, drifting and broken models.

use super::*;

const HOP: i64 = 16_000_000;
/// How many hops late the synthetic scale shows the level (the default
/// lag in flow, 0.65 s).
const LAG_HOPS: i64 = 41;

#[test]
fn the_synthetic_scale_is_as_late_as_the_filter_takes_it() {
    let lag = HeightConfig::default().scale_lag_in_flow_s();
    assert!((LAG_HOPS as f32 * 0.016 - lag).abs() < 0.008, "{lag}");
}

/// Uniform noise of standard deviation `std` from a seeded LCG.
struct Noise(u64, f32);
impl Noise {
    fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        let u = (self.0 >> 40) as f32 / (1u64 << 24) as f32;
        (u - 0.5) * self.1 * 12f32.sqrt()
    }
}

/// The truth when the filtered value first reaches `target` on a noisy
/// ramp falling at `rate` mm/s, as a stop rule would see it.
fn truth_at_first_crossing(seed: u64, rate: f32, target: f32) -> f32 {
    let mut f = HeightFilter::new(HeightConfig::default());
    let mut noise = Noise(seed, 4.0);
    for k in 0..5000 {
        let truth = 100.0 - rate * k as f32 * 0.016;
        let h = f.update(k * HOP, truth + noise.next(), true).unwrap();
        if h <= target {
            return truth;
        }
    }
    f32::NAN
}

#[test]
fn a_noisy_ramp_is_crossed_near_where_the_truth_crosses_it() {
    for rate in [2.0, 5.0] {
        let errors: Vec<f32> = (0..200)
            .map(|s| truth_at_first_crossing(s, rate, 40.0) - 40.0)
            .collect();
        let bias = errors.iter().sum::<f32>() / errors.len() as f32;
        let worst = errors.iter().fold(0.0f32, |m, e| m.max(e.abs()));
        // Raw estimates 4 mm apart from the truth: the first raw value
        // below the target comes about 8-10 mm early.
        assert!(bias.abs() < 2.0, "rate {rate}: bias {bias}");
        assert!(worst < 5.0, "rate {rate}: worst {worst}");
    }
}

#[test]
fn a_dip_of_the_model_is_not_kept() {
    let mut f = HeightFilter::new(HeightConfig::default());
    let mut h = 0.0;
    for k in 0..400 {
        let truth = 80.0 - 2.0 * k as f32 * 0.016;
        // 0.3 s in which the model reads 8 mm short.
        let dip = if (150..170).contains(&k) { -8.0 } else { 0.0 };
        h = f.update(k * HOP, truth + dip, true).unwrap() - truth;
    }
    assert!(h.abs() < 1.0, "{h} mm off 3.7 s after the dip");
    assert!(f.rate_mm_s().unwrap() < -1.5, "{:?}", f.rate_mm_s());
}

/// A pour whose model reads 7 mm short from the 8th second on (as the
/// committed MP-Net does in the mug): the filtered error at the end,
/// with and without a scale reading once a second.
fn error_at_end_with_a_drifting_model(weighed: bool) -> f32 {
    let mut f = HeightFilter::new(HeightConfig::default());
    let mut noise = Noise(7, 1.5);
    let truth = |k: i64| 90.0 - 3.0 * k as f32 * 0.016;
    let mut h = f32::NAN;
    for k in 0..1000 {
        let t = k * HOP;
        if weighed && k > 0 && k % 62 == 0 {
            // The scale shows the level of its lag ago; the container
            // held 6 mm more than the model's first estimate said.
            let shown = truth(k - LAG_HOPS) + 6.0;
            f.scale_air_mm(t, shown, None);
        }
        let drift = if k > 500 { -7.0 } else { 0.0 };
        let first = if k == 0 { 6.0 } else { 0.0 };
        h = f
            .update(t, truth(k) + drift + first + noise.next(), true)
            .unwrap();
    }
    h - truth(999)
}

#[test]
fn a_scale_keeps_a_drifting_model_from_stopping_early() {
    let alone = error_at_end_with_a_drifting_model(false);
    let weighed = error_at_end_with_a_drifting_model(true);
    assert!(alone < -5.5, "without a scale the drift shows: {alone}");
    assert!(
        weighed.abs() < 0.5 * alone.abs(),
        "with the scale: {weighed}"
    );
}

/// A pour at 3 mm/s from 110 mm, weighed once a second by an absolute
/// scale (late by its lag in flow), with the model's estimate `model(k, truth)`;
/// returns the filter and the truth at the end.
fn weighed_pour(model: impl Fn(i64, f32) -> f32) -> (HeightFilter, f32) {
    let mut f = HeightFilter::new(HeightConfig::default());
    let mut noise = Noise(11, 1.0);
    let truth = |k: i64| 110.0 - 3.0 * k as f32 * 0.016;
    for k in 0..700 {
        let t = k * HOP;
        if k >= 50 && k % 62 == 0 {
            f.scale_air_mm(t, truth(k - LAG_HOPS) + noise.next(), Some(2.0));
        }
        f.update(t, model(k, truth(k)) + noise.next(), true);
    }
    (f, truth(699))
}

#[test]
fn a_model_that_collapses_is_outvoted_by_the_scale() {
    // From the 4th second the model falls at 30 mm/s to 24 mm and stays
    // there (a retrained MP-Net did this on a closed-loop pour).
    let (f, truth) = weighed_pour(|k, h| {
        if k < 250 {
            h
        } else {
            (h - 30.0 * (k - 250) as f32 * 0.016).max(24.0)
        }
    });
    let h = f.value().unwrap();
    assert!((h - truth).abs() < 3.0, "filtered {h}, truth {truth}");
    assert!(f.model_outvoted() && f.disagreements() >= 1);
    assert!(f.weights().scale > 0.9, "{:?}", f.weights());
}

#[test]
fn a_model_stuck_on_one_answer_is_outvoted_at_once() {
    // A model that always answers 42.5 mm while the container is empty.
    let (f, truth) = weighed_pour(|_, _| 42.5);
    let h = f.value().unwrap();
    assert!((h - truth).abs() < 4.0, "filtered {h}, truth {truth}");
    assert!(f.model_outvoted());
}

#[test]
fn a_model_that_agrees_with_the_scale_is_not_outvoted() {
    let (f, truth) = weighed_pour(|_, h| h);
    let h = f.value().unwrap();
    assert!((h - truth).abs() < 1.5, "filtered {h}, truth {truth}");
    assert_eq!(f.disagreements(), 0);
    let w = f.weights();
    // The absolute scale leads; the model still counts.
    assert!(
        w.model > 0.1 && (w.model + w.scale - 1.0).abs() < 1e-4,
        "{w:?}"
    );
}

#[test]
fn once_the_robot_has_stopped_the_level_holds_still() {
    let mut f = HeightFilter::new(HeightConfig::default());
    let mut noise = Noise(3, 2.0);
    let mut k = 0;
    while k < 500 {
        f.update(k * HOP, 80.0 - 4.0 * k as f32 * 0.016 + noise.next(), true);
        k += 1;
    }
    // The flow ends at 48 mm; the model goes on reading that level.
    f.hold_still();
    for _ in 0..120 {
        f.update(k * HOP, 48.0 + noise.next(), true);
        k += 1;
    }
    let h = f.value().unwrap();
    assert!((h - 48.0).abs() < 1.5, "{h}");
    assert_eq!(f.rate_mm_s(), Some(0.0));
}

#[test]
fn guesses_before_the_flow_are_averaged_and_then_forgotten() {
    let mut f = HeightFilter::new(HeightConfig::default());
    for k in 0..100 {
        f.update(k * HOP, if k % 2 == 0 { 50.0 } else { 70.0 }, false);
    }
    let avg = f.value().unwrap();
    assert!((avg - 60.0).abs() < 3.0, "{avg}");
    assert_eq!(f.rate_mm_s(), None);
    // The flow is established: the filter starts from the model.
    assert_eq!(f.update(100 * HOP, 90.0, true), Some(90.0));
    // As uncertain as one estimate and the model's wandering error, as
    // calibrated.
    let cfg = HeightConfig::default();
    let onset = cfg.model_noise_mm.hypot(cfg.model_error_unseen_mm) * cfg.sigma_calibration;
    assert!(
        (f.std_mm().unwrap() - onset).abs() < 0.01,
        "{:?}",
        f.std_mm()
    );
}

#[test]
fn the_rate_never_rises_while_flowing_and_bad_estimates_are_skipped() {
    let mut f = HeightFilter::new(HeightConfig::default());
    for k in 0..100 {
        // The model says the air column grows: the rate stays at zero.
        f.update(k * HOP, 40.0 + k as f32 * 0.2, true);
        assert!(f.rate_mm_s().unwrap() <= 0.0);
    }
    let before = f.value().unwrap();
    assert_eq!(f.update(100 * HOP, f32::NAN, true), Some(before));
    assert!(before.is_finite());
    f.reset();
    assert_eq!(f.value(), None);
}

/// A pour at 3 mm/s from 120 mm heard without F/T: the model reads
/// `model_bias(k)` off the truth, the resonance (every 8th frame, 1 mm
/// sigma) 2 mm long; returns the worst |error| over the last 5 s.
fn heard_pour(model_bias: impl Fn(i64) -> f32) -> (HeightFilter, f32) {
    let mut f = HeightFilter::new(HeightConfig::default());
    f.model_without_ft(true);
    let mut noise = Noise(5, 3.0);
    let truth = |k: i64| 120.0 - 3.0 * k as f32 * 0.016;
    let mut worst = 0.0f32;
    for k in 0..1200 {
        if k > 0 && k % 8 == 0 {
            f.physics_air_mm(truth(k) + 2.0 + noise.next() / 3.0, 1.0);
        }
        let h = f
            .update(k * HOP, truth(k) + model_bias(k) + noise.next(), true)
            .unwrap();
        if k >= 900 {
            worst = worst.max((h - truth(k)).abs());
        }
    }
    (f, worst)
}

#[test]
fn a_model_that_hears_only_is_led_by_the_resonance() {
    // An audio-only model 25 mm long for 10 s (real sound it was not
    // trained on), then 15 mm short.
    let (f, worst) = heard_pour(|k| if k < 600 { 25.0 } else { -15.0 });
    assert!(worst < 4.0, "worst {worst} mm");
    let w = f.weights();
    assert!(w.physics > w.model, "{w:?}");
    // The filter says how well it knows the level: the resonance's offset
    // is not known to better than the end correction's error.
    let sigma = f.std_mm().unwrap();
    assert!((1.0..6.0).contains(&sigma), "sigma {sigma}");
}

#[test]
fn a_resonance_that_agrees_with_the_model_is_not_dropped() {
    let (f, worst) = heard_pour(|_| 0.0);
    assert!(worst < 4.0, "worst {worst} mm");
    assert_eq!(f.physics_dropped(), 0);
}

/// A pour at 3 mm/s from 120 mm whose model reads 40 mm long throughout
/// and whose resonance, 1 mm long, is heard from the 4th second on: the
/// worst |error| over the last 4 s.
fn late_resonance(without_ft: bool, resonance_offset: f32) -> (HeightFilter, f32) {
    let mut f = HeightFilter::new(HeightConfig::default());
    f.model_without_ft(without_ft);
    let mut noise = Noise(7, 2.0);
    let truth = |k: i64| 120.0 - 3.0 * k as f32 * 0.016;
    let (model, resonance) = if without_ft {
        (40.0, resonance_offset)
    } else {
        (0.0, resonance_offset)
    };
    let mut worst = 0.0f32;
    for k in 0..1000 {
        if k >= 250 && k % 4 == 0 {
            f.physics_air_mm(truth(k) + resonance + noise.next() / 2.0, 1.0);
        }
        let h = f
            .update(k * HOP, truth(k) + model + noise.next(), true)
            .unwrap();
        if k >= 750 {
            worst = worst.max((h - truth(k)).abs());
        }
    }
    (f, worst)
}

#[test]
fn a_resonance_heard_late_leads_a_model_that_hears_only() {
    let (f, worst) = late_resonance(true, 1.0);
    // Without a third witness the resonance's offset is known only to its
    // prior (4 mm), and the model pulls on it.
    assert!(worst < 5.0, "worst {worst} mm");
    let sigma = f.std_mm().unwrap();
    assert!(worst < 2.0 * sigma, "worst {worst} mm, sigma {sigma} mm");
}

#[test]
fn a_resonance_locked_on_a_harmonic_does_not_outvote_a_model_with_its_ft() {
    // The tracker follows 3 f1: an air column about a third as long.
    let (f, worst) = late_resonance(false, -40.0);
    assert!(worst < 4.0, "worst {worst} mm");
    assert!(!f.model_outvoted() && f.physics_dropped() > 10);
}

/// A pour at 3 mm/s from 90 mm whose model (with its F/T) reads 15 mm
/// long for its first 5 s and then right, its resonance heard from the
/// onset (every 4th frame, 1 mm), an absolute scale from the first second:
/// the worst |error| over the last 3 s.
fn long_at_the_onset() -> f32 {
    let mut f = HeightFilter::new(HeightConfig::default());
    let mut noise = Noise(17, 1.0);
    let truth = |k: i64| 90.0 - 3.0 * k as f32 * 0.016;
    let mut worst = 0.0f32;
    for k in 0..700 {
        let t = k * HOP;
        if k > 0 && k % 4 == 0 {
            f.physics_air_mm(truth(k) + noise.next(), 1.0);
        }
        if k >= 50 && k % 62 == 0 {
            f.scale_air_mm(t, truth(k - LAG_HOPS) + noise.next(), Some(2.0));
        }
        let bias = if k < 312 { 15.0 } else { 0.0 };
        let h = f.update(t, truth(k) + bias + noise.next(), true).unwrap();
        if k >= 512 {
            worst = worst.max((h - truth(k)).abs());
        }
    }
    worst
}

#[test]
fn a_model_long_at_the_onset_is_not_laid_on_the_other_witnesses() {
    // The level the model led before the resonance and the scale spoke is
    // its own error: blamed on the resonance's and the scale's offsets
    // instead (an absolute scale's for good), it stayed 8 mm off in the
    // repeating mug.
    let worst = long_at_the_onset();
    assert!(worst < 2.0, "worst {worst} mm");
}

/// A pour at 3 mm/s from 100 mm, no scale, the model (with its F/T) 6 mm
/// long, the resonance 5 mm long (every 4th frame): |error| at the end.
fn resonance_5_mm_long(prior: Option<(f32, f32)>) -> f32 {
    let mut f = HeightFilter::new(HeightConfig::default());
    f.set_physics_prior(prior);
    f.reset();
    let mut noise = Noise(23, 1.0);
    let truth = |k: i64| 100.0 - 3.0 * k as f32 * 0.016;
    let mut h = 0.0;
    for k in 0..600 {
        if k > 0 && k % 4 == 0 {
            f.physics_air_mm(truth(k) + 5.0 + noise.next(), 1.0);
        }
        h = f
            .update(k * HOP, truth(k) + 6.0 + noise.next(), true)
            .unwrap();
    }
    if prior.is_some() {
        let (offset, _) = f.physics_offset().unwrap();
        assert!((offset - 5.0).abs() < 1.0, "learnt offset {offset}");
        // The pour is over and its filter gone: what it learnt is kept
        // for the book (the engine asks once the pour has ended).
        f.update(600 * HOP, truth(599), false);
        assert_eq!(f.physics_offset().map(|o| o.0), Some(offset));
        f.reset();
        assert_eq!(f.physics_offset(), None);
    }
    (h - truth(599)).abs()
}

#[test]
fn a_learnt_end_correction_carries_the_next_pour() {
    let without = resonance_5_mm_long(None);
    let with = resonance_5_mm_long(Some((5.0, 0.7)));
    assert!(with < 1.5, "with the calibration {with} mm");
    assert!(
        without > 3.0,
        "without it {without} mm: the test shows nothing"
    );
}

#[test]
fn a_quiet_pour_heard_only_holds_its_level_while_the_model_drifts() {
    // Heard only, from 100 mm at 3 mm/s, with the resonance every 4th
    // frame; the pour pauses at 6 s, and the model, hearing silence, goes
    // back toward where it began (140 mm).
    let run = |pause: bool| {
        let mut f = HeightFilter::new(HeightConfig::default());
        f.model_without_ft(true);
        let truth = |k: i64| 100.0 - 3.0 * (k.min(375)) as f32 * 0.016;
        let mut h = 0.0;
        for k in 0..1200 {
            let quiet = k >= 375;
            if !quiet && k % 4 == 0 {
                f.physics_air_mm(truth(k), 1.0);
            }
            f.pause(pause && quiet);
            let raw = if quiet { 140.0 } else { truth(k) + 5.0 };
            h = f.update(k * HOP, raw, true).unwrap();
        }
        (h - truth(1199)).abs()
    };
    let (held, drifted) = (run(true), run(false));
    assert!(held < 1.0, "held {held} mm off");
    assert!(
        drifted > 5.0,
        "without the pause {drifted} mm: the test shows nothing"
    );
}

/// A pour at 3 mm/s from 75 mm whose model starts 30 mm long and catches
/// up within a second (an unseen container, its network converging), with
/// an absolute scale that weighed the level at the onset and then every
/// second (late by its lag in flow): how far short of the truth the filter read, worst,
/// over the next 3 s (a short reading stops the pour early).
fn converging_model() -> (HeightFilter, f32) {
    let mut f = HeightFilter::new(HeightConfig::default());
    let mut noise = Noise(29, 1.0);
    let truth = |k: i64| 75.0 - 3.0 * k as f32 * 0.016;
    let mut shortest = 0.0f32;
    for k in 0..250 {
        let t = k * HOP;
        if k == 1 {
            f.scale_air_mm(0, truth(0), Some(1.5));
        } else if k >= 50 && k % 62 == 0 {
            f.scale_air_mm(t, truth(k - LAG_HOPS) + noise.next(), Some(1.5));
        }
        let catching_up = 30.0 * (1.0 - k as f32 / 62.0).max(0.0);
        let h = f
            .update(t, truth(k) + catching_up + noise.next(), true)
            .unwrap();
        if k > 0 {
            shortest = shortest.min(h - truth(k));
        }
    }
    (f, shortest)
}

#[test]
fn a_model_far_from_the_first_absolute_reading_does_not_lead_the_rate() {
    // Taken in, the model's catching up read as a fast fall: container 8
    // of the experiments stopped 5 mm early so.
    let (f, shortest) = converging_model();
    assert!(shortest > -2.0, "read {shortest:.1} mm short");
    assert!(f.disagreements() >= 1);
}
