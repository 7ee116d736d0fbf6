//! Reading recordings back: every message decoded against its stream's type,
//! grouped per cell, in log-time order.

use std::collections::BTreeMap;
use std::path::Path;

use pour_proto::Message;
use pour_proto::keys::{self, CellId, Key, Stream};
use pour_proto::v1::*;

use crate::METADATA_ATTACHMENT;

#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("reading {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path} is not a readable MCAP file: {source}")]
    Mcap {
        path: String,
        source: mcap::McapError,
    },
    #[error("{path}: channel {topic} has schema {found:?}, expected {expected}")]
    Schema {
        path: String,
        topic: String,
        found: String,
        expected: String,
    },
    #[error("{path}: message {sequence} on {topic} does not decode: {source}")]
    Decode {
        path: String,
        topic: String,
        sequence: u32,
        source: prost::DecodeError,
    },
    #[error("{path}: expected one cell, found {found}")]
    CellCount { path: String, found: usize },
}

/// Everything one cell published in a recording.
#[derive(Debug, Clone, Default)]
pub struct PourRecording {
    pub metadata: Option<PourMetadata>,
    pub audio: Vec<AudioFrame>,
    pub ft: Vec<WrenchBatch>,
    pub scale: Vec<ScaleReading>,
    pub truth: Vec<GroundTruth>,
    pub estimates: Vec<HeightEstimate>,
    pub status: Vec<PourStatus>,
    pub profiles: Vec<ContainerProfile>,
    pub commands: Vec<PourCommand>,
    pub robot: Vec<RobotState>,
    /// Log time (ns) of every message above, per stream, in file order.
    pub times_ns: BTreeMap<&'static str, Vec<u64>>,
}

/// A whole file: its cells, and messages on topics this crate does not know.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    pub cells: BTreeMap<CellId, PourRecording>,
    pub metadata: Option<PourMetadata>,
    pub skipped_messages: usize,
    /// Read with [`Recording::recover`]: the file ended early (a recorder
    /// killed before it finished) at this reason; what came before is kept.
    pub truncated: Option<String>,
}

/// The full protobuf name of a stream's messages (the MCAP schema name);
/// its one home is `pour-proto`.
pub use pour_proto::schema_name;

impl Recording {
    pub fn read(path: &Path) -> Result<Self, ReadError> {
        let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// Parses a file held in memory; `name` is used in errors.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self, ReadError> {
        Self::parse(bytes, name, false)
    }

    /// Reads what a recorder wrote before it died: a file without its
    /// summary and end, cut anywhere. Every complete chunk is kept; where
    /// the file ends early is in [`Recording::truncated`].
    pub fn recover(path: &Path) -> Result<Self, ReadError> {
        let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&bytes, &path.display().to_string(), true)
    }

    fn parse(bytes: &[u8], name: &str, tolerant: bool) -> Result<Self, ReadError> {
        let mcap_err = |source| ReadError::Mcap {
            path: name.to_owned(),
            source,
        };
        let options = if tolerant {
            mcap::read::Options::IgnoreEndMagic.into()
        } else {
            Default::default()
        };
        let mut out = Recording::default();
        let records =
            mcap::read::LinearReader::new_with_options(bytes, options).map_err(mcap_err)?;
        for record in records {
            match record {
                Ok(mcap::records::Record::Attachment { header, data, .. })
                    if header.name == METADATA_ATTACHMENT =>
                {
                    out.metadata = PourMetadata::decode(&data[..]).ok();
                }
                Ok(_) => {}
                Err(_) if tolerant => break,
                Err(e) => return Err(mcap_err(e)),
            }
        }
        let messages = mcap::MessageStream::new_with_options(bytes, options).map_err(mcap_err)?;
        for message in messages {
            let message = match message {
                Ok(m) => m,
                Err(e) if tolerant => {
                    out.truncated = Some(e.to_string());
                    break;
                }
                Err(e) => return Err(mcap_err(e)),
            };
            let topic = &message.channel.topic;
            let Ok(Key::Stream { cell, stream }) = keys::parse(topic) else {
                out.skipped_messages += 1;
                continue;
            };
            let found = message
                .channel
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default();
            let expected = schema_name(stream);
            if found != expected {
                return Err(ReadError::Schema {
                    path: name.to_owned(),
                    topic: topic.clone(),
                    found,
                    expected,
                });
            }
            let decode_err = |source| ReadError::Decode {
                path: name.to_owned(),
                topic: topic.clone(),
                sequence: message.sequence,
                source,
            };
            let data = &message.data[..];
            let rec = out.cells.entry(cell).or_default();
            match stream {
                Stream::Audio => rec
                    .audio
                    .push(AudioFrame::decode(data).map_err(decode_err)?),
                Stream::Ft => rec.ft.push(WrenchBatch::decode(data).map_err(decode_err)?),
                Stream::Scale => rec
                    .scale
                    .push(ScaleReading::decode(data).map_err(decode_err)?),
                Stream::Truth => rec
                    .truth
                    .push(GroundTruth::decode(data).map_err(decode_err)?),
                Stream::EstHeight => rec
                    .estimates
                    .push(HeightEstimate::decode(data).map_err(decode_err)?),
                Stream::Status => rec
                    .status
                    .push(PourStatus::decode(data).map_err(decode_err)?),
                Stream::Profile => rec
                    .profiles
                    .push(ContainerProfile::decode(data).map_err(decode_err)?),
                Stream::Cmd => rec
                    .commands
                    .push(PourCommand::decode(data).map_err(decode_err)?),
                Stream::Robot => rec
                    .robot
                    .push(RobotState::decode(data).map_err(decode_err)?),
            }
            rec.times_ns
                .entry(stream.suffix())
                .or_default()
                .push(message.log_time);
        }
        if let Some(meta) = &out.metadata {
            for rec in out.cells.values_mut() {
                rec.metadata = Some(meta.clone());
            }
        }
        Ok(out)
    }
}

impl PourRecording {
    /// Reads a file that holds exactly one cell (a dataset pour).
    pub fn read(path: &Path) -> Result<Self, ReadError> {
        let rec = Recording::read(path)?;
        let found = rec.cells.len();
        let mut cells = rec.cells.into_values();
        match (cells.next(), found) {
            (Some(cell), 1) => Ok(cell),
            _ => Err(ReadError::CellCount {
                path: path.display().to_string(),
                found,
            }),
        }
    }
}
