//! Container profile from pouring (MP-Net Sec. V-C): the liquid's mass rises
//! (F/T: the source bottle lightens) while its height rises (the estimated
//! air column falls), so the cross-section is `dm/dh / rho` and the radius
//! `r(h) = sqrt(dm/dh / (rho pi))`. Local slopes give scatter points (kept
//! with iterative outlier rejection: residuals beyond 3 robust sigmas of a
//! quadratic through them are dropped) for a person to look at. The fit
//! itself comes from the mass curve as a whole: a cubic `m(h)` through every
//! sample (its own outliers dropped likewise), whose slope is a quadratic
//! cross-section, so a millimetre's error of the estimate over a few
//! seconds bends it far less than it bends an 8 mm slope; the quadratic
//! `r(h) = c0 + c1 h + c2 h^2` is fitted to its radius.
//!
//! Heights are liquid heights above the bottom when the container's height
//! is known, otherwise heights above the liquid level at the start of the pour.

use pour_geometry::ContainerShape;

/// Tunables of the reconstruction.
#[derive(Debug, Clone, Copy)]
pub struct ProfileConfig {
    /// Height span of the samples one slope is measured over, mm.
    pub slope_span_mm: f64,
    /// Spacing of the scatter points, mm.
    pub step_mm: f64,
    /// Radii outside this range are not physical for a drinking container.
    pub min_radius_mm: f64,
    pub max_radius_mm: f64,
    /// Fewest surviving points for a fit.
    pub min_points: usize,
    /// Degree of the mass curve m(h) (its slope is the cross-section) and
    /// of the radius polynomial fitted to that cross-section's radius.
    /// Chosen on the validation sweep of the shape containers
    /// (`pour-experiments sweep --containers 1,2,4,5,6,7 --target-share 0.1
    /// --seeds 4`): 3 and 2 gave 0.55 mm, 4 and 3 0.80 mm, 5 and 4 1.21 mm.
    pub mass_degree: usize,
    pub radius_degree: usize,
}

impl Default for ProfileConfig {
    fn default() -> Self {
        Self {
            slope_span_mm: 8.0,
            step_mm: 2.0,
            min_radius_mm: 5.0,
            max_radius_mm: 150.0,
            min_points: 6,
            mass_degree: 3,
            radius_degree: 2,
        }
    }
}

/// A fitted profile.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfileFit {
    /// `r(h) = c[0] + c[1] h + c[2] h^2 + ...`, mm.
    pub coefficients: Vec<f64>,
    /// Scatter points (h, r) kept by the outlier rejection.
    pub points: Vec<(f64, f64)>,
    pub residual_rms_mm: f64,
    pub valid_from_mm: f64,
    pub valid_to_mm: f64,
}

impl ProfileFit {
    pub fn radius_at(&self, h: f64) -> f64 {
        eval(&self.coefficients, h)
    }

    /// Mean |r_fit - r_true| over the valid range, against a known shape.
    pub fn mean_error_against(&self, shape: &ContainerShape) -> f64 {
        let n = 50;
        let span = self.valid_to_mm - self.valid_from_mm;
        (0..=n)
            .map(|i| {
                let h = self.valid_from_mm + span * f64::from(i) / f64::from(n);
                (self.radius_at(h) - shape.radius_at(h)).abs()
            })
            .sum::<f64>()
            / f64::from(n + 1)
    }
}

/// Collects (liquid height, poured mass) during a pour and fits the profile.
#[derive(Debug, Clone)]
pub struct ProfileBuilder {
    cfg: ProfileConfig,
    density_g_ml: f64,
    /// Container height if known: heights become absolute.
    container_height_mm: Option<f64>,
    /// Air column at the first sample (heights are relative to it when the
    /// container is unknown).
    first_air_mm: Option<f64>,
    samples: Vec<(f64, f64)>,
}

impl ProfileBuilder {
    pub fn new(cfg: ProfileConfig, density_g_ml: f64, container_height_mm: Option<f64>) -> Self {
        Self {
            cfg,
            density_g_ml,
            container_height_mm,
            first_air_mm: None,
            samples: Vec::new(),
        }
    }

