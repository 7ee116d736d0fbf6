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
//!
//! When the container's empty mass is known and the scale's reading fits
//! it, the scale tells the absolute level (its offset is then known to a
//! few grams). A scale reading that the filter finds impossible (beyond
//! `outvote_gate` standard deviations) means the model has led the level
//! astray: the model is outvoted, the scale sets the level again, and the
//! model rejoins only once it has agreed with the filter for `rejoin_s`.
//!
//! The air column's first resonance is a third witness: c / (4 f1) less
//! the end correction beta r, as sharp as the tracker's f1 and offset by
//! the error of the assumed beta (a state, learnt from the other witnesses
//! during the pour: the container's calibration). A resonance reading the
//! filter finds impossible is dropped (a lock on a harmonic, a noise); the
//! physics does not outvote the model on its own.

mod config;
mod kalman;
mod sources;

pub use config::HeightConfig;
pub use sources::{Source, SourceWeights};

use sources::SOURCES;

use kalman::{B, D, E, H, Kalman, Matrix, N, Process, V, Vector};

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
    /// The resonance's air column for the next frame and its sigma, mm.
    physics_pending: Option<(f32, f32)>,
    /// Resonance readings dropped at the gate during this pour...
    physics_dropped: u32,
    /// ...and the side of the filter on which those dropped in a row
    /// fell (the sign of their innovation), with their count.
    physics_refused: Option<(f64, u32)>,
    /// The model's F/T input is missing: it hears only.
    model_without_ft: bool,
    /// A scale has weighed this pour...
    weighed: bool,
    /// ...or will: the cell has one (it weighs a second or so late).
    scale_expected: bool,
    /// ...knowing the container's empty mass: its offset is a constant.
    weighed_absolutely: bool,
    /// The first absolute reading is still to come: the level itself, to
    /// judge the model's start by.
    first_absolute: bool,
    /// The resonance has been heard this pour (a reading passed the gate).
    heard: bool,
    /// The robot has stopped pouring: the level holds still.
    still: bool,
    /// A pour heard only has fallen quiet: the level holds, and the model
    /// (hearing silence) is not listened to, until it is loud again.
    paused: bool,
    /// The model is outvoted: since when its estimates have agreed with
    /// the filter (ns), if they have.
    outvoted: Option<Option<i64>>,
    /// Scale readings that outvoted the model during this pour.
    disagreements: u32,
    /// What this pour learnt of the resonance's offset (mm, standard
    /// deviation mm), kept when the flow ends and the filter goes.
    physics_learnt: Option<(f32, f32)>,
    /// The resonance's offset at the onset (mm, and its standard
    /// deviation): learnt in earlier pours of this container, else none.
    physics_prior: Option<(f64, f64)>,
    /// What each source has told the filter about H_a lately (the
    /// variance it removed, decayed over a second), by [`Source`].
    information: [f64; SOURCES],
    last_t_ns: Option<i64>,
}

impl HeightFilter {
    pub fn new(cfg: HeightConfig) -> Self {
        Self {
            cfg,
            average: None,
            kalman: None,
            scale_pending: Vec::new(),
            physics_pending: None,
            physics_dropped: 0,
            physics_refused: None,
            model_without_ft: false,
            weighed: false,
            scale_expected: false,
            weighed_absolutely: false,
            first_absolute: false,
            heard: false,
            still: false,
            paused: false,
            outvoted: None,
            disagreements: 0,
            information: [0.0; SOURCES],
            physics_prior: None,
            physics_learnt: None,
            last_t_ns: None,
        }
    }

    /// Forgets the pour (a new one starts from the model's next estimate);
    /// the container's calibration stays.
    pub fn reset(&mut self) {
        let prior = self.physics_prior;
        *self = Self::new(self.cfg);
        self.physics_prior = prior;
    }

    /// The resonance's offset (mm; the end correction's error times the rim
    /// radius) and its standard deviation learnt in earlier pours of this
    /// container, for the next pour's onset (None: the default's).
    pub fn set_physics_prior(&mut self, prior: Option<(f32, f32)>) {
        self.physics_prior = prior
            .filter(|(o, s)| o.is_finite() && s.is_finite() && *s > 0.0)
            .map(|(o, s)| (f64::from(o), f64::from(s)));
    }

