//! The nine containers of the MP-Net robot experiments.
//!
//! The paper gives only material, height and volume. Each built-in shape is a
//! documented normalised profile `g(u)`, u = h / H, scaled so that the volume
//! of the piecewise-linear profile equals the table value exactly (see
//! `docs/sim.md`).

use crate::container::{Container, ContainerError};
use crate::material::Material;

impl Container {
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
}
