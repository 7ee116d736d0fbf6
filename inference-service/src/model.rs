//! The model seam: what the [`Engine`](crate::engine::Engine) needs of a
//! model, and nothing of how it runs. The ONNX runner implements it
//! ([`crate::runner::OnnxModel`]); tests bring small pure models, so the
//! engine's batching and control are tested without ONNX Runtime.

use pour_features::contract::Normalization;

/// One cell's recurrent state, `[layers * hidden]` each. A new pour starts
/// from zeros ([`crate::cell::CellPipeline::command`]).
#[derive(Debug, Clone, PartialEq)]
pub struct LstmState {
    pub h: Vec<f32>,
    pub c: Vec<f32>,
}

/// A streaming height model: frames of normalised audio bins and F/T in,
/// the air column (`H_a`, mm) out.
pub trait Model {
    type Error: std::error::Error;

    /// Shown on every estimate (e.g. the file stem and version).
    fn id(&self) -> &str;

    /// The feature normalisation the model expects its frames in.
    fn norm(&self) -> Normalization;

    /// The state a cell starts from, and every pour.
    fn zero_state(&self) -> LstmState;

    /// One streaming step for a batch of cells: frame `b` (audio bins, F/T
    /// block) advances `states[b]`; returns each cell's `H_a` in mm.
    fn step(
        &mut self,
        frames: &[(&[f32], &[f32])],
        states: &mut [&mut LstmState],
    ) -> Result<Vec<f32>, Self::Error>;

    /// Window mode: `frames` frames (row-major audio and F/T) from a zero
    /// state; returns the estimate at every frame.
    fn window(&mut self, audio: &[f32], ft: &[f32], frames: usize)
    -> Result<Vec<f32>, Self::Error>;
}
