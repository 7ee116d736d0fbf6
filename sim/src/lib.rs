//! A simulated MP-Net pouring cell: the project's data source, closed-loop
//! test bench and the demo's default cell. Pure and deterministic from a
//! seed: no I/O, no clock (time advances only through [`Cell::step`]). Files
//! (datasets, renders, container JSON, noise WAVs) and the `pour-sim` command
//! live in the shell crate, `pour-sim-io`.
//!
//! Layout, from the physics up:
//! - [`container`]: target containers (the paper's nine), from the shared
//!   `pour_geometry` crate; [`material`]: how wall materials sound, liquids.
//! - [`source`]: the source bottle, its lip volume against tilt, weir flow.
//! - [`robot`]: the tilt trajectory and the stop motion.
//! - [`acoustics`] (with [`dsp`]): bubbles and jet noise through the
//!   air-column resonances; [`noise`]: interferers mixed at an SNR.
//! - [`sensors`]: force/torque sensor and scale.
//! - [`params`]: the domain-randomised parameters of one pour.
//! - [`cell`]: ties it together behind the step API.
//! - [`wire`]: a cell's output as the `pour.v1` messages a real cell publishes.
//! - [`dataset`]: recipes of the training and held-out sets.
//! - [`analysis`]: measuring what the simulator makes.
//!
//! `docs/sim.md` documents every parameter and its range.

pub mod acoustics;
pub mod analysis;
pub mod cell;
pub mod dataset;
pub mod dsp;
pub mod material;
pub mod noise;
pub mod params;
pub mod rng;
pub mod robot;
pub mod sensors;
pub mod source;
pub mod wire;

pub use cell::{Cell, OpenLoop, OpenLoopStop, Scenario, ScenarioError, StepOutput, Truth};
pub use material::{Liquid, Material};
pub use noise::{NoiseConfig, NoiseKind};
pub use pour_geometry::container;
pub use pour_geometry::{Container, ContainerError};
pub use robot::{RobotCommand, RobotPhase};
pub use source::SourceKind;
