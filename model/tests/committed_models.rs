//! Each committed model's ONNX file (models/*.onnx, what the service loads)
//! holds the weights of its `.safetensors` (what `eval` and `figures` load):
//! exported again from them, it gives the same initializers, and its
//! metadata is the `.json` next to them.

use std::path::{Path, PathBuf};

use pour_features::onnx::{ModelProto, TensorProto};
use pour_model::export::to_onnx;
use pour_model::train;
use prost::Message;

fn committed_onnx_files() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "onnx"))
        .collect();
    files.sort();
    files
}

fn initializers(model: &ModelProto) -> Vec<&TensorProto> {
    let mut inits: Vec<&TensorProto> = model.graph.as_ref().unwrap().initializer.iter().collect();
    inits.sort_by(|a, b| a.name.cmp(&b.name));
    inits
}

fn metadata(model: &ModelProto) -> Vec<(&str, &str)> {
    let mut props: Vec<(&str, &str)> = model
        .metadata_props
        .iter()
        .map(|p| (p.key(), p.value()))
        .collect();
    props.sort_unstable();
    props
}

/// Equal weights: the LSTMs' are copied into the file, so exactly; the
/// head's have its batch norms folded in by float arithmetic, so up to its
/// rounding.
fn assert_same_weights(file: &Path, committed: &TensorProto, exported: &TensorProto) {
    let name = exported.name();
    assert_eq!(committed.name(), name, "{}", file.display());
    assert_eq!(committed.dims, exported.dims, "{}: {name}", file.display());
    assert_eq!(
        committed.data_type,
        exported.data_type,
        "{}: {name}",
        file.display()
    );
    assert_eq!(
        committed.int64_data,
        exported.int64_data,
        "{}: {name}",
        file.display()
    );
    let (a, b) = (&committed.float_data, &exported.float_data);
    assert_eq!(a.len(), b.len(), "{}: {name}", file.display());
    if name.starts_with("lstm") {
        assert!(a == b, "{}: {name} differs", file.display());
    } else {
        for (x, y) in a.iter().zip(b) {
            assert!(
                (x - y).abs() <= 1e-5 * y.abs().max(1.0),
                "{}: {name}: {x} in the file, {y} from the safetensors",
                file.display()
            );
        }
    }
}

#[test]
fn every_committed_onnx_holds_the_weights_of_its_safetensors() {
    let files = committed_onnx_files();
    assert!(!files.is_empty(), "no models/*.onnx");
    for file in files {
        let committed = ModelProto::decode(&std::fs::read(&file).unwrap()[..]).unwrap();
        let trained = train::load(&file.with_extension("safetensors")).unwrap();
        let exported = to_onnx(&trained.net, &trained.info).unwrap();
        let (ours, theirs) = (initializers(&committed), initializers(&exported));
        assert_eq!(ours.len(), theirs.len(), "{}", file.display());
        for (c, e) in ours.iter().zip(&theirs) {
            assert_same_weights(&file, c, e);
        }
        assert_eq!(
            metadata(&committed),
            metadata(&exported),
            "{}",
            file.display()
        );
    }
}
