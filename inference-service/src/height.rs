//! The air column the stop rule, the profile and the dashboard read: the
//! model's raw estimates, one per hop, filtered. Sans-IO; time is an argument.
//!
//! Before the flow is established the model guesses (there is nothing to
//! hear yet), and a short exponential average follows its guesses. Once the
//! flow is established a constant-rate Kalman filter on (H_a, dH_a/dt) takes
//! over, its rate held at or below zero: the air column only shrinks while
//! liquid flows in. The filter replaced a running minimum of the average,
//! which kept every downward excursion of the model (up to 10 mm, for as long
//! as the pour lasted) and so stopped pours early; here the estimates after a
//! dip pull the filter back.
//!
//! A cell that weighs a known container adds a second witness: the air
//! column the scale's gain implies, late (the scale's delay) and offset by
//! what the container held before (a state of the filter). The model's
//! error then becomes a state too, one that wanders over seconds as the
//! committed models' errors do: the model fixes the level, the scale,
//! accurate to a few grams, its course, so a model that reads 5-9 mm short
//! for seconds (the mug pour of the closed-loop tests) is averaged with the
//! rest of the pour instead of stopping it early. The settings were chosen
//! on `pour-experiments sweep` (validation seeds of their own).

/// Settings of the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeightConfig {
    /// Time constant of the average before the flow is established, s.
    pub guess_smoothing_s: f32,
    /// Standard deviation of one raw estimate about the truth, mm.
    pub model_noise_mm: f32,
    /// How fast the fill rate may change: the spectral density of its
    /// random walk, mm^2/s^3 (a bottle tilting on, a container widening).
    pub rate_walk_mm2_s3: f32,
    /// Standard deviation of the rate when the flow is established, mm/s.
    pub initial_rate_std_mm_s: f32,
    /// The scale's air column: its delay (display and load-cell filter), s...
    pub scale_delay_s: f32,
    /// ...its noise (accuracy, the delay's spread times the rate), mm...
    pub scale_noise_mm: f32,
    /// ...and its offset: the standard deviation at the flow's onset (what
    /// the container held is known only from the model), mm, and its walk,
    /// mm^2/s.
    pub scale_offset_std_mm: f32,
    pub scale_offset_walk_mm2_s: f32,
    /// With a scale, the model's error is not white: it wanders, by this
    /// much (mm) over about this long (s), and the scale tells it apart.
    pub model_drift_mm: f32,
    pub model_drift_s: f32,
    /// ...and what is left of it from one hop to the next, mm.
    pub model_white_mm: f32,
}

impl Default for HeightConfig {
    fn default() -> Self {
        Self {
            guess_smoothing_s: 0.15,
            model_noise_mm: 4.0,
            rate_walk_mm2_s3: 4.0,
            initial_rate_std_mm_s: 5.0,
            scale_delay_s: 0.8,
            scale_noise_mm: 2.0,
            scale_offset_std_mm: 8.0,
            scale_offset_walk_mm2_s: 0.5,
            model_drift_mm: 5.0,
            model_drift_s: 3.0,
            model_white_mm: 2.0,
        }
    }
}

/// The filter's state for one pour.
#[derive(Debug, Clone)]
pub struct HeightFilter {
    cfg: HeightConfig,
    /// The average of the guesses before the flow (mm).
    average: Option<f32>,
    /// The Kalman filter, once the flow is established.
    kalman: Option<Kalman>,
    /// Scale readings not yet applied: (age at the next frame s, air column mm).
    scale_pending: Vec<(i64, f32)>,
    /// A scale has weighed this pour.
    weighed: bool,
    /// The robot has stopped pouring: the level holds still.
    still: bool,
    last_t_ns: Option<i64>,
}

impl HeightFilter {
    pub fn new(cfg: HeightConfig) -> Self {
        Self {
            cfg,
            average: None,
            kalman: None,
            scale_pending: Vec::new(),
            weighed: false,
            still: false,
            last_t_ns: None,
        }
    }

    /// Forgets the pour (a new one starts from the model's next estimate).
    pub fn reset(&mut self) {
        *self = Self::new(self.cfg);
    }

    /// The filtered air column, if any estimate has come.
    pub fn value(&self) -> Option<f32> {
        match &self.kalman {
            Some(k) => Some(k.x[H] as f32),
            None => self.average,
        }
    }

    /// The filter's rate while the flow is established, mm/s (at most 0).
    pub fn rate_mm_s(&self) -> Option<f32> {
        self.kalman.map(|k| k.x[V] as f32)
    }

    /// The filter's standard deviation of H_a while the flow is
    /// established, mm.
    pub fn std_mm(&self) -> Option<f32> {
        self.kalman.map(|k| k.p[(H, H)].max(0.0).sqrt() as f32)
    }

    /// The air column the scale implies for its reading taken at `t_ns`
    /// (before the offset of what the container held), applied with the
    /// next frame; ignored until the flow is established.
    pub fn scale_air_mm(&mut self, t_ns: i64, air_mm: f32) {
        let Some(k) = &mut self.kalman else {
            return;
        };
        if !air_mm.is_finite() {
            return;
        }
        if !self.weighed {
            // From now on the model's error is a state of its own.
            self.weighed = true;
            k.p[(E, E)] = f64::from(self.cfg.model_drift_mm).powi(2);
        }
        self.scale_pending.push((t_ns, air_mm));
    }

