//! A source bottle that ran dry. Once liquid has flowed, the mass out of the
//! bottle (F/T) grows for as long as the robot pours; when it stops growing
//! for seconds while the target is still ahead, the bottle is empty (or the
//! robot is at its tilt limit), and pouring on would only wait for the time
//! limit. Sans-IO: the controller feeds it each observation (the scale's
//! gain when the cell has a scale, else the F/T's).

/// What counts as a dry bottle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DryConfig {
    /// The flow counts as established once this much left the bottle, g.
    pub flowed_g: f32,
    /// Growth below this (g) is noise, not flow...
    pub growth_g: f32,
    /// ...and no growth for this long means dry.
    pub for_ns: i64,
}

impl Default for DryConfig {
    fn default() -> Self {
        Self {
            flowed_g: 20.0,
            growth_g: 3.0,
            for_ns: 3_000_000_000,
        }
    }
}

/// The watch over one pour.
#[derive(Debug, Clone, Default)]
pub struct DryWatch {
    /// When, and at what mass, the bottle last lost more than `growth_g`.
    last_growth: Option<(i64, f32)>,
}

impl DryWatch {
    /// A new pour starts.
    pub fn reset(&mut self) {
        self.last_growth = None;
    }

    /// The mass out of the bottle at `t_ns`; `Some(poured g)` once the
    /// bottle has given nothing for `for_ns`.
    pub fn observe(&mut self, cfg: &DryConfig, t_ns: i64, poured_g: Option<f32>) -> Option<f32> {
        let g = poured_g.filter(|g| g.is_finite() && *g >= cfg.flowed_g)?;
        match self.last_growth {
            Some((since, from)) if g - from <= cfg.growth_g => {
                (t_ns - since >= cfg.for_ns).then_some(g)
            }
            _ => {
                self.last_growth = Some((t_ns, g));
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: i64 = 1_000_000_000;

    #[test]
    fn a_steady_trickle_is_flow_and_a_flat_mass_is_dry() {
        let cfg = DryConfig::default();
        let mut w = DryWatch::default();
        // 2 g/s for 10 s: growth every 1.5 s, never dry.
        for i in 0..=100 {
            let t = i * S / 10;
            assert_eq!(w.observe(&cfg, t, Some(30.0 + 2.0 * i as f32 / 10.0)), None);
        }
        // Then flat, with 1 g of noise: dry 3 s after the last growth.
        let flat_from = 10 * S;
        let mut dry_at = None;
        for i in 1..=50 {
            let t = flat_from + i * S / 10;
            let noise = if i % 2 == 0 { 1.0 } else { -1.0 };
            if w.observe(&cfg, t, Some(50.0 + noise)).is_some() {
                dry_at = Some(t);
                break;
            }
        }
        let dry_at = dry_at.expect("dry");
        assert!(dry_at - flat_from <= 3 * S + S / 10, "{dry_at}");
    }

    #[test]
    fn before_the_flow_or_without_f_t_nothing_is_dry() {
        let cfg = DryConfig::default();
        let mut w = DryWatch::default();
        for i in 0..100 {
            assert_eq!(w.observe(&cfg, i * S, Some(5.0)), None);
            assert_eq!(w.observe(&cfg, i * S, None), None);
            assert_eq!(w.observe(&cfg, i * S, Some(f32::NAN)), None);
        }
    }
}
