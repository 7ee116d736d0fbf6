//! Liquid or the arm moving when no pour was commanded. Sans-IO.
//!
//! Between pours (Idle, Armed, Done, Aborted) the source bottle must not
//! lighten, nor the arm move. Once a cell has been still for `SETTLE_NS`
//! after its last pour (liquid in flight lands, the arm comes upright), a
//! peer that drives the robot around the service or a bridge left in
//! motion shows on the F/T in two ways, and either, kept for `HOLD_NS`,
//! faults the cell (its status says why, and a stop goes to the robot):
//! - the arm turns: the force's direction in the sensor's frame, which is
//!   gravity's, turns by `TURN_DEG` (a tilt of as much). This comes first:
//!   liquid leaves a tilting bottle only some 40-60 degrees on. A refill
//!   turns it too, when the sensor has a bias (the weight grows, the bias
//!   does not): while the bottle is heavier than its reference, the
//!   direction at rest is taken again once the arm is still;
//! - the bottle lightens: its heaviest weight is the reference (a refill
//!   raises it, a drift slower than 1 g/s moves it) and a loss of `LOSS_G`
//!   is liquid leaving.
//!
//! Without F/T, the scale's lightest reading is the reference and a gain of
//! `LOSS_G` is the same news.
//!
//! A batch's mean force is noisy (up to 10 g of one sigma on the
//! simulator's noisiest sensors), and the heaviest of noisy means stands
//! 3-4 sigmas above the rest: taken raw, the reference made a still bottle
//! look 30 g lighter, and most cells faulted seconds after a pour ended
//! Done. So the references come from a slow average (`REFERENCE_S`) and
//! the bottle now from a fast one (`NOW_S`).

use super::{CellPipeline, GRAVITY};
use crate::controller::Action;
use pour_proto::v1::PourState;

const SETTLE_NS: i64 = 2_000_000_000;
/// Settling ends this long after the cell went idle even if the arm never
/// stood still (an intruder already driving it).
const MAX_SETTLE_NS: i64 = 10_000_000_000;
const HOLD_NS: i64 = 200_000_000;
const LOSS_G: f64 = 15.0;
const TURN_DEG: f64 = 5.0;
/// A bottle this much heavier than its reference is being refilled. A
/// smaller refill turns a biased sensor's force by under a degree; a tilt
/// of `TURN_DEG` makes it at most some 16 g heavier.
const REFILL_G: f64 = 50.0;
/// The slow and the fast average of a still arm's force agree within this.
const AT_REST_DEG: f64 = 1.0;
/// The references follow a slower change (a sensor's drift, evaporation).
const DRIFT_G_PER_S: f64 = 1.0;
/// Time constants of the F/T's averages, s: the references' and now's.
const REFERENCE_S: f64 = 1.0;
const NOW_S: f64 = 0.1;

/// A force (N) in the sensor's frame.
type Force = [f64; 3];

#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Uncommanded {
    idle_since: Option<i64>,
    still_since: Option<i64>,
    /// The bottle's heaviest weight (N), and its force's direction (N), at
    /// rest; the target's lightest (g).
    heaviest_n: Option<f64>,
    at_rest: Option<Force>,
    lightest_g: Option<f64>,
    moving_since: Option<i64>,
    last_ns: Option<i64>,
    raised: bool,
    /// Still for `SETTLE_NS`: the references are taken.
    settled: bool,
    /// Heavier than the reference: a refill, whose turn is not the arm's.
    refilling: bool,
    /// The F/T's force, averaged slowly and fast (N).
    slow: Option<Force>,
    fast: Option<Force>,
}

/// `avg` moved toward `x` over `dt_s` with time constant `tau_s`.
fn follow(avg: &mut Option<Force>, x: Force, dt_s: f64, tau_s: f64) -> Force {
    let a = avg.get_or_insert(x);
    let k = 1.0 - (-dt_s / tau_s).exp();
    a.iter_mut().zip(x).for_each(|(a, x)| *a += k * (x - *a));
    *a
}

fn norm(f: Force) -> f64 {
    f.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// The angle between two forces, degrees.
fn turn_deg(a: Force, b: Force) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(a, b)| a * b).sum();
    (dot / (norm(a) * norm(b)).max(1e-9))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// How far the cell has moved from rest.
enum Moved {
    /// Grams gone from the bottle (F/T) or come onto the scale, and the
    /// degrees the F/T's force has turned (0 without F/T).
    By {
        grams: f64,
        turned_deg: f64,
    },
    Settling,
}

