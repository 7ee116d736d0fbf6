//! The course of each cell's current pour (or its last one, once it has
//! ended), kept by the gateway so that a dashboard opened in the middle of
//! a pour, or reconnected after a blip, shows it from its start. Sans-IO:
//! estimates and statuses come in with the receive time; points come out.
//!
//! One point per `STEP_NS` at most (10 a second), for at most `SPAN_NS`
//! (90 s): a few hundred points a cell, whatever the estimate rate.

use std::collections::VecDeque;

use pour_proto::v1::{GroundTruth, HeightEstimate, PourState, PourStatus};
use serde::Serialize;
use utoipa::ToSchema;

/// The least time between two kept points.
pub const STEP_NS: i64 = 100_000_000;
/// How much of a pour is kept.
pub const SPAN_NS: i64 = 90_000_000_000;
/// How long after its end a pour's course still grows (the settling).
const AFTER_NS: i64 = 2_000_000_000;

/// One moment of a pour: `[t_s, estimate, raw, truth, target, sigma]`, mm
/// (t in seconds since the epoch, as the live chart's x axis; absent values
/// null).
#[derive(Debug, Clone, Copy, Serialize, ToSchema, PartialEq)]
pub struct Point(pub [Option<f64>; 6]);

/// One cell's course.
#[derive(Debug, Clone, Default)]
pub struct Course {
    pour_id: Option<u64>,
    points: VecDeque<(i64, Point)>,
    /// When the pour ended (it stops growing `AFTER_NS` later).
    ended_ns: Option<i64>,
    target: Option<f64>,
    truth: Option<f64>,
}

fn running(state: i32) -> bool {
    [PourState::Armed, PourState::Pouring, PourState::Stopping]
        .iter()
        .any(|s| *s as i32 == state)
}

impl Course {
    /// Follows the service's status: a new pour starts a new course.
    pub fn status(&mut self, s: &PourStatus, now_ns: i64) {
        let live = running(s.state);
        if live && self.pour_id != Some(s.pour_id) {
            self.pour_id = Some(s.pour_id);
            self.points.clear();
            self.ended_ns = None;
        }
        if self.pour_id == Some(s.pour_id) {
            let armed = s.target.as_ref().and_then(|t| t.value.as_ref()).is_some();
            self.target = armed.then_some(f64::from(s.target_h_air_mm));
            if !live && self.ended_ns.is_none() {
                self.ended_ns = Some(now_ns);
            }
        }
    }

    pub fn truth(&mut self, t: &GroundTruth) {
        self.truth = Some(f64::from(t.h_air_mm));
    }

    /// Adds the estimate while a pour runs (and just after it).
    pub fn estimate(&mut self, e: &HeightEstimate, now_ns: i64) {
        let growing =
            self.pour_id.is_some() && self.ended_ns.is_none_or(|end| now_ns - end <= AFTER_NS);
        let due = self
            .points
            .back()
            .is_none_or(|(t, _)| now_ns - t >= STEP_NS);
        if !growing || !due {
            return;
        }
        let finite = |v: f32| v.is_finite().then_some(f64::from(v));
        // Before the flow is established the estimate is a guess: not drawn.
        let sigma = finite(e.sigma_mm).filter(|s| *s > 0.0);
        let established = sigma.is_some() && e.weights.is_some();
        let t = e.acquisition_time_ns as f64 / 1e9;
        let point = Point([
            Some(t),
            finite(e.h_air_smoothed_mm).filter(|_| established),
            finite(e.h_air_mm),
            self.truth,
            self.target,
            sigma,
        ]);
        self.points.push_back((now_ns, point));
        while self
            .points
            .front()
            .is_some_and(|(t, _)| now_ns - t > SPAN_NS)
        {
            self.points.pop_front();
        }
    }

    /// The pour this course is of.
    pub fn pour_id(&self) -> Option<u64> {
        self.pour_id
    }

    /// Every point kept, oldest first.
    pub fn points(&self) -> Vec<Point> {
        self.points.iter().map(|(_, p)| *p).collect()
    }

