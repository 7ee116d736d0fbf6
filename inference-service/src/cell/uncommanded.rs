//! Liquid that moves when no pour was commanded. Sans-IO.
//!
//! Between pours (Idle, Armed, Done, Aborted) the source bottle must not
//! lighten. Once a cell has been still for `SETTLE_NS` after its last pour
//! (liquid in flight lands, the arm comes upright), the bottle's heaviest
//! weight on the F/T is its reference: a refill raises it, a drift slower
//! than 1 g/s moves it, and a loss of `LOSS_G` kept for `HOLD_NS` is liquid
//! leaving, or the arm moving, without
//! a command (a peer that drives the robot around the service, a bridge
//! left in motion). Without F/T, the scale's lightest reading is the
//! reference and a gain of as much is the same news. The controller faults
//! the cell: its status says so, and a stop goes to the robot.

use super::{CellPipeline, GRAVITY};
use crate::controller::Action;
use pour_proto::v1::PourState;

const SETTLE_NS: i64 = 2_000_000_000;
const HOLD_NS: i64 = 200_000_000;
const LOSS_G: f64 = 15.0;
/// The references follow a slower change (a sensor's drift, evaporation).
const DRIFT_G_PER_S: f64 = 1.0;

#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Uncommanded {
    still_since: Option<i64>,
    /// The bottle's heaviest weight (N) and the target's lightest (g) since.
    heaviest_n: Option<f64>,
    lightest_g: Option<f64>,
    moving_since: Option<i64>,
    last_ns: Option<i64>,
    raised: bool,
}

impl Uncommanded {
    /// Grams gone from the bottle (or, without F/T, come onto the scale)
    /// against the references, once the cell has settled; `None` before.
    fn moved_g(&mut self, force_n: Option<f64>, scale_g: Option<f64>, now_ns: i64) -> Option<f64> {
        let since = *self.still_since.get_or_insert(now_ns);
        let dt_s = (now_ns - self.last_ns.replace(now_ns).unwrap_or(now_ns)) as f64 / 1e9;
        if now_ns - since < SETTLE_NS {
            return None;
        }
        let drift_g = DRIFT_G_PER_S * dt_s.max(0.0);
        if let Some(f) = force_n {
            let top = self.heaviest_n.get_or_insert(f);
            *top = top.max(f).min(f.max(*top - drift_g / 1000.0 * GRAVITY));
            return Some((*top - f) / GRAVITY * 1000.0);
        }
        let g = scale_g?;
        let low = self.lightest_g.get_or_insert(g);
        *low = low.min(g).max(g.min(*low + drift_g));
        Some(g - *low)
    }

    /// The reason to fault the cell, once, when liquid has moved for long enough.
    fn check(
        &mut self,
        idle: bool,
        force_n: Option<f64>,
        scale_g: Option<f64>,
        now_ns: i64,
    ) -> Option<String> {
        if !idle {
            *self = Self::default();
            return None;
        }
        let moved = self.moved_g(force_n, scale_g, now_ns)?;
        if moved < LOSS_G {
            self.moving_since = None;
            return None;
        }
        let since = *self.moving_since.get_or_insert(now_ns);
        if self.raised || now_ns - since < HOLD_NS {
            return None;
        }
        self.raised = true;
        let what = if force_n.is_some() {
            "left the bottle (F/T)"
        } else {
            "arrived on the scale"
        };
        Some(format!(
            "liquid moved with no pour commanded: {moved:.0} g {what}"
        ))
    }
}

impl CellPipeline {
    /// Faults the cell if liquid moves between pours (call on every tick).
    pub(super) fn watch_uncommanded(&mut self, now_ns: i64, actions: &mut Vec<Action>) {
        let idle = matches!(
            self.controller.state(),
            PourState::Idle | PourState::Armed | PourState::Done | PourState::Aborted
        );
        let scale = self.last_scale.map(|s| s.mass_g);
        if let Some(reason) = self.uncommanded.check(idle, self.force_now, scale, now_ns) {
            tracing::error!("{reason}");
            self.controller.uncommanded(reason, now_ns, actions);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    /// Force (N) of a bottle holding `g` grams more than an empty one.
    fn n(g: f64) -> Option<f64> {
        Some(5.0 + g / 1000.0 * GRAVITY)
    }

    #[test]
    fn a_bottle_that_lightens_between_pours_is_noticed_and_a_refill_is_not() {
        let mut u = Uncommanded::default();
        let clock = std::cell::Cell::new(0);
        let step = |u: &mut Uncommanded, force, idle| {
            clock.set(clock.get() + 16 * MS);
            u.check(idle, force, None, clock.get())
                .map(|r| (clock.get(), r))
        };
        // Settling, then a refill: nothing.
        for _ in 0..200 {
            assert_eq!(step(&mut u, n(300.0), true), None);
        }
        for _ in 0..50 {
            assert_eq!(step(&mut u, n(600.0), true), None);
        }
        // 10 g of noise or slosh: nothing. 40 g gone: raised within 250 ms, once.
        for _ in 0..50 {
            assert_eq!(step(&mut u, n(590.0), true), None);
        }
        let from = clock.get();
        let raised = (0..100).find_map(|_| step(&mut u, n(560.0), true));
        let (at, reason) = raised.expect("raised");
        assert!(at - from <= 250 * MS, "{} ms", (at - from) / MS);
        assert!(
            reason.contains("39 g") || reason.contains("40 g"),
            "{reason}"
        );
        assert_eq!(step(&mut u, n(500.0), true), None);
        // A pour resets it.
        assert_eq!(step(&mut u, n(400.0), false), None);
        assert!(u.heaviest_n.is_none() && !u.raised);
    }

    #[test]
    fn a_slow_drift_is_not_a_flow() {
        let mut u = Uncommanded::default();
        let mut t = 0;
        // 60 g lost over two minutes (0.5 g/s): a drifting sensor.
        for i in 0..7500 {
            t += 16 * MS;
            let g = 300.0 - (i as f64 * 0.016 * 0.5).min(60.0);
            assert_eq!(u.check(true, n(g), None, t), None, "at {i}");
        }
    }

    #[test]
    fn without_ft_the_scale_tells() {
        let mut u = Uncommanded::default();
        let mut t = 0;
        let mut raised = None;
        for i in 0..400 {
            t += 16 * MS;
            // The target emptied (lighter) after settling, then filling.
            let g = if i < 150 {
                400.0
            } else if i < 250 {
                120.0
            } else {
                160.0
            };
            raised = raised.or(u.check(true, None, Some(g), t));
        }
        let reason = raised.expect("raised");
        assert!(reason.contains("40 g arrived on the scale"), "{reason}");
    }
}