impl Uncommanded {
    /// How far the cell has moved from its references, once it has settled.
    fn moved(&mut self, force: Option<Force>, scale_g: Option<f64>, now_ns: i64) -> Moved {
        let idle_since = *self.idle_since.get_or_insert(now_ns);
        let since = *self.still_since.get_or_insert(now_ns);
        let dt_s = (now_ns - self.last_ns.replace(now_ns).unwrap_or(now_ns)).max(0) as f64 / 1e9;
        let averaged = force.map(|f| {
            let slow = follow(&mut self.slow, f, dt_s, REFERENCE_S);
            (slow, follow(&mut self.fast, f, dt_s, NOW_S))
        });
        // At rest, the two averages agree: a Done comes while the arm is
        // still returning upright, and settling lasts until it is still.
        let at_rest = averaged.is_none_or(|(slow, now)| turn_deg(slow, now) < AT_REST_DEG);
        if !self.settled {
            if !at_rest {
                self.still_since = Some(now_ns);
            }
            let still = now_ns - since >= SETTLE_NS && at_rest;
            if !still && now_ns - idle_since < MAX_SETTLE_NS {
                return Moved::Settling;
            }
            self.settled = true;
        }
        let drift_g = DRIFT_G_PER_S * dt_s;
        if let Some((slow, now)) = averaged {
            return self.moved_on_ft(slow, now, at_rest, drift_g);
        }
        let Some(g) = scale_g else {
            return Moved::Settling;
        };
        let low = self.lightest_g.get_or_insert(g);
        *low = low.min(g).max(g.min(*low + drift_g));
        Moved::By {
            grams: g - *low,
            turned_deg: 0.0,
        }
    }

    /// How far the F/T's force (`slow` and fast averages, N) has moved from
    /// the references, which follow a drift of `drift_g` since the last call.
    fn moved_on_ft(&mut self, slow: Force, now: Force, at_rest: bool, drift_g: f64) -> Moved {
        let top = self.heaviest_n.get_or_insert(norm(slow));
        *top = top
            .max(norm(slow))
            .min(norm(slow).max(*top - drift_g / 1000.0 * GRAVITY));
        let gained_g = (norm(now) - *top) / GRAVITY * 1000.0;
        self.refilling |= gained_g > REFILL_G;
        if self.refilling && at_rest && gained_g < LOSS_G {
            self.refilling = false;
        }
        // The direction at rest follows the slow average while the arm is
        // still (a sensor's drift) or being refilled, not while it turns.
        let rest = self.at_rest.get_or_insert(slow);
        if at_rest || self.refilling {
            *rest = slow;
        }
        Moved::By {
            grams: (*top - norm(now)) / GRAVITY * 1000.0,
            turned_deg: if self.refilling {
                0.0
            } else {
                turn_deg(*rest, now)
            },
        }
    }

    /// The reason to fault the cell, once, when liquid or the arm has
    /// moved for long enough.
    fn check(
        &mut self,
        idle: bool,
        force: Option<Force>,
        scale_g: Option<f64>,
        now_ns: i64,
    ) -> Option<String> {
        if !idle {
            *self = Self::default();
            return None;
        }
        let Moved::By { grams, turned_deg } = self.moved(force, scale_g, now_ns) else {
            return None;
        };
        if grams < LOSS_G && turned_deg < TURN_DEG {
            self.moving_since = None;
            return None;
        }
        let since = *self.moving_since.get_or_insert(now_ns);
        if self.raised || now_ns - since < HOLD_NS {
            return None;
        }
        self.raised = true;
        Some(if turned_deg >= TURN_DEG {
            format!("the arm moved with no pour commanded: the F/T turned {turned_deg:.0} degrees")
        } else if force.is_some() {
            format!("liquid moved with no pour commanded: {grams:.0} g left the bottle (F/T)")
        } else {
            format!("liquid moved with no pour commanded: {grams:.0} g arrived on the scale")
        })
    }
}