    /// What this pour learnt of the resonance's offset (mm, standard
    /// deviation mm), when it heard the resonance.
    pub fn physics_offset(&self) -> Option<(f32, f32)> {
        match self.kalman.as_ref().filter(|_| self.heard) {
            Some(k) => Some((k.x[D] as f32, k.p[(D, D)].max(0.0).sqrt() as f32)),
            None => self.physics_learnt,
        }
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
        // Without a witness of the model's wandering error the filter
        // cannot tell it from the level, so it is not a state then; it is
        // still part of what the filter does not know.
        let unseen = if self.model_error_seen() {
            0.0
        } else {
            f64::from(self.cfg.model_error_unseen_mm).powi(2)
        };
        self.kalman.map(|k| {
            let sd = (k.p[(H, H)].max(0.0) + unseen).sqrt();
            (sd * f64::from(self.cfg.sigma_calibration)) as f32
        })
    }

    /// The standard deviation of H_a `lead_s` ahead along the filter's
    /// rate, mm: the level's, the rate's over the lead, and what they share.
    pub fn std_ahead_mm(&self, lead_s: f32) -> Option<f32> {
        let now = self.std_mm()?;
        let k = self.kalman.as_ref()?;
        let t = f64::from(lead_s.max(0.0));
        let extra = 2.0 * t * k.p[(H, V)] + t * t * k.p[(V, V)];
        let scale = f64::from(self.cfg.sigma_calibration).powi(2);
        Some((f64::from(now).powi(2) + scale * extra).max(0.0).sqrt() as f32)
    }

    /// The model is outvoted: a witness contradicts it.
    pub fn model_outvoted(&self) -> bool {
        self.outvoted.is_some()
    }

    /// Scale readings that have outvoted the model since the flow began.
    pub fn disagreements(&self) -> u32 {
        self.disagreements
    }

    /// Each source's share of what the filter has learnt about H_a over
    /// the last second (all zero before the flow is established).
    pub fn weights(&self) -> SourceWeights {
        let total: f64 = self.information.iter().sum();
        let share = |s: Source| {
            if total > 0.0 {
                (self.information[s as usize] / total) as f32
            } else {
                0.0
            }
        };
        SourceWeights {
            model: share(Source::Model),
            scale: share(Source::Scale),
            physics: share(Source::Physics),
        }
    }

    /// Resonance readings dropped at the gate since the flow began.
    pub fn physics_dropped(&self) -> u32 {
        self.physics_dropped
    }

    /// The model's F/T input is missing (`true`) or back (`false`). Its
    /// error is then another one: forgotten, at the new mode's size.
    pub fn model_without_ft(&mut self, missing: bool) {
        if missing != self.model_without_ft {
            self.model_without_ft = missing;
            let drift = self.model_drift_mm();
            if let Some(k) = &mut self.kalman {
                k.forget(E, drift);
            }
        }
    }

    /// The model's wandering error is a state of the filter: a scale or
    /// the resonance tells it from the level, or the model hears only (and
    /// the resonance may tell it).
    fn model_error_seen(&self) -> bool {
        self.weighed || self.heard || self.model_without_ft
    }

    /// How far the model's error wanders in its present mode, as a state
    /// of the filter, mm (0 while it is not one).
    fn model_drift_mm(&self) -> f64 {
        if !self.model_error_seen() {
            0.0
        } else if self.model_without_ft {
            self.cfg.model_drift_without_ft_mm.into()
        } else {
            self.cfg.model_drift_mm.into()
        }
    }

    /// The air column the first resonance implies for the next frame, mm,
    /// with its standard deviation from the tracker, mm; ignored until the
    /// flow is established.
    pub fn physics_air_mm(&mut self, air_mm: f32, sigma_mm: f32) {
        if air_mm.is_finite() && sigma_mm.is_finite() && sigma_mm >= 0.0 {
            self.physics_pending = Some((air_mm, sigma_mm));
        }
    }

