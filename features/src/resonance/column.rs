//! A container's own air column: how far its first resonance is from the
//! cylinder's that the quarter-wave formula assumes.
//!
//! A column that widens toward the rim (a tapered cup) resonates higher than
//! a cylinder of the same length and rim, so the quarter-wave formula reads
//! it short: for the built-in party cup, 6 mm at 60 mm of air. The column is
//! taken as a stack of short cylinders (plane waves, Webster's horn), closed
//! by the liquid and open at the rim behind an end correction of beta r.
//! Its first resonance is c / (4 L) for an effective length L, and the
//! correction is L less the cylinder's H_a + beta r: a length, so it does not
//! depend on the air's temperature, and one table per container serves every
//! pour into it.
//!
//! [`AirColumn`] is the one home of f1 <-> H_a for a container: the
//! simulator sings through it and the service's witness reads through it.

use std::sync::Arc;

use super::physics::QuarterWave;

/// A container's air column as its first resonance hears it: the
/// quarter-wave tube of its rim and, for a profile that is not a cylinder,
/// the correction of its own shape.
#[derive(Debug, Clone, PartialEq)]
pub struct AirColumn {
    pub tube: QuarterWave,
    /// Shared: a table serves every pour into the container.
    shape: Option<Arc<ShapeCorrection>>,
}

impl AirColumn {
    /// The column of a container `height_mm` tall with inner radius
    /// `radius_at(h)`, heard through `tube` (its rim, beta and air). A
    /// profile the table cannot be made for is heard as the cylinder.
    pub fn new(tube: QuarterWave, height_mm: f64, radius_at: impl Fn(f64) -> f64) -> Self {
        let shape = ShapeCorrection::new(height_mm, radius_at, tube.beta)
            .filter(|c| c.delta_mm.iter().any(|d| d.abs() > 0.05))
            .map(Arc::new);
        Self { tube, shape }
    }

    /// The quarter-wave cylinder of `tube` alone.
    pub fn cylinder(tube: QuarterWave) -> Self {
        Self { tube, shape: None }
    }

    /// The same column in air at `temp_c` (the correction is a length).
    pub fn at_temperature(&self, temp_c: f64) -> Self {
        Self {
            tube: self.tube.at_temperature(temp_c),
            shape: self.shape.clone(),
        }
    }

    /// The correction at `h_air_mm`, mm (0 for a cylinder).
    pub fn delta_mm(&self, h_air_mm: f64) -> f64 {
        self.shape.as_ref().map_or(0.0, |s| s.delta_mm(h_air_mm))
    }

    /// The effective length of the column, mm: H_a, beta r and the shape's
    /// correction (a column below zero is taken as empty).
    pub fn length_mm(&self, h_air_mm: f64) -> f64 {
        let h = h_air_mm.max(0.0);
        h + self.tube.end_correction_mm() + self.delta_mm(h)
    }

    /// The first resonance of an air column of `h_air_mm`, Hz.
    pub fn f1_hz(&self, h_air_mm: f64) -> f64 {
        self.f1_hz_at_beta(h_air_mm, self.tube.beta)
    }

    /// The same with an end correction of `beta` rim radii instead of the
    /// tube's (the range a band must allow for).
    pub fn f1_hz_at_beta(&self, h_air_mm: f64, beta: f64) -> f64 {
        let shift = (beta - self.tube.beta) * self.tube.rim_radius_mm;
        1000.0 * self.tube.speed_of_sound_m_s / (4.0 * (self.length_mm(h_air_mm) + shift))
    }

    /// The air column whose first resonance is `f1_hz`, mm (not clamped,
    /// as [`QuarterWave::h_air_mm`]).
    pub fn h_air_mm(&self, f1_hz: f64) -> f64 {
        let end = self.tube.end_correction_mm();
        let length = 1000.0 * self.tube.speed_of_sound_m_s / (4.0 * f1_hz);
        match &self.shape {
            Some(s) => s.h_air_mm(length, end),
            None => length - end,
        }
    }

    /// One sigma of [`Self::h_air_mm`] from one sigma of f1, mm: the
    /// tube's, over the slope of the length against H_a.
    pub fn h_air_sigma_mm(&self, f1_hz: f64, f1_sigma_hz: f64) -> f64 {
        let tube = self.tube.h_air_sigma_mm(f1_hz, f1_sigma_hz);
        let h = self.h_air_mm(f1_hz);
        let slope = 1.0 + (self.delta_mm(h + 0.5) - self.delta_mm(h - 0.5));
        tube / slope.max(0.2)
    }
}

