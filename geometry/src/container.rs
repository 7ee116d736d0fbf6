//! A validated, named target container: its shape, wall material and mass,
//! and its wire description.

use pour_proto::v1::{ContainerSpec, ProfilePoint};

use crate::material::{Material, UnknownMaterial};
use crate::shape::{self, ContainerShape};

/// What is wrong with a container definition.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ContainerError {
    #[error("container {id:?}: a profile needs at least 2 points, got {got}")]
    TooFewPoints { id: String, got: usize },
    #[error("container {id:?}: the first profile point must be at height 0 mm, got {got} mm")]
    NotFromBottom { id: String, got: f64 },
    #[error(
        "container {id:?}: profile heights must strictly increase, point {index} is at {height} mm after {previous} mm"
    )]
    NonMonotone {
        id: String,
        index: usize,
        height: f64,
        previous: f64,
    },
    #[error("container {id:?}: radius at point {index} is {radius} mm; radii must be positive")]
    NonPositiveRadius {
        id: String,
        index: usize,
        radius: f64,
    },
    #[error("container {id:?}: value {what} is not finite")]
    NotFinite { id: String, what: &'static str },
    #[error(
        "container {id:?}: beyond any real container (at most {} points, {} mm tall, radii up to {} mm)",
        shape::MAX_POINTS,
        shape::MAX_HEIGHT_MM,
        shape::MAX_RADIUS_MM
    )]
    TooLarge { id: String },
    #[error(
        "container {id:?}: declared volume {declared} ml differs from the profile's {computed:.1} ml by more than 2 %"
    )]
    VolumeMismatch {
        id: String,
        declared: f64,
        computed: f64,
    },
    #[error("container {id:?}: mass must be positive, got {mass_g} g")]
    BadMass { id: String, mass_g: f64 },
    #[error(transparent)]
    UnknownMaterial(#[from] UnknownMaterial),
    #[error("unknown built-in container {0:?}; known: 1-9 (or c1-c9)")]
    UnknownBuiltIn(String),
    /// A container file that could not be read or parsed (its readers
    /// live outside this crate).
    #[error("reading container file {path}: {message}")]
    File { path: String, message: String },
}

/// A validated container: a profile whose heights strictly increase from 0
/// and whose radii are all positive.
#[derive(Debug, Clone)]
pub struct Container {
    pub id: String,
    pub name: String,
    pub material: Material,
    /// Empty mass, g.
    pub mass_g: f64,
    /// Bottom thickness below the inner bottom, mm (raises the liquid above the scale).
    pub bottom_mm: f64,
    shape: ContainerShape,
}

impl Container {
    /// Validates a profile; `declared_volume_ml` (when given) must match within 2 %.
    pub fn new(
        id: &str,
        name: &str,
        material: Material,
        mass_g: f64,
        profile: Vec<(f64, f64)>,
        declared_volume_ml: Option<f64>,
    ) -> Result<Self, ContainerError> {
        validate(id, &profile, mass_g)?;
        let height = profile.last().map_or(0.0, |p| p.0);
        let c = Container {
            id: id.to_owned(),
            name: name.to_owned(),
            material,
            mass_g,
            bottom_mm: 6.0,
            shape: ContainerShape::from_points(id, height, profile).with_mass(mass_g),
        };
        if let Some(declared) = declared_volume_ml {
            let computed = c.volume_ml();
            if !declared.is_finite() || ((computed - declared) / declared).abs() > 0.02 {
                return Err(ContainerError::VolumeMismatch {
                    id: id.to_owned(),
                    declared,
                    computed,
                });
            }
        }
        Ok(c)
    }

    /// The container's shape, for volume and height conversions.
    pub fn shape(&self) -> &ContainerShape {
        &self.shape
    }

    /// Inner height (bottom to rim), mm.
    pub fn height_mm(&self) -> f64 {
        self.shape.height_mm
    }

    /// Radius at the rim, mm (sets the open-end correction).
    pub fn rim_radius_mm(&self) -> f64 {
        self.shape.rim_radius_mm()
    }

    pub fn profile(&self) -> &[(f64, f64)] {
        self.shape.points()
    }

    /// Inner radius at height `h` (clamped to the container), mm.
    pub fn radius_at(&self, h: f64) -> f64 {
        self.shape.radius_at(h)
    }

    /// Volume up to the rim, ml.
    pub fn volume_ml(&self) -> f64 {
        self.shape.volume_ml()
    }

    /// Volume of liquid filled to height `h`, ml.
    pub fn volume_at(&self, h: f64) -> f64 {
        self.shape.volume_at(h)
    }

    /// Liquid height for a volume (clamped to the container), mm.
    pub fn height_at_volume(&self, v_ml: f64) -> f64 {
        self.shape.height_at_volume(v_ml)
    }

    /// Air column (liquid surface to rim) for a volume, mm.
    pub fn air_column_at_volume(&self, v_ml: f64) -> f64 {
        self.shape.air_column_at_volume(v_ml)
    }

