//! How well a pour reconstructed its container (paper Sec. V-C).

use pour_proto::v1::ContainerProfile;
use pour_sim::container::Container;

/// The height bands of the report, as fractions of the container's height.
pub const BANDS: [(f64, f64); 4] = [(0.1, 0.3), (0.3, 0.5), (0.5, 0.7), (0.7, 0.9)];

/// Radius error of one reconstruction against the true profile, mm.
#[derive(Debug, Clone, PartialEq)]
pub struct ShapeError {
    /// Mean |r_fit - r_true| from 10 % to 90 % of the height.
    pub mean_mm: f32,
    /// The same per band of [`BANDS`].
    pub bands_mm: [f32; 4],
}

/// The fitted radius at liquid height `h`, mm.
pub fn fitted_radius(profile: &ContainerProfile, h: f64) -> f64 {
    profile
        .fit_coefficients
        .iter()
        .rev()
        .fold(0.0, |acc, c| acc * h + c)
}

/// Mean |fit - truth| on a 1 mm grid over `[from, to)` of the height.
fn mean_error(profile: &ContainerProfile, container: &Container, from: f64, to: f64) -> f32 {
    let height = container.height_mm();
    let (lo, hi) = (from * height, to * height);
    let steps = ((hi - lo).ceil() as usize).max(1);
    let sum: f64 = (0..steps)
        .map(|k| {
            let h = lo + (hi - lo) * (k as f64 + 0.5) / steps as f64;
            (fitted_radius(profile, h) - container.radius_at(h)).abs()
        })
        .sum();
    (sum / steps as f64) as f32
}

/// `None` when the profile has no fit.
pub fn shape_error(profile: &ContainerProfile, container: &Container) -> Option<ShapeError> {
    if profile.fit_coefficients.is_empty() {
        return None;
    }
    Some(ShapeError {
        mean_mm: mean_error(profile, container, 0.1, 0.9),
        bands_mm: BANDS.map(|(a, b)| mean_error(profile, container, a, b)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn profile(coefficients: Vec<f64>) -> ContainerProfile {
        ContainerProfile {
            fit_coefficients: coefficients,
            ..Default::default()
        }
    }

    #[test]
    fn a_cylinder_is_judged_by_the_offset_of_its_fit() {
        let glass = Container::new(
            "cyl",
            "cylinder",
            pour_sim::material::Material::Glass,
            200.0,
            vec![(0.0, 40.0), (100.0, 40.0)],
            None,
        )
        .unwrap();
        let exact = shape_error(&profile(vec![40.0]), &glass).unwrap();
        assert!(exact.mean_mm < 1e-9 && exact.bands_mm.iter().all(|&e| e < 1e-9));
        // r = 38 + 0.04 h: 2 mm narrow at the bottom, right at h = 50.
        let tilted = shape_error(&profile(vec![38.0, 0.04]), &glass).unwrap();
        assert!((tilted.bands_mm[0] - 1.2).abs() < 0.01, "{tilted:?}");
        assert!((tilted.mean_mm - 0.8).abs() < 0.01, "{tilted:?}");
        assert!(shape_error(&profile(vec![]), &glass).is_none());
    }

    #[test]
    fn the_fitted_polynomial_is_evaluated_in_ascending_powers() {
        let p = profile(vec![1.0, 2.0, 3.0]);
        assert_eq!(fitted_radius(&p, 2.0), 1.0 + 4.0 + 12.0);
    }
}
