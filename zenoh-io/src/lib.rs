//! Zenoh plumbing shared by every binary of the product.
//!
//! - [`ZenohArgs`]: the flags every binary accepts, as in Zenoh's own
//!   examples: `--mode`, `--connect`, `--listen`, `--no-multicast-scouting`,
//!   `--config`.
//! - [`open`]: a session from those flags.
//! - [`decode`] / [`encode`]: protobuf payloads, with errors that say what
//!   arrived on which key.
//! - [`init_logging`]: the structured logs every binary writes to stderr.
//! - [`now_ns`]: the wall clock every acquisition time and deadline is read
//!   from; [`steady_now_ns`]: the same, but never stepping (the service's
//!   timers).
//! - [`keyfile`]: the command keys of a site, from a file only its owner reads.
//!
//! Key expressions are built only in `pour_proto::keys`.

use std::path::PathBuf;
use std::time::{SystemTime, UNIX_EPOCH};

pub mod keyfile;

pub use zenoh;
use zenoh::{Config, Session};

/// Wall-clock now, ns since the Unix epoch: the time base of every
/// acquisition time, deadline and pour record on the wire.
pub fn now_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

/// A clock that never steps: the wall clock when the process first asked,
/// advanced by the monotonic clock since. The service times stalls, stops
/// and settling by it, so an NTP step of the host's clock cannot hide a
/// stall nor cut a pour short.
pub fn steady_now_ns() -> i64 {
    static START: std::sync::OnceLock<(std::time::Instant, i64)> = std::sync::OnceLock::new();
    let (at, wall) = START.get_or_init(|| (std::time::Instant::now(), now_ns()));
    wall.saturating_add(i64::try_from(at.elapsed().as_nanos()).unwrap_or(i64::MAX))
}

/// Zenoh options common to every binary.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ZenohArgs {
    /// Zenoh mode: peer (the default; links directly with other peers),
    /// client (through a router) or router.
    #[arg(long, value_parser = ["peer", "client", "router"])]
    pub mode: Option<String>,
    /// Endpoints to connect to, e.g. tcp/10.0.0.2:7447 (repeatable).
    #[arg(short = 'e', long)]
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(short = 'l', long)]
    pub listen: Vec<String>,
    /// Do not discover peers by UDP multicast (use with --connect/--listen).
    #[arg(long)]
    pub no_multicast_scouting: bool,
    /// A Zenoh JSON5 configuration file; the flags above override it.
    #[arg(short = 'c', long)]
    pub config: Option<PathBuf>,
}

/// Why a session could not be configured or opened.
#[derive(Debug, thiserror::Error)]
pub enum ZenohError {
    #[error("reading Zenoh config {path}: {reason}")]
    ConfigFile { path: PathBuf, reason: String },
    #[error("Zenoh config {key} = {value}: {reason}")]
    ConfigValue {
        key: &'static str,
        value: String,
        reason: String,
    },
    #[error("opening the Zenoh session: {0}")]
    Open(String),
}

impl ZenohArgs {
    /// Loopback-only peer settings for tests and the embedded demo: no
    /// multicast, listening on 127.0.0.1 with an OS-chosen port.
    pub fn loopback() -> Self {
        Self {
            mode: Some("peer".into()),
            listen: vec!["tcp/127.0.0.1:0".into()],
            no_multicast_scouting: true,
            ..Self::default()
        }
    }

    /// Loopback peer that connects to `endpoints` (e.g. another session's locators).
    pub fn loopback_connecting(endpoints: Vec<String>) -> Self {
        Self {
            connect: endpoints,
            ..Self::loopback()
        }
    }

    pub fn to_config(&self) -> Result<Config, ZenohError> {
        let mut config = match &self.config {
            Some(path) => Config::from_file(path).map_err(|e| ZenohError::ConfigFile {
                path: path.clone(),
                reason: e.to_string(),
            })?,
            None => Config::default(),
        };
        let mut set = |key: &'static str, value: String| -> Result<(), ZenohError> {
            config
                .insert_json5(key, &value)
                .map_err(|e| ZenohError::ConfigValue {
                    key,
                    value,
                    reason: e.to_string(),
                })
        };
        if let Some(mode) = &self.mode {
            set("mode", json(mode))?;
        }
        if !self.connect.is_empty() {
            set("connect/endpoints", json_list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            set("listen/endpoints", json_list(&self.listen))?;
        }
        if self.no_multicast_scouting {
            set("scouting/multicast/enabled", "false".into())?;
        }
        Ok(config)
    }
}

