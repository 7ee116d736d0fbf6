//! The geometry of target containers, in one place for every crate that
//! needs it: the simulator fills them, the inference service converts
//! between air column, liquid height and volume, the gateway lists them.
//! Pure: no I/O, no clock.
//!
//! Layout:
//! - [`shape`]: a solid of revolution from a piecewise-linear profile, with
//!   exact frustum volumes and their inverse.
//! - [`material`]: wall materials.
//! - [`container`]: a validated, named container (shape, material, mass)
//!   and its `pour.v1.ContainerSpec`.
//! - [`builtin`]: the nine containers of the MP-Net robot experiments.

pub mod builtin;
pub mod container;
pub mod material;
pub mod shape;

pub use container::{Container, ContainerError};
pub use material::{Material, UnknownMaterial};
pub use shape::{ContainerShape, ShapeError};
