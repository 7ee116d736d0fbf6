//! Why the service cannot start: its own module, so the shell's parts
//! (e.g. [`crate::membership`]) need not import the composition root that
//! uses them.

use crate::pourlog::LogError;
use crate::runner::ModelError;

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Log(#[from] LogError),
    #[error(transparent)]
    Key(#[from] pour_proto::keys::KeyError),
    #[error("Zenoh: {0}")]
    Zenoh(String),
    /// Another service already controls these cells.
    #[error("{0}")]
    Conflict(String),
}

/// A Zenoh (or thread) error as a [`ServiceError`].
pub(crate) fn zerr(e: impl std::fmt::Display) -> ServiceError {
    ServiceError::Zenoh(e.to_string())
}
