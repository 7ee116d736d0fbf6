//! The central inference service, in layers (as tokio's mini-redis): pure
//! cores first, then the model runner, then the thin Zenoh shell.
//!
//! - [`align`]: one cell's audio and F/T become model frames by acquisition
//!   time (reordering, gaps, held F/T). Sans-IO.
//! - container geometry from a `ContainerSpec` (volume, height, air-column
//!   conversions) is `pour_geometry::ContainerShape`, shared with the
//!   simulator and the gateway.
//! - [`controller`]: the pour state machine (stop rule, outliers, stalls,
//!   heartbeats, target validation). Sans-IO.
//! - [`profile`]: container profile reconstruction from mass and height
//!   (robust quadratic fit). Sans-IO.
//! - [`height`]: the estimate the stop rule reads: a Kalman filter on H_a
//!   and its rate once the flow is established, fusing the model, the scale
//!   and the first resonance. Sans-IO.
//! - [`cell`]: one cell's pipeline (aligner, height filter, controller, profile).
//! - [`shard`]: which worker of a site serves which cell (rendezvous
//!   hashing over the live workers). Sans-IO.
//! - [`handover`]: when a worker takes or lets go of a cell, and what
//!   happens to a pour whose worker died. Sans-IO.
//! - [`stats`]: per-cell and per-worker counters, JSON and Prometheus text.
//! - [`pourlog`]: the SQLite pour log.
//! - [`model`]: what the engine needs of a model (zero state, a batched
//!   step, a window): the seam between the engine and the runner.
//! - [`runner`]: the ONNX model through ort (streaming step, 4 s window).
//! - [`engine`]: one worker's cells and their batched model calls; its
//!   `slot` what each kind of message does to a cell. No I/O.
//! - [`offline`]: the same pipeline over a recorded pour's samples, for
//!   `pour-model track`. No I/O.
//!
//! The Zenoh shell, one part per file:
//!
//! - [`service`]: the composition root ([`service::start`]), and its
//!   settings (`config`) and errors ([`error`]).
//! - `ingest`: the sensor subscribers; a new cell is asked for its
//!   description and has its keys declared (`declared`).
//! - [`queries`]: the queryables and their answers (targets, commands,
//!   container choices, pour history).
//! - [`calibrations`]: the containers' end corrections, from the pour log
//!   to the workers' engines, and the queryable that reads or resets them.
//! - `router`: which worker thread hears a cell (ownership, then a hash of
//!   its id); the only way in to the workers.
//! - `worker`: the worker threads, each looping over one [`engine::Engine`]
//!   (restarted, and counted, if one panics).
//! - `publish`: the workers' outputs onto the cells' keys (robot commands
//!   signed with the cell's key), ended pours into the pour log on a thread
//!   of its own.
//! - `report`: the stats task (merged snapshots, once a second);
//!   [`metrics`]: the Prometheus endpoint.
//! - [`membership`]: with a site and a worker id, this worker's token, the
//!   site's live workers and the shared pour records.
//! - `exclusive`: one controller per cell: a duplicate worker id, or an
//!   unsharded service beside sharded workers, is refused at start.

pub mod align;
pub mod calibrations;
pub mod cell;
mod config;
pub mod controller;
mod declared;
pub mod engine;
pub mod error;
mod exclusive;
pub mod handover;
pub mod height;
mod ingest;
pub mod membership;
pub mod metrics;
pub mod model;
pub mod offline;
pub mod pourlog;
pub mod profile;
mod publish;
pub mod queries;
mod report;
mod router;
pub mod runner;
pub mod service;
pub mod shard;
pub mod stats;
mod worker;
