//! Writing a pour: one channel per Zenoh key, schemas from the descriptor set.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use pour_proto::v1::PourMetadata;
use pour_proto::{FILE_DESCRIPTOR_SET, Message, Name};

use crate::{METADATA_ATTACHMENT, METADATA_MEDIA_TYPE, PROFILE};

#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("creating {path}: {source}")]
    Create {
        path: String,
        source: std::io::Error,
    },
    #[error("writing MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("syncing the file to disk: {0}")]
    Sync(std::io::Error),
}

/// Writes `pour.v1` messages into an MCAP file.
pub struct PourWriter<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    /// Channel id per (topic, full message name).
    channels: HashMap<(String, String), u16>,
    /// Schema id per full message name.
    schemas: HashMap<String, u16>,
    sequences: HashMap<u16, u32>,
}

impl<W: Write + Seek> std::fmt::Debug for PourWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PourWriter")
            .field("channels", &self.channels.len())
            .finish()
    }
}

impl PourWriter<BufWriter<File>> {
    /// Creates (or truncates) a file.
    pub fn create(path: &Path) -> Result<Self, WriteError> {
        let file = File::create(path).map_err(|source| WriteError::Create {
            path: path.display().to_string(),
            source,
        })?;
        Self::new(BufWriter::new(file))
    }

    /// Creates a file that must not exist yet (a recording is never overwritten).
    pub fn create_new(path: &Path) -> Result<Self, WriteError> {
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|source| WriteError::Create {
                path: path.display().to_string(),
                source,
            })?;
        Self::new(BufWriter::new(file))
    }

    /// Completes the file and waits until it is on the disk.
    pub fn finish_synced(self) -> Result<(), WriteError> {
        let file = self
            .finish()?
            .into_inner()
            .map_err(|e| WriteError::Sync(e.into_error()))?;
        file.sync_all().map_err(WriteError::Sync)
    }
}

impl<W: Write + Seek> PourWriter<W> {
    /// zstd-compressed chunks of up to 1 MiB, with summary and indexes.
    pub fn new(w: W) -> Result<Self, WriteError> {
        let mcap = mcap::WriteOptions::new()
            .profile(PROFILE)
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(1024 * 1024))
            .create(w)?;
        Ok(Self {
            mcap,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            sequences: HashMap::new(),
        })
    }

    fn channel(&mut self, topic: &str, schema_name: &str) -> Result<u16, WriteError> {
        let key = (topic.to_owned(), schema_name.to_owned());
        if let Some(&id) = self.channels.get(&key) {
            return Ok(id);
        }
        let schema = match self.schemas.get(schema_name) {
            Some(&id) => id,
            None => {
                let id = self
                    .mcap
                    .add_schema(schema_name, "protobuf", FILE_DESCRIPTOR_SET)?;
                self.schemas.insert(schema_name.to_owned(), id);
                id
            }
        };
        let id = self
            .mcap
            .add_channel(schema, topic, "protobuf", &BTreeMap::new())?;
        self.channels.insert(key, id);
        Ok(id)
    }

    /// Writes one message on `topic` (a Zenoh key) at acquisition time `time_ns`.
    pub fn write<M: Message + Name>(
        &mut self,
        topic: &str,
        time_ns: u64,
        msg: &M,
    ) -> Result<(), WriteError> {
        self.write_encoded(
            topic,
            &M::full_name(),
            time_ns,
            time_ns,
            &msg.encode_to_vec(),
        )
    }

    /// Writes an already encoded message of type `schema_name` (a full
    /// protobuf name): the live recorder keeps the bytes as they arrived.
    pub fn write_encoded(
        &mut self,
        topic: &str,
        schema_name: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let channel_id = self.channel(topic, schema_name)?;
        let seq = self.sequences.entry(channel_id).or_insert(0);
        *seq = seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *seq,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        self.mcap.write_to_known_channel(&header, data)?;
        Ok(())
    }

    /// Stores the pour's metadata (attachment plus a readable metadata record).
    pub fn write_metadata(&mut self, time_ns: u64, meta: &PourMetadata) -> Result<(), WriteError> {
        self.mcap.attach(&mcap::Attachment {
            log_time: time_ns,
            create_time: time_ns,
            name: METADATA_ATTACHMENT.into(),
            media_type: METADATA_MEDIA_TYPE.into(),
            data: meta.encode_to_vec().into(),
        })?;
        let container = meta
            .container
            .as_ref()
            .map(|c| c.id.clone())
            .unwrap_or_default();
        let fields: BTreeMap<String, String> = [
            ("recipe", meta.recipe.clone()),
            ("pour_index", meta.pour_index.to_string()),
            ("seed", meta.seed.to_string()),
            ("container", container),
            ("liquid", meta.liquid.clone()),
            ("noise", meta.noise_kind.clone()),
            ("snr_db", meta.snr_db.to_string()),
            ("site", meta.site.clone()),
            ("cell", meta.cell.clone()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v))
        .collect();
        self.mcap.write_metadata(&mcap::records::Metadata {
            name: "pour".into(),
            metadata: fields,
        })?;
        Ok(())
    }

    /// Ends the current chunk and flushes, so a crash after this loses nothing before it.
    pub fn flush(&mut self) -> Result<(), WriteError> {
        self.mcap.flush()?;
        Ok(())
    }

    /// Writes the summary and indexes; the file is complete afterwards.
    pub fn finish(mut self) -> Result<W, WriteError> {
        self.mcap.finish()?;
        Ok(self.mcap.into_inner())
    }
}
