//! The witnesses of the air column, and how much each has told the filter.

/// The witnesses of the air column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    Model = 0,
    Scale = 1,
    Physics = 2,
}
pub(super) const SOURCES: usize = 3;

/// How much of what the filter knows comes from each source, in [0, 1].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SourceWeights {
    pub model: f32,
    pub scale: f32,
    pub physics: f32,
}