    pub fn clear(&mut self) {
        self.samples.clear();
        self.first_air_mm = None;
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// One observation while pouring: estimated air column and the liquid
    /// mass that has left the source so far. Non-finite values are ignored.
    pub fn push(&mut self, h_air_mm: f64, poured_g: f64) {
        if !(h_air_mm.is_finite() && poured_g.is_finite()) {
            return;
        }
        let first = *self.first_air_mm.get_or_insert(h_air_mm);
        let h = match self.container_height_mm {
            Some(height) => height - h_air_mm,
            None => first - h_air_mm,
        };
        self.samples.push((h, poured_g));
    }

    /// Scatter points: at every `step`, the least-squares slope dm/dh of the
    /// samples within half a span, turned into a radius.
    pub fn scatter(&self) -> Vec<(f64, f64)> {
        if self.samples.len() < 8 {
            return Vec::new();
        }
        let (lo, hi) = self
            .samples
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| {
                (lo.min(s.0), hi.max(s.0))
            });
        let half = self.cfg.slope_span_mm / 2.0;
        let mut points = Vec::new();
        let mut centre = lo + half;
        while centre <= hi - half {
            let near = self.samples.iter().filter(|s| (s.0 - centre).abs() <= half);
            let (mut n, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for &(x, y) in near {
                n += 1.0;
                sx += x;
                sy += y;
                sxx += x * x;
                sxy += x * y;
            }
            let denom = n * sxx - sx * sx;
            if n >= 4.0 && denom > 1e-9 {
                let slope_g_mm = (n * sxy - sx * sy) / denom;
                // dV/dh in mm^3/mm = pi r^2.
                let area = slope_g_mm / self.density_g_ml * 1000.0;
                if area > 0.0 {
                    let r = (area / std::f64::consts::PI).sqrt();
                    if (self.cfg.min_radius_mm..=self.cfg.max_radius_mm).contains(&r) {
                        points.push((centre, r));
                    }
                }
            }
            centre += self.cfg.step_mm;
        }
        points
    }

    /// The robust quadratic fit, or `None` with too little data.
    pub fn fit(&self) -> Option<ProfileFit> {
        let mut points = self.scatter();
        let mut coefficients = None;
        for _ in 0..4 {
            if points.len() < self.cfg.min_points {
                return None;
            }
            let c = least_squares_quadratic(&points)?;
            let residuals: Vec<f64> = points.iter().map(|p| p.1 - eval(&c, p.0)).collect();
            let sigma = 1.4826 * median(residuals.iter().map(|r| r.abs()).collect());
            coefficients = Some(c);
            let before = points.len();
            let limit = (3.0 * sigma).max(0.5);
            points = points
                .iter()
                .zip(&residuals)
                .filter(|(_, r)| r.abs() <= limit)
                .map(|(p, _)| *p)
                .collect();
            if points.len() == before {
                break;
            }
        }
        let c = least_squares_quadratic(&points).or(coefficients)?;
        let c = self.radius_from_mass_curve(&points).unwrap_or(c);
        let rms = (points
            .iter()
            .map(|p| (p.1 - eval(&c, p.0)).powi(2))
            .sum::<f64>()
            / points.len().max(1) as f64)
            .sqrt();
        let (from, to) = points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                (a.min(p.0), b.max(p.0))
            });
        Some(ProfileFit {
            coefficients: c,
            points,
            residual_rms_mm: rms,
            valid_from_mm: from,
            valid_to_mm: to,
        })
    }
}

impl ProfileBuilder {
    /// The quadratic radius through the slope of the robust cubic mass
    /// curve, over the heights the scatter `points` span.
    fn radius_from_mass_curve(&self, points: &[(f64, f64)]) -> Option<Vec<f64>> {
        let (from, to) = points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                (a.min(p.0), b.max(p.0))
            });
        let mut kept: Vec<(f64, f64)> = self.samples.clone();
        let degree = self.cfg.mass_degree;
        let mut curve = Poly::fit(&kept, degree)?;
        for _ in 0..4 {
            let residuals: Vec<f64> = kept.iter().map(|p| p.1 - curve.at(p.0)).collect();
            let limit =
                (3.0 * 1.4826 * median(residuals.iter().map(|r| r.abs()).collect())).max(0.5);
            let before = kept.len();
            kept = kept
                .iter()
                .zip(&residuals)
                .filter(|(_, r)| r.abs() <= limit)
                .map(|(p, _)| *p)
                .collect();
            curve = Poly::fit(&kept, degree)?;
            if kept.len() == before {
                break;
            }
        }
        let n = 40;
        let radii: Vec<(f64, f64)> = (0..=n)
            .map(|i| from + (to - from) * f64::from(i) / f64::from(n))
            .filter_map(|h| {
                let area = curve.slope(h) / self.density_g_ml * 1000.0;
                let r = (area.max(0.0) / std::f64::consts::PI).sqrt();
                (self.cfg.min_radius_mm..=self.cfg.max_radius_mm)
                    .contains(&r)
                    .then_some((h, r))
            })
            .collect();
        (radii.len() > n as usize / 2)
            .then(|| Poly::fit(&radii, self.cfg.radius_degree).map(|p| p.coefficients()))
            .flatten()
    }
}

/// Highest polynomial degree fitted.
const MAX_DEGREE: usize = 6;

