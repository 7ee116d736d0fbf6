//! The scale as a witness of the level: once the flow is established, each
//! reading goes to the height filter as the air column it implies through
//! the container's profile. At that moment the last reading, taken before
//! the flow reached the container, goes at once: with a container of known
//! empty mass it is the level itself, so the filter starts from it and not
//! from the model's guess before the flow. (An audio-only model guesses
//! anything before it hears a pour; stopping on such a guess as the filter
//! took it over once ended pours with nothing poured.)

use pour_proto::v1::ScaleReading;

use super::CellPipeline;
use super::witness::{MassPrior, scale_air_mm};

/// Readings held from a pour's start to its flow's establishment (a few
/// seconds of a scale that reads once a second).
const HELD_READINGS: usize = 8;
/// A reading this much over the weight at the start weighed liquid (and
/// not the scale's noise and rounding), g.
const LIQUID_G: f64 = 3.0;

impl CellPipeline {
    /// Scale readings are not a model input; they give the truth for the log.
    pub fn push_scale(&mut self, msg: &ScaleReading, now_ns: i64) {
        if msg.mass_g.is_finite() {
            self.last_seen_ns = now_ns;
            self.last_scale = Some(*msg);
            let t = self.clock.scale_time(msg.time_ns, now_ns);
            self.start_weight.reading(t, msg.mass_g);
            if self.scale_ref.is_none() {
                if self.scale_in_pour.len() >= HELD_READINGS {
                    self.scale_in_pour.pop_front();
                }
                self.scale_in_pour.push_back((t, msg.mass_g));
            }
            self.weigh(t, msg.mass_g);
        }
    }

    /// Grams the scale gained since the pour started: the poured liquid
    /// (the scale reads gross, the container included).
    pub fn scale_poured_g(&self) -> Option<f64> {
        Some(self.last_scale?.mass_g - self.start_weight.mass_g()?)
    }

    /// Liquid that has arrived, as far as the cell can weigh it: the scale
    /// under the target when the cell has one, else the F/T. The F/T's |F|
    /// also changes as the tilting bottle turns its bias against gravity
    /// (100 g and more with no liquid leaving), so a scale, late as it is,
    /// is the better witness of a flow and of the mass a profile divides.
    pub(super) fn flow_evidence_g(&self) -> Option<f64> {
        if self.start_weight.mass_g().is_some() {
            self.scale_poured_g()
        } else {
            self.poured_g()
        }
    }

    /// A pour starts at `start_ns` (the cell's clock): its weight is the
    /// newest reading, until one shows the load before the start better.
    pub(super) fn weigh_the_start(&mut self, start_ns: i64) {
        let delay_ns = (f64::from(self.cfg.height.scale_delay_s) * 1e9) as i64;
        self.start_weight.start(start_ns, delay_ns);
        self.scale_in_pour.clear();
    }

    /// The flow has just been established: the level as last weighed, and
    /// as weighed by the readings before it that showed liquid arriving
    /// (their ages tell the filter the rate the flow has had).
    pub(super) fn weigh_at_onset(&mut self, now_ns: i64) {
        let start_g = self.start_weight.mass_g();
        let held = std::mem::take(&mut self.scale_in_pour);
        let last = held.back().map(|(t, _)| *t);
        for (t, mass_g) in held {
            let weighed_liquid = start_g.is_some_and(|g| mass_g - g >= LIQUID_G);
            if weighed_liquid && Some(t) != last {
                self.weigh(t, mass_g);
            }
        }
        if let Some(reading) = self.last_scale {
            let t = self.clock.scale_time(reading.time_ns, now_ns);
            self.weigh(t, reading.mass_g);
        }
    }

    /// Only once the flow is established, as the filter's level at the
    /// onset anchors a scale that weighs only the gain.
    fn weigh(&mut self, t: i64, mass_g: f64) {
        if let (Some(shape), Some(_)) = (self.controller.shape(), self.scale_ref)
            && let Some(w) = scale_air_mm(
                shape,
                self.cfg.density_g_ml,
                MassPrior {
                    tolerance: self.cfg.height.container_mass_tolerance.into(),
                    accuracy_g: self.cfg.height.scale_accuracy_g.into(),
                },
                mass_g,
                self.start_weight.mass_g(),
                self.scale_ref,
            )
        {
            self.height.scale_air_mm(t, w.air_mm, w.absolute_std_mm);
        }
    }
}
