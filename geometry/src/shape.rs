//! A container's shape: radius against height from the inner bottom, the
//! volume below a liquid height, and the conversions between air column,
//! liquid height and volume that targets in ml and published volumes need.
//!
//! The profile is piecewise linear, so each segment is a cone frustum and
//! both directions are exact: volume from height by the frustum formula,
//! height from volume by the frustum's closed-form inverse (no tables, no
//! iteration).

use std::f64::consts::PI;

use pour_proto::v1::ContainerSpec;

/// The tallest container a spec may describe, mm: a metre, beyond what a
/// pouring arm fills. The resonance's table of a column costs the square
/// of its height (a 1 m column some 0.1 s once; a spec of 10^9 mm from a
/// hostile peer would have held a worker for ever).
pub const MAX_HEIGHT_MM: f32 = 1000.0;
/// The widest, as a radius, mm.
pub const MAX_RADIUS_MM: f32 = 500.0;
/// The most profile points a spec may have.
pub const MAX_POINTS: usize = 1024;

/// Why a container spec cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShapeError {
    #[error("container height {0} mm is not a positive finite number up to {MAX_HEIGHT_MM}")]
    Height(f32),
    #[error("container profile needs 2 to {MAX_POINTS} points, got {0}")]
    PointCount(usize),
    #[error(
        "profile point {0} is not finite, has a radius outside 0-{MAX_RADIUS_MM} mm or goes down in height"
    )]
    BadPoint(usize),
}

/// A solid of revolution: radius (mm) at heights (mm) from the inner bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct ContainerShape {
    pub id: String,
    pub height_mm: f64,
    /// (height, radius), non-decreasing height, first at 0, last at `height_mm`.
    points: Vec<(f64, f64)>,
    /// Volume (ml) below each point.
    cumulative_ml: Vec<f64>,
    /// The empty container's mass, g, when known: a scale under it then
    /// tells the liquid it holds, not only what it gained.
    pub mass_g: Option<f64>,
}

/// Volume of a frustum `dh` mm tall between radii `r0` and `r1` mm, ml.
fn frustum_ml(dh: f64, r0: f64, r1: f64) -> f64 {
    PI * dh * (r0 * r0 + r0 * r1 + r1 * r1) / 3.0 / 1000.0
}

impl ContainerShape {
    /// A shape from a wire spec, as a cell describes it: points outside the
    /// height are clamped to it, and a profile that starts above the bottom
    /// or ends below the rim is extended straight down or up.
    pub fn from_spec(spec: &ContainerSpec) -> Result<Self, ShapeError> {
        let height = f64::from(spec.height_mm);
        if !(height.is_finite() && height > 0.0 && height <= f64::from(MAX_HEIGHT_MM)) {
            return Err(ShapeError::Height(spec.height_mm));
        }
        if !(2..=MAX_POINTS).contains(&spec.profile.len()) {
            return Err(ShapeError::PointCount(spec.profile.len()));
        }
        let mut points = Vec::with_capacity(spec.profile.len() + 2);
        for (i, p) in spec.profile.iter().enumerate() {
            let (h, r) = (f64::from(p.height_mm), f64::from(p.radius_mm));
            let previous = points
                .last()
                .map_or(f64::NEG_INFINITY, |q: &(f64, f64)| q.0);
            let radius_ok = r.is_finite() && (0.0..=f64::from(MAX_RADIUS_MM)).contains(&r);
            if !(h.is_finite() && radius_ok && h >= previous) {
                return Err(ShapeError::BadPoint(i));
            }
            points.push((h.clamp(0.0, height), r));
        }
        if points[0].0 > 0.0 {
            points.insert(0, (0.0, points[0].1));
        }
        if let Some(&(h, r)) = points.last()
            && h < height
        {
            points.push((height, r));
        }
        let mass = f64::from(spec.mass_g);
        Ok(Self::from_points(&spec.id, height, points).with_mass(mass))
    }

