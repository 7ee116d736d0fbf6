//! The paper's robot experiments (Sec. V) in simulation, closed loop and
//! faster than real time.
//!
//! - [`trial`]: one pour, sans-IO: the edge agent's simulated cell (robot
//!   bridge included), the inference engine with an ONNX model through ort,
//!   the pour controller; the result against the simulator's ground truth.
//! - [`studies`]: the eight studies and shape prediction as condition grids.
//! - [`study`]: the (model, trial) jobs of a study, run on a thread pool.
//! - [`shape`]: a reconstructed profile against the true one.
//! - [`report`]: tables shaped like the paper's, and figures.
//! - [`suite`]: the whole report, with the targets checked.
//! - [`sweep`]: a validation sweep on seeds of its own, where settings are
//!   chosen (the studies then check the choice).
//!
//! `pour-experiments run` runs them all and writes `docs/results/experiments.md`.

pub mod report;
pub mod shape;
pub mod studies;
pub mod study;
pub mod suite;
pub mod sweep;
pub mod trial;
