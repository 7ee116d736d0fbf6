//! The estimate's rate before the height filter has one.

use std::collections::VecDeque;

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
