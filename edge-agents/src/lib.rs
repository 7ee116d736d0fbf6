//! The agents that run at a robot cell, as one binary `pour-edge` with a
//! subcommand per agent.
//!
//! - [`args`]: the flags every agent shares (Zenoh options, site).
//! - [`replay`]: sans-IO playback of recorded streams as live ones;
//!   [`replay_agent`]: a recording played back onto Zenoh.
//! - [`record_agent`]: a site's streams into rotating MCAP files.
//! - [`load`]: many replayed cells at once, to load the inference service.
//! - [`bridge`]: the robot bridge's core (commands, deadman). Sans-IO.
//! - [`simcell`]: one simulated cell: physics, wire encoding, bridge. Sans-IO.
//! - [`sim_agent`]: simulated cells in real time over Zenoh.
//! - [`ur`] and [`robot_agent`]: the robot bridge in front of a Universal
//!   Robots arm (URScript over TCP 30002).
//! - [`mic`]: microphone frames (resampling, sample-count time). Sans-IO;
//!   [`mic_agent`]: capture through cpal (ALSA) with a reconnect loop.
//! - [`netft`] and [`netft_agent`]: ATI Net F/T over RDT/UDP.
//! - [`scale`] and [`scale_agent`]: serial bench scales (configurable lines).
//! - [`wire`]: a cell's four streams in one order, and their encoding. Sans-IO.
//! - [`publisher`]: declared publishers, the way every agent publishes.
//! - [`shutdown`]: Ctrl-C, the one way every agent stops.
//! - [`status`]: every agent's counters on `pour/v1/{site}/{cell}/agents/{agent}`.
//! - [`emulators`]: hardware stand-ins on loopback (UR secondary interface,
//!   Net F/T box).
//!
//! Each agent's module owns its subcommand: the flags (`MicArgs`,
//! `SimArgs`, ...), their conversion into the agent's configuration, and
//! `execute`, which runs the agent until Ctrl-C; `main.rs` only dispatches.
//!
//! Every agent publishes the `pour.v1` messages of `docs/wire.md` on the keys
//! built by `pour_proto::keys`, stamps each with the acquisition time of its
//! samples, and holds a liveliness token `pour/v1/{site}/{cell}/alive/{agent}`
//! while it runs.

pub mod args;
pub mod bridge;
pub mod emulators;
pub mod load;
pub mod mic;
pub mod mic_agent;
pub mod netft;
pub mod netft_agent;
pub mod publisher;
pub mod record_agent;
pub mod replay;
pub mod replay_agent;
pub mod robot_agent;
pub mod scale;
pub mod scale_agent;
pub mod shutdown;
pub mod sim_agent;
pub mod simcell;
pub mod status;
pub mod ur;
pub mod wire;
