//! Wall materials and liquids: the properties that colour sound and flow.
//! The materials themselves are `pour_geometry`'s (a container's data); how
//! each sounds is the simulator's.

pub use pour_geometry::material::Material;

/// Acoustic character of a wall material.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallAcoustics {
    /// Q of the air column's wall losses alone (thermoviscous boundary layer,
    /// a few hundred for a 35 mm cup; flexible plastic walls absorb far more),
    /// combined with the radiation Q.
    pub wall_q: f64,
    /// Lowest radial wall mode of the empty container, Hz.
    pub wall_mode_hz: f64,
    /// Q of that wall mode (steel and glass ring, plastic is dull).
    pub wall_mode_q: f64,
    /// Relative loudness of the wall mode.
    pub wall_mode_gain: f64,
}

/// The acoustic character of a wall material.
pub fn wall_acoustics(material: Material) -> WallAcoustics {
    let (wall_q, wall_mode_hz, wall_mode_q, wall_mode_gain) = match material {
        Material::Steel => (400.0, 1900.0, 120.0, 0.10),
        Material::Glass => (300.0, 2600.0, 90.0, 0.08),
        Material::Enamel => (250.0, 1600.0, 60.0, 0.07),
        Material::Ceramic => (250.0, 2200.0, 40.0, 0.05),
        Material::Plastic => (60.0, 900.0, 8.0, 0.02),
    };
    WallAcoustics {
        wall_q,
        wall_mode_hz,
        wall_mode_q,
        wall_mode_gain,
    }
}

/// A poured liquid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Liquid {
    pub name: &'static str,
    /// Density, g/ml.
    pub density: f64,
    /// Dynamic viscosity, mPa·s.
    pub viscosity_mpas: f64,
    /// Bubble entrainment relative to water (viscous liquids entrain fewer).
    pub bubble_factor: f64,
    /// Extra damping of bubble and cavity ringing relative to water (Q divisor).
    pub damping_factor: f64,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown liquid {0:?}; known: water, orange_juice, milk")]
pub struct UnknownLiquid(pub String);

impl Liquid {
    pub const WATER: Liquid = Liquid {
        name: "water",
        density: 0.998,
        viscosity_mpas: 1.0,
        bubble_factor: 1.0,
        damping_factor: 1.0,
    };
    /// Pulp and sugar raise viscosity a little and damp the bubbles.
    pub const ORANGE_JUICE: Liquid = Liquid {
        name: "orange_juice",
        density: 1.045,
        viscosity_mpas: 2.5,
        bubble_factor: 0.7,
        damping_factor: 1.3,
    };
    /// 1.8 % milk: fewer, shorter-lived bubbles, a weak and dull sound.
    pub const MILK: Liquid = Liquid {
        name: "milk",
        density: 1.032,
        viscosity_mpas: 2.1,
        bubble_factor: 0.3,
        damping_factor: 2.2,
    };

    pub const ALL: [Liquid; 3] = [Liquid::WATER, Liquid::ORANGE_JUICE, Liquid::MILK];

    pub fn by_name(name: &str) -> Result<Liquid, UnknownLiquid> {
        let n = name.replace('-', "_").to_ascii_lowercase();
        let n = if n == "juice" {
            "orange_juice".into()
        } else {
            n
        };
        Liquid::ALL
            .into_iter()
            .find(|l| l.name == n)
            .ok_or_else(|| UnknownLiquid(name.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknowns_are_refused() {
        // Material names: pour_geometry::material's test of the same name.
        assert_eq!(
            Liquid::by_name("Orange-Juice").unwrap(),
            Liquid::ORANGE_JUICE
        );
        assert_eq!(Liquid::by_name("milk").unwrap(), Liquid::MILK);
        let e = Liquid::by_name("beer").unwrap_err();
        assert!(e.to_string().contains("beer"));
    }
}