/// `y = k0 + k1 x + ... + kd x^d` in `x = (h - mean) / scale`. Plain arrays
/// over the samples, not nalgebra's generic types, which an unoptimised
/// build (the tests' services) runs a hundred times slower: a pour's
/// thousands of samples, refitted at 2 Hz, held the worker up.
#[derive(Debug, Clone, Copy)]
struct Poly {
    mean: f64,
    scale: f64,
    degree: usize,
    k: [f64; MAX_DEGREE + 1],
}

impl Poly {
    /// Least squares of degree `degree` (at most [`MAX_DEGREE`]), or None
    /// with too few samples or a singular system.
    fn fit(samples: &[(f64, f64)], degree: usize) -> Option<Self> {
        let degree = degree.min(MAX_DEGREE);
        let n = degree + 1;
        if samples.len() < (2 * n).max(3) {
            return None;
        }
        let (mean, scale) = centre_and_scale(samples);
        let mut ata = [[0.0f64; MAX_DEGREE + 1]; MAX_DEGREE + 1];
        let mut atb = [0.0f64; MAX_DEGREE + 1];
        let mut row = [0.0f64; MAX_DEGREE + 1];
        for &(h, y) in samples {
            let x = (h - mean) / scale;
            row[0] = 1.0;
            for i in 1..n {
                row[i] = row[i - 1] * x;
            }
            for i in 0..n {
                for j in 0..n {
                    ata[i][j] += row[i] * row[j];
                }
                atb[i] += row[i] * y;
            }
        }
        for (i, r) in ata.iter_mut().enumerate().take(n) {
            r[i] += 1e-9;
        }
        let k = solve(&mut ata, &mut atb, n)?;
        Some(Self {
            mean,
            scale,
            degree,
            k,
        })
    }

    fn at(&self, h: f64) -> f64 {
        let x = (h - self.mean) / self.scale;
        self.k[..=self.degree]
            .iter()
            .rev()
            .fold(0.0, |acc, k| acc * x + k)
    }

    /// dy/dh.
    fn slope(&self, h: f64) -> f64 {
        let x = (h - self.mean) / self.scale;
        let d = (1..=self.degree)
            .rev()
            .fold(0.0, |acc, i| acc * x + i as f64 * self.k[i]);
        d / self.scale
    }

    /// Coefficients in ascending powers of the unscaled h.
    fn coefficients(&self) -> Vec<f64> {
        // x = (h - m) / s: expand each k_i x^i binomially.
        let (m, s) = (self.mean, self.scale);
        let mut c = vec![0.0; self.degree + 1];
        for i in 0..=self.degree {
            let ki = self.k[i] / s.powi(i as i32);
            let mut binom = 1.0;
            for (j, cj) in c.iter_mut().enumerate().take(i + 1) {
                // C(i, j) h^j (-m)^(i - j)
                *cj += ki * binom * (-m).powi((i - j) as i32);
                binom = binom * (i - j) as f64 / (j + 1) as f64;
            }
        }
        c
    }
}

