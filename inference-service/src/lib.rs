//! The central inference service, in layers (as tokio's mini-redis): pure
//! cores first, then the model runner, then the thin Zenoh shell.
//!
//! - [`align`]: one cell's audio and F/T become model frames by acquisition
//!   time (reordering, gaps, held F/T). Sans-IO.
//! - [`shape`]: container geometry from a `ContainerSpec` (volume, height,
//!   air-column conversions).
//! - [`controller`]: the pour state machine (stop rule, outliers, stalls,
//!   heartbeats, target validation). Sans-IO.
//! - [`profile`]: container profile reconstruction from mass and height
//!   (robust quadratic fit). Sans-IO.
//! - [`cell`]: one cell's pipeline (aligner, smoothing, controller, profile).
//! - [`shard`]: which worker of a site serves which cell (rendezvous
//!   hashing over the live workers). Sans-IO.
//! - [`handover`]: when a worker takes or lets go of a cell, and what
//!   happens to a pour whose worker died. Sans-IO.
//! - [`stats`]: per-cell and per-worker counters, JSON and Prometheus text.
//! - [`pourlog`]: the SQLite pour log.
//! - [`runner`]: the ONNX model through ort (streaming step, 4 s window).
//! - [`engine`]: one worker's cells and their batched model calls. No I/O.
//! - `router`: which worker thread hears a cell (ownership, then a hash
//!   of its id).
//! - [`service`]: the Zenoh shell (subscribers, queryables, publishers,
//!   worker threads); `ingest`: its sensor subscribers; `publish`: its
//!   publications and the pour log's writes; [`membership`]: its worker token, the site's live
//!   workers and the shared pour records; [`queries`]: what its queryables answer; [`metrics`]:
//!   the Prometheus endpoint; [`error`]: why it cannot start.

pub mod align;
pub mod cell;
pub mod controller;
mod declared;
pub mod engine;
pub mod error;
pub mod handover;
mod ingest;
pub mod membership;
pub mod metrics;
pub mod pourlog;
pub mod profile;
mod publish;
pub mod queries;
mod router;
pub mod runner;
pub mod service;
pub mod shape;
pub mod shard;
pub mod stats;
