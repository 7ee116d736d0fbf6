//! Axisymmetric target containers: inner profile r(h), volume tables, and the
//! nine containers of the MP-Net robot experiments.
//!
//! The paper gives only material, height and volume. Each built-in shape is a
//! documented normalised profile `g(u)`, u = h / H, scaled so that the volume
//! of the piecewise-linear profile equals the table value exactly (see
//! `docs/sim.md`).

use crate::material::Material;

/// Volume table resolution, mm.
const TABLE_STEP_MM: f64 = 0.25;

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
        "container {id:?}: declared volume {declared} ml differs from the profile's {computed:.1} ml by more than 2 %"
    )]
    VolumeMismatch {
        id: String,
        declared: f64,
        computed: f64,
    },
    #[error("container {id:?}: mass must be positive, got {mass_g} g")]
    BadMass { id: String, mass_g: f64 },
    #[error("unknown material {0:?}; known: glass, ceramic, steel, plastic, enamel")]
    UnknownMaterial(String),
    #[error("unknown built-in container {0:?}; known: 1-9 (or c1-c9)")]
    UnknownBuiltIn(String),
    #[error("reading container file {path}: {message}")]
    File { path: String, message: String },
}

/// A validated container with precomputed volume tables.
#[derive(Debug, Clone)]
pub struct Container {
    pub id: String,
    pub name: String,
    pub material: Material,
    /// Empty mass, g.
    pub mass_g: f64,
    /// Bottom thickness below the inner bottom, mm (raises the liquid above the scale).
    pub bottom_mm: f64,
    /// (height mm, radius mm), heights strictly increasing from 0.
    profile: Vec<(f64, f64)>,
    /// Cumulative volume in ml at heights k * TABLE_STEP_MM.
    volume_table: Vec<f64>,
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
        let mut c = Container {
            id: id.to_owned(),
            name: name.to_owned(),
            material,
            mass_g,
            bottom_mm: 6.0,
            profile,
            volume_table: Vec::new(),
        };
        c.volume_table = c.build_volume_table();
        if let Some(declared) = declared_volume_ml {
            let computed = c.volume_ml();
            if !declared.is_finite() || ((computed - declared) / declared).abs() > 0.02 {
                return Err(ContainerError::VolumeMismatch {
                    id: id_s(),
                    declared,
                    computed,
                });
            }
        }
        Ok(c)
    }

    /// Inner height (bottom to rim), mm.
    pub fn height_mm(&self) -> f64 {
        self.profile.last().map_or(0.0, |p| p.0)
    }

    /// Radius at the rim, mm (sets the open-end correction).
    pub fn rim_radius_mm(&self) -> f64 {
        self.profile.last().map_or(0.0, |p| p.1)
    }

    pub fn profile(&self) -> &[(f64, f64)] {
        &self.profile
    }

    /// Inner radius at height `h` (clamped to the container), mm.
    pub fn radius_at(&self, h: f64) -> f64 {
        let h = h.clamp(0.0, self.height_mm());
        let i = self
            .profile
            .partition_point(|p| p.0 <= h)
            .clamp(1, self.profile.len() - 1);
        let (h0, r0) = self.profile[i - 1];
        let (h1, r1) = self.profile[i];
        r0 + (r1 - r0) * (h - h0) / (h1 - h0)
    }

    fn build_volume_table(&self) -> Vec<f64> {
        let n = (self.height_mm() / TABLE_STEP_MM).ceil() as usize;
        let mut table = Vec::with_capacity(n + 1);
        let mut v = 0.0;
        table.push(0.0);
        for k in 0..n {
            let h0 = k as f64 * TABLE_STEP_MM;
            let h1 = ((k + 1) as f64 * TABLE_STEP_MM).min(self.height_mm());
            let (r0, r1) = (self.radius_at(h0), self.radius_at(h1));
            // Frustum slice, mm^3 -> ml.
            v += std::f64::consts::PI * (h1 - h0) * (r0 * r0 + r0 * r1 + r1 * r1) / 3.0 / 1000.0;
            table.push(v);
        }
        table
    }

    /// Volume up to the rim, ml.
    pub fn volume_ml(&self) -> f64 {
        self.volume_table.last().copied().unwrap_or(0.0)
    }

    /// Volume of liquid filled to height `h`, ml.
    pub fn volume_at(&self, h: f64) -> f64 {
        let x = (h.clamp(0.0, self.height_mm())) / TABLE_STEP_MM;
        let k = (x.floor() as usize).min(self.volume_table.len() - 1);
        let next = self
            .volume_table
            .get(k + 1)
            .copied()
            .unwrap_or(self.volume_table[k]);
        self.volume_table[k] + (next - self.volume_table[k]) * (x - k as f64)
    }

    /// Liquid height for a volume (clamped to the container), mm.
    pub fn height_at_volume(&self, v_ml: f64) -> f64 {
        let v = v_ml.clamp(0.0, self.volume_ml());
        let k = self
            .volume_table
            .partition_point(|&t| t <= v)
            .clamp(1, self.volume_table.len() - 1);
        let (v0, v1) = (self.volume_table[k - 1], self.volume_table[k]);
        let frac = if v1 > v0 { (v - v0) / (v1 - v0) } else { 0.0 };
        (((k - 1) as f64 + frac) * TABLE_STEP_MM).min(self.height_mm())
    }

    /// Air column (liquid surface to rim) for a volume, mm.
    pub fn air_column_at_volume(&self, v_ml: f64) -> f64 {
        self.height_mm() - self.height_at_volume(v_ml)
    }

    /// Container `n` (1-9) of the MP-Net table.
    pub fn builtin(n: usize) -> Result<Self, ContainerError> {
        let b = BUILTINS
            .get(n.wrapping_sub(1))
            .ok_or_else(|| ContainerError::UnknownBuiltIn(n.to_string()))?;
        let unit: Vec<(f64, f64)> = (0..=PROFILE_POINTS)
            .map(|i| {
                let u = i as f64 / PROFILE_POINTS as f64;
                (u * b.height_mm, (b.shape)(u))
            })
            .collect();
        // Scale the radii so the piecewise-linear volume is the table's exactly.
        let unit_c = Container::new("unit", "unit", b.material, b.mass_g, unit.clone(), None)?;
        let k = (b.volume_ml / unit_c.volume_ml()).sqrt();
        let profile = unit.into_iter().map(|(h, r)| (h, r * k)).collect();
        let id = format!("c{n}");
        let mut c = Container::new(
            &id,
            b.name,
            b.material,
            b.mass_g,
            profile,
            Some(b.volume_ml),
        )?;
        c.bottom_mm = b.bottom_mm;
        Ok(c)
    }

    /// A built-in by name: "3" or "c3".
    pub fn builtin_by_name(name: &str) -> Result<Self, ContainerError> {
        let digits = name.strip_prefix('c').unwrap_or(name);
        digits
            .parse::<usize>()
            .ok()
            .filter(|n| (1..=BUILTINS.len()).contains(n))
            .ok_or_else(|| ContainerError::UnknownBuiltIn(name.to_owned()))
            .and_then(Container::builtin)
    }

    /// All nine built-ins.
    pub fn all_builtins() -> Vec<Container> {
        (1..=BUILTINS.len())
            .filter_map(|n| Container::builtin(n).ok())
            .collect()
    }
}

