//! The model seam: what the [`Engine`](crate::engine::Engine) needs of a
//! model, and nothing of how it runs. The ONNX runner implements it
//! ([`crate::runner::OnnxModel`]); tests bring small pure models, so the
//! engine's batching and control are tested without ONNX Runtime.

use pour_features::contract::{AUDIO_BINS, FT_VALUES, Normalization};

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

    /// [`Model::step`] on the rows of `batch`, which the engine keeps from
    /// round to round: a model that overrides this (the ONNX runner does)
    /// costs the engine no allocation per row. This default goes through
    /// `step`, allocating as it does.
    fn step_batch(&mut self, batch: &mut StepBatch) -> Result<(), Self::Error> {
        let rows = batch.rows();
        let mut states: Vec<LstmState> = (0..rows).map(|b| batch.state(b)).collect();
        let frames: Vec<(&[f32], &[f32])> = (0..rows).map(|b| batch.inputs(b)).collect();
        let mut refs: Vec<&mut LstmState> = states.iter_mut().collect();
        let y = self.step(&frames, &mut refs)?;
        batch.y.clear();
        batch.y.extend_from_slice(&y);
        for (b, s) in states.iter().enumerate() {
            batch.set_state(b, s);
        }
        Ok(())
    }

    /// Window mode: `frames` frames (row-major audio and F/T) from a zero
    /// state; returns the estimate at every frame.
    fn window(&mut self, audio: &[f32], ft: &[f32], frames: usize)
    -> Result<Vec<f32>, Self::Error>;
}

/// One round of streaming steps, row `b` being one cell's frame and state;
/// the engine keeps it from round to round, so once its buffers have grown
/// to the largest batch a round allocates nothing.
#[derive(Debug, Default)]
pub struct StepBatch {
    /// `[rows, AUDIO_BINS]` and `[rows, FT_VALUES]`, row-major.
    pub audio: Vec<f32>,
    pub ft: Vec<f32>,
    /// Each row's state (`[rows, state_len]`, `h` and `c` as in
    /// [`LstmState`]): the state before the step, then the one after.
    pub h: Vec<f32>,
    pub c: Vec<f32>,
    /// Each row's `H_a`, mm, once stepped.
    pub y: Vec<f32>,
    rows: usize,
    state_len: usize,
}

impl StepBatch {
    /// Empties the batch, keeping its buffers.
    pub fn clear(&mut self) {
        self.audio.clear();
        self.ft.clear();
        self.h.clear();
        self.c.clear();
        self.y.clear();
        self.rows = 0;
    }

    /// Adds a row: one frame's inputs (audio bins, F/T block) and its
    /// cell's state (every row's state the same length).
    pub fn push(&mut self, audio: &[f32], ft: &[f32], state: &LstmState) {
        debug_assert!(self.rows == 0 || state.h.len() == self.state_len);
        self.state_len = state.h.len();
        self.audio.extend_from_slice(&audio[..AUDIO_BINS]);
        self.ft.extend_from_slice(&ft[..FT_VALUES]);
        self.h.extend_from_slice(&state.h);
        self.c.extend_from_slice(&state.c);
        self.rows += 1;
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Length of one row's `h` (and `c`).
    pub fn state_len(&self) -> usize {
        self.state_len
    }

    /// Row `b`'s audio bins and F/T block.
    pub fn inputs(&self, b: usize) -> (&[f32], &[f32]) {
        (
            &self.audio[b * AUDIO_BINS..(b + 1) * AUDIO_BINS],
            &self.ft[b * FT_VALUES..(b + 1) * FT_VALUES],
        )
    }

    /// Row `b`'s state, copied out into `state`.
    pub fn state_into(&self, b: usize, state: &mut LstmState) {
        let r = b * self.state_len..(b + 1) * self.state_len;
        state.h.clear();
        state.h.extend_from_slice(&self.h[r.clone()]);
        state.c.clear();
        state.c.extend_from_slice(&self.c[r]);
    }

    /// Row `b`'s state, as a new [`LstmState`].
    pub fn state(&self, b: usize) -> LstmState {
        let mut s = LstmState {
            h: Vec::new(),
            c: Vec::new(),
        };
        self.state_into(b, &mut s);
        s
    }

    /// Sets row `b`'s state.
    pub fn set_state(&mut self, b: usize, state: &LstmState) {
        let r = b * self.state_len..(b + 1) * self.state_len;
        self.h[r.clone()].copy_from_slice(&state.h);
        self.c[r].copy_from_slice(&state.c);
    }
}
