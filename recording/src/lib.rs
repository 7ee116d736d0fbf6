//! The project's one recording format: MCAP files whose channels are the
//! Zenoh keys of `docs/wire.md`, whose messages are `pour.v1` protobuf, and
//! whose schemas carry the embedded descriptor set, so Foxglove and any
//! protobuf reader can open them. The simulator's datasets, the live
//! recorder and the training pipeline all go through this crate.
//!
//! - [`write`]: [`PourWriter`], chunked and compressed, one channel per key.
//! - [`read`]: [`PourRecording::read`], every stream decoded, in time order;
//!   [`Recording::recover`] for a file whose recorder died.
//! - [`live`]: [`live::LiveRecorder`], live samples to rotating files,
//!   flushed every second.
//!
//! A pour's [`pour_proto::v1::PourMetadata`] is stored as the attachment
//! [`METADATA_ATTACHMENT`], and its headline fields as the MCAP metadata
//! record `pour`, readable without protobuf.

pub mod live;
pub mod read;
pub mod write;

pub use read::{PourRecording, ReadError, Recording, schema_name};
pub use write::{PourWriter, WriteError};

/// Name of the attachment holding the encoded `PourMetadata`.
pub const METADATA_ATTACHMENT: &str = "pour.v1.PourMetadata";
/// Media type of that attachment.
pub const METADATA_MEDIA_TYPE: &str = "application/x-protobuf; messageType=pour.v1.PourMetadata";
/// MCAP profile written into every file's header.
pub const PROFILE: &str = "pour.v1";
