//! The central inference service, in layers (as tokio's mini-redis):
//!
//! - [`align`]: one cell's audio and F/T become model frames by acquisition
//!   time (reordering, gaps, held F/T). Sans-IO.
pub mod align;
pub mod controller;
pub mod shape;