    /// A shape from points already known good: at least two, the first at
    /// height 0, heights non-decreasing up to `height_mm`, radii >= 0.
    pub(crate) fn from_points(id: &str, height_mm: f64, points: Vec<(f64, f64)>) -> Self {
        let mut cumulative_ml = Vec::with_capacity(points.len());
        cumulative_ml.push(0.0);
        let mut total = 0.0;
        for w in points.windows(2) {
            let ((h0, r0), (h1, r1)) = (w[0], w[1]);
            total += frustum_ml(h1 - h0, r0, r1);
            cumulative_ml.push(total);
        }
        Self {
            id: id.to_owned(),
            height_mm,
            points,
            cumulative_ml,
            mass_g: None,
        }
    }

    /// The same shape with its empty mass (ignored unless positive and finite).
    pub fn with_mass(mut self, mass_g: f64) -> Self {
        self.mass_g = (mass_g.is_finite() && mass_g > 0.0).then_some(mass_g);
        self
    }

    /// Index `i` of the segment `points[i - 1]..points[i]` holding height `h`.
    fn segment_at(&self, h: f64) -> usize {
        self.points
            .partition_point(|p| p.0 <= h)
            .clamp(1, self.points.len() - 1)
    }

    /// Inner radius at liquid height `h` (clamped to the container).
    pub fn radius_at(&self, h: f64) -> f64 {
        let h = h.clamp(0.0, self.height_mm);
        let i = self.segment_at(h);
        let ((h0, r0), (h1, r1)) = (self.points[i - 1], self.points[i]);
        if h1 <= h0 {
            return r1;
        }
        r0 + (r1 - r0) * (h - h0) / (h1 - h0)
    }

    /// Radius at the rim, mm (sets the open-end correction).
    pub fn rim_radius_mm(&self) -> f64 {
        self.points.last().map_or(0.0, |p| p.1)
    }

    /// Brim-full volume, ml.
    pub fn volume_ml(&self) -> f64 {
        self.cumulative_ml.last().copied().unwrap_or(0.0)
    }

    /// Volume (ml) below liquid height `h` mm.
    pub fn volume_at(&self, h: f64) -> f64 {
        let h = h.clamp(0.0, self.height_mm);
        let i = self.segment_at(h);
        let (h0, r0) = self.points[i - 1];
        self.cumulative_ml[i - 1] + frustum_ml(h - h0, r0, self.radius_at(h))
    }

    /// Liquid height (mm) holding `v` ml (clamped to the container): the
    /// exact inverse of [`Self::volume_at`].
    pub fn height_at_volume(&self, v: f64) -> f64 {
        if v.is_nan() || v <= 0.0 {
            return 0.0;
        }
        let v = v.min(self.volume_ml());
        // The segment whose volume reaches v; segments holding nothing
        // (steps, a zero radius) are passed over.
        let i = self
            .cumulative_ml
            .partition_point(|&c| c < v)
            .clamp(1, self.points.len() - 1);
        let ((h0, r0), (h1, r1)) = (self.points[i - 1], self.points[i]);
        if h1 <= h0 {
            return h0;
        }
        // Within the segment r(x) = r0 + s x and the volume is
        // pi/1000 * integral of r^2 = (r^3 - r0^3) / 3s; solved for r, then
        // x = 3 w / (r^2 + r r0 + r0^2), which has no cancellation as s -> 0.
        let w = (v - self.cumulative_ml[i - 1]) * 1000.0 / PI;
        let s = (r1 - r0) / (h1 - h0);
        let r = (r0 * r0 * r0 + 3.0 * s * w).max(0.0).cbrt();
        let x = 3.0 * w / (r * r + r * r0 + r0 * r0);
        (h0 + x).clamp(h0, h1)
    }

    /// Liquid height for an air column of `h_air` mm.
    pub fn liquid_height(&self, h_air: f64) -> f64 {
        (self.height_mm - h_air).clamp(0.0, self.height_mm)
    }

    /// Air column (mm) left when the container holds `v` ml.
    pub fn air_column_at_volume(&self, v: f64) -> f64 {
        self.height_mm - self.height_at_volume(v)
    }