    /// The established estimate at most `n` times over the course, to the
    /// nearest 0.5 mm: an overview card's sparkline.
    pub fn spark(&self, n: usize) -> Vec<f32> {
        // Every overview event asks this of every cell: no copy of the course.
        let est = || self.points.iter().filter_map(|(_, p)| p.0[1]);
        let len = est().count();
        if len == 0 || n == 0 {
            return Vec::new();
        }
        let step = len.div_ceil(n);
        let half_mm = |v: f64| ((v * 2.0).round() / 2.0) as f32;
        let mut out: Vec<f32> = est().step_by(step).map(half_mm).collect();
        // The newest value ends the line, whatever the stride.
        if !(len - 1).is_multiple_of(step)
            && let Some(last) = est().next_back()
        {
            out.push(half_mm(last));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pour_proto::v1::{Target, target};

    #[test]
    fn a_sparkline_has_at_most_n_plus_one_points_and_ends_with_the_newest() {
        let mut c = Course {
            pour_id: Some(1),
            ..Course::default()
        };
        for i in 0..100 {
            let p = Point([
                Some(i as f64),
                Some(100.0 - i as f64 * 0.26),
                None,
                None,
                None,
                None,
            ]);
            c.points.push_back((i, p));
        }
        let s = c.spark(24);
        assert!(s.len() <= 25, "{}", s.len());
        assert_eq!(s[0], 100.0);
        assert_eq!(*s.last().unwrap(), 74.5);
        assert!(Course::default().spark(24).is_empty());
    }

    const MS: i64 = 1_000_000;

    fn status(pour_id: u64, state: PourState) -> PourStatus {
        PourStatus {
            pour_id,
            state: state as i32,
            target_h_air_mm: 40.0,
            target: Some(Target {
                value: Some(target::Value::HAirMm(40.0)),
            }),
            ..PourStatus::default()
        }
    }

    fn estimate(t_ns: i64, h: f32) -> HeightEstimate {
        HeightEstimate {
            acquisition_time_ns: t_ns,
            h_air_mm: h,
            h_air_smoothed_mm: h,
            sigma_mm: 2.0,
            weights: Some(pour_proto::v1::SourceWeights::default()),
            ..HeightEstimate::default()
        }
    }

    #[test]
    fn a_pour_is_kept_from_its_start_at_ten_points_a_second() {
        let mut c = Course::default();
        for i in 0..100 {
            c.estimate(&estimate(i * 16 * MS, 100.0), i * 16 * MS);
        }
        assert!(c.points().is_empty(), "nothing before a pour");
        c.status(&status(7, PourState::Pouring), 0);
        for i in 0..625 {
            let t = i * 16 * MS;
            c.estimate(&estimate(t, 100.0 - i as f32 * 0.1), t);
        }
        let p = c.points();
        // At most ten a second: one every seventh 16 ms hop.
        assert_eq!(p.len(), 90, "10 s at a point per 112 ms");
        assert_eq!(p[0].0[4], Some(40.0), "with the target");
        assert_eq!(p[0].0[5], Some(2.0), "and the uncertainty");
    }

    #[test]
    fn the_last_pour_stays_until_the_next_begins_and_the_span_is_bounded() {
        let mut c = Course::default();
        c.status(&status(1, PourState::Pouring), 0);
        for i in 0..2000 {
            let t = i * 100 * MS;
            c.estimate(&estimate(t, 50.0), t);
        }
        assert_eq!(c.points().len(), 901, "90 s kept of 200 s");
        let end = 200_000 * MS;
        c.status(&status(1, PourState::Done), end);
        for i in 0..100 {
            let t = end + i * 100 * MS;
            c.estimate(&estimate(t, 50.0), t);
        }
        let kept = c.points().len();
        c.estimate(&estimate(end + 60_000 * MS, 50.0), end + 60_000 * MS);
        assert_eq!(c.points().len(), kept, "an ended pour stops growing");
        c.status(&status(2, PourState::Armed), end + 61_000 * MS);
        assert_eq!((c.pour_id(), c.points().len()), (Some(2), 0), "a new pour");
    }

    #[test]
    fn a_guess_before_the_flow_is_not_drawn() {
        let mut c = Course::default();
        c.status(&status(1, PourState::Pouring), 0);
        let guess = HeightEstimate {
            weights: None,
            sigma_mm: 0.0,
            ..estimate(0, 122.4)
        };
        c.estimate(&guess, 0);
        assert_eq!(c.points()[0].0[1], None, "no estimate drawn");
        assert_eq!(
            c.points()[0].0[2],
            Some(f64::from(122.4f32)),
            "the raw output stays"
        );
    }

    #[test]
    fn non_finite_values_are_absent_not_nan() {
        let mut c = Course::default();
        c.status(&status(1, PourState::Pouring), 0);
        c.estimate(&estimate(0, f32::NAN), 0);
        assert_eq!(c.points()[0].0[1], None);
        assert!(serde_json::to_string(&c.points()).unwrap().contains("null"));
    }
}
