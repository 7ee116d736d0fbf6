//! The agents that run at a robot cell, as one binary `pour-edge` with a
//! subcommand per agent.
//!
//! - [`args`]: the flags every agent shares (Zenoh options, site).
//! - [`replay`]: sans-IO playback of recorded streams as live ones.
//! - [`load`]: many replayed cells at once, to load the inference service.
//!
//! Every agent publishes the `pour.v1` messages of `docs/wire.md` on the keys
//! built by `pour_proto::keys`, stamps each with the acquisition time of its
//! samples, and holds a liveliness token `pour/v1/{site}/{cell}/alive/{agent}`
//! while it runs.

pub mod args;
pub mod load;
pub mod replay;
