//! What the scale weighed when the pour started: the flow's gains are
//! measured from it. Sans-IO.
//!
//! At the start the newest reading is late: a scale shows the load of up to
//! its delay before the stamp, once a second. A cup placed just before the
//! start shows in a reading after it, and taken for liquid, its mass made
//! the flow look established before any flowed (and then stopped: the
//! dry-bottle fault), or the level look reached with nothing poured. So
//! until the flow is established, the weight at the start is taken again
//! from a reading that
//! - is stamped within the scale's delay after the start: it shows the
//!   load before the start;
//! - is lighter than it: liquid does not leave the target, so the cup was
//!   swapped for a lighter one, or lifted;
//! - is heavier than the previous reading by more than the fastest flow
//!   brings between the two: a cup was placed.
//!
//! A pour started before any reading (as the cell came up) takes the first
//! one, if the flow is not yet established. A light cup (under about 100 g)
//! placed within a second of the start is the case left: its mass is one a
//! flow could bring.

/// The fastest flow into a target, g/s, the jet's impact included: twice
/// the fastest pour the controller is made for.
const FASTEST_FLOW_G_S: f64 = 100.0;
/// A reading's noise and rounding, g: lighter or heavier by this much is
/// the same load.
const SAME_LOAD_G: f64 = 3.0;

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct StartWeight {
    /// Gross mass, g (the container included); `None` while the pour that
    /// started before any reading waits for the first.
    mass_g: Option<f64>,
    /// Readings stamped up to here show the load before the start (the
    /// cell's clock, ns).
    before_start_until_ns: i64,
    /// The newest reading (its stamp, g), pour or not.
    previous: Option<(i64, f64)>,
    /// Once the flow is established the weight at the start holds.
    held: bool,
}

impl StartWeight {
    /// A pour starts at `start_ns` (the cell's clock) with the newest
    /// reading as its weight; `delay_ns` is the scale's delay.
    pub(crate) fn start(&mut self, start_ns: i64, delay_ns: i64) {
        self.mass_g = self.previous.map(|(_, g)| g);
        self.before_start_until_ns = start_ns.saturating_add(delay_ns);
        self.held = false;
    }

    /// A new reading of `mass_g` stamped `t_ns` (the cell's clock), pour
    /// or not.
    pub(crate) fn reading(&mut self, t_ns: i64, mass_g: f64) {
        let previous = self.previous.replace((t_ns, mass_g));
        if self.held || !mass_g.is_finite() {
            return;
        }
        let Some(start_g) = self.mass_g else {
            // The pour started before any reading (as the cell came up):
            // the first one, before the flow is established, is its start.
            self.mass_g = Some(mass_g);
            return;
        };
        let before_start = t_ns <= self.before_start_until_ns;
        let lighter = mass_g < start_g - SAME_LOAD_G;
        let placed = previous.is_some_and(|(t0, g0)| {
            let dt_s = (t_ns - t0).max(0) as f64 / 1e9;
            mass_g - g0 > FASTEST_FLOW_G_S * dt_s + SAME_LOAD_G
        });
        if before_start || lighter || placed {
            self.mass_g = Some(mass_g);
        }
    }

    /// The flow is established: gains from here on are liquid.
    pub(crate) fn hold(&mut self) {
        self.held = true;
    }

    /// The scale's gross reading at the start of the newest pour, g.
    pub(crate) fn mass_g(&self) -> Option<f64> {
        self.mass_g
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: i64 = 1_000_000_000;

    /// Started at 10 s with a delay of 0.8 s; readings every second.
    fn started(last_g: f64) -> StartWeight {
        let mut w = StartWeight::default();
        w.reading(9_700_000_000, last_g);
        w.start(10 * S, 800_000_000);
        w
    }

    #[test]
    fn a_reading_of_the_load_before_the_start_is_the_start() {
        let mut w = started(2.0);
        // Stamped 0.7 s after the start: the cup placed just before it.
        w.reading(10_700_000_000, 342.0);
        assert_eq!(w.mass_g(), Some(342.0));
    }

    #[test]
    fn a_cup_placed_shows_as_a_step_no_flow_can_make() {
        let mut w = started(2.0);
        w.reading(10_700_000_000, 2.0);
        // A second on: 340 g more, more than a flow brings in a second.
        w.reading(11_700_000_000, 342.0);
        assert_eq!(w.mass_g(), Some(342.0));
        // Then liquid: 40 g in a second is a flow, measured from the cup.
        w.reading(12_700_000_000, 382.0);
        assert_eq!(w.mass_g(), Some(342.0));
    }

    #[test]
    fn a_lighter_reading_is_a_cup_swapped_or_lifted() {
        let mut w = started(500.0);
        w.reading(11_700_000_000, 340.0);
        assert_eq!(w.mass_g(), Some(340.0));
        // Noise and rounding are not a swap.
        w.reading(12_700_000_000, 338.5);
        assert_eq!(w.mass_g(), Some(340.0));
    }

    #[test]
    fn once_the_flow_is_established_the_start_holds() {
        let mut w = started(340.0);
        w.reading(11_700_000_000, 360.0);
        w.hold();
        // A cup knocked off or a splash on the pan: no new start mid-pour.
        w.reading(12_700_000_000, 10.0);
        w.reading(13_700_000_000, 400.0);
        assert_eq!(w.mass_g(), Some(340.0));
        // A new pour starts afresh.
        w.reading(19_900_000_000, 401.0);
        w.start(20 * S, 800_000_000);
        assert_eq!(w.mass_g(), Some(401.0));
    }

    #[test]
    fn a_pour_started_before_any_reading_is_weighed_by_the_first() {
        // Unweighed, a start as the cell came up poured on the model and
        // the resonance alone (`tests/tests/early_start.rs`).
        let mut w = StartWeight::default();
        w.start(10 * S, 800_000_000);
        assert_eq!(w.mass_g(), None);
        w.reading(10_500_000_000, 340.0);
        assert_eq!(w.mass_g(), Some(340.0));
        // Then liquid, measured from it.
        w.reading(11_500_000_000, 360.0);
        assert_eq!(w.mass_g(), Some(340.0));
        // Once the flow is established without a reading, none starts it.
        let mut w = StartWeight::default();
        w.start(10 * S, 800_000_000);
        w.hold();
        w.reading(12_500_000_000, 380.0);
        assert_eq!(w.mass_g(), None);
    }
}