    /// The profile points (height, radius).
    pub fn points(&self) -> &[(f64, f64)] {
        &self.points
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pour_proto::v1::ProfilePoint;

    fn cylinder(r: f32, h: f32) -> ContainerSpec {
        ContainerSpec {
            id: "cyl".into(),
            height_mm: h,
            profile: vec![
                ProfilePoint {
                    height_mm: 0.0,
                    radius_mm: r,
                },
                ProfilePoint {
                    height_mm: h,
                    radius_mm: r,
                },
            ],
            ..ContainerSpec::default()
        }
    }

    #[test]
    fn a_cylinder_has_pi_r2_h() {
        let s = ContainerShape::from_spec(&cylinder(40.0, 100.0)).unwrap();
        let v = std::f64::consts::PI * 40.0 * 40.0 * 100.0 / 1000.0;
        assert!((s.volume_ml() - v).abs() < 1e-9);
        assert!((s.volume_at(50.0) - v / 2.0).abs() < 1e-9);
        assert!((s.height_at_volume(v / 4.0) - 25.0).abs() < 1e-6);
        assert!((s.air_column_at_volume(v / 4.0) - 75.0).abs() < 1e-6);
    }

    #[test]
    fn a_cone_frustum_integrates_exactly() {
        let mut spec = cylinder(30.0, 90.0);
        spec.profile[1].radius_mm = 45.0;
        let s = ContainerShape::from_spec(&spec).unwrap();
        assert!((s.radius_at(45.0) - 37.5).abs() < 1e-9);
        let v = std::f64::consts::PI * 90.0 * (900.0 + 1350.0 + 2025.0) / 3.0 / 1000.0;
        assert!((s.volume_ml() - v).abs() < 1e-9);
    }

    #[test]
    fn height_at_volume_inverts_volume_at_on_tapers_and_steps() {
        let points = vec![
            (0.0, 0.0),
            (20.0, 25.0),
            (20.0, 30.0),
            (70.0, 30.0),
            (90.0, 42.0),
        ];
        let s = ContainerShape::from_points("steps", 90.0, points);
        for k in 0..=180 {
            let h = f64::from(k) * 0.5;
            let back = s.height_at_volume(s.volume_at(h));
            assert!((back - h).abs() < 1e-9, "{h} -> {back}");
        }
        assert_eq!(s.height_at_volume(0.0), 0.0);
        assert_eq!(s.height_at_volume(1e9), 90.0);
    }

    #[test]
    fn bad_specs_are_refused() {
        let mut spec = cylinder(30.0, 90.0);
        spec.height_mm = f32::NAN;
        assert!(matches!(
            ContainerShape::from_spec(&spec),
            Err(ShapeError::Height(_))
        ));
        let mut spec = cylinder(30.0, 90.0);
        spec.profile.truncate(1);
        assert_eq!(
            ContainerShape::from_spec(&spec),
            Err(ShapeError::PointCount(1))
        );
        let mut spec = cylinder(30.0, 90.0);
        spec.profile[1].height_mm = -5.0;
        assert_eq!(
            ContainerShape::from_spec(&spec),
            Err(ShapeError::BadPoint(1))
        );
    }

    /// A peer's spec must not cost a worker more than a real container:
    /// the resonance's column table grows with the square of the height.
    #[test]
    fn specs_beyond_any_real_container_are_refused() {
        assert!(ContainerShape::from_spec(&cylinder(30.0, MAX_HEIGHT_MM)).is_ok());
        let tall = cylinder(30.0, 1e9);
        assert_eq!(
            ContainerShape::from_spec(&tall),
            Err(ShapeError::Height(1e9))
        );
        let wide = cylinder(1e6, 90.0);
        assert_eq!(
            ContainerShape::from_spec(&wide),
            Err(ShapeError::BadPoint(0))
        );
        let mut many = cylinder(30.0, 90.0);
        many.profile = (0..=MAX_POINTS)
            .map(|i| ProfilePoint {
                height_mm: 90.0 * i as f32 / MAX_POINTS as f32,
                radius_mm: 30.0,
            })
            .collect();
        assert_eq!(
            ContainerShape::from_spec(&many),
            Err(ShapeError::PointCount(MAX_POINTS + 1))
        );
    }
}
