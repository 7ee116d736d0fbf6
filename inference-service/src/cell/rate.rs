//! The estimate's rate before the height filter has one.

use std::collections::VecDeque;

/// Adds `point` and forgets those more than `span_ns` older.
pub(super) fn keep_recent(points: &mut VecDeque<(i64, f32)>, point: (i64, f32), span_ns: i64) {
    points.push_back(point);
    while points.front().is_some_and(|(t, _)| point.0 - t > span_ns) {
        points.pop_front();
    }
}

/// Least-squares slope of (t ns, value) in value per second.
pub(super) fn slope_per_s(points: &VecDeque<(i64, f32)>) -> f32 {
    if points.len() < 3 {
        return 0.0;
    }
    let t0 = points[0].0;
    let n = points.len() as f64;
    let (mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0);
    for &(t, v) in points {
        let x = (t - t0) as f64 / 1e9;
        let y = f64::from(v);
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
    }
    let denom = n * sxx - sx * sx;
    if denom <= 1e-12 {
        return 0.0;
    }
    ((n * sxy - sx * sy) / denom) as f32
}
