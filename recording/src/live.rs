//! Recording live traffic, sans-IO: Zenoh samples (key, payload, arrival
//! time) in, MCAP files out. Payloads are checked against their stream's
//! type and kept byte for byte; what is not a `pour.v1` stream is counted,
//! not written. Chunks are closed and flushed twice a second, so a
//! recorder killed at any moment loses at most the last second and leaves a
//! file [`crate::Recording::recover`] reads. Files rotate by size or age;
//! memory stays bounded by one chunk.

use std::path::{Path, PathBuf};

use pour_proto::keys::{self, Key};

use crate::{PourWriter, WriteError, schema_name};

/// A chunk is closed and flushed this often, ns (twice a second: a killed
/// recorder loses less than one).
pub const FLUSH_NS: i64 = 500_000_000;

/// When a file is closed and the next begun.
#[derive(Debug, Clone, Copy)]
pub struct Rotation {
    /// Message bytes per file.
    pub max_bytes: u64,
    /// Age of a file (from its first message), ns.
    pub max_ns: i64,
}

impl Default for Rotation {
    fn default() -> Self {
        Self {
            max_bytes: 512 << 20,
            max_ns: 600_000_000_000,
        }
    }
}

/// What the recorder did, for its status and its summary line.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LiveStats {
    pub messages: u64,
    pub bytes: u64,
    /// Payloads that were not the key's message type.
    pub malformed: u64,
    /// Keys that are not `pour.v1` streams.
    pub skipped: u64,
    pub files_finished: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error(transparent)]
    Write(#[from] WriteError),
}

struct Open {
    writer: PourWriter<std::io::BufWriter<std::fs::File>>,
    path: PathBuf,
    first_ns: i64,
    bytes: u64,
    last_flush_ns: i64,
}

/// Writes a stream of samples into `{dir}/{prefix}-{n:04}.mcap` files, each
/// a new file (an existing one is never overwritten), synced to disk when it
/// is finished.
pub struct LiveRecorder {
    dir: PathBuf,
    prefix: String,
    rotation: Rotation,
    open: Option<Open>,
    next_index: u32,
    pub stats: LiveStats,
    /// Files completed so far (summary and index written).
    pub finished: Vec<PathBuf>,
}

impl std::fmt::Debug for LiveRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveRecorder")
            .field("dir", &self.dir)
            .field("stats", &self.stats)
            .finish()
    }
}

/// Whether `data` decodes as the stream's message type.
impl LiveRecorder {
    pub fn new(dir: &Path, prefix: &str, rotation: Rotation) -> Self {
        Self {
            dir: dir.to_owned(),
            prefix: prefix.to_owned(),
            rotation,
            open: None,
            next_index: 0,
            stats: LiveStats::default(),
            finished: Vec::new(),
        }
    }

    /// The file being written, if any.
    pub fn current(&self) -> Option<&Path> {
        self.open.as_ref().map(|o| o.path.as_path())
    }

    /// One sample as received at `now_ns`.
    pub fn push(&mut self, key: &str, data: &[u8], now_ns: i64) -> Result<(), LiveError> {
        let Ok(Key::Stream { stream, .. }) = keys::parse(key) else {
            self.stats.skipped += 1;
            return Ok(());
        };
        if !pour_proto::decodes(stream, data) {
            self.stats.malformed += 1;
            return Ok(());
        }
        let rotate = self.open.as_ref().is_some_and(|o| {
            o.bytes >= self.rotation.max_bytes || now_ns - o.first_ns >= self.rotation.max_ns
        });
        if rotate {
            self.finish_current()?;
        }
        if self.open.is_none() {
            // The next number no file has yet: a restarted recorder
            // goes on after the files of its earlier runs.
            let path = loop {
                let path = self
                    .dir
                    .join(format!("{}-{:04}.mcap", self.prefix, self.next_index));
                self.next_index += 1;
                if !path.exists() {
                    break path;
                }
            };
            self.open = Some(Open {
                writer: PourWriter::create_new(&path)?,
                path,
                first_ns: now_ns,
                bytes: 0,
                last_flush_ns: now_ns,
            });
        }
        if let Some(o) = self.open.as_mut() {
            let t = now_ns.max(0) as u64;
            o.writer
                .write_encoded(key, &schema_name(stream), t, t, data)?;
            o.bytes += data.len() as u64;
            self.stats.messages += 1;
            self.stats.bytes += data.len() as u64;
        }
        self.tick(now_ns)
    }

    /// Time passes: closes the chunk every [`FLUSH_NS`].
    pub fn tick(&mut self, now_ns: i64) -> Result<(), LiveError> {
        if let Some(o) = self.open.as_mut()
            && now_ns - o.last_flush_ns >= FLUSH_NS
        {
            o.writer.flush()?;
            o.last_flush_ns = now_ns;
        }
        Ok(())
    }

    fn finish_current(&mut self) -> Result<(), LiveError> {
        if let Some(o) = self.open.take() {
            o.writer.finish_synced()?;
            self.stats.files_finished += 1;
            self.finished.push(o.path);
        }
        Ok(())
    }

    /// Completes the current file (summary and index); returns every file written.
    pub fn finish(mut self) -> Result<Vec<PathBuf>, LiveError> {
        self.finish_current()?;
        Ok(self.finished)
    }
}