impl CellPipeline {
    /// Faults the cell if liquid or the arm moves between pours (call on
    /// every tick).
    pub(super) fn watch_uncommanded(&mut self, now_ns: i64, actions: &mut Vec<Action>) {
        let idle = matches!(
            self.controller.state(),
            PourState::Idle | PourState::Armed | PourState::Done | PourState::Aborted
        );
        let scale = self.last_scale.map(|s| s.mass_g);
        let force = self.force_vector_now;
        if let Some(reason) = self.uncommanded.check(idle, force, scale, now_ns) {
            tracing::error!("{reason}");
            self.controller.uncommanded(reason, now_ns, actions);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    /// Force (N) of a bottle holding `g` grams more than an empty one,
    /// upright.
    fn n(g: f64) -> Option<Force> {
        Some([0.0, 5.0 + g / 1000.0 * GRAVITY, 0.0])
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
        // (The reference follows a refill within a few of its time constants.)
        for _ in 0..250 {
            assert_eq!(step(&mut u, n(600.0), true), None);
        }
        // 10 g of noise or slosh: nothing. 40 g gone: raised within 300 ms
        // (the hold and the fast average's time constant), once.
        for _ in 0..50 {
            assert_eq!(step(&mut u, n(590.0), true), None);
        }
        let from = clock.get();
        let raised = (0..100).find_map(|_| step(&mut u, n(560.0), true));
        let (at, reason) = raised.expect("raised");
        assert!(at - from <= 300 * MS, "{} ms", (at - from) / MS);
        // The loss against the reference, which was still rising to 600 g.
        let grams: f64 = reason
            .split(": ")
            .nth(1)
            .and_then(|r| r.split(" g").next())
            .and_then(|g| g.parse().ok())
            .unwrap_or(0.0);
        assert!((28.0..=41.0).contains(&grams), "{reason}");
        assert_eq!(step(&mut u, n(500.0), true), None);
        // A pour resets it.
        assert_eq!(step(&mut u, n(400.0), false), None);
        assert!(u.heaviest_n.is_none() && !u.raised);
    }

    #[test]
    fn a_refill_on_a_biased_sensor_is_not_a_turn_and_a_tilt_after_it_is() {
        // 20 N of bias across gravity: 300 g -> 800 g turns the force 8 degrees.
        let biased = |g: f64, tilt_deg: f64| {
            let w = n(g).unwrap()[1];
            let a = tilt_deg.to_radians();
            Some([w * a.sin(), w * a.cos(), 20.0])
        };
        assert!(turn_deg(biased(300.0, 0.0).unwrap(), biased(800.0, 0.0).unwrap()) > 7.0);
        let mut u = Uncommanded::default();
        let mut t = 0;
        let mut step = |u: &mut Uncommanded, f| {
            t += 16 * MS;
            u.check(true, f, None, t).map(|r| (t, r))
        };
        for _ in 0..200 {
            assert_eq!(step(&mut u, biased(300.0, 0.0)), None);
        }
        for i in 0..500 {
            assert_eq!(step(&mut u, biased(800.0, 0.0)), None, "refill, tick {i}");
        }
        // Then an intruder tilts the full bottle at 30 degrees a second.
        let raised = (1..100).find_map(|i| step(&mut u, biased(800.0, 0.48 * i as f64)));
        let (_, reason) = raised.expect("raised");
        assert!(reason.contains("arm moved"), "{reason}");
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

    #[test]
    fn a_still_bottle_on_a_noisy_sensor_is_not_taken_for_a_flow() {
        // 10 g of one sigma per batch (the simulator's noisiest F/T, 8
        // samples of 0.3 N a batch) for ten minutes after a pour.
        let mut u = Uncommanded::default();
        let mut rng = 0x9E37_79B9_7F4A_7C15u64;
        let mut gauss = || {
            let mut uniform = || {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                (rng >> 11) as f64 / (1u64 << 53) as f64
            };
            let (a, b) = (uniform().max(1e-12), uniform());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        };
        let mut t = 0;
        for i in 0..37_500 {
            t += 16 * MS;
            let axis = |g: f64| g / 1000.0 * GRAVITY;
            let f = n(400.0).map(|[x, y, z]| {
                [
                    x + axis(10.0 * gauss()),
                    y + axis(10.0 * gauss()),
                    z + axis(10.0 * gauss()),
                ]
            });
            let raised = u.check(true, f, None, t);
            assert_eq!(raised, None, "at {:.1} s", i as f64 * 0.016);
        }
    }

    #[test]
    fn an_arm_that_tilts_is_noticed_before_any_liquid_leaves() {
        let mut u = Uncommanded::default();
        let mut t = 0;
        let upright = n(600.0).unwrap();
        for _ in 0..200 {
            t += 16 * MS;
            assert_eq!(u.check(true, Some(upright), None, t), None);
        }
        // Tilting at 30 degrees a second, no liquid gone.
        let from = t;
        let mut raised = None;
        for i in 1..100 {
            t += 16 * MS;
            let a = (30.0 * i as f64 * 0.016f64).min(60.0).to_radians();
            let f = [upright[1] * a.sin(), upright[1] * a.cos(), 0.0];
            raised = raised.or(u.check(true, Some(f), None, t).map(|r| (t, r)));
        }
        let (at, reason) = raised.expect("raised");
        assert!(reason.contains("the arm moved"), "{reason}");
        assert!(at - from <= 600 * MS, "{} ms", (at - from) / MS);
    }

    #[test]
    fn an_arm_that_never_stands_still_is_noticed_once_settling_times_out() {
        // Already swinging when the cell goes idle (an intruder driving it
        // before the service started): up to 8 degrees a second, to and fro.
        let mut u = Uncommanded::default();
        let upright = n(600.0).unwrap()[1];
        let mut raised = None;
        for i in 1..1000 {
            let t = i * 16 * MS;
            let a = (40.0 * (0.2 * t as f64 / 1e9).sin()).to_radians();
            let f = [upright * a.sin(), upright * a.cos(), 0.0];
            raised = raised.or(u.check(true, Some(f), None, t).map(|r| (t, r)));
        }
        let (at, reason) = raised.expect("raised");
        assert!(reason.contains("the arm moved"), "{reason}");
        assert!(at <= MAX_SETTLE_NS + 2_000 * MS, "{} ms", at / MS);
    }
}
