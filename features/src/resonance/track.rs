//! The causal track of f1 across frames: a Kalman filter on the period
//! u = 1/f1 with its rate, gated so that harmonics and outliers do not move it.
//!
//! Why 1/f1: u = 4 (H_a + beta r) / c falls linearly while a cylinder fills at
//! a constant flow, so a constant-rate model is exact there and only the
//! changes of flow and of cross-section are process noise. f1 only rises
//! during a pour, but clamping the rate on every update turned measurement
//! noise into an upward drift (0.2-1.1 % on steady tones), so only a
//! coasting track is kept from falling.
//!
//! Each frame the analysis offers combs (hypotheses for f1). The track takes
//! the best-scoring salient comb inside its gate; 3 f1 or f1 / 3 sit far
//! outside it. Without one it coasts: the rate decays, so in silence the
//! track holds instead of wandering. A salient comb that stays outside the
//! gate for `reacquire_frames` consistent frames moves the track there (a
//! new pour, or a lock taken on the wrong harmonic).
//!
//! A caller that knows roughly where f1 must be (the service: from its
//! estimate of the air column) narrows the search to a band: combs outside
//! it are not candidates, and a track outside it is dropped, so a lock on a
//! steady tone (a motor's whine) before the pour gives way to the air
//! column's resonance as soon as the pour sounds.

use super::spectrum::Comb;

/// Tracking parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackConfig {
    /// A comb updates the track only if it stands this far above the
    /// background, dB (white noise alone averages about 9 dB).
    pub min_salience_db: f32,
    /// One sigma of a frame's f1, relative, at 20 dB salience; it scales as
    /// 10^(-(salience - 20) / 20), within a third to five times this.
    pub measurement_rel_sigma: f32,
    /// A floor under a frame's sigma, Hz: a fraction of a bin, which at a
    /// low f1 is a larger share of it.
    pub measurement_abs_hz: f32,
    /// Random change of the rate of u per frame, relative to u, per frame.
    pub accel_rel: f32,
    /// A comb further than this many sigmas from the prediction is outside.
    pub gate_sigmas: f32,
    /// Ceiling of the track's relative sigma while it coasts (keeps the gate
    /// from opening to 3 f1 after a long silence).
    pub max_rel_sigma: f32,
    /// The rate is multiplied by this on every coasted frame.
    pub coast_rate_decay: f32,
    /// Consistent salient frames needed to lock on, and to move the lock.
    pub acquire_frames: u32,
    pub reacquire_frames: u32,
    /// Frames are consistent when their f1 agree within this, relative.
    pub consistency: f32,
    /// Time constant, frames, of the learnt ratios f3 / 3 f1 and f5 / 5 f1.
    /// A real rim's end correction falls with frequency, so its higher modes
    /// are a little sharp of 3 f1 and 5 f1; the measurement divides them by
    /// these ratios before averaging the teeth.
    pub ratio_frames: f32,
}

impl Default for TrackConfig {
    /// Update above 12 dB; 5 % per frame at 20 dB and no less than 16 Hz
    /// (the frames overlap four times, so their errors are not
    /// independent); lock after 4 frames, move after 15 (0.24 s); gate at
    /// 2.5 sigma, opened to at most 10 %.
    fn default() -> Self {
        Self {
            min_salience_db: 12.0,
            measurement_rel_sigma: 0.05,
            measurement_abs_hz: 16.0,
            accel_rel: 1e-5,
            gate_sigmas: 2.5,
            max_rel_sigma: 0.1,
            coast_rate_decay: 0.85,
            acquire_frames: 4,
            reacquire_frames: 15,
            consistency: 0.03,
            ratio_frames: 1000.0,
        }
    }
}

/// What the track says after one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TrackState {
    pub f1_hz: Option<f32>,
    pub sigma_hz: f32,
    pub updated: bool,
}

