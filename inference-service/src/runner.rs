//! MP-Net through ONNX Runtime: one session per worker thread (intra-op
//! threads 1, no spinning), in streaming mode (one step per hop for a batch
//! of cells, each with its own LSTM state) or window mode (the latest frames
//! re-run from a zero state, as the paper's robot did).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::environment::Environment;
use ort::session::Session;
use ort::value::TensorRef;
use pour_features::contract::{AUDIO_BINS, FT_VALUES, ModelInfo, Normalization, tensors};
use pour_features::onnx::{ModelFileError, check_model};

pub use crate::model::LstmState;
use crate::model::{Model, StepBatch};

/// Why a model cannot be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(
        "ONNX Runtime library not found: set ORT_DYLIB_PATH to libonnxruntime.so.1.31.1 (scripts/setup.sh fetches it)"
    )]
    NoRuntime,
    #[error("loading ONNX Runtime from {path}: {reason}")]
    Runtime { path: PathBuf, reason: String },
    #[error("reading model {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("model {path} breaks the model contract: {source}")]
    Contract {
        path: PathBuf,
        source: ModelFileError,
    },
    #[error("ONNX Runtime: {0}")]
    Ort(#[from] ort::Error),
    #[error("model output {name} has {got} values, expected {want}")]
    OutputShape {
        name: &'static str,
        got: usize,
        want: usize,
    },
    #[error("the session takes {0} inputs; the contract's model takes 4")]
    Inputs(usize),
    #[error("the session has no {0} tensor")]
    Missing(&'static str),
    #[error("a state of {got} values per row; the model's is {want}")]
    StateShape { got: usize, want: usize },
}

/// The process's ONNX Runtime, loaded once from `ORT_DYLIB_PATH`.
pub fn environment() -> Result<&'static Environment, ModelError> {
    static ENV: OnceLock<Environment> = OnceLock::new();
    if let Some(env) = ENV.get() {
        return Ok(env);
    }
    let path = std::env::var_os("ORT_DYLIB_PATH")
        .map(PathBuf::from)
        .ok_or(ModelError::NoRuntime)?;
    if !path.exists() {
        return Err(ModelError::NoRuntime);
    }
    let failed = |reason: String| ModelError::Runtime {
        path: path.clone(),
        reason,
    };
    let env = ort::init_from(&path)
        .map_err(|e| failed(e.to_string()))?
        .build()
        .map_err(|e| failed(e.to_string()))?;
    Ok(ENV.get_or_init(|| env))
}

/// The model's inputs in the contract's order (see [`OnnxModel::run_into`]).
const INPUTS: [&str; 4] = [tensors::AUDIO, tensors::FT, tensors::H0, tensors::C0];

/// A loaded model file and its session.
#[derive(Debug)]
pub struct OnnxModel {
    session: Session,
    pub info: ModelInfo,
    /// Shown on every estimate: file stem and version.
    pub id: String,
    /// Which of [`INPUTS`] the session takes at each of its positions:
    /// inputs go by position, which needs no list of names per call.
    input_order: [usize; 4],
    /// States in the session's `[layers, B, hidden]` layout, in and out,
    /// kept from call to call.
    h0: Vec<f32>,
    c0: Vec<f32>,
    hn: Vec<f32>,
    cn: Vec<f32>,
}

