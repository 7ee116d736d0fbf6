//! The embedded demo: a whole pouring site in one process, and the
//! autopilot that plays its operator.
//!
//! - [`autopilot`]: sans-IO; decides when a simulated cell pours next and to
//!   what target, and reports each ended pour against the simulator's truth.
//! - [`pilot`]: the autopilot over Zenoh (statuses and truth in, targets out).
//! - [`embedded`]: simulated cells (`pour-edge`'s sim agent), the inference
//!   service and the gateway, each on its own loopback Zenoh session.
//!
//! The binary `pour-demo` runs [`embedded`] (the README's first command) or,
//! with `autopilot`, only the operator, for the demo as separate processes
//! (`scripts/demo-distributed.sh`).

pub mod autopilot;
pub mod embedded;
pub mod pilot;
