//! The reconstructed profile's samples: the estimate against the mass that
//! has arrived, from the scale when the cell has one, else from the F/T.

use pour_proto::v1::{CommandKind, ContainerProfile, PourState, ProfilePoint};

use super::CellPipeline;
use crate::controller::Action;

impl CellPipeline {
    /// The current profile fit as a message (`final` at the end of a pour).
    pub fn profile_message(&self, now_ns: i64, is_final: bool) -> Option<ContainerProfile> {
        let fit = self.profile.fit()?;
        let shape = self.controller.shape();
        Some(ContainerProfile {
            container_id: shape.map(|s| s.id.clone()).unwrap_or_default(),
            pour_id: self.controller.status().pour_id,
            fit_coefficients: fit.coefficients.clone(),
            points: fit
                .points
                .iter()
                .map(|(h, r)| ProfilePoint {
                    height_mm: *h as f32,
                    radius_mm: *r as f32,
                })
                .collect(),
            residual_rms_mm: fit.residual_rms_mm as f32,
            valid_from_mm: fit.valid_from_mm as f32,
            valid_to_mm: fit.valid_to_mm as f32,
            r#final: is_final,
            time_ns: now_ns,
            mean_radius_error_mm: shape.map(|s| fit.mean_error_against(s) as f32),
        })
    }

    /// Feeds the profile while pouring and resets it when a pour starts.
    pub(super) fn track_pour(&mut self, t_ns: i64, smoothed: f32, actions: &[Action]) {
        if actions.contains(&Action::Robot(CommandKind::Start)) {
            self.profile.clear();
            self.profiled_reading = None;
            self.profile_pending.clear();
            self.force_at_start = self.force_now;
            self.weigh_the_start(t_ns);
        }
        let state = self.controller.state();
        // Before the flow is established the estimate is the model's guess
        // (in a sweep, 40 mm off for seconds) and jumps when the scale's
        // first gain takes over: paired with the mass, that jump made the
        // bottom of every profile too narrow.
        if !matches!(state, PourState::Pouring | PourState::Stopping)
            || !self.flow_established(t_ns)
        {
            return;
        }
        if self.start_weight.mass_g().is_some() {
            self.profile_from_scale(t_ns, smoothed);
        } else if let Some(poured_g) = self.poured_g() {
            self.profile.push(f64::from(smoothed), poured_g);
        }
    }

    /// Profile samples from the scale: its mass interpolated linearly in
    /// time between readings (as the paper treats its 1 Hz scale) at every
    /// estimate in between. A reading shows the load of the scale's delay
    /// before its stamp (display and load-cell filter, less the jet's impact,
    /// as the height filter takes it), so it is paired with the estimates of then: paired with
    /// those of its stamp, the mass lags the level, and the profile comes
    /// out too narrow where the flow starts and too wide where it stops.
    fn profile_from_scale(&mut self, t_ns: i64, smoothed: f32) {
        self.profile_pending.push((t_ns, smoothed));
        let (Some(reading), Some(g)) = (self.last_scale, self.scale_poured_g()) else {
            return;
        };
        let delay_ns = (f64::from(self.cfg.height.scale_lag_in_flow_s()) * 1e9) as i64;
        let t1 = reading.time_ns.saturating_sub(delay_ns);
        let Some((t0, g0)) = self.profiled_reading else {
            self.profiled_reading = Some((t1, g));
            self.profile_pending.retain(|p| p.0 > t1);
            return;
        };
        if t1 <= t0 {
            return;
        }
        let mut later = Vec::new();
        for (t, h) in self.profile_pending.drain(..) {
            if t > t1 {
                later.push((t, h));
            } else if t >= t0 {
                let m = g0 + (g - g0) * (t - t0) as f64 / (t1 - t0) as f64;
                self.profile.push(f64::from(h), m);
            }
        }
        self.profile_pending = later;
        self.profiled_reading = Some((t1, g));
    }
}
