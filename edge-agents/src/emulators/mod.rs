//! Stand-ins for the hardware a cell talks to, on loopback, for tests and
//! for exercising the real agents end to end without the hardware.

pub mod netft;
pub mod ur;