/// Kalman state on u (ms) and its rate (ms per frame), with a candidate
/// counter for locking on and moving the lock.
#[derive(Debug, Clone)]
pub(crate) struct F1Track {
    config: TrackConfig,
    /// Frames between the centre of the analysis window and the frame the
    /// track reports (the window ends with the model's frame but is longer).
    lag: f64,
    state: Option<Kalman>,
    challenger: Option<(f32, u32)>,
    /// Learnt (f_n / n) / f1 of the 3rd and 5th modes (index 0 is 1).
    ratio: [f64; 3],
    /// How far a ratio may stray from 1 (the comb's tooth tolerance).
    max_inharmonicity: f64,
    /// Where f1 may be, Hz (None: anywhere in the spectrum's range).
    band: Option<(f64, f64)>,
}

#[derive(Debug, Clone, Copy)]
struct Kalman {
    u: f64,
    rate: f64,
    /// Covariance [[uu, ur], [ur, rr]].
    p: [f64; 3],
}

impl F1Track {
    pub(crate) fn new(config: TrackConfig, lag_frames: f64, max_inharmonicity: f32) -> Self {
        Self {
            config,
            lag: lag_frames,
            state: None,
            challenger: None,
            ratio: [1.0; 3],
            max_inharmonicity: f64::from(max_inharmonicity),
            band: None,
        }
    }

    /// Narrows the search to f1 in `band` Hz (None: no narrowing) from the
    /// next frame on.
    pub(crate) fn set_band(&mut self, band: Option<(f32, f32)>) {
        self.band = band
            .filter(|(lo, hi)| lo.is_finite() && hi.is_finite() && lo < hi)
            .map(|(lo, hi)| (f64::from(lo), f64::from(hi)));
    }

    /// A comb the track may take: salient, and in the band; with a band,
    /// only one that hears its first tooth there (a comb on a tone's
    /// third tooth, the tone being out of the band, is not f1 in it).
    fn candidate(&self, c: &Comb) -> bool {
        c.salience_db >= self.config.min_salience_db
            && (self.band.is_none() || c.tooth_f1_hz[0].is_some())
            && self.in_band(self.measured_f1(c))
    }

    fn in_band(&self, f1_hz: f64) -> bool {
        self.band.is_none_or(|(lo, hi)| (lo..=hi).contains(&f1_hz))
    }

    pub(crate) fn reset(&mut self) {
        self.state = None;
        self.challenger = None;
        self.ratio = [1.0; 3];
    }

    /// This comb's f1, Hz: its heard teeth, each over its order and learnt
    /// ratio, averaged by their weights.
    pub(crate) fn measured_f1(&self, c: &Comb) -> f64 {
        let (mut sum, mut weight) = (0.0, 0.0);
        for i in 0..3 {
            if let Some(f) = c.tooth_f1_hz[i] {
                let w = f64::from(c.tooth_weight[i]);
                sum += w * f64::from(f) / self.ratio[i];
                weight += w;
            }
        }
        if weight > 0.0 {
            sum / weight
        } else {
            f64::from(c.f1_hz)
        }
    }

    /// Moves the ratios toward this comb's, where it hears the 1st tooth.
    fn learn_ratios(&mut self, c: &Comb) {
        let Some(f1) = c.tooth_f1_hz[0] else { return };
        let rate = 1.0 / f64::from(self.config.ratio_frames.max(1.0));
        let (lo, hi) = (1.0 - self.max_inharmonicity, 1.0 + self.max_inharmonicity);
        for i in 1..3 {
            if let Some(f) = c.tooth_f1_hz[i] {
                let seen = f64::from(f) / f64::from(f1);
                self.ratio[i] = (self.ratio[i] + rate * (seen - self.ratio[i])).clamp(lo, hi);
            }
        }
    }

