//! The stop rule on the estimate's posterior. Sans-IO.
//!
//! The robot stops pouring a stopping latency after the stop is sent, so the
//! rule judges the air column then: the filter's level advanced along its
//! rate by the latency, with the standard deviation the filter states for
//! that instant. The stop goes out once the air column then is at or below
//! the target with the configured probability (`stop_probability`): at 0.5
//! the predicted level meets the target; above it, the rule stops
//! `z sigma` earlier in level, trading a fill that is short of the target
//! on average for one that seldom stays above it. Whatever the probability,
//! the air column must also be within a tolerance of the target with 95 %
//! assurance, so an estimate too unsure to pour on never stops a pour (the
//! controller faults one that stays so).

use pour_proto::v1::StopCause;

use super::{Action, Controller, Observation};

/// The air column a stopping latency ahead, as the filter sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Predicted {
    /// Its mean, mm.
    pub h_air_mm: f32,
    /// Its standard deviation, mm (0 when the estimate states none).
    pub sigma_mm: f32,
}

/// However the probability is set, a stop also needs this assurance that
/// the air column is no more than the tolerance above the target: an
/// estimate that merely guesses low (a model that hears only, its F/T
/// unplugged, before any witness) must not stop a pour.
const ASSURANCE: f32 = 0.95;

impl Predicted {
    /// P(H_a <= `target_mm`) >= `probability`, and P(H_a <= `target_mm` +
    /// `tolerance_mm`) >= 0.95.
    pub fn reached(&self, target_mm: f32, probability: f32, tolerance_mm: f32) -> bool {
        let sigma = if self.sigma_mm.is_finite() {
            self.sigma_mm.max(0.0)
        } else {
            0.0
        };
        let at = |p: f32| self.h_air_mm + normal_quantile(p) * sigma;
        at(probability) <= target_mm && at(ASSURANCE) <= target_mm + tolerance_mm
    }
}

/// The standard normal quantile (Acklam's rational approximation, relative
/// error below 1.2e-9), for p in (0, 1); clamped to +-8 outside it.
pub fn normal_quantile(p: f32) -> f32 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let p = f64::from(p);
    if p.is_nan() {
        return 0.0;
    }
    if p <= 0.0 || p >= 1.0 {
        return if p <= 0.0 { -8.0 } else { 8.0 };
    }
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    let z = if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    };
    z.clamp(-8.0, 8.0) as f32
}

impl Controller {
    /// One estimate while pouring: the outlier check, the rate's lead, the
    /// stop rule on the posterior, the unsure-estimate fault and the
    /// overfill guard.
    pub(super) fn observe_pouring(&mut self, obs: Observation, actions: &mut Vec<Action>) {
        let now = obs.t_ns;
        let consistent = self.consistent(obs);
        self.history.push_back((obs.t_ns, obs.h_air_smoothed_mm));
        while self
            .history
            .front()
            .is_some_and(|(t, _)| obs.t_ns - t > 2 * self.cfg.outlier_lag_ns)
        {
            self.history.pop_front();
        }
        self.flowing_since = match (obs.flowing, self.flowing_since) {
            (true, None) => Some(now),
            (true, since) => since,
            (false, _) => None,
        };
        let rate_trusted = self
            .flowing_since
            .is_some_and(|t| now - t >= self.cfg.rate_trust_ns)
            || now - self.status.pour_started_ns >= self.cfg.guess_grace_ns;
        let rate = if rate_trusted {
            obs.dh_dt_mm_s.min(0.0)
        } else {
            0.0
        };
        let lead_s = self.stop_latency_ns() as f32 / 1e9;
        let lead_mm = (rate * lead_s).max(-self.cfg.max_lead_mm);
        let ahead = Predicted {
            h_air_mm: obs.h_air_smoothed_mm + lead_mm,
            sigma_mm: obs.sigma_ahead_mm,
        };
        let trusted = obs.flowing || now - self.status.pour_started_ns >= self.cfg.guess_grace_ns;
        let reached = ahead.reached(
            self.status.target_h_air_mm,
            self.cfg.stop_probability,
            self.cfg.stop_tolerance_mm,
        );
        self.unsure_since = match (obs.flowing, ahead.sigma_mm > self.cfg.max_sigma_mm) {
            (true, true) => self.unsure_since.or(Some(now)),
            _ => None,
        };
        if self
            .unsure_since
            .is_some_and(|t| now - t >= self.cfg.uncertain_for_ns)
        {
            let reason = format!(
                "the estimate stayed too unsure to pour on (sigma {:.0} mm): no sensor tells the level",
                ahead.sigma_mm
            );
            self.fault(reason, now, actions);
            return;
        }
        if consistent && trusted && reached {
            self.agreeing += 1;
        } else {
            self.agreeing = 0;
        }
        let overfilled = obs
            .arrived_g
            .zip(self.overfill_limit_g)
            .is_some_and(|(g, limit)| g >= limit);
        if overfilled {
            self.send_stop(StopCause::OverfillGuard, now, actions);
        } else if self.agreeing >= self.cfg.confirm {
            self.send_stop(StopCause::Target, now, actions);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_quantile_is_the_normal_ones() {
        for (p, z) in [
            (0.5, 0.0),
            (0.95, 1.644_853_6),
            (0.975, 1.959_964),
            (0.01, -2.326_348),
        ] {
            assert!(
                (normal_quantile(p) - z).abs() < 1e-5,
                "{p}: {}",
                normal_quantile(p)
            );
        }
        assert_eq!(normal_quantile(1.0), 8.0);
        assert_eq!(normal_quantile(f32::NAN), 0.0);
    }

    #[test]
    fn a_surer_rule_stops_a_sigma_multiple_earlier() {
        let at = |h, sigma| Predicted {
            h_air_mm: h,
            sigma_mm: sigma,
        };
        // Median: the predicted level meets the target.
        assert!(at(60.0, 2.0).reached(60.0, 0.5, 5.0));
        // 95 %: only 1.645 sigma below it.
        assert!(!at(58.0, 2.0).reached(60.0, 0.95, 5.0));
        assert!(at(56.7, 2.0).reached(60.0, 0.95, 5.0));
        // No stated sigma: the level alone.
        assert!(at(60.0, 0.0).reached(60.0, 0.95, 5.0));
        assert!(at(60.0, f32::NAN).reached(60.0, 0.95, 5.0));
        // A guess far below the target but 20 mm unsure does not stop.
        assert!(!at(40.0, 20.0).reached(60.0, 0.5, 5.0));
        assert!(at(40.0, 2.0).reached(60.0, 0.5, 5.0));
    }
}
