//! The container catalogue: the nine containers of the MP-Net paper, as
//! `pour_geometry` defines them (their documented shapes, the ones the
//! simulator pours into), for the operator to pick from and for profiles to
//! be compared against.

use serde::Serialize;
use utoipa::ToSchema;

#[derive(Debug, Clone, Serialize, ToSchema, PartialEq)]
pub struct ContainerView {
    pub id: String,
    pub name: String,
    pub height_mm: f32,
    pub volume_ml: f32,
    /// (height mm, inner radius mm) from the bottom up.
    pub profile: Vec<[f32; 2]>,
}

/// A catalogue container's full spec by id ("c3"), for a choice to be sent
/// to the service; `None` for ids outside the catalogue.
pub fn spec(id: &str) -> Option<pour_proto::v1::ContainerSpec> {
    id.strip_prefix('c')?;
    pour_geometry::Container::builtin_by_name(id)
        .ok()
        .map(|c| c.to_spec())
}

pub fn catalogue() -> Vec<ContainerView> {
    (1..=9)
        .filter_map(|n| pour_geometry::Container::builtin(n).ok())
        .map(|c| {
            let spec = c.to_spec();
            ContainerView {
                id: spec.id,
                name: spec.name,
                height_mm: spec.height_mm,
                volume_ml: spec.volume_ml,
                profile: spec
                    .profile
                    .iter()
                    .map(|p| [p.height_mm, p.radius_mm])
                    .collect(),
            }
        })
        .collect()
}