    /// One frame: predict, then update from the best comb in the gate, or
    /// coast; `combs` are sorted best first.
    pub(crate) fn step(&mut self, combs: &[Comb]) -> TrackState {
        if self.state.is_some_and(|k| !self.in_band(1000.0 / k.u)) {
            self.state = None;
            self.challenger = None;
        }
        let updated = match self.state {
            None => {
                if let Some(best) = combs.iter().find(|c| self.candidate(c))
                    && self.challenge(best) >= self.config.acquire_frames
                {
                    self.state = Some(self.start(best));
                    self.challenger = None;
                }
                false
            }
            Some(mut k) => {
                self.predict(&mut k);
                let gated = combs
                    .iter()
                    .filter(|c| self.candidate(c))
                    .find(|c| self.innovation(&k, c).0.abs() <= f64::from(self.config.gate_sigmas));
                let updated = if let Some(c) = gated {
                    self.update(&mut k, c);
                    self.learn_ratios(c);
                    self.challenger = None;
                    true
                } else {
                    self.coast(&mut k);
                    false
                };
                self.state = Some(k);
                if !updated
                    && let Some(best) = combs.iter().find(|c| self.candidate(c))
                    && self.challenge(best) >= self.config.reacquire_frames
                {
                    self.reset();
                    self.state = Some(self.start(best));
                }
                updated
            }
        };
        match self.state {
            Some(k) => TrackState {
                f1_hz: Some((1000.0 / k.u) as f32),
                sigma_hz: (k.p[0].sqrt() * 1000.0 / (k.u * k.u)) as f32,
                updated,
            },
            None => TrackState {
                f1_hz: None,
                sigma_hz: f32::INFINITY,
                updated: false,
            },
        }
    }

    /// Counts consecutive frames whose candidate agrees with the previous one.
    fn challenge(&mut self, c: &Comb) -> u32 {
        let f1_hz = self.measured_f1(c) as f32;
        let count = match self.challenger {
            Some((f, n)) if ((f1_hz - f) / f).abs() <= self.config.consistency => n + 1,
            _ => 1,
        };
        self.challenger = Some((f1_hz, count));
        count
    }

    fn measurement_var(&self, c: &Comb) -> f64 {
        let base = f64::from(self.config.measurement_rel_sigma);
        let rel = (base * 10f64.powf(-(f64::from(c.salience_db) - 20.0) / 20.0))
            .clamp(base / 3.0, base * 5.0);
        let f1 = self.measured_f1(c);
        let rel = rel.hypot(f64::from(self.config.measurement_abs_hz) / f1);
        (rel * 1000.0 / f1).powi(2)
    }

    fn start(&self, c: &Comb) -> Kalman {
        let u = 1000.0 / self.measured_f1(c);
        // Unknown rate: up to about 1 % of u per frame, the fastest pours.
        Kalman {
            u,
            rate: 0.0,
            p: [self.measurement_var(c), 0.0, (0.01 * u).powi(2)],
        }
    }

    fn predict(&self, k: &mut Kalman) {
        let [uu, ur, rr] = k.p;
        k.u += k.rate;
        let q = (f64::from(self.config.accel_rel) * k.u).powi(2);
        k.p = [uu + 2.0 * ur + rr + q / 4.0, ur + rr + q / 2.0, rr + q];
    }

    /// Normalised innovation and its parts: the measurement sees u `lag`
    /// frames ago, z = u - lag * rate.
    fn innovation(&self, k: &Kalman, c: &Comb) -> (f64, f64, f64) {
        let z = 1000.0 / self.measured_f1(c);
        let y = z - (k.u - self.lag * k.rate);
        let [uu, ur, rr] = k.p;
        let s = uu - 2.0 * self.lag * ur + self.lag * self.lag * rr + self.measurement_var(c);
        (y / s.sqrt(), y, s)
    }

    fn update(&self, k: &mut Kalman, c: &Comb) {
        let (_, y, s) = self.innovation(k, c);
        let [uu, ur, rr] = k.p;
        // P H^T with H = [1, -lag].
        let (pu, pr) = (uu - self.lag * ur, ur - self.lag * rr);
        let (gu, gr) = (pu / s, pr / s);
        k.u += gu * y;
        k.rate += gr * y;
        k.p = [uu - gu * pu, ur - gu * pr, rr - gr * pr];
    }

    /// No measurement: the rate decays, and a coasting track never falls.
    fn coast(&self, k: &mut Kalman) {
        k.rate = k.rate.min(0.0) * f64::from(self.config.coast_rate_decay);
        let cap = (f64::from(self.config.max_rel_sigma) * k.u).powi(2);
        if k.p[0] > cap {
            let shrink = (cap / k.p[0]).sqrt();
            k.p = [cap, k.p[1] * shrink, k.p[2]];
        }
    }
}
