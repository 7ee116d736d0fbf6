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

/// The room before the flow: the least of its average over this long, s...
const ROOM_S: f64 = 0.25;
/// ...which the pour's sound must exceed by this much for its onset to be
/// heard (a steady whine or hum is in the room's level; a jet is louder).
const ONSET: f32 = 0.4;

#[derive(Debug, Clone, Default)]
pub struct Quiet {
    last_ns: Option<i64>,
    pour: Option<f32>,
    now: Option<f32>,
    below: u32,
    /// The room's short average, and its least value, before the flow.
    room_avg: Option<f32>,
    room: Option<f32>,
    /// The pour's level after this frame, if the pour is loud.
    learn_pour: Option<f32>,
}

impl Quiet {
    /// Forgets the room (a pour starts: its room is the one from now on).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// One frame at `t_ns` of `loudness`, before the flow is judged.
    pub fn listen(&mut self, t_ns: i64, loudness: f32) {
        let dt = self
            .last_ns
            .map_or(0.016, |t| ((t_ns - t).max(0) as f64 / 1e9).min(1.0));
        self.last_ns = Some(t_ns);
        if !loudness.is_finite() {
            return;
        }
        let ema = |avg: Option<f32>, tau: f64| {
            let alpha = (1.0 - (-dt / tau).exp()) as f32;
            avg.map_or(loudness, |a| a + alpha * (loudness - a))
        };
        self.now = Some(ema(self.now, NOW_S));
        if self.pour.is_none() {
            let room = ema(self.room_avg, ROOM_S);
            self.room_avg = Some(room);
            self.room = Some(self.room.map_or(room, |r| r.min(room)));
        }
        self.learn_pour = Some(ema(self.pour, POUR_S));
    }

    /// The frames are a pour's: louder than the room was before it.
    pub fn loud(&self) -> bool {
        matches!((self.now, self.room), (Some(n), Some(r)) if n >= r + ONSET)
    }

    /// After [`Self::listen`]: `flowing`, the flow is established. Returns
    /// whether the pour is quiet now.
    pub fn observe(&mut self, flowing: bool) -> bool {
        let next_pour = self.learn_pour.take();
        if !flowing {
            self.pour = None;
            self.below = 0;
            return false;
        }
        let Some(now) = self.now else {
            return self.quiet();
        };
        self.below = match self.pour {
            Some(p) if now < p - DROP => self.below + 1,
            _ => 0,
        };
        if !self.quiet() {
            self.pour = next_pour.or(self.pour);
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
            q.listen(k * FRAME, level + wobble);
            if q.observe(t >= 1.0) {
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
    #[test]
    fn a_steady_whine_is_the_room_and_a_jet_is_a_pour() {
        let mut q = Quiet::default();
        let mut loud_at = None;
        for k in 0..500_i64 {
            let t = k as f64 * 0.016;
            // A whine at -0.5 from the start; the jet adds 0.8 from 4 s.
            let level = -0.5 + if t >= 4.0 { 0.8 } else { 0.0 };
            q.listen(k * 16_000_000, level);
            if q.loud() && loud_at.is_none() {
                loud_at = Some(t);
            }
            q.observe(false);
        }
        let at = loud_at.expect("the jet is heard");
        assert!((4.0..4.1).contains(&at), "heard at {at}");
    }
}
