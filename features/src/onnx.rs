//! ONNX model files: the protobuf types (generated from the vendored
//! `proto/onnx/onnx.proto`) and the contract check every model must pass
//! before it is served.

use std::collections::BTreeMap;

use prost::Message;

use crate::contract::{AUDIO_BINS, ContractError, FT_VALUES, ModelInfo, tensors};

#[allow(missing_debug_implementations, clippy::all)]
mod generated {
    include!(concat!(env!("OUT_DIR"), "/onnx.rs"));
}

pub use generated::*;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelFileError {
    #[error("not an ONNX model: {0}")]
    Decode(String),
    #[error("the model has no graph")]
    NoGraph,
    #[error("the model lacks the {what} {name:?} of the contract")]
    MissingTensor {
        what: &'static str,
        name: &'static str,
    },
    #[error("{name:?} has shape {found}, the contract says {expected}")]
    Shape {
        name: &'static str,
        found: String,
        expected: String,
    },
    #[error("{name:?} is not a float32 tensor")]
    Type { name: &'static str },
    #[error(transparent)]
    Metadata(#[from] ContractError),
}

/// A dimension as text: a number, a symbolic name, or `?`.
fn dims_of(v: &ValueInfoProto) -> Option<(i32, Vec<String>)> {
    let Some(type_proto::Value::TensorType(t)) = v.r#type.as_ref()?.value.as_ref() else {
        return None;
    };
    let dims = t
        .shape
        .as_ref()
        .map(|s| {
            s.dim
                .iter()
                .map(|d| match &d.value {
                    Some(tensor_shape_proto::dimension::Value::DimValue(n)) => n.to_string(),
                    Some(tensor_shape_proto::dimension::Value::DimParam(p)) => p.clone(),
                    None => "?".into(),
                })
                .collect()
        })
        .unwrap_or_default();
    Some((t.elem_type.unwrap_or(0), dims))
}

/// Checks an ONNX file against the contract: tensor names, float32, ranks,
/// the fixed dimensions (257, 48, layers, hidden) and the metadata.
pub fn check_model(bytes: &[u8]) -> Result<ModelInfo, ModelFileError> {
    let model = ModelProto::decode(bytes).map_err(|e| ModelFileError::Decode(e.to_string()))?;
    let meta: BTreeMap<String, String> = model
        .metadata_props
        .iter()
        .filter_map(|p| Some((p.key.clone()?, p.value.clone().unwrap_or_default())))
        .collect();
    let info = ModelInfo::from_metadata(&meta)?;
    let graph = model.graph.as_ref().ok_or(ModelFileError::NoGraph)?;
    let (l, h) = (info.layers.to_string(), info.hidden.to_string());
    let expect: [(&'static str, &'static str, Vec<Option<&str>>); 7] = [
        ("input", tensors::AUDIO, vec![None, None, Some("257")]),
        ("input", tensors::FT, vec![None, None, Some("48")]),
        ("input", tensors::H0, vec![Some(&l), None, Some(&h)]),
        ("input", tensors::C0, vec![Some(&l), None, Some(&h)]),
        ("output", tensors::H_AIR_MM, vec![None, None]),
        ("output", tensors::HN, vec![Some(&l), None, Some(&h)]),
        ("output", tensors::CN, vec![Some(&l), None, Some(&h)]),
    ];
    debug_assert_eq!((AUDIO_BINS, FT_VALUES), (257, 48));
    for (what, name, want) in expect {
        let list = if what == "input" {
            &graph.input
        } else {
            &graph.output
        };
        let v = list
            .iter()
            .find(|v| v.name.as_deref() == Some(name))
            .ok_or(ModelFileError::MissingTensor { what, name })?;
        let (elem, dims) = dims_of(v).ok_or(ModelFileError::Type { name })?;
        if elem != tensor_proto::DataType::Float as i32 {
            return Err(ModelFileError::Type { name });
        }
        let fits = dims.len() == want.len()
            && dims
                .iter()
                .zip(&want)
                .all(|(d, w)| w.is_none_or(|w| d == w || d == "?"));
        if !fits {
            let show = |xs: Vec<String>| format!("[{}]", xs.join(", "));
            return Err(ModelFileError::Shape {
                name,
                found: show(dims),
                expected: show(
                    want.iter()
                        .map(|w| w.unwrap_or("dynamic").to_owned())
                        .collect(),
                ),
            });
        }
    }
    Ok(info)
}
