//! User-defined containers in JSON files, for `--container mug.json`.

use std::path::Path;

use pour_sim::container::{Container, ContainerError};
use pour_sim::material::Material;
use serde::Deserialize;

/// JSON form of a user-defined container:
/// `{"id": "mug", "material": "ceramic", "mass_g": 300,
///   "profile": [[0, 30], [90, 36]], "volume_ml": 320}`
/// (heights and radii in mm; `name`, `volume_ml` and `bottom_mm` optional).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContainerFile {
    pub id: String,
    pub name: Option<String>,
    pub material: String,
    pub mass_g: f64,
    pub profile: Vec<[f64; 2]>,
    pub volume_ml: Option<f64>,
    pub bottom_mm: Option<f64>,
}

/// Reads a user-defined container from a JSON file; see [`ContainerFile`].
pub fn read_container(path: &Path) -> Result<Container, ContainerError> {
    let err = |message: String| ContainerError::File {
        path: path.display().to_string(),
        message,
    };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    parse_container(&text).map_err(|e| match e {
        ContainerError::File { message, .. } => err(message),
        other => other,
    })
}

/// Parses a [`ContainerFile`] document.
pub fn parse_container(text: &str) -> Result<Container, ContainerError> {
    let file: ContainerFile = serde_json::from_str(text).map_err(|e| ContainerError::File {
        path: "<json>".into(),
        message: e.to_string(),
    })?;
    let material: Material = file.material.parse()?;
    let mut c = Container::new(
        &file.id,
        file.name.as_deref().unwrap_or(&file.id),
        material,
        file.mass_g,
        file.profile.iter().map(|p| (p[0], p[1])).collect(),
        file.volume_ml,
    )?;
    if let Some(b) = file.bottom_mm {
        c.bottom_mm = b.clamp(0.0, 50.0);
    }
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_containers_are_validated() {
        let ok = r#"{"id":"mug","material":"ceramic","mass_g":300,
                     "profile":[[0,30],[90,30]],"volume_ml":254}"#;
        let c = parse_container(ok).unwrap();
        assert_eq!(c.material, Material::Ceramic);
        let bad_mat = ok.replace("ceramic", "wood");
        assert!(matches!(
            parse_container(&bad_mat),
            Err(ContainerError::UnknownMaterial(_))
        ));
        let unknown_field = ok.replace("\"mass_g\"", "\"weight\":1,\"mass_g\"");
        assert!(matches!(
            parse_container(&unknown_field),
            Err(ContainerError::File { .. })
        ));
        let missing = read_container(Path::new("/nonexistent/c.json")).unwrap_err();
        assert!(missing.to_string().contains("/nonexistent/c.json"));
    }
}