/// Gaussian elimination with partial pivoting of the first `n` rows.
fn solve(
    a: &mut [[f64; MAX_DEGREE + 1]; MAX_DEGREE + 1],
    b: &mut [f64; MAX_DEGREE + 1],
    n: usize,
) -> Option<[f64; MAX_DEGREE + 1]> {
    for col in 0..n {
        let pivot = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-300 || !a[pivot][col].is_finite() {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        let (top, below) = a.split_at_mut(col + 1);
        let pivot_row = &top[col];
        for (offset, row) in below.iter_mut().take(n - col - 1).enumerate() {
            let f = row[col] / pivot_row[col];
            for (x, p) in row[col..n].iter_mut().zip(&pivot_row[col..n]) {
                *x -= f * p;
            }
            b[col + 1 + offset] -= f * b[col];
        }
    }
    let mut x = [0.0; MAX_DEGREE + 1];
    for row in (0..n).rev() {
        let tail: f64 = (row + 1..n).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - tail) / a[row][row];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// A polynomial in ascending powers of h at h.
fn eval(c: &[f64], h: f64) -> f64 {
    c.iter().rev().fold(0.0, |acc, c| acc * h + c)
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The mean of the points' heights and their largest distance from it: a
/// polynomial in `(h - mean) / scale` keeps its normal equations well
/// conditioned.
fn centre_and_scale(points: &[(f64, f64)]) -> (f64, f64) {
    let mean = points.iter().map(|p| p.0).sum::<f64>() / points.len().max(1) as f64;
    let scale = points
        .iter()
        .map(|p| (p.0 - mean).abs())
        .fold(1e-6, f64::max);
    (mean, scale)
}

/// The least-squares quadratic `r = c0 + c1 h + c2 h^2` through the points.
fn least_squares_quadratic(points: &[(f64, f64)]) -> Option<Vec<f64>> {
    Poly::fit(points, 2).map(|p| p.coefficients())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pour into a frustum (r = 30 + 0.1 h) with noisy mass and height.
    fn frustum_pour(noise_g: f64, outliers: bool) -> ProfileBuilder {
        let mut b = ProfileBuilder::new(ProfileConfig::default(), 1.0, Some(100.0));
        let mut rng = lcg(3);
        for i in 0..2000 {
            let h = 5.0 + 80.0 * f64::from(i) / 2000.0;
            // V(h) = integral of pi (30 + 0.1 h)^2 dh, ml.
            let v = std::f64::consts::PI * ((30.0 + 0.1 * h).powi(3) - 27_000.0) / 0.3 / 1000.0;
            let mut m = v + noise_g * (rng() - 0.5);
            if outliers && i % 97 == 0 {
                m += 40.0;
            }
            b.push(100.0 - h, m);
        }
        b
    }

    fn lcg(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed;
        move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn a_frustum_is_recovered_within_a_millimetre() {
        let fit = frustum_pour(0.5, false).fit().unwrap();
        for h in [20.0, 40.0, 70.0] {
            let r = fit.radius_at(h);
            assert!((r - (30.0 + 0.1 * h)).abs() < 1.0, "r({h}) = {r}");
        }
        assert!(fit.valid_from_mm < 15.0 && fit.valid_to_mm > 75.0);
    }

    #[test]
    fn mass_spikes_are_rejected() {
        let fit = frustum_pour(0.5, true).fit().unwrap();
        for h in [20.0, 40.0, 70.0] {
            let r = fit.radius_at(h);
            assert!((r - (30.0 + 0.1 * h)).abs() < 1.5, "r({h}) = {r}");
        }
    }

    #[test]
    fn a_height_estimate_that_wanders_by_a_millimetre_bends_the_profile_little() {
        // The frustum again, the estimate off by 1.5 mm in a slow wave (a
        // few seconds of a pour): local slopes bend with it, the mass
        // curve hardly does.
        let mut b = ProfileBuilder::new(ProfileConfig::default(), 1.0, Some(100.0));
        for i in 0..2000 {
            let h = 5.0 + 80.0 * f64::from(i) / 2000.0;
            let v = std::f64::consts::PI * ((30.0 + 0.1 * h).powi(3) - 27_000.0) / 0.3 / 1000.0;
            let wander = 1.5 * (h / 2.4).sin();
            b.push(100.0 - (h + wander), v);
        }
        let truth = |h: f64| 30.0 + 0.1 * h;
        let mean_error = |r: &dyn Fn(f64) -> f64| {
            (15..=75)
                .map(|h| (r(f64::from(h)) - truth(f64::from(h))).abs())
                .sum::<f64>()
                / 61.0
        };
        let fit = b.fit().unwrap();
        let by_curve = mean_error(&|h| fit.radius_at(h));
        let slopes = least_squares_quadratic(&b.scatter()).unwrap();
        let by_slopes = mean_error(&|h| eval(&slopes, h));
        assert!(
            by_curve < 0.5 && by_curve < by_slopes / 2.0,
            "{by_curve} against {by_slopes}"
        );
    }

    #[test]
    fn a_polynomial_comes_back_in_powers_of_the_unscaled_height() {
        let truth = [3.0, -0.5, 0.02, 1e-4, -2e-6];
        let points: Vec<(f64, f64)> = (0..60)
            .map(|i| {
                let h = 40.0 + 2.0 * f64::from(i);
                (h, eval(&truth, h))
            })
            .collect();
        let fit = Poly::fit(&points, 4).unwrap();
        for (h, y) in &points {
            assert!((fit.at(*h) - y).abs() < 1e-6, "{h}");
            assert!((eval(&fit.coefficients(), *h) - y).abs() < 1e-6, "{h}");
            let slope = -0.5 + 0.04 * h + 3e-4 * h * h - 8e-6 * h * h * h;
            assert!((fit.slope(*h) - slope).abs() < 1e-6, "{h}");
        }
        assert!(Poly::fit(&points[..9], 4).is_none(), "too few samples");
    }

    #[test]
    fn too_little_data_gives_no_fit() {
        let mut b = ProfileBuilder::new(ProfileConfig::default(), 1.0, None);
        assert!(b.fit().is_none());
        for i in 0..5 {
            b.push(100.0 - f64::from(i), f64::from(i) * 3.0);
        }
        b.push(f64::NAN, 1.0);
        assert!(b.fit().is_none());
        assert_eq!(b.len(), 5);
    }
}