/// The correction on a grid of air columns, mm.
#[derive(Debug, Clone, PartialEq)]
pub struct ShapeCorrection {
    step_mm: f64,
    /// At H_a = i * step_mm: the column's effective length less H_a + beta r.
    delta_mm: Vec<f32>,
}

/// Grid step of the table and the longest slice of the column, mm.
const STEP_MM: f64 = 1.0;
const SLICE_MM: f64 = 2.0;

impl ShapeCorrection {
    /// The column of a container `height_mm` tall whose inner radius at
    /// height h above its inside bottom is `radius_at(h)` (mm), with an end
    /// correction of `beta` rim radii. None when a radius is not positive
    /// and finite or the height is not.
    pub fn new(height_mm: f64, radius_at: impl Fn(f64) -> f64, beta: f64) -> Option<Self> {
        if !(height_mm.is_finite() && height_mm > 0.0 && beta.is_finite() && beta >= 0.0) {
            return None;
        }
        let end = beta * radius_at(height_mm);
        let steps = (height_mm / STEP_MM).floor() as usize;
        let mut delta_mm = Vec::with_capacity(steps + 1);
        let mut length = end;
        for i in 0..=steps {
            let h_air = i as f64 * STEP_MM;
            let column = Column::new(height_mm, h_air, end, &radius_at)?;
            // The last column's length, shifted by the step, is close.
            length = column.effective_length_mm(length + if i > 0 { STEP_MM } else { h_air })?;
            delta_mm.push((length - h_air - end) as f32);
        }
        Some(Self {
            step_mm: STEP_MM,
            delta_mm,
        })
    }

    /// The correction at an air column of `h_air_mm`, mm (interpolated;
    /// held at the table's ends).
    pub fn delta_mm(&self, h_air_mm: f64) -> f64 {
        let x = (h_air_mm / self.step_mm).max(0.0);
        let last = self.delta_mm.len() - 1;
        let i = (x.floor() as usize).min(last);
        let j = (i + 1).min(last);
        let t = (x - i as f64).clamp(0.0, 1.0);
        f64::from(self.delta_mm[i]) * (1.0 - t) + f64::from(self.delta_mm[j]) * t
    }

    /// The air column whose effective length is `length_mm` (H_a, beta r
    /// and the correction), with `end_mm` = beta r: the correction changes
    /// slowly with H_a (its slope stays well below 1), so fixed-point steps
    /// settle it.
    pub fn h_air_mm(&self, length_mm: f64, end_mm: f64) -> f64 {
        let mut h = length_mm - end_mm;
        for _ in 0..12 {
            h = length_mm - end_mm - self.delta_mm(h);
        }
        h
    }
}

/// The column from the liquid to the rim as slices (length mm, area in
/// units of pi mm^2), the end correction first.
struct Column {
    slices: Vec<(f64, f64)>,
}

impl Column {
    fn new(
        height_mm: f64,
        h_air_mm: f64,
        end_mm: f64,
        radius_at: &impl Fn(f64) -> f64,
    ) -> Option<Self> {
        let n = (h_air_mm / SLICE_MM).ceil().max(1.0) as usize;
        let slice = h_air_mm / n as f64;
        let area = |r: f64| (r.is_finite() && r > 0.0).then_some(r * r);
        let mut slices = Vec::with_capacity(n + 1);
        slices.push((end_mm, area(radius_at(height_mm))?));
        for s in 0..n {
            slices.push((
                slice,
                area(radius_at(height_mm - (s as f64 + 0.5) * slice))?,
            ));
        }
        Some(Self { slices })
    }

    /// The volume flow at the liquid for a unit flow at the open end
    /// (pressure 0 there) at wavenumber `k` (1/mm); the pressure is carried
    /// as a real amplitude 90 degrees out of phase with the flow.
    fn flow_at_liquid(&self, k: f64) -> f64 {
        let (mut p, mut u) = (0.0, 1.0);
        for &(len, a) in &self.slices {
            let (s, c) = (k * len).sin_cos();
            (p, u) = (c * p + s * u / a, c * u - s * p * a);
        }
        u
    }

