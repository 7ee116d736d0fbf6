//! MP-Net through ONNX Runtime: one session per worker thread (intra-op
//! threads 1, no spinning), in streaming mode (one step per hop for a batch
//! of cells, each with its own LSTM state) or window mode (the latest frames
//! re-run from a zero state, as the paper's robot did).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::environment::Environment;
use ort::session::Session;
use ort::value::Tensor;
use pour_features::contract::{AUDIO_BINS, FT_VALUES, ModelInfo, Normalization, tensors};
use pour_features::onnx::{ModelFileError, check_model};

pub use crate::model::LstmState;
use crate::model::Model;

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

/// `h_air_mm`, `hn`, `cn` of one call.
type Outputs = (Vec<f32>, Vec<f32>, Vec<f32>);

/// A loaded model file and its session.
#[derive(Debug)]
pub struct OnnxModel {
    session: Session,
    pub info: ModelInfo,
    /// Shown on every estimate: file stem and version.
    pub id: String,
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
        Ok(Self {
            session,
            id: format!("{name}@{}", info.version),
            info,
        })
    }

    pub fn zero_state(&self) -> LstmState {
        let n = self.info.layers * self.info.hidden;
        LstmState {
            h: vec![0.0; n],
            c: vec![0.0; n],
        }
    }

    fn run(
        &mut self,
        audio: Vec<f32>,
        ft: Vec<f32>,
        h0: Vec<f32>,
        c0: Vec<f32>,
        batch: usize,
        frames: usize,
    ) -> Result<Outputs, ModelError> {
        let (layers, hidden) = (self.info.layers, self.info.hidden);
        let dims = |a: usize, b: usize, c: usize| vec![a as i64, b as i64, c as i64];
        let outputs = self.session.run(ort::inputs![
            tensors::AUDIO => Tensor::from_array((dims(batch, frames, AUDIO_BINS), audio))?,
            tensors::FT => Tensor::from_array((dims(batch, frames, FT_VALUES), ft))?,
            tensors::H0 => Tensor::from_array((dims(layers, batch, hidden), h0))?,
            tensors::C0 => Tensor::from_array((dims(layers, batch, hidden), c0))?,
        ])?;
        let take = |name: &'static str, want: usize| -> Result<Vec<f32>, ModelError> {
            let (_, v) = outputs[name].try_extract_tensor::<f32>()?;
            if v.len() != want {
                return Err(ModelError::OutputShape {
                    name,
                    got: v.len(),
                    want,
                });
            }
            Ok(v.to_vec())
        };
        Ok((
            take(tensors::H_AIR_MM, batch * frames)?,
            take(tensors::HN, layers * batch * hidden)?,
            take(tensors::CN, layers * batch * hidden)?,
        ))
    }

    /// One streaming step for a batch of cells: frame `b` (audio 257, F/T 48)
    /// advances `states[b]`; returns each cell's H_a in mm.
    pub fn step(
        &mut self,
        frames: &[(&[f32], &[f32])],
        states: &mut [&mut LstmState],
    ) -> Result<Vec<f32>, ModelError> {
        let batch = frames.len();
        assert_eq!(batch, states.len(), "one state per frame");
        if batch == 0 {
            return Ok(Vec::new());
        }
        let (layers, hidden) = (self.info.layers, self.info.hidden);
        let mut audio = Vec::with_capacity(batch * AUDIO_BINS);
        let mut ft = Vec::with_capacity(batch * FT_VALUES);
        for (a, f) in frames {
            audio.extend_from_slice(&a[..AUDIO_BINS]);
            ft.extend_from_slice(&f[..FT_VALUES]);
        }
        // States are [layers, B, hidden]: layer-major across the batch.
        let mut h0 = vec![0.0; layers * batch * hidden];
        let mut c0 = vec![0.0; layers * batch * hidden];
        for (b, s) in states.iter().enumerate() {
            for l in 0..layers {
                let dst = (l * batch + b) * hidden;
                h0[dst..dst + hidden].copy_from_slice(&s.h[l * hidden..(l + 1) * hidden]);
                c0[dst..dst + hidden].copy_from_slice(&s.c[l * hidden..(l + 1) * hidden]);
            }
        }
        let (y, hn, cn) = self.run(audio, ft, h0, c0, batch, 1)?;
        for (b, s) in states.iter_mut().enumerate() {
            for l in 0..layers {
                let src = (l * batch + b) * hidden;
                s.h[l * hidden..(l + 1) * hidden].copy_from_slice(&hn[src..src + hidden]);
                s.c[l * hidden..(l + 1) * hidden].copy_from_slice(&cn[src..src + hidden]);
            }
        }
        Ok(y)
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
        let (layers, hidden) = (self.info.layers, self.info.hidden);
        debug_assert_eq!(zero.h.len(), layers * hidden);
        let (y, _, _) = self.run(
            audio[..frames * AUDIO_BINS].to_vec(),
            ft[..frames * FT_VALUES].to_vec(),
            zero.h,
            zero.c,
            1,
            frames,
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

    fn window(&mut self, audio: &[f32], ft: &[f32], frames: usize) -> Result<Vec<f32>, ModelError> {
        OnnxModel::window(self, audio, ft, frames)
    }
}