    /// The robot stopped pouring a stopping latency ago: from now on the
    /// level holds still (the rate is zero), and the estimates after it are
    /// averaged into one level instead of extrapolated along the fall.
    pub fn hold_still(&mut self) {
        if let Some(k) = &mut self.kalman
            && !self.still
        {
            self.still = true;
            k.x[V] = 0.0;
            for i in 0..N {
                k.p[(V, i)] = 0.0;
                k.p[(i, V)] = 0.0;
            }
        }
    }

    /// One raw estimate `raw_mm` for the frame acquired at `t_ns`; `flowing`:
    /// the flow into the container is established. A non-finite estimate
    /// only advances the filter. Returns the filtered value.
    pub fn update(&mut self, t_ns: i64, raw_mm: f32, flowing: bool) -> Option<f32> {
        let dt = self
            .last_t_ns
            .map_or(0.0, |t| ((t_ns - t).max(0) as f64 / 1e9).min(1.0));
        self.last_t_ns = Some(t_ns);
        if !flowing {
            self.kalman = None;
            self.scale_pending.clear();
            if raw_mm.is_finite() {
                let alpha = 1.0 - (-(dt as f32).max(0.016) / self.cfg.guess_smoothing_s).exp();
                self.average = Some(self.average.map_or(raw_mm, |a| a + alpha * (raw_mm - a)));
            }
            return self.value();
        }
        let cfg = self.cfg;
        match &mut self.kalman {
            Some(k) => {
                // The model's error wanders only once a scale can tell it
                // from the level; without one it is the white noise below.
                let (tau, sigma_e) = if self.weighed {
                    (cfg.model_drift_s, cfg.model_drift_mm)
                } else {
                    (1.0, 0.0)
                };
                let q = if self.still {
                    0.0
                } else {
                    cfg.rate_walk_mm2_s3
                };
                let qb = cfg.scale_offset_walk_mm2_s;
                k.predict(dt, q.into(), qb.into(), tau.into(), sigma_e.into());
                if raw_mm.is_finite() {
                    let r = if self.weighed {
                        cfg.model_white_mm
                    } else {
                        cfg.model_noise_mm
                    };
                    let r = f64::from(r).powi(2);
                    k.correct([1.0, 0.0, 0.0, 1.0], f64::from(raw_mm), r);
                }
                for (taken_ns, z) in self.scale_pending.drain(..) {
                    // The reading shows the level of `lag` s ago: the level
                    // now less the rate times the lag, plus the offset.
                    let age = (t_ns - taken_ns).max(0) as f64 / 1e9;
                    let lag = age + f64::from(cfg.scale_delay_s);
                    let r = f64::from(cfg.scale_noise_mm).powi(2);
                    k.correct([1.0, -lag, 1.0, 0.0], f64::from(z), r);
                }
            }
            // The flow has just been established: start from the model, as
            // the guesses before it are not evidence of the level.
            None if raw_mm.is_finite() => {
                let r = f64::from(cfg.model_noise_mm);
                let s = f64::from(cfg.initial_rate_std_mm_s);
                let b = f64::from(cfg.scale_offset_std_mm);
                self.kalman = Some(Kalman {
                    x: Vector::new(f64::from(raw_mm), 0.0, 0.0, 0.0),
                    p: Matrix::from_diagonal(&Vector::new(r * r, s * s, b * b, 0.0)),
                });
                self.weighed = false;
            }
            None => {}
        }
        self.value()
    }
}

const N: usize = 4;
/// Indices of the state: the air column (mm), its rate (mm/s), the offset
/// of the scale's air column (mm), the model's slowly wandering error (mm).
const H: usize = 0;
const V: usize = 1;
const B: usize = 2;
const E: usize = 3;

type Vector = nalgebra::SVector<f64, N>;
type Matrix = nalgebra::SMatrix<f64, N, N>;

/// The state and its covariance.
#[derive(Debug, Clone, Copy)]
struct Kalman {
    x: Vector,
    p: Matrix,
}

impl Kalman {
    /// Over `dt`: a constant rate, the rate a random walk of density `q`,
    /// the scale's offset a slow walk of density `qb` (a flared container
    /// moves it as the level rises), the model's error a first-order
    /// process of time constant `tau` and standard deviation `sigma_e`.
    fn predict(&mut self, dt: f64, q: f64, qb: f64, tau: f64, sigma_e: f64) {
        let phi = (-dt / tau).exp();
        let mut f = Matrix::identity();
        f[(H, V)] = dt;
        f[(E, E)] = phi;
        self.x = f * self.x;
        self.p = f * self.p * f.transpose();
        self.p[(H, H)] += q * dt.powi(3) / 3.0;
        self.p[(H, V)] += q * dt * dt / 2.0;
        self.p[(V, H)] += q * dt * dt / 2.0;
        self.p[(V, V)] += q * dt;
        self.p[(B, B)] += qb * dt;
        self.p[(E, E)] += sigma_e * sigma_e * (1.0 - phi * phi);
    }

    /// One measurement `z` = h . x with variance `r`; the rate then held at
    /// or below zero (the air column cannot grow while liquid flows in).
    fn correct(&mut self, h: [f64; N], z: f64, r: f64) {
        let h = Vector::from(h);
        let ph = self.p * h;
        let gain = ph / (h.dot(&ph) + r);
        self.x += gain * (z - h.dot(&self.x));
        self.p -= gain * ph.transpose();
        self.x[V] = self.x[V].min(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HOP: i64 = 16_000_000;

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
                // The scale shows the level of 0.8 s ago; the container
                // held 6 mm more than the model's first estimate said.
                let shown = truth(k - 50) + 6.0;
                f.scale_air_mm(t, shown);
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
        assert!(f.std_mm().unwrap() <= 4.0);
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
}
