//! A pour heard to fall quiet, for a cell that only hears. Sans-IO.
//!
//! With neither F/T nor a scale the sound is the only evidence that liquid
//! arrives, and a model that hears silence says nothing of the level (in a
//! real recording it drifts back toward where it began). The pour's jet is
//! its loudest sound, so while the frames stay well below the pour's own
//! level the flow has paused or ended: the level holds until it is loud
//! again.

/// Time constants of the averages, s: the pour's level (learnt while it is
/// loud) and the frames now.
const POUR_S: f64 = 0.5;
const NOW_S: f64 = 0.04;
/// Quiet: this far below the pour's level (the mean of the model's
/// normalised log-spectrum bins; real pours vary by about 0.5 within a pour,
/// and a room without one sits 1-2 below it)...
const DROP: f32 = 0.8;
/// ...for this many frames in a row.
const FRAMES: u32 = 3;

#[derive(Debug, Clone, Default)]
pub struct Quiet {
    last_ns: Option<i64>,
    pour: Option<f32>,
    now: Option<f32>,
    below: u32,
}

impl Quiet {
    /// One frame at `t_ns` of `loudness`; `flowing`: the flow is
    /// established. Returns whether the pour is quiet now.
    pub fn observe(&mut self, t_ns: i64, loudness: f32, flowing: bool) -> bool {
        let dt = self
            .last_ns
            .map_or(0.016, |t| ((t_ns - t).max(0) as f64 / 1e9).min(1.0));
        self.last_ns = Some(t_ns);
        if !flowing {
            *self = Self {
                last_ns: self.last_ns,
                ..Self::default()
            };
            return false;
        }
        if !loudness.is_finite() {
            return self.quiet();
        }
        let ema = |avg: Option<f32>, tau: f64| {
            let alpha = (1.0 - (-dt / tau).exp()) as f32;
            avg.map_or(loudness, |a| a + alpha * (loudness - a))
        };
        let now = ema(self.now, NOW_S);
        self.now = Some(now);
        self.below = match self.pour {
            Some(p) if now < p - DROP => self.below + 1,
            _ => 0,
        };
        if !self.quiet() {
            self.pour = Some(ema(self.pour, POUR_S));
        }
        self.quiet()
    }

    fn quiet(&self) -> bool {
        self.below >= FRAMES
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRAME: i64 = 16_000_000;

    /// Quiet frames of a pour at 0.8 that pauses from 4 s to 6 s (the room
    /// at -0.9), wobbling by 0.4 throughout.
    fn quiet_seconds() -> Vec<f64> {
        let mut q = Quiet::default();
        let mut quiet = Vec::new();
        for k in 0..(10.0 / 0.016) as i64 {
            let t = k as f64 * 0.016;
            let wobble = 0.4 * ((k * 7919 % 13) as f32 / 6.0 - 1.0);
            let level = if (4.0..6.0).contains(&t) { -0.9 } else { 0.8 };
            if q.observe(k * FRAME, level + wobble, t >= 1.0) {
                quiet.push(t);
            }
        }
        quiet
    }

    #[test]
    fn a_pause_is_quiet_and_the_pour_resumes_after_it() {
        let quiet = quiet_seconds();
        let (first, last) = (quiet[0], quiet[quiet.len() - 1]);
        assert!((4.0..4.15).contains(&first), "quiet from {first}");
        assert!((5.95..6.15).contains(&last), "quiet until {last}");
        // The wobble of the pour itself is never quiet.
        assert!(quiet.iter().all(|t| (4.0..6.2).contains(t)), "{quiet:?}");
    }
}
