//! The service's settings, in a module of their own so the shell's parts
//! read them without importing the composition root.

use std::path::PathBuf;
use std::sync::Arc;

use pour_proto::auth::Keyring;
use std::time::Duration;

use crate::engine::EngineConfig;

/// Service settings.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// Site to serve; `None` serves every site.
    pub site: Option<String>,
    pub model: PathBuf,
    pub workers: usize,
    pub engine: EngineConfig,
    /// SQLite pour log; `None` keeps it in memory.
    pub pour_log: Option<PathBuf>,
    /// Controller and aligner timers.
    pub tick: Duration,
    /// Per-worker queue of sensor data, in messages and in payload bytes
    /// (data beyond either is dropped and counted; operators' messages have
    /// a queue of their own).
    pub queue: usize,
    pub queue_bytes: usize,
    /// How long a worker gathers messages before it runs a batch: the
    /// queueing delay bought for larger batches (at most 2 ms).
    pub batch_window: Duration,
    /// This process's id among the site's inference workers: with a site,
    /// the workers share the cells ([`crate::handover`]); `None` serves
    /// every cell it hears (one service per site, or every site).
    pub worker: Option<String>,
    /// The cells' command keys: every robot command is signed with its
    /// cell's (`pour_proto::auth`). `None` sends them unsigned, which only
    /// a bridge in `--insecure-lab` obeys.
    pub command_keys: Option<Arc<Keyring>>,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            site: None,
            model: PathBuf::from("models/mpnet.onnx"),
            workers: 1,
            engine: EngineConfig::default(),
            pour_log: None,
            tick: Duration::from_millis(5),
            queue: 1 << 16,
            queue_bytes: 32 << 20,
            batch_window: Duration::from_millis(1),
            worker: None,
            command_keys: None,
        }
    }
}
