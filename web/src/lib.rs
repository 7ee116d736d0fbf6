//! The web gateway: what operators see and touch. It talks to the rest of the
//! system only through Zenoh.
//!
//! - [`view`]: every cell as heard on Zenoh, as JSON views, with
//!   [`course`]: each cell's pour so far, for a dashboard opened mid-pour,
//!   and [`reading`]: what its estimate may be shown as. Sans-IO.
//! - [`auth`]: bearer tokens (argon2 hashes, each verified once), roles,
//!   rate limits; [`guard`]: the middleware that verifies tokens off the
//!   async workers, refuses floods of bad ones per address, changes from
//!   other origins, and event streams beyond a cap; [`session`]: sign-in
//!   cookies, so that the dashboard's event streams need no open reads.
//! - [`history`]: pour history merged from several workers. Sans-IO.
//! - [`signals`]: a cell's spectrogram and F/T in bounded rings, read by
//!   each watcher from its own cursor. Sans-IO. [`signal_store`]: which
//!   cells' pours are recorded (at most 32, from their start, for a view
//!   opened mid-pour), and the subscriptions that feed them.
//! - [`link`]: the Zenoh side: subscribers feeding the view, queries to the
//!   inference service and the agents.
//! - [`api`]: routes, handlers, layers and the OpenAPI document (with
//!   [`openapi`]: the refusals of the layers, documented on every route);
//!   [`sse`]: live streams; [`error`]: JSON errors;
//!   [`catalogue`]: the container catalogue; [`calibration`]: containers'
//!   end corrections, read and reset.
//! - [`report`]: a finished pour's report and its course as CSV;
//!   [`alarms`]: faults and aborts, and operators' acknowledgements;
//!   [`figures`]: the site's figures over a window.
//! - [`metrics`]: the gateway's Prometheus metrics at `/metrics`.
//! - [`serve`]: the TCP side: header and idle timeouts, a connection cap.
//! - [`foxglove`]: Foxglove live, every cell's streams as protobuf channels
//!   of a Foxglove WebSocket server, subscribed on Zenoh only while a client
//!   subscribes; its decisions (cells, caps, `--foxglove`) in
//!   [`foxglove::plan`], the spectrogram images in [`foxglove::waterfall`]
//!   and the handshake's bounds and old subprotocol name in
//!   [`foxglove::door`], sans-IO cores.

pub mod alarms;
pub mod api;
pub mod auth;
pub mod calibration;
pub mod catalogue;
pub mod course;
pub mod error;
pub mod figures;
pub mod foxglove;
pub mod guard;
pub mod history;
pub mod link;
pub mod metrics;
pub mod openapi;
pub mod reading;
pub mod report;
pub mod serve;
pub mod session;
pub mod signal_store;
pub mod signals;
pub mod sse;
pub mod view;
