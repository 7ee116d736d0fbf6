//! Wall materials of target containers. How each sounds is the simulator's
//! business (`pour_sim::material::wall_acoustics`).

use std::str::FromStr;

/// Wall material of a target container.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Material {
    Glass,
    Ceramic,
    Steel,
    Plastic,
    Enamel,
}

/// A material name that is none of [`Material::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown material {0:?}; known: glass, ceramic, steel, plastic, enamel")]
pub struct UnknownMaterial(pub String);

impl Material {
    pub const ALL: [Material; 5] = [
        Material::Glass,
        Material::Ceramic,
        Material::Steel,
        Material::Plastic,
        Material::Enamel,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Material::Glass => "glass",
            Material::Ceramic => "ceramic",
            Material::Steel => "steel",
            Material::Plastic => "plastic",
            Material::Enamel => "enamel",
        }
    }

    /// The wire enum of `pour.v1.Material`.
    pub fn to_proto(self) -> pour_proto::v1::Material {
        use pour_proto::v1::Material as P;
        match self {
            Material::Glass => P::Glass,
            Material::Ceramic => P::Ceramic,
            Material::Steel => P::Steel,
            Material::Plastic => P::Plastic,
            Material::Enamel => P::Enamel,
        }
    }
}

impl FromStr for Material {
    type Err = UnknownMaterial;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Material::ALL
            .into_iter()
            .find(|m| m.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| UnknownMaterial(s.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknowns_are_refused() {
        for m in Material::ALL {
            assert_eq!(m.name().parse::<Material>().unwrap(), m);
        }
        assert!("wood".parse::<Material>().is_err());
    }
}