    /// The air column the scale implies for its reading taken at `t_ns`,
    /// applied with the next frame; ignored until the flow is established.
    /// `absolute_std_mm`: the reading was converted with the container's
    /// known empty mass, so it needs no offset of what the container held;
    /// only this much (mm) for the mass's tolerance.
    pub fn scale_air_mm(&mut self, t_ns: i64, air_mm: f32, absolute_std_mm: Option<f32>) {
        let seen = self.model_error_seen();
        let Some(k) = &mut self.kalman else {
            return;
        };
        if !air_mm.is_finite() {
            return;
        }
        if !self.weighed {
            // From now on the scale tells the model's wandering error from
            // the level, and the model's estimates count as sharper.
            self.weighed = true;
            self.weighed_absolutely = absolute_std_mm.is_some();
            self.first_absolute = self.weighed_absolutely;
            if let Some(std) = absolute_std_mm {
                k.forget(B, std.into());
            }
            if !seen {
                // The level so far is the model's: its error, now a state,
                // is in it (else the first readings would lay the model's
                // error on the scale's offset, for good once absolute).
                k.blame(E, self.cfg.model_drift_mm.into());
            }
        }
        self.scale_pending.push((t_ns, air_mm));
    }

    /// The cell has a scale under the target: until it weighs, the
    /// resonance is not read for a model that hears only (a motor's whine
    /// locks the tracker as well as a pour does, and the model's guess
    /// admits anything; the scale will tell), nor does it outvote one.
    pub fn expect_scale(&mut self, expected: bool) {
        self.scale_expected = expected;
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

    /// A pour heard only is quiet (`true`: it holds its level, and the model
    /// hearing silence is not listened to) or loud again (its rate is open).
    pub fn pause(&mut self, quiet: bool) {
        if quiet == self.paused {
            return;
        }
        self.paused = quiet;
        if let Some(k) = &mut self.kalman {
            if quiet {
                k.x[V] = 0.0;
                for i in 0..N {
                    k.p[(V, i)] = 0.0;
                    k.p[(i, V)] = 0.0;
                }
            } else if !self.still {
                k.p[(V, V)] = f64::from(self.cfg.initial_rate_std_mm_s).powi(2);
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
        let physics = self.physics_pending.take();
        if !flowing {
            // The pour is over (or not begun): what it learnt stays.
            if self.kalman.is_some() {
                self.physics_learnt = self.physics_offset();
            }
            self.kalman = None;
            self.scale_pending.clear();
            if raw_mm.is_finite() {
                let alpha = 1.0 - (-(dt as f32).max(0.016) / self.cfg.guess_smoothing_s).exp();
                self.average = Some(self.average.map_or(raw_mm, |a| a + alpha * (raw_mm - a)));
            }
            return self.value();
        }
        let cfg = self.cfg;
        let Some(mut k) = self.kalman else {
            // The flow has just been established: start from the model, as
            // the guesses before it are not evidence of the level.
            if raw_mm.is_finite() {
                let r = f64::from(if self.model_without_ft {
                    cfg.model_noise_without_ft_mm
                } else {
                    cfg.model_noise_mm
                });
                let s = f64::from(cfg.initial_rate_std_mm_s);
                let b = f64::from(cfg.scale_offset_std_mm);
                let (d0, d) = self
                    .physics_prior
                    .unwrap_or((0.0, f64::from(cfg.physics_offset_std_mm)));
                // The level is the model's estimate less its error, which
                // wanders over seconds: as uncertain as both together.
                self.weighed = false;
                self.weighed_absolutely = false;
                self.first_absolute = false;
                self.heard = false;
                let e = self.model_drift_mm();
                let mut p = Matrix::from_diagonal(&Vector::from([
                    r * r + e * e,
                    s * s,
                    b * b,
                    e * e,
                    d * d,
                ]));
                p[(H, E)] = -e * e;
                p[(E, H)] = -e * e;
                self.kalman = Some(Kalman {
                    x: Vector::from([f64::from(raw_mm), 0.0, 0.0, 0.0, d0]),
                    p,
                });
                self.physics_dropped = 0;
                self.physics_refused = None;
                self.outvoted = None;
                self.disagreements = 0;
                self.information = [0.0; SOURCES];
                self.information[Source::Model as usize] = r * r;
            }
            return self.value();
        };
        // The model's error wanders over seconds: it is what keeps the
        // filter's sigma honest when the model is the only witness.
        let tau = f64::from(if self.model_without_ft {
            cfg.model_drift_without_ft_s
        } else {
            cfg.model_drift_s
        });
        let sigma_e = self.model_drift_mm();
        let q = if self.still || self.paused {
            0.0
        } else {
            cfg.rate_walk_mm2_s3
        };
        k.predict(
            dt,
            Process {
                rate_walk: q.into(),
                // The offset of an absolute scale is the container's and
                // the scale's tolerance, which does not move.
                scale_offset_walk: if self.weighed_absolutely {
                    0.0
                } else {
                    cfg.scale_offset_walk_mm2_s.into()
                },
                model_tau: tau,
                model_sigma: sigma_e,
                physics_offset_walk: cfg.physics_offset_walk_mm2_s.into(),
            },
        );
        let fade = (-dt / INFORMATION_S).exp();
        self.information.iter_mut().for_each(|i| *i *= fade);
        if raw_mm.is_finite() && !self.paused {
            self.model_estimate(&mut k, t_ns, f64::from(raw_mm));
        }
        if let Some((z, sigma)) = physics {
            self.physics_reading(&mut k, f64::from(z), f64::from(sigma));
        }
        let mut pending = std::mem::take(&mut self.scale_pending);
        for (taken_ns, z) in pending.drain(..) {
            self.scale_reading(&mut k, t_ns, taken_ns, f64::from(z));
        }
        // The buffer is kept for the next readings.
        self.scale_pending = pending;
        self.kalman = Some(k);
        self.value()
    }

    /// One raw estimate of the model: a measurement of H_a + E, unless a
    /// witness has outvoted the model; then only a test of whether it
    /// agrees with the filter again.
    fn model_estimate(&mut self, k: &mut Kalman, t_ns: i64, raw: f64) {
        let cfg = self.cfg;
        let r = if self.model_without_ft {
            cfg.model_noise_without_ft_mm
        } else if self.model_error_seen() {
            cfg.model_white_mm
        } else {
            cfg.model_noise_mm
        };
        let r = f64::from(r).powi(2);
        let h = [1.0, 0.0, 0.0, 1.0, 0.0];
        if let Some(since) = self.outvoted {
            // Agreeing means reading the filter's level as closely as a
            // working model does, whatever the mode's noise.
            let (nu, s) = k.innovation(
                [1.0, 0.0, 0.0, 0.0, 0.0],
                raw,
                f64::from(cfg.model_noise_mm).powi(2),
            );
            self.outvoted = match (nu.abs() <= 2.0 * s.sqrt(), since) {
                (false, _) => Some(None),
                (true, None) => Some(Some(t_ns)),
                (true, Some(t0)) if (t_ns - t0) as f64 / 1e9 < f64::from(cfg.rejoin_s) => {
                    Some(Some(t0))
                }
                (true, Some(_)) => None,
            };
            if self.outvoted.is_some() {
                return;
            }
            // Rejoined: its error starts afresh.
            k.forget(E, self.model_drift_mm());
        }
        self.correct(k, Source::Model, h, raw, r);
    }

    /// One scale reading taken at `taken_ns`, applied at `t_ns`: it shows
    /// the level of `lag` s ago (the level now less the rate times the
    /// lag), plus the offset of what the container held.
    fn scale_reading(&mut self, k: &mut Kalman, t_ns: i64, taken_ns: i64, z: f64) {
        let cfg = self.cfg;
        let age = (t_ns - taken_ns).max(0) as f64 / 1e9;
        let lag = age + f64::from(cfg.scale_lag_in_flow_s());
        let h = [1.0, -lag, 1.0, 0.0, 0.0];
        let r = f64::from(cfg.scale_noise_mm).powi(2);
        let (nu, s) = k.innovation(h, z, r);
        // The first absolute reading is the level itself. A model that
        // starts beyond its own noise from it (an unseen container, whose
        // network is still converging) would lead the rate down as it
        // catches up: it is outvoted until it agrees.
        let astray = std::mem::take(&mut self.first_absolute)
            && nu * nu
                > f64::from(cfg.outvote_gate).powi(2)
                    * (f64::from(cfg.model_noise_mm).powi(2) + r + k.p[(B, B)]);
        if astray || nu * nu > f64::from(cfg.outvote_gate).powi(2) * s {
            // The filter thought this reading impossible: the model has led
            // the level astray. Outvote it and let the scale set the level
            // (and the rate, which the model led too) again.
            self.outvoted = Some(None);
            self.disagreements += 1;
            self.reopen(k, nu);
            // So is the resonance's offset, learnt against the level the
            // model led: kept, it drags the level back after every reading.
            k.p[(D, D)] += nu * nu;
        }
        self.correct(k, Source::Scale, h, z, r);
    }

    /// One resonance reading `z` (mm) of standard deviation `sigma` (mm):
    /// the air column plus the physics offset. Dropped beyond the gate,
    /// unless the model hears only and the resonance has said so, on the
    /// same side, `PHYSICS_OUTVOTE_RUN` times in a row: then the model, off the
    /// sounds it was trained on, is outvoted (with a scale or the F/T the
    /// model is the better witness, and a lock on a harmonic is dropped).
    fn physics_reading(&mut self, k: &mut Kalman, z: f64, sigma: f64) {
        if self.model_without_ft && self.scale_expected && !self.weighed {
            // Nothing tells a whine from the air column yet: the model's
            // guess without its F/T admits any reading. The scale will.
            return;
        }
        let cfg = self.cfg;
        let h = [1.0, 0.0, 0.0, 0.0, 1.0];
        let r = sigma.hypot(cfg.physics_noise_floor_mm.into()).powi(2);
        // The first reading heard makes the model's error a state, as the
        // scale's does (the level so far is the model's, error and all).
        let mut heard = *k;
        if !self.model_error_seen() {
            heard.blame(E, cfg.model_drift_mm.into());
        }
        let (nu, s) = heard.innovation(h, z, r);
        if nu * nu <= f64::from(cfg.physics_gate).powi(2) * s {
            *k = heard;
            self.heard = true;
            self.physics_refused = None;
            self.correct(k, Source::Physics, h, z, r);
            return;
        }
        self.physics_dropped += 1;
        let run = match self.physics_refused {
            Some((side, n)) if side == nu.signum() => n + 1,
            _ => 1,
        };
        self.physics_refused = Some((nu.signum(), run));
        if run < PHYSICS_OUTVOTE_RUN
            || !self.model_without_ft
            || self.weighed
            || self.scale_expected
        {
            return;
        }
        self.physics_refused = None;
        self.outvoted = Some(None);
        self.disagreements += 1;
        self.reopen(k, nu);
        self.correct(k, Source::Physics, h, z, r);
    }

    /// A witness has outvoted the model, `nu` mm away from the filter: the
    /// level and its rate, which the model led, are open again.
    fn reopen(&self, k: &mut Kalman, nu: f64) {
        k.p[(H, H)] += nu * nu;
        k.p[(V, V)] = k.p[(V, V)].max(f64::from(self.cfg.initial_rate_std_mm_s).powi(2));
        k.forget(E, self.model_drift_mm());
    }

    /// A correction by `source`, remembering how much it taught the filter.
    fn correct(&mut self, k: &mut Kalman, source: Source, h: [f64; N], z: f64, r: f64) {
        let before = k.p[(H, H)];
        k.correct(h, z, r);
        self.information[source as usize] += (before - k.p[(H, H)]).max(0.0);
    }
}

/// Time over which the sources' weights are judged, s.
const INFORMATION_S: f64 = 1.0;
/// Resonance readings refused in a row, all on one side of the filter,
/// that outvote a model that hears only.
const PHYSICS_OUTVOTE_RUN: u32 = 3;

#[cfg(test)]
mod tests;