    /// The wire description of this container.
    pub fn to_spec(&self) -> ContainerSpec {
        ContainerSpec {
            id: self.id.clone(),
            name: self.name.clone(),
            material: self.material.to_proto() as i32,
            height_mm: self.height_mm() as f32,
            volume_ml: self.volume_ml() as f32,
            profile: self
                .profile()
                .iter()
                .map(|&(h, r)| ProfilePoint {
                    height_mm: h as f32,
                    radius_mm: r as f32,
                })
                .collect(),
            mass_g: self.mass_g as f32,
        }
    }
}

/// The checks of [`Container::new`] on the profile and the mass.
fn validate(id: &str, profile: &[(f64, f64)], mass_g: f64) -> Result<(), ContainerError> {
    let id_s = || id.to_owned();
    if profile.len() < 2 {
        return Err(ContainerError::TooFewPoints {
            id: id_s(),
            got: profile.len(),
        });
    }
    if profile
        .iter()
        .any(|(h, r)| !h.is_finite() || !r.is_finite())
    {
        return Err(ContainerError::NotFinite {
            id: id_s(),
            what: "profile point",
        });
    }
    let too_large = profile.len() > shape::MAX_POINTS
        || profile.iter().any(|&(h, r)| {
            h > f64::from(shape::MAX_HEIGHT_MM) || r > f64::from(shape::MAX_RADIUS_MM)
        });
    if too_large {
        return Err(ContainerError::TooLarge { id: id_s() });
    }
    if profile[0].0 != 0.0 {
        return Err(ContainerError::NotFromBottom {
            id: id_s(),
            got: profile[0].0,
        });
    }
    for (index, w) in profile.windows(2).enumerate() {
        if w[1].0 <= w[0].0 {
            return Err(ContainerError::NonMonotone {
                id: id_s(),
                index: index + 1,
                height: w[1].0,
                previous: w[0].0,
            });
        }
    }
    if let Some((index, &(_, radius))) = profile.iter().enumerate().find(|(_, p)| p.1 <= 0.0) {
        return Err(ContainerError::NonPositiveRadius {
            id: id_s(),
            index,
            radius,
        });
    }
    if !(mass_g.is_finite() && mass_g > 0.0) {
        return Err(ContainerError::BadMass { id: id_s(), mass_g });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::Material;

    #[test]
    fn cylinder_volume_and_inverse_are_consistent() {
        let c = Container::new(
            "cyl",
            "cyl",
            Material::Steel,
            100.0,
            vec![(0.0, 40.0), (100.0, 40.0)],
            None,
        )
        .unwrap();
        let expect = std::f64::consts::PI * 40.0 * 40.0 * 100.0 / 1000.0;
        assert!((c.volume_ml() - expect).abs() < 1e-6);
        for h in [0.0, 3.3, 50.0, 99.9, 100.0] {
            assert!((c.height_at_volume(c.volume_at(h)) - h).abs() < 1e-6, "{h}");
        }
        assert_eq!(c.air_column_at_volume(0.0), 100.0);
        assert!((c.height_at_volume(expect / 2.0) - 50.0).abs() < 1e-6);
    }

    #[test]
    fn invalid_definitions_name_the_problem() {
        let mk = |p: Vec<(f64, f64)>, v| Container::new("x", "x", Material::Glass, 100.0, p, v);
        let e = mk(vec![(0.0, 30.0), (50.0, 31.0), (40.0, 32.0)], None).unwrap_err();
        assert!(
            matches!(e, ContainerError::NonMonotone { index: 2, .. }),
            "{e}"
        );
        assert!(e.to_string().contains("strictly increase"));
        let e = mk(vec![(0.0, 30.0), (50.0, -1.0)], None).unwrap_err();
        assert!(
            matches!(e, ContainerError::NonPositiveRadius { index: 1, .. }),
            "{e}"
        );
        let e = mk(vec![(0.0, 30.0), (100.0, 30.0)], Some(400.0)).unwrap_err();
        assert!(e.to_string().contains("differs from the profile"), "{e}");
        let e = mk(vec![(5.0, 30.0), (100.0, 30.0)], None).unwrap_err();
        assert!(matches!(e, ContainerError::NotFromBottom { .. }));
        let e = mk(vec![(0.0, f64::NAN), (100.0, 30.0)], None).unwrap_err();
        assert!(matches!(e, ContainerError::NotFinite { .. }));
        let e = mk(vec![(0.0, 30.0), (1e9, 30.0)], None).unwrap_err();
        assert!(matches!(e, ContainerError::TooLarge { .. }), "{e}");
        let e = mk(vec![(0.0, 1e6), (100.0, 30.0)], None).unwrap_err();
        assert!(matches!(e, ContainerError::TooLarge { .. }), "{e}");
        assert!(Container::builtin(0).is_err() && Container::builtin(10).is_err());
        assert!(Container::builtin_by_name("c10").is_err());
        assert_eq!(Container::builtin_by_name("c4").unwrap().id, "c4");
    }
}
