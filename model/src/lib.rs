//! MP-Net and its baselines: networks, data, training, evaluation.
//!
//! - [`net`]: the candle networks (MP-Net, AP-Net, FT-Net) and the loss.
//! - [`init`]: initial weights drawn from the training seed.
//! - [`bptt`]: the LSTM's forward and backward pass by hand, for fast training.
//! - [`data`]: pours from pour.v1 MCAP files, aligned for training, and the
//!   dataset they came from by name (what a model's recipe records).
//! - [`augment`]: noise mixed at an SNR before the STFT; modality dropout.
//! - [`train`]: the training loop; in its modules the batch sampler and
//!   normalisation, the data-parallel backprop, and checkpoints on disk.
//! - [`eval`]: the paper's accuracy-within-threshold, windowed and stateful.
//! - [`export`]: ONNX export to the model contract.
//! - [`figures`]: the paper's Fig. 7 as markdown tables and [`plots`] (PNG).

pub mod augment;
pub mod bptt;
pub mod data;
pub mod eval;
pub mod export;
pub mod figures;
pub mod init;
pub mod net;
pub mod plots;
pub mod train;