    /// pi / (2 k) at the first k where the flow at the liquid vanishes, mm,
    /// searched from the length `guess_mm` (secant steps, then a scan from
    /// low k if they stray).
    fn effective_length_mm(&self, guess_mm: f64) -> Option<f64> {
        let to_k = |l: f64| std::f64::consts::FRAC_PI_2 / l.max(1e-6);
        let total: f64 = self.slices.iter().map(|s| s.0).sum();
        let (lo, hi) = (to_k(4.0 * total), to_k(0.25 * total));
        let (mut k0, mut k1) = (to_k(guess_mm), to_k(guess_mm) * 1.001);
        let (mut f0, mut f1) = (self.flow_at_liquid(k0), self.flow_at_liquid(k1));
        for _ in 0..30 {
            if f1 == f0 {
                break;
            }
            let k2 = k1 - f1 * (k1 - k0) / (f1 - f0);
            if !(lo..=hi).contains(&k2) {
                break;
            }
            (k0, f0, k1) = (k1, f1, k2);
            f1 = self.flow_at_liquid(k1);
            if (k1 - k0).abs() <= 1e-10 * k1 {
                // The first root: no sign change of the flow below it.
                let first = (1..8).all(|j| self.flow_at_liquid(k1 * j as f64 / 8.0) > 0.0);
                return first.then_some(std::f64::consts::FRAC_PI_2 / k1);
            }
        }
        self.scan(lo, hi)
    }

    /// The first root by a scan from `lo` and bisection.
    fn scan(&self, lo: f64, hi: f64) -> Option<f64> {
        let steps = 400;
        let mut a = lo;
        let mut fa = self.flow_at_liquid(a);
        for i in 1..=steps {
            let b = lo + (hi - lo) * i as f64 / steps as f64;
            let fb = self.flow_at_liquid(b);
            if fa.signum() != fb.signum() {
                let (mut a, mut b) = (a, b);
                for _ in 0..48 {
                    let m = 0.5 * (a + b);
                    if self.flow_at_liquid(m).signum() == fa.signum() {
                        a = m;
                    } else {
                        b = m;
                    }
                }
                return Some(std::f64::consts::FRAC_PI_2 / (0.5 * (a + b)));
            }
            (a, fa) = (b, fb);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cylinder_needs_no_correction() {
        let c = ShapeCorrection::new(150.0, |_| 40.0, 0.6).unwrap();
        for h in [0.0, 10.0, 55.5, 149.0] {
            assert!(c.delta_mm(h).abs() < 1e-3, "{h}: {}", c.delta_mm(h));
        }
    }

    #[test]
    fn a_column_widening_to_the_rim_resonates_higher_than_its_cylinder() {
        // A party cup: radius 0.72 -> 1.0 of 41.5 mm over 103 mm.
        let r = |h: f64| 41.5 * (0.72 + 0.28 * h / 103.0);
        let c = ShapeCorrection::new(103.0, r, 0.6).unwrap();
        // Shorter effective length, growing with the column (the transfer
        // matrix of a cone against a hand-run of the same method: -3.1 mm
        // at 40 mm, -6.4 mm at 60 mm).
        assert!((c.delta_mm(40.0) + 3.1).abs() < 0.3, "{}", c.delta_mm(40.0));
        assert!((c.delta_mm(60.0) + 6.4).abs() < 0.4, "{}", c.delta_mm(60.0));
        assert!(c.delta_mm(5.0).abs() < 0.3);
        // Back from the length to the column.
        let end = 0.6 * r(103.0);
        for h in [10.0, 40.0, 70.0] {
            let length = h + end + c.delta_mm(h);
            assert!((c.h_air_mm(length, end) - h).abs() < 0.05, "{h}");
        }
    }

    #[test]
    fn an_impossible_profile_has_no_table() {
        assert!(ShapeCorrection::new(100.0, |_| 0.0, 0.6).is_none());
        assert!(ShapeCorrection::new(f64::NAN, |_| 30.0, 0.6).is_none());
    }

    #[test]
    fn an_air_column_reads_back_the_column_it_sings_for() {
        let r = |h: f64| 41.5 * (0.72 + 0.28 * h / 103.0);
        let tube = QuarterWave::new(r(103.0));
        let cup = AirColumn::new(tube, 103.0, r);
        let straight = AirColumn::new(tube, 103.0, |_| r(103.0));
        for h in [8.0, 40.0, 60.0, 95.0] {
            let f = cup.f1_hz(h);
            assert!(
                (cup.h_air_mm(f) - h).abs() < 0.05,
                "{h}: {}",
                cup.h_air_mm(f)
            );
            // The quarter-wave reading of the cup's resonance is short.
            assert!(tube.h_air_mm(f) < h + 0.1, "{h}");
            assert!((straight.f1_hz(h) - tube.f1_hz(h)).abs() < 1e-9);
            assert!((straight.h_air_mm(f) - tube.h_air_mm(f)).abs() < 1e-9);
        }
        // The cup's reading is steeper in f1 (its length grows slower).
        let f = cup.f1_hz(60.0);
        assert!(cup.h_air_sigma_mm(f, 5.0) > tube.h_air_sigma_mm(f, 5.0));
    }
}
