//! MP-Net and its baselines: networks, data, training, evaluation.
//!
//! - [`net`]: the candle networks (MP-Net, AP-Net, FT-Net) and the loss.

pub mod net;
