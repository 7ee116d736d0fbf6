//! A pour's course as its report shows it, kept by the cell's slot while
//! the pour runs and handed to the pour record when it ends. Bounded: 5
//! points a second, and a pour long enough to fill [`MAX_POINTS`] keeps
//! every other point and halves the rate, so any pour fits. Once its
//! points are taken (the pour ended), the pour collects none again: the
//! estimates after a pour still carry its id.

use pour_proto::v1::{CoursePoint, HeightEstimate};

/// Points a course holds at most (about 3.4 min at the full rate).
pub const MAX_POINTS: usize = 1024;
const EVERY_NS: i64 = 200_000_000;

#[derive(Debug, Default)]
pub(crate) struct Course {
    pour_id: u64,
    every_ns: i64,
    next_ns: i64,
    points: Vec<CoursePoint>,
    /// The pour's points went to its record: it keeps none from now on.
    taken: bool,
}

impl Course {
    /// Whether the estimate of pour `pour_id` at host time `now_ns` makes
    /// a point; a new pour forgets the previous one's.
    pub fn due(&mut self, pour_id: u64, now_ns: i64) -> bool {
        if pour_id == 0 {
            return false;
        }
        if pour_id != self.pour_id {
            *self = Course {
                pour_id,
                every_ns: EVERY_NS,
                next_ns: i64::MIN,
                points: Vec::with_capacity(64),
                taken: false,
            };
        }
        !self.taken && now_ns >= self.next_ns
    }

    /// Adds the point of `e`, at `now_ns` of a pour that started at
    /// `started_ns`; call only when [`Course::due`].
    pub fn push(&mut self, e: &HeightEstimate, now_ns: i64, started_ns: i64, scale_h: Option<f32>) {
        if self.points.len() >= MAX_POINTS {
            let mut keep = false;
            self.points.retain(|_| {
                keep = !keep;
                keep
            });
            self.every_ns *= 2;
        }
        self.next_ns = now_ns + self.every_ns;
        self.points.push(CoursePoint {
            t_s: ((now_ns - started_ns).max(0) as f64 * 1e-9) as f32,
            h_air_mm: e.h_air_smoothed_mm,
            sigma_mm: e.sigma_mm,
            raw_mm: e.h_air_mm,
            scale_h_air_mm: scale_h,
        });
    }

    /// The course of pour `pour_id` (empty if this is not its course);
    /// the pour collects no more points.
    pub fn take(&mut self, pour_id: u64) -> Vec<CoursePoint> {
        if pour_id != self.pour_id {
            return Vec::new();
        }
        self.taken = true;
        std::mem::take(&mut self.points)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feed(c: &mut Course, pour_id: u64, from_s: f64, to_s: f64) {
        let mut t = from_s;
        while t < to_s {
            let now = (t * 1e9) as i64;
            if c.due(pour_id, now) {
                let e = HeightEstimate {
                    h_air_smoothed_mm: t as f32,
                    ..HeightEstimate::default()
                };
                c.push(&e, now, 0, None);
            }
            t += 0.016;
        }
    }

    #[test]
    fn five_points_a_second_and_a_new_pour_starts_afresh() {
        let mut c = Course::default();
        feed(&mut c, 1, 0.0, 10.0);
        feed(&mut c, 2, 10.0, 12.0);
        assert!(c.take(1).is_empty());
        let p = c.take(2);
        assert!((10..=11).contains(&p.len()), "{}", p.len());
        assert!((p[0].t_s - 10.0).abs() < 0.02);
        assert!(!c.due(0, 0));
    }

    #[test]
    fn an_ended_pour_keeps_no_points_and_the_next_one_does() {
        let mut c = Course::default();
        feed(&mut c, 3, 0.0, 10.0);
        assert!((49..=51).contains(&c.take(3).len()));
        // The estimates after the pour's end still carry its id.
        feed(&mut c, 3, 10.0, 60.0);
        assert!(c.take(3).is_empty());
        assert_eq!(c.points.capacity(), 0, "nothing held for an ended pour");
        feed(&mut c, 4, 60.0, 62.0);
        assert!((10..=11).contains(&c.take(4).len()));
    }

    #[test]
    fn a_long_pour_stays_within_the_bound_and_covers_all_of_it() {
        let mut c = Course::default();
        feed(&mut c, 7, 0.0, 1200.0);
        let p = c.take(7);
        assert!(
            p.len() <= MAX_POINTS && p.len() > MAX_POINTS / 3,
            "{}",
            p.len()
        );
        assert!(p[0].t_s < 0.1);
        assert!(p.last().unwrap().t_s > 1190.0);
        assert!(p.windows(2).all(|w| w[0].t_s < w[1].t_s));
    }
}