impl OnnxModel {
    /// Reads, checks against the contract, and opens a model file.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let bytes = std::fs::read(path).map_err(|source| ModelError::Read {
            path: path.to_owned(),
            source,
        })?;
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        Self::from_bytes(&bytes, &stem).map_err(|e| match e {
            ModelError::Contract { source, .. } => ModelError::Contract {
                path: path.to_owned(),
                source,
            },
            other => other,
        })
    }

    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self, ModelError> {
        let info = check_model(bytes).map_err(|source| ModelError::Contract {
            path: PathBuf::from(name),
            source,
        })?;
        let session = Session::builder(environment()?)?
            .with_intra_threads(1)
            .map_err(ort::Error::from)?
            .with_inter_threads(1)
            .map_err(ort::Error::from)?
            .with_intra_op_spinning(false)
            .map_err(ort::Error::from)?
            .with_inter_op_spinning(false)
            .map_err(ort::Error::from)?
            .commit_from_memory(bytes)?;
        let names: Vec<&str> = session.inputs().iter().map(|i| i.name()).collect();
        if names.len() != INPUTS.len() {
            return Err(ModelError::Inputs(names.len()));
        }
        let mut input_order = [0; 4];
        for (k, want) in INPUTS.iter().enumerate() {
            let at = names
                .iter()
                .position(|n| n == want)
                .ok_or(ModelError::Missing(want))?;
            input_order[at] = k;
        }
        Ok(Self {
            session,
            id: format!("{name}@{}", info.version),
            info,
            input_order,
            h0: Vec::new(),
            c0: Vec::new(),
            hn: Vec::new(),
            cn: Vec::new(),
        })
    }

    pub fn zero_state(&self) -> LstmState {
        let n = self.info.layers * self.info.hidden;
        LstmState {
            h: vec![0.0; n],
            c: vec![0.0; n],
        }
    }

    /// One call on borrowed inputs (`[audio, ft, h0, c0]`, the shapes the
    /// contract gives them for `batch` x `frames`); the outputs go into
    /// the caller's buffers. No copy of the inputs, no list of names:
    /// what is left allocating is ONNX Runtime's wrapper, per call.
    fn run_into(
        &mut self,
        inputs: [&[f32]; 4],
        batch: usize,
        frames: usize,
        y: &mut Vec<f32>,
        hn: &mut Vec<f32>,
        cn: &mut Vec<f32>,
    ) -> Result<(), ModelError> {
        let (layers, hidden) = (self.info.layers, self.info.hidden);
        let shapes = [
            [batch, frames, AUDIO_BINS],
            [batch, frames, FT_VALUES],
            [layers, batch, hidden],
            [layers, batch, hidden],
        ];
        let tensor = |k: usize| TensorRef::from_array_view((shapes[k], inputs[k]));
        let [a, b, c, d] = self.input_order;
        let outputs =
            self.session
                .run(ort::inputs![tensor(a)?, tensor(b)?, tensor(c)?, tensor(d)?])?;
        let take =
            |name: &'static str, want: usize, into: &mut Vec<f32>| -> Result<(), ModelError> {
                let value = outputs.get(name).ok_or(ModelError::Missing(name))?;
                let (_, v) = value.try_extract_tensor::<f32>()?;
                if v.len() != want {
                    return Err(ModelError::OutputShape {
                        name,
                        got: v.len(),
                        want,
                    });
                }
                into.clear();
                into.extend_from_slice(v);
                Ok(())
            };
        take(tensors::H_AIR_MM, batch * frames, y)?;
        take(tensors::HN, layers * batch * hidden, hn)?;
        take(tensors::CN, layers * batch * hidden, cn)
    }

    /// One streaming step for the rows of `batch` (see [`StepBatch`]): its
    /// states are laid out `[layers, B, hidden]` for the session and back.
    pub fn step_batch(&mut self, batch: &mut StepBatch) -> Result<(), ModelError> {
        let rows = batch.rows();
        if rows == 0 {
            batch.y.clear();
            return Ok(());
        }
        let (layers, hidden) = (self.info.layers, self.info.hidden);
        if batch.state_len() != layers * hidden {
            return Err(ModelError::StateShape {
                got: batch.state_len(),
                want: layers * hidden,
            });
        }
        let (mut h0, mut c0) = (std::mem::take(&mut self.h0), std::mem::take(&mut self.c0));
        let (mut hn, mut cn) = (std::mem::take(&mut self.hn), std::mem::take(&mut self.cn));
        h0.resize(layers * rows * hidden, 0.0);
        c0.resize(layers * rows * hidden, 0.0);
        for b in 0..rows {
            for l in 0..layers {
                let (dst, src) = ((l * rows + b) * hidden, (b * layers + l) * hidden);
                h0[dst..dst + hidden].copy_from_slice(&batch.h[src..src + hidden]);
                c0[dst..dst + hidden].copy_from_slice(&batch.c[src..src + hidden]);
            }
        }
        let r = self.run_into(
            [&batch.audio, &batch.ft, &h0, &c0],
            rows,
            1,
            &mut batch.y,
            &mut hn,
            &mut cn,
        );
        if r.is_ok() {
            for b in 0..rows {
                for l in 0..layers {
                    let (src, dst) = ((l * rows + b) * hidden, (b * layers + l) * hidden);
                    batch.h[dst..dst + hidden].copy_from_slice(&hn[src..src + hidden]);
                    batch.c[dst..dst + hidden].copy_from_slice(&cn[src..src + hidden]);
                }
            }
        }
        (self.h0, self.c0, self.hn, self.cn) = (h0, c0, hn, cn);
        r
    }

    /// One streaming step for a batch of cells: frame `b` (audio 257, F/T 48)
    /// advances `states[b]`; returns each cell's H_a in mm.
    pub fn step(
        &mut self,
        frames: &[(&[f32], &[f32])],
        states: &mut [&mut LstmState],
    ) -> Result<Vec<f32>, ModelError> {
        assert_eq!(frames.len(), states.len(), "one state per frame");
        let mut batch = StepBatch::default();
        for ((a, f), s) in frames.iter().zip(states.iter()) {
            batch.push(a, f, s);
        }
        self.step_batch(&mut batch)?;
        for (b, s) in states.iter_mut().enumerate() {
            batch.state_into(b, s);
        }
        Ok(batch.y)
    }

    /// Window mode: `frames` frames (row-major audio and F/T) from a zero
    /// state; returns the estimate at every frame.
    pub fn window(
        &mut self,
        audio: &[f32],
        ft: &[f32],
        frames: usize,
    ) -> Result<Vec<f32>, ModelError> {
        let zero = self.zero_state();
        let (mut y, mut hn, mut cn) = (Vec::new(), Vec::new(), Vec::new());
        self.run_into(
            [
                audio.get(..frames * AUDIO_BINS).unwrap_or(audio),
                ft.get(..frames * FT_VALUES).unwrap_or(ft),
                &zero.h,
                &zero.c,
            ],
            1,
            frames,
            &mut y,
            &mut hn,
            &mut cn,
        )?;
        Ok(y)
    }
}

/// The engine's seam, through the inherent methods above.
impl Model for OnnxModel {
    type Error = ModelError;

    fn id(&self) -> &str {
        &self.id
    }

    fn norm(&self) -> Normalization {
        self.info.norm
    }

    fn zero_state(&self) -> LstmState {
        OnnxModel::zero_state(self)
    }

    fn step(
        &mut self,
        frames: &[(&[f32], &[f32])],
        states: &mut [&mut LstmState],
    ) -> Result<Vec<f32>, ModelError> {
        OnnxModel::step(self, frames, states)
    }

    fn step_batch(&mut self, batch: &mut StepBatch) -> Result<(), ModelError> {
        OnnxModel::step_batch(self, batch)
    }

    fn window(&mut self, audio: &[f32], ft: &[f32], frames: usize) -> Result<Vec<f32>, ModelError> {
        OnnxModel::window(self, audio, ft, frames)
    }
}
