//! Helpers of the end-to-end tests (`tests/tests/`): the workspace's
//! binaries as child processes that die with the test, a watcher of a cell's
//! streams, and waiting with a deadline.
//!
//! The binaries are the ones `cargo test --workspace` (`make test`) builds
//! next to the test executables; a test run alone needs
//! `cargo build -p pour-edge -p pour-inference` first.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::{GroundTruth, PourStatus};
use pour_zenoh::decode;
use pour_zenoh::zenoh::Session;
use pour_zenoh::zenoh::pubsub::Subscriber;

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A workspace binary built next to this test executable.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    let dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target/debug/deps");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is missing: run `make test`, or `cargo build -p pour-edge -p pour-inference` first",
        path.display()
    );
    path
}

/// A child process killed (SIGKILL) when dropped.
#[derive(Debug)]
pub struct Child(pub std::process::Child);

impl Child {
    /// Starts `name` from the repository's root, its output discarded
    /// unless `POUR_E2E_VERBOSE` is set.
    pub fn spawn(name: &str, args: &[&str]) -> Self {
        let verbose = std::env::var_os("POUR_E2E_VERBOSE").is_some();
        let out = || {
            if verbose {
                Stdio::inherit()
            } else {
                Stdio::null()
            }
        };
        let child = Command::new(binary(name))
            .args(args)
            .current_dir(repo())
            .stdout(out())
            .stderr(out())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Self(child)
    }

    pub fn kill(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Polls `f` every 50 ms until it gives a value or `timeout` passes.
pub async fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Some(v) = f() {
            return Some(v);
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    None
}

/// What a cell published, as received, with the arrival instant.
#[derive(Debug, Default)]
pub struct Seen {
    pub truth: Vec<(Instant, GroundTruth)>,
    pub status: Vec<(Instant, PourStatus)>,
    /// The sim agent's status JSON (`.../agents/sim`), latest.
    pub agent: Option<serde_json::Value>,
}

/// Subscribes to a cell's truth, status and sim-agent status.
#[derive(Debug)]
pub struct Watch {
    pub seen: Arc<Mutex<Seen>>,
    _subs: Vec<Subscriber<()>>,
}

impl Watch {
    pub async fn start(session: &Session, cell: &CellId) -> anyhow::Result<Self> {
        let seen = Arc::new(Mutex::new(Seen::default()));
        let mut subs = Vec::new();
        let s = seen.clone();
        subs.push(
            session
                .declare_subscriber(cell.stream(Stream::Truth))
                .callback(move |x| {
                    if let (Ok(t), Ok(mut s)) =
                        (decode::<GroundTruth>("truth", x.payload()), s.lock())
                    {
                        s.truth.push((Instant::now(), t));
                    }
                })
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?,
        );
        let s = seen.clone();
        subs.push(
            session
                .declare_subscriber(cell.stream(Stream::Status))
                .callback(move |x| {
                    if let (Ok(t), Ok(mut s)) =
                        (decode::<PourStatus>("status", x.payload()), s.lock())
                    {
                        s.status.push((Instant::now(), t));
                    }
                })
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?,
        );
        let s = seen.clone();
        subs.push(
            session
                .declare_subscriber(cell.agent_status("sim")?)
                .callback(move |x| {
                    let json = serde_json::from_slice(&x.payload().to_bytes()).ok();
                    if let (Some(j), Ok(mut s)) = (json, s.lock()) {
                        s.agent = Some(j);
                    }
                })
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?,
        );
        Ok(Self { seen, _subs: subs })
    }

    /// The newest truth.
    pub fn truth(&self) -> Option<GroundTruth> {
        self.seen
            .lock()
            .ok()
            .and_then(|s| s.truth.last().map(|(_, t)| *t))
    }

    /// The newest status.
    pub fn status(&self) -> Option<PourStatus> {
        self.seen
            .lock()
            .ok()
            .and_then(|s| s.status.last().map(|(_, t)| t.clone()))
    }
}
