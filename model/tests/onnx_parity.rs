//! An exported model runs in ONNX Runtime (through `ort`) and gives the
//! candle model's numbers; a file that breaks the contract is refused.
//!
//! Needs ONNX Runtime's library: `make test` fetches it (scripts/setup.sh)
//! and sets ORT_DYLIB_PATH.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use ort::session::Session;
use ort::value::Tensor as OrtTensor;
use pour_features::contract::{H_AIR_SCALE_MM, ModelInfo, ModelKind, Normalization, tensors};
use pour_features::onnx::{ModelFileError, check_model};
use pour_model::export::to_onnx_bytes;
use pour_model::net::{LstmState, NetConfig, PourNet};

fn ort_session(bytes: &[u8]) -> Session {
    static ENV: std::sync::OnceLock<ort::environment::Environment> = std::sync::OnceLock::new();
    let env = ENV.get_or_init(|| {
        let path = std::env::var("ORT_DYLIB_PATH")
            .expect("ORT_DYLIB_PATH must name libonnxruntime.so (run `make test`, which sets it)");
        ort::init_from(path)
            .expect("loading ONNX Runtime")
            .build()
            .expect("an ONNX Runtime environment")
    });
    Session::builder(env)
        .unwrap()
        .with_intra_threads(1)
        .unwrap()
        .commit_from_memory(bytes)
        .unwrap()
}

fn info(kind: ModelKind) -> ModelInfo {
    ModelInfo {
        kind,
        version: "test".into(),
        layers: 2,
        hidden: 64,
        recipe: "random weights".into(),
        norm: Normalization::PAPER,
        h_air_scale_mm: H_AIR_SCALE_MM,
    }
}

/// A net with random weights and non-trivial batch-norm statistics.
fn random_net(kind: ModelKind) -> PourNet {
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let net = PourNet::new(NetConfig::paper(kind), vb).unwrap();
    let dev = Device::Cpu;
    for _ in 0..5 {
        let a = (Tensor::randn(0f32, 1.0, (4, 20, 257), &dev).unwrap() * 2.0).unwrap();
        let f = (Tensor::randn(0f32, 1.0, (4, 20, 48), &dev).unwrap() + 0.5).unwrap();
        net.forward_unit(&a, &f, None, true).unwrap();
    }
    // Push the output layer positive so the final ReLU passes most frames.
    for var in vm.all_vars() {
        if var.dims() == [1] {
            var.set(&Tensor::new(&[0.3f32], &dev).unwrap()).unwrap();
        }
    }
    net
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn onnx_runtime_matches_candle_within_1e_3_mm() {
    let dev = Device::Cpu;
    let (b, t) = (3usize, 40usize);
    for kind in ModelKind::ALL {
        let net = random_net(kind);
        let bytes = to_onnx_bytes(&net, &info(kind)).unwrap();
        assert_eq!(check_model(&bytes).unwrap().kind, kind);
        let audio = Tensor::randn(0f32, 1.0, (b, t, 257), &dev).unwrap();
        let ft = Tensor::randn(0f32, 1.0, (b, t, 48), &dev).unwrap();
        let h0 = (Tensor::randn(0f32, 1.0, (2, b, 64), &dev).unwrap() * 0.3).unwrap();
        let c0 = (Tensor::randn(0f32, 1.0, (2, b, 64), &dev).unwrap() * 0.3).unwrap();
        let state: Vec<LstmState> = (0..2)
            .map(|l| LstmState {
                h: h0.get(l).unwrap(),
                c: c0.get(l).unwrap(),
            })
            .collect();
        let (want, want_state) = net.forward_mm(&audio, &ft, Some(&state)).unwrap();

        let mut session = ort_session(&bytes);
        let input = |x: &Tensor| OrtTensor::from_array((x.dims().to_vec(), to_vec(x))).unwrap();
        let outputs = session
            .run(ort::inputs![
                tensors::AUDIO => input(&audio),
                tensors::FT => input(&ft),
                tensors::H0 => input(&h0),
                tensors::C0 => input(&c0),
            ])
            .unwrap();
        let (shape, got) = outputs[tensors::H_AIR_MM]
            .try_extract_tensor::<f32>()
            .unwrap();
        assert_eq!(shape.to_vec(), vec![b as i64, t as i64]);
        let want = to_vec(&want);
        let diff = want
            .iter()
            .zip(got)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(diff <= 1e-3, "{kind:?}: max |candle - ort| = {diff} mm");
        assert!(
            want.iter().filter(|v| **v > 0.0).count() > want.len() / 4,
            "{kind:?}: output mostly clipped"
        );
        let (_, hn) = outputs[tensors::HN].try_extract_tensor::<f32>().unwrap();
        let want_hn: Vec<f32> = want_state.iter().flat_map(|s| to_vec(&s.h)).collect();
        let dh = want_hn
            .iter()
            .zip(hn)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(dh <= 1e-5, "{kind:?}: hn differs by {dh}");
    }
}

#[test]
fn files_that_break_the_contract_are_refused_by_name() {
    let net = random_net(ModelKind::MpNet);
    let good = pour_model::export::to_onnx(&net, &info(ModelKind::MpNet)).unwrap();
    let encode = |m: &pour_features::onnx::ModelProto| prost::Message::encode_to_vec(m);

    let mut no_meta = good.clone();
    no_meta
        .metadata_props
        .retain(|p| p.key.as_deref() != Some("pour.norm.audio_std_db"));
    let e = check_model(&encode(&no_meta)).unwrap_err();
    assert!(e.to_string().contains("pour.norm.audio_std_db"), "{e}");

    let mut renamed = good.clone();
    renamed.graph.as_mut().unwrap().input[1].name = Some("force".into());
    assert_eq!(
        check_model(&encode(&renamed)).unwrap_err(),
        ModelFileError::MissingTensor {
            what: "input",
            name: "ft"
        }
    );

    let mut wrong_hidden = good.clone();
    wrong_hidden
        .metadata_props
        .iter_mut()
        .filter(|p| p.key.as_deref() == Some("pour.model.hidden"))
        .for_each(|p| p.value = Some("32".into()));
    let e = check_model(&encode(&wrong_hidden)).unwrap_err();
    assert!(matches!(e, ModelFileError::Shape { name: "h0", .. }), "{e}");

    assert!(matches!(
        check_model(b"not a model"),
        Err(ModelFileError::Decode(_))
    ));
}
