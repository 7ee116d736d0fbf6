//! ONNX export of a trained network, to the contract of
//! `docs/model-contract.md`: ONNX `LSTM` nodes (gates reordered from
//! PyTorch's i, f, g, o to ONNX's i, o, f, c), the head with its batch
//! normalisation folded into the linear layers, and every feature constant in
//! the metadata properties.

use candle_core::Tensor;
use pour_features::contract::{AUDIO_BINS, FT_VALUES, ModelInfo, ModelKind, tensors};
use prost::Message;

use crate::net::{Lstm, PourNet};

use onnx::tensor_proto::DataType;
use onnx::tensor_shape_proto::{Dimension, dimension::Value as Dim};
use onnx::type_proto::{Tensor as TensorType, Value as TypeValue};
use onnx::{
    AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, StringStringEntryProto,
    TensorProto, TensorShapeProto, TypeProto, ValueInfoProto, attribute_proto::AttributeType,
};
use pour_features::onnx;

/// Opset the graph is written for (LSTM, Squeeze with axes input: 13+).
pub const OPSET: i64 = 17;
const IR_VERSION: i64 = 8;

fn floats(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

fn initializer(name: &str, dims: &[i64], data: Vec<f32>) -> TensorProto {
    TensorProto {
        name: Some(name.into()),
        dims: dims.to_vec(),
        data_type: Some(DataType::Float as i32),
        float_data: data,
        ..Default::default()
    }
}

fn int_initializer(name: &str, data: Vec<i64>) -> TensorProto {
    TensorProto {
        name: Some(name.into()),
        dims: vec![data.len() as i64],
        data_type: Some(DataType::Int64 as i32),
        int64_data: data,
        ..Default::default()
    }
}

fn node(
    op: &str,
    name: &str,
    inputs: &[&str],
    outputs: &[&str],
    attrs: Vec<AttributeProto>,
) -> NodeProto {
    NodeProto {
        op_type: Some(op.into()),
        name: Some(name.into()),
        input: inputs.iter().map(|s| (*s).to_owned()).collect(),
        output: outputs.iter().map(|s| (*s).to_owned()).collect(),
        attribute: attrs,
        ..Default::default()
    }
}

fn attr_int(name: &str, v: i64) -> AttributeProto {
    AttributeProto {
        name: Some(name.into()),
        r#type: Some(AttributeType::Int as i32),
        i: Some(v),
        ..Default::default()
    }
}

fn attr_ints(name: &str, v: &[i64]) -> AttributeProto {
    AttributeProto {
        name: Some(name.into()),
        r#type: Some(AttributeType::Ints as i32),
        ints: v.to_vec(),
        ..Default::default()
    }
}

fn attr_string(name: &str, v: &str) -> AttributeProto {
    AttributeProto {
        name: Some(name.into()),
        r#type: Some(AttributeType::String as i32),
        s: Some(v.as_bytes().to_vec()),
        ..Default::default()
    }
}

/// A float tensor value with named (dynamic) or fixed dimensions.
fn value(name: &str, dims: &[Result<i64, &str>]) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|d| Dimension {
            value: Some(match d {
                Ok(n) => Dim::DimValue(*n),
                Err(p) => Dim::DimParam((*p).to_owned()),
            }),
            ..Default::default()
        })
        .collect();
    ValueInfoProto {
        name: Some(name.into()),
        r#type: Some(TypeProto {
            value: Some(TypeValue::TensorType(TensorType {
                elem_type: Some(DataType::Float as i32),
                shape: Some(TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

/// PyTorch gate blocks (i, f, g, o) in ONNX order (i, o, f, c).
fn onnx_gate_order(t: &Tensor, hidden: usize) -> candle_core::Result<Tensor> {
    let blocks: Vec<Tensor> = [0, 3, 1, 2]
        .iter()
        .map(|&b| t.narrow(0, b * hidden, hidden))
        .collect::<candle_core::Result<_>>()?;
    Tensor::cat(&blocks, 0)
}

fn lstm_initializers(
    l: &Lstm,
    layer: usize,
    out: &mut Vec<TensorProto>,
) -> candle_core::Result<()> {
    let h = l.hidden;
    let w = onnx_gate_order(&l.w_ih, h)?;
    let r = onnx_gate_order(&l.w_hh, h)?;
    let b = Tensor::cat(
        &[onnx_gate_order(&l.b_ih, h)?, onnx_gate_order(&l.b_hh, h)?],
        0,
    )?;
    let (rows, cols) = w.dims2()?;
    out.push(initializer(
        &format!("lstm{layer}.W"),
        &[1, rows as i64, cols as i64],
        floats(&w)?,
    ));
    out.push(initializer(
        &format!("lstm{layer}.R"),
        &[1, 4 * h as i64, h as i64],
        floats(&r)?,
    ));
    out.push(initializer(
        &format!("lstm{layer}.B"),
        &[1, 8 * h as i64],
        floats(&b)?,
    ));
    Ok(())
}

/// Builds the ONNX model of `net` with `info` in its metadata.
pub fn to_onnx(net: &PourNet, info: &ModelInfo) -> anyhow::Result<ModelProto> {
    let cfg = net.config;
    let (layers, hidden) = (cfg.layers as i64, cfg.hidden as i64);
    let mut nodes = Vec::new();
    let mut inits = Vec::new();
    inits.push(int_initializer("axes0", vec![0]));
    inits.push(int_initializer("axes1", vec![1]));
    inits.push(int_initializer("axes2", vec![2]));

    // Encoder input [B, T, I] -> [T, B, I].
    let x = match cfg.kind {
        ModelKind::MpNet => {
            nodes.push(node(
                "Concat",
                "fuse",
                &[tensors::AUDIO, tensors::FT],
                &["x_bti"],
                vec![attr_int("axis", 2)],
            ));
            "x_bti"
        }
        ModelKind::ApNet => tensors::AUDIO,
        ModelKind::FtNet => tensors::FT,
    };
    nodes.push(node(
        "Transpose",
        "to_tbi",
        &[x],
        &["x0"],
        vec![attr_ints("perm", &[1, 0, 2])],
    ));
    let mut hn = Vec::new();
    let mut cn = Vec::new();
    let mut input = "x0".to_owned();
    for (l, lstm) in net.lstms.iter().enumerate() {
        lstm_initializers(lstm, l, &mut inits)?;
        let li = l as i64;
        inits.push(int_initializer(&format!("start{l}"), vec![li]));
        inits.push(int_initializer(&format!("end{l}"), vec![li + 1]));
        for (state, name) in [(tensors::H0, "h"), (tensors::C0, "c")] {
            nodes.push(node(
                "Slice",
                &format!("{name}0_{l}"),
                &[state, &format!("start{l}"), &format!("end{l}"), "axes0"],
                &[&format!("{name}0_{l}")],
                vec![],
            ));
        }
        let (y, yh, yc) = (format!("y{l}"), format!("hn{l}"), format!("cn{l}"));
        nodes.push(node(
            "LSTM",
            &format!("lstm{l}"),
            &[
                &input,
                &format!("lstm{l}.W"),
                &format!("lstm{l}.R"),
                &format!("lstm{l}.B"),
                "",
                &format!("h0_{l}"),
                &format!("c0_{l}"),
            ],
            &[&y, &yh, &yc],
            vec![
                attr_int("hidden_size", hidden),
                attr_string("direction", "forward"),
            ],
        ));
        // Y is [T, 1, B, H]: drop the direction axis.
        let next = format!("x{}", l + 1);
        nodes.push(node(
            "Squeeze",
            &format!("squeeze{l}"),
            &[&y, "axes1"],
            &[&next],
            vec![],
        ));
        input = next;
        hn.push(yh);
        cn.push(yc);
    }
    let hn: Vec<&str> = hn.iter().map(String::as_str).collect();
    let cn: Vec<&str> = cn.iter().map(String::as_str).collect();
    nodes.push(node(
        "Concat",
        "hn",
        &hn,
        &[tensors::HN],
        vec![attr_int("axis", 0)],
    ));
    nodes.push(node(
        "Concat",
        "cn",
        &cn,
        &[tensors::CN],
        vec![attr_int("axis", 0)],
    ));
    nodes.push(node(
        "Transpose",
        "to_bth",
        &[&input],
        &["enc"],
        vec![attr_ints("perm", &[1, 0, 2])],
    ));

    // Head: batch norm folded into each linear layer.
    let mut prev = "enc".to_owned();
    for (i, (w, b)) in net.folded_head()?.into_iter().enumerate() {
        let (o, inp) = w.dims2()?;
        inits.push(initializer(
            &format!("head{i}.W"),
            &[inp as i64, o as i64],
            floats(&w.t()?.contiguous()?)?,
        ));
        inits.push(initializer(&format!("head{i}.b"), &[o as i64], floats(&b)?));
        let (mm, add, relu) = (
            format!("head{i}.mm"),
            format!("head{i}.add"),
            format!("head{i}.relu"),
        );
        nodes.push(node(
            "MatMul",
            &mm,
            &[&prev, &format!("head{i}.W")],
            &[&mm],
            vec![],
        ));
        nodes.push(node(
            "Add",
            &add,
            &[&mm, &format!("head{i}.b")],
            &[&add],
            vec![],
        ));
        nodes.push(node("Relu", &relu, &[&add], &[&relu], vec![]));
        prev = relu;
    }
    inits.push(initializer("scale_mm", &[], vec![info.h_air_scale_mm]));
    nodes.push(node(
        "Mul",
        "to_mm",
        &[&prev, "scale_mm"],
        &["h_air_btn"],
        vec![],
    ));
    nodes.push(node(
        "Squeeze",
        "h_air",
        &["h_air_btn", "axes2"],
        &[tensors::H_AIR_MM],
        vec![],
    ));

    let (b, t) = (Err("batch"), Err("time"));
    let graph = GraphProto {
        name: Some(format!("pour-{}", info.kind.name())),
        node: nodes,
        initializer: inits,
        input: vec![
            value(tensors::AUDIO, &[b, t, Ok(AUDIO_BINS as i64)]),
            value(tensors::FT, &[b, t, Ok(FT_VALUES as i64)]),
            value(tensors::H0, &[Ok(layers), b, Ok(hidden)]),
            value(tensors::C0, &[Ok(layers), b, Ok(hidden)]),
        ],
        output: vec![
            value(tensors::H_AIR_MM, &[b, t]),
            value(tensors::HN, &[Ok(layers), b, Ok(hidden)]),
            value(tensors::CN, &[Ok(layers), b, Ok(hidden)]),
        ],
        ..Default::default()
    };
    Ok(ModelProto {
        ir_version: Some(IR_VERSION),
        opset_import: vec![OperatorSetIdProto {
            domain: Some(String::new()),
            version: Some(OPSET),
        }],
        producer_name: Some("pour-model".into()),
        producer_version: Some(env!("CARGO_PKG_VERSION").into()),
        model_version: Some(1),
        doc_string: Some(format!(
            "{} air-column estimator; see docs/model-contract.md",
            info.kind.name()
        )),
        graph: Some(graph),
        metadata_props: info
            .to_metadata()
            .into_iter()
            .map(|(key, value)| StringStringEntryProto {
                key: Some(key),
                value: Some(value),
            })
            .collect(),
        ..Default::default()
    })
}

/// Encoded ONNX bytes of `net`.
pub fn to_onnx_bytes(net: &PourNet, info: &ModelInfo) -> anyhow::Result<Vec<u8>> {
    Ok(to_onnx(net, info)?.encode_to_vec())
}
