//! `deploy/foxglove/cell-layout.json` is JSON, every topic it names is a
//! channel the bridge advertises for the demo's cell `demo/c1`, and every
//! field of its message paths exists in that channel's schema. No sockets.

use std::collections::BTreeSet;
use std::path::PathBuf;

use pour_proto::keys::CellId;
use pour_web::foxglove::plan::channels_of;
use prost::Message;
use prost_types::{DescriptorProto, FileDescriptorSet, field_descriptor_proto::Type};
use serde_json::Value;

fn layout() -> Value {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/foxglove/cell-layout.json");
    let text = std::fs::read_to_string(&path).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// Every message path (`topic.field...`) or topic of the panels' configs.
fn paths(layout: &Value) -> Vec<String> {
    let mut out = Vec::new();
    for cfg in layout["configById"].as_object().unwrap().values() {
        for p in cfg["paths"].as_array().into_iter().flatten() {
            out.push(p["value"].as_str().unwrap().to_owned());
        }
        for t in [&cfg["topicPath"], &cfg["imageMode"]["imageTopic"]] {
            if let Some(t) = t.as_str() {
                out.push(t.to_owned());
            }
        }
    }
    out
}

fn message<'a>(set: &'a FileDescriptorSet, full_name: &str) -> &'a DescriptorProto {
    let name = full_name.trim_start_matches('.');
    set.file
        .iter()
        .flat_map(|f| {
            f.message_type
                .iter()
                .map(move |m| (format!("{}.{}", f.package(), m.name()), m))
        })
        .find(|(n, _)| n == name)
        .map(|(_, m)| m)
        .unwrap_or_else(|| panic!("no message {name}"))
}

#[test]
fn the_layout_names_only_advertised_channels_and_their_fields() {
    let layout = layout();
    let panels: Vec<&String> = layout["configById"].as_object().unwrap().keys().collect();
    for kind in ["Plot!", "StateTransitions!", "RawMessages!", "Image!"] {
        assert!(
            panels.iter().any(|p| p.starts_with(kind)),
            "{kind} {panels:?}"
        );
    }
    let channels = channels_of(&CellId::new("demo", "c1").unwrap());
    let set = FileDescriptorSet::decode(pour_proto::FILE_DESCRIPTOR_SET).unwrap();
    let mut topics = BTreeSet::new();
    for path in paths(&layout) {
        let (topic, fields) = path.split_once('.').unwrap_or((&path, ""));
        let channel = channels
            .iter()
            .find(|c| c.topic == topic)
            .unwrap_or_else(|| panic!("{topic} is not advertised"));
        topics.insert(topic.to_owned());
        if fields.is_empty() {
            continue;
        }
        let mut msg = message(&set, &channel.schema_name);
        for field in fields.split('.').filter(|f| !f.is_empty()) {
            let name = field.split('[').next().unwrap_or(field);
            let f = msg
                .field
                .iter()
                .find(|f| f.name() == name)
                .unwrap_or_else(|| panic!("{path}: no field {name} in {}", msg.name()));
            if f.r#type() == Type::Message {
                msg = message(&set, f.type_name());
            }
        }
    }
    for stream in ["est/height", "status", "ft", "audio", "audio/spectrogram"] {
        assert!(
            topics.contains(&format!("pour/v1/demo/c1/{stream}")),
            "{stream}: {topics:?}"
        );
    }
}
