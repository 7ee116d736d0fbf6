//! Targets and commands the controller refuses, and why.

use pour_geometry::ContainerShape;
use pour_proto::v1::{CommandKind, PourState, Target, target};

/// Why a target was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TargetError {
    #[error("no target value given")]
    Missing,
    #[error("target {0} is not a finite positive number")]
    NotFinite(f32),
    #[error("air column {value} mm is outside the container (0..{max} mm)")]
    OutsideContainer { value: f32, max: f32 },
    #[error("volume {value} ml is outside the container (0..{max} ml)")]
    OutsideVolume { value: f32, max: f32 },
    #[error("a target in ml needs the container's shape, and this cell's is unknown")]
    UnknownContainer,
    #[error("cannot change the target while {0:?}")]
    Busy(PourState),
}

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    #[error("start needs an armed cell (set a target first); the cell is {0:?}")]
    NotArmed(PourState),
    #[error("nothing to stop: the cell is {0:?}")]
    NotPouring(PourState),
    #[error("{0:?} is not a command for the controller")]
    Unsupported(CommandKind),
}

/// A target converted to mm of air column, if it fits the container (or,
/// when the container is unknown, is at most `max_unknown_mm`).
pub(super) fn validate(
    shape: Option<&ContainerShape>,
    max_unknown_mm: f32,
    target: &Target,
) -> Result<f32, TargetError> {
    match target.value {
        None => Err(TargetError::Missing),
        Some(target::Value::HAirMm(mm)) => {
            if !mm.is_finite() || mm <= 0.0 {
                return Err(TargetError::NotFinite(mm));
            }
            let max = shape.map_or(max_unknown_mm, |s| s.height_mm as f32);
            if mm >= max {
                return Err(TargetError::OutsideContainer { value: mm, max });
            }
            Ok(mm)
        }
        Some(target::Value::VolumeMl(ml)) => {
            if !ml.is_finite() || ml <= 0.0 {
                return Err(TargetError::NotFinite(ml));
            }
            let shape = shape.ok_or(TargetError::UnknownContainer)?;
            let max = shape.volume_ml() as f32;
            if ml >= max {
                return Err(TargetError::OutsideVolume { value: ml, max });
            }
            Ok(shape.air_column_at_volume(f64::from(ml)) as f32)
        }
    }
}
