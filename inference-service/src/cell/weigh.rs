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

impl CellPipeline {
    /// Scale readings are not a model input; they give the truth for the log.
    pub fn push_scale(&mut self, msg: &ScaleReading, now_ns: i64) {
        if msg.mass_g.is_finite() {
            self.last_seen_ns = now_ns;
            self.last_scale = Some(*msg);
            self.weigh(msg, now_ns);
        }
    }

    /// The flow has just been established: the level as last weighed.
    pub(super) fn weigh_at_onset(&mut self, now_ns: i64) {
        if let Some(reading) = self.last_scale {
            self.weigh(&reading, now_ns);
        }
    }

    /// Only once the flow is established, as the filter's level at the
    /// onset anchors a scale that weighs only the gain.
    fn weigh(&mut self, msg: &ScaleReading, now_ns: i64) {
        if let (Some(shape), Some(_)) = (self.controller.shape(), self.scale_ref)
            && let Some(w) = scale_air_mm(
                shape,
                self.cfg.density_g_ml,
                MassPrior {
                    tolerance: self.cfg.height.container_mass_tolerance.into(),
                    accuracy_g: self.cfg.height.scale_accuracy_g.into(),
                },
                msg.mass_g,
                self.scale_at_start,
                self.scale_ref,
            )
        {
            let t = self.clock.scale_time(msg.time_ns, now_ns);
            self.height.scale_air_mm(t, w.air_mm, w.absolute_std_mm);
        }
    }
}