fn json(s: &str) -> String {
    serde_json::Value::String(s.to_owned()).to_string()
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::Array(
        items
            .iter()
            .map(|s| serde_json::Value::String(s.clone()))
            .collect(),
    )
    .to_string()
}

/// Opens a session with these options.
pub async fn open(args: &ZenohArgs) -> Result<Session, ZenohError> {
    let config = args.to_config()?;
    zenoh::open(config)
        .await
        .map_err(|e| ZenohError::Open(e.to_string()))
}

/// A `tcp/127.0.0.1:PORT` endpoint on a port free right now, so that tests
/// and the embedded demo can make one session listen where others connect.
pub fn free_loopback_endpoint() -> std::io::Result<String> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(format!("tcp/{}", listener.local_addr()?))
}

/// Two sessions linked on loopback only: the first listens on a free port,
/// the second connects to it (tests and the embedded demo).
pub async fn loopback_pair() -> Result<(Session, Session), ZenohError> {
    let endpoint = free_loopback_endpoint().map_err(|e| ZenohError::Open(e.to_string()))?;
    let first = open(&ZenohArgs {
        listen: vec![endpoint.clone()],
        ..ZenohArgs::loopback()
    })
    .await?;
    let second = open(&ZenohArgs::loopback_connecting(vec![endpoint])).await?;
    Ok((first, second))
}

/// A payload that is not the expected message.
#[derive(Debug, Clone, thiserror::Error)]
#[error("malformed {type_name} on {key}: {reason}")]
pub struct DecodeError {
    pub key: String,
    pub type_name: &'static str,
    pub reason: String,
}

/// Structured logs (tracing) to stderr, so stdout stays for what a binary
/// prints for people or scripts. `RUST_LOG` overrides `default_filter`.
pub fn init_logging(default_filter: &str) {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| default_filter.into()),
        )
        .init();
}

/// Decodes a protobuf payload received on `key`.
pub fn decode<M: prost::Message + Default>(
    key: &str,
    payload: &zenoh::bytes::ZBytes,
) -> Result<M, DecodeError> {
    let bytes = payload.to_bytes();
    M::decode(bytes.as_ref()).map_err(|e| DecodeError {
        key: key.to_owned(),
        type_name: std::any::type_name::<M>()
            .rsplit("::")
            .next()
            .unwrap_or("message"),
        reason: e.to_string(),
    })
}

/// Encodes a message for a put or a reply.
pub fn encode<M: prost::Message>(msg: &M) -> Vec<u8> {
    msg.encode_to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_become_config_entries() {
        let args = ZenohArgs {
            mode: Some("client".into()),
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: vec![],
            no_multicast_scouting: true,
            config: None,
        };
        let c = args.to_config().unwrap();
        let text = format!("{c}");
        assert!(text.contains("client"), "{text}");
        assert!(text.contains("tcp/127.0.0.1:7447"));
    }

    #[test]
    fn a_missing_config_file_is_a_clear_error() {
        let args = ZenohArgs {
            config: Some("/nonexistent/zenoh.json5".into()),
            ..ZenohArgs::default()
        };
        let e = args.to_config().unwrap_err().to_string();
        assert!(e.contains("/nonexistent/zenoh.json5"), "{e}");
    }

    #[test]
    fn bad_payloads_name_the_key_and_type() {
        let payload = zenoh::bytes::ZBytes::from(vec![0xff, 0xff, 0xff]);
        // Any key: decode only names it in the error.
        let e = decode::<prost_types_free::Dummy>("some/key", &payload).unwrap_err();
        assert!(e.to_string().contains("some/key"));
        assert!(e.to_string().contains("Dummy"));
    }

    mod prost_types_free {
        #[derive(Clone, PartialEq, prost::Message)]
        pub struct Dummy {
            #[prost(uint64, tag = "1")]
            pub x: u64,
        }
    }
}