const PROFILE_POINTS: usize = 32;

struct BuiltIn {
    name: &'static str,
    material: Material,
    height_mm: f64,
    volume_ml: f64,
    mass_g: f64,
    bottom_mm: f64,
    /// Normalised radius against u = h / H; scaled to the volume afterwards.
    shape: fn(f64) -> f64,
}

/// The nine containers of the MP-Net robot experiments (Table in mpnet.md).
const BUILTINS: [BuiltIn; 9] = [
    BuiltIn {
        name: "1 glass tumbler",
        material: Material::Glass,
        height_mm: 127.0,
        volume_ml: 460.0,
        mass_g: 260.0,
        bottom_mm: 10.0,
        shape: |u| 0.9 + 0.1 * u, // slightly flared tumbler
    },
    BuiltIn {
        name: "2 ceramic mug",
        material: Material::Ceramic,
        height_mm: 99.0,
        volume_ml: 428.0,
        mass_g: 340.0,
        bottom_mm: 8.0,
        shape: |u| 1.0 - 0.12 * (1.0 - (u / 0.15).min(1.0)).powi(2), // mug, rounded foot
    },
    BuiltIn {
        name: "3 steel cup",
        material: Material::Steel,
        height_mm: 150.0,
        volume_ml: 766.0,
        mass_g: 180.0,
        bottom_mm: 2.0,
        shape: |_| 1.0, // straight cylinder
    },
    BuiltIn {
        name: "4 ceramic cup",
        material: Material::Ceramic,
        height_mm: 97.0,
        volume_ml: 310.0,
        mass_g: 250.0,
        bottom_mm: 7.0,
        shape: |u| 0.8 + 0.2 * u, // tapered cup
    },
    BuiltIn {
        name: "5 ceramic bowl-cup",
        material: Material::Ceramic,
        height_mm: 94.0,
        volume_ml: 298.0,
        mass_g: 230.0,
        bottom_mm: 7.0,
        shape: |u| 0.7 + 0.3 * u.sqrt(), // curved wall
    },
    BuiltIn {
        name: "6 plastic cup",
        material: Material::Plastic,
        height_mm: 103.0,
        volume_ml: 416.0,
        mass_g: 25.0,
        bottom_mm: 2.0,
        shape: |u| 0.72 + 0.28 * u, // strongly tapered party cup
    },
    BuiltIn {
        name: "7 plastic beaker",
        material: Material::Plastic,
        height_mm: 115.0,
        volume_ml: 408.0,
        mass_g: 40.0,
        bottom_mm: 3.0,
        shape: |u| 0.85 + 0.15 * u,
    },
    BuiltIn {
        name: "8 enamel mug",
        material: Material::Enamel,
        height_mm: 78.0,
        volume_ml: 382.0,
        mass_g: 210.0,
        bottom_mm: 2.0,
        shape: |u| 1.0 - 0.1 * (1.0 - u).powi(2), // wide, rounded lower wall
    },
    BuiltIn {
        name: "9 tall glass",
        material: Material::Glass,
        height_mm: 135.0,
        volume_ml: 358.0,
        mass_g: 220.0,
        bottom_mm: 12.0,
        shape: |u| 0.85 + 0.25 * u - 0.1 * u * u, // tulip
    },
];

#[cfg(test)]
mod tests {
    use super::*;

    const TABLE: [(f64, f64); 9] = [
        (127.0, 460.0),
        (99.0, 428.0),
        (150.0, 766.0),
        (97.0, 310.0),
        (94.0, 298.0),
        (103.0, 416.0),
        (115.0, 408.0),
        (78.0, 382.0),
        (135.0, 358.0),
    ];

    #[test]
    fn builtins_match_the_paper_table_within_2_percent() {
        for (n, (h, v)) in TABLE.iter().enumerate() {
            let c = Container::builtin(n + 1).unwrap();
            assert_eq!(c.height_mm(), *h);
            let err = (c.volume_ml() - v).abs() / v;
            assert!(
                err < 0.02,
                "container {} volume {} vs {v}",
                n + 1,
                c.volume_ml()
            );
        }
    }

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
        assert!(Container::builtin(0).is_err() && Container::builtin(10).is_err());
        assert!(Container::builtin_by_name("c10").is_err());
        assert_eq!(Container::builtin_by_name("c4").unwrap().id, "c4");
    }
}
