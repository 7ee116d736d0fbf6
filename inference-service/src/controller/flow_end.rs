//! When the flow into the container ended after a stop, as heard. Sans-IO.
//!
//! The stop rule leads the estimate by the stopping latency (stop sent to
//! flow ended). Measured from the F/T, that latency ends only when the arm
//! is upright and still: an F/T's bias turns with the bottle, so the mass it
//! shows moves while the arm tilts back, long after the last drop left (in
//! the simulated cell 1.9 s against 0.3 s). The pour's loudest sound is the
//! jet landing, so the audio says when it ended: the frames fall from the
//! pour's level to the level the cell had before the flow (the arm moving,
//! the room) once the last liquid lands.

/// Time constants of the averages, s: the pour's level, the level before
/// the flow (a short one: its least value is the quiet), the frames after
/// the stop.
const POUR_S: f64 = 0.5;
const QUIET_S: f64 = 0.25;
const AFTER_S: f64 = 0.04;
/// The pour must be this much louder than before it (the mean of the
/// model's normalised log-spectrum bins), or the audio says nothing.
const MIN_CONTRAST: f32 = 0.1;
/// The flow has ended once the frames after the stop stay below the
/// midpoint of quiet and pour for this many frames in a row.
const BELOW_FRAMES: u32 = 3;

/// One pour's loudness, from its start to the flow's end.
#[derive(Debug, Clone, Default)]
pub struct FlowEnd {
    last_ns: Option<i64>,
    /// Before the flow: the short average, and its least value.
    before: Option<f32>,
    quiet: Option<f32>,
    pour: Option<f32>,
    after: Option<f32>,
    below: Option<(i64, u32)>,
    ended_ns: Option<i64>,
}

impl FlowEnd {
    /// One frame of the pour at `t_ns` of `loudness`; `flowing`: the flow
    /// is established; `stopped`: the stop has been sent.
    pub fn observe(&mut self, t_ns: i64, loudness: f32, flowing: bool, stopped: bool) {
        let dt = self
            .last_ns
            .map_or(0.016, |t| ((t_ns - t).max(0) as f64 / 1e9).min(1.0));
        self.last_ns = Some(t_ns);
        if !loudness.is_finite() || self.ended_ns.is_some() {
            return;
        }
        let ema = |avg: &mut Option<f32>, tau: f64| {
            let alpha = (1.0 - (-dt / tau).exp()) as f32;
            let v = avg.map_or(loudness, |a| a + alpha * (loudness - a));
            *avg = Some(v);
            v
        };
        if stopped {
            let now = ema(&mut self.after, AFTER_S);
            self.after_stop(t_ns, now);
        } else if flowing {
            ema(&mut self.pour, POUR_S);
        } else if self.pour.is_none() {
            let v = ema(&mut self.before, QUIET_S);
            self.quiet = Some(self.quiet.map_or(v, |q| q.min(v)));
        }
    }

    fn after_stop(&mut self, t_ns: i64, now: f32) {
        let (Some(quiet), Some(pour)) = (self.quiet, self.pour) else {
            return;
        };
        if pour - quiet < MIN_CONTRAST {
            return;
        }
        self.below = if now <= quiet + 0.5 * (pour - quiet) {
            let (since, n) = self.below.unwrap_or((t_ns, 0));
            Some((since, n + 1))
        } else {
            None
        };
        if let Some((since, n)) = self.below
            && n >= BELOW_FRAMES
        {
            self.ended_ns = Some(since);
        }
    }

    /// When the flow was heard to end (the frame it fell quiet), if it was.
    pub fn ended_ns(&self) -> Option<i64> {
        self.ended_ns
    }
}

/// How loud a frame is: the mean of its normalised log-spectrum bins.
pub fn loudness(bins: &[f32]) -> f32 {
    if bins.is_empty() {
        return f32::NAN;
    }
    bins.iter().sum::<f32>() / bins.len() as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRAME: i64 = 16_000_000;

    /// A pour: quiet 0.4 until 2 s, the flow from 2 s (0.75) established at
    /// 2.5 s, the stop at `stop_s`, the jet gone `flow_end_s` later.
    fn pour(contrast: f32, stop_s: f64, flow_end_s: f64) -> FlowEnd {
        let mut f = FlowEnd::default();
        for k in 0..(10.0 / 0.016) as i64 {
            let t = k as f64 * 0.016;
            let wobble = 0.03 * ((k * 7919 % 13) as f32 / 6.0 - 1.0);
            let flowing_now = t >= 2.0 && t < stop_s + flow_end_s;
            let l = 0.4 + if flowing_now { contrast } else { 0.0 } + wobble;
            f.observe(
                k * FRAME,
                l,
                t >= 2.5 && t < stop_s + flow_end_s,
                t >= stop_s,
            );
        }
        f
    }

    #[test]
    fn the_flow_ends_when_the_jet_falls_quiet() {
        let f = pour(0.35, 6.0, 0.3);
        let ended = f.ended_ns().expect("heard") as f64 / 1e9;
        assert!((6.3..6.4).contains(&ended), "{ended}");
    }

    #[test]
    fn a_pour_no_louder_than_the_room_says_nothing() {
        assert_eq!(pour(0.05, 6.0, 0.3).ended_ns(), None);
    }
}
