//! The paper's preprocessing, in one place for every consumer.
//!
//! Training, the inference service, the simulator's tests and its spectrogram
//! export all link this crate, so there is exactly one STFT in the project.
//!
//! - [`contract`]: the model contract (tensor names, feature geometry,
//!   metadata keys, normalisation); `docs/model-contract.md` explains it.
//! - [`onnx`]: ONNX protobuf types and the contract check of a model file.
//! - [`frames`]: normalised model frames (dB spectra, F/T blocks), streaming
//!   and per clip.
//! - [`resample`]: native microphone rates to the model's 16 kHz.
//! - [`resonance`]: the air column's first resonance f1 per frame (sub-bin,
//!   comb over odd harmonics, salience), tracked across frames, and the
//!   quarter-wave physics from f1 to the air column; `docs/resonance.md`.
//! - [`stft`]: short-time Fourier transform (batch and streaming, same frames)
//!   and the dB conversion with a fixed floor.

pub mod approx;
pub mod contract;
pub mod frames;
pub mod onnx;
pub mod resample;
pub mod resonance;
pub mod stft;
