//! Helpers of the end-to-end tests (`tests/tests/`): the workspace's
//! binaries as child processes that die with the test, a watcher of a cell's
//! streams, the arrivals of a whole site, waiting with a deadline, and
//! network namespaces ([`netns`]), and the engine with a simulated cell in
//! one loop without Zenoh ([`inproc`]).
//!
//! The binaries are the ones `cargo test --workspace` (`make test`) builds
//! next to the test executables; a test run alone needs
//! `cargo build -p pour-edge -p pour-inference` first.

pub mod fuzz;
pub mod inproc;
pub mod netns;

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pour_proto::keys::{self, CellId, Key, Stream};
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

/// A fresh command key file (mode 0600) for `cells` of `site`, removed
/// when dropped: what `pour-edge keygen` writes.
#[derive(Debug)]
pub struct CommandKeys {
    pub path: PathBuf,
    pub ring: pour_proto::auth::Keyring,
}

impl CommandKeys {
    pub fn new(site: &str, cells: &[&str]) -> Self {
        let mut ring = pour_proto::auth::Keyring::default();
        for cell in cells {
            let id = CellId::new(site, cell).expect("a valid cell id");
            ring.insert(
                id,
                pour_proto::auth::CommandKey::generate().expect("random bytes"),
            );
        }
        static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!("pour-e2e-{}-{n}.keys", std::process::id()));
        let _ = std::fs::remove_file(&path);
        pour_zenoh::keyfile::create(&path, &ring).expect("writing the command keys");
        Self { path, ring }
    }

    /// `--command-keys PATH`, for a child's arguments.
    pub fn args(&self) -> [&str; 2] {
        [
            "--command-keys",
            self.path.to_str().expect("a UTF-8 temp path"),
        ]
    }
}

impl Drop for CommandKeys {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// This test's own session as the site's Zenoh router, on a free loopback
/// port; the endpoint is what children connect to ([`client_of`]).
pub async fn router_here() -> (Session, String) {
    let endpoint = pour_zenoh::free_loopback_endpoint().expect("a free loopback port");
    let router = pour_zenoh::open(&pour_zenoh::ZenohArgs {
        mode: Some("router".into()),
        listen: vec![endpoint.clone()],
        no_multicast_scouting: true,
        ..pour_zenoh::ZenohArgs::default()
    })
    .await
    .expect("a router session on loopback");
    (router, endpoint)
}

/// The flags that make a child process a client of the router at `endpoint`.
pub fn client_of(endpoint: &str) -> [&str; 5] {
    [
        "--mode",
        "client",
        "--no-multicast-scouting",
        "--connect",
        endpoint,
    ]
}

/// `pour-edge sim`: simulated `cells` of site `lab` holding `containers`
/// (catalogue ids, comma-separated, one per cell in turn), each refilled a
/// second after its pour ends, as a client of the router at `endpoint`.
pub fn spawn_sim(endpoint: &str, keys: &CommandKeys, cells: &[&str], containers: &str) -> Child {
    let cells = cells.join(",");
    let args = [
        &["sim"][..],
        &client_of(endpoint),
        &keys.args(),
        &["--site", "lab", "--cells", &cells],
        &["--containers", containers, "--repeat-after", "1"],
    ]
    .concat();
    Child::spawn("pour-edge", &args)
}

/// A child process killed (SIGKILL) when dropped.
#[derive(Debug)]
pub struct Child(pub std::process::Child);

impl Child {
    /// Starts `name` from the repository's root, its output discarded
    /// unless `POUR_E2E_VERBOSE` is set.
    pub fn spawn(name: &str, args: &[&str]) -> Self {
        Self::spawn_program(&binary(name), args, None)
    }

    /// Starts `program` (inside network namespace `netns` if given, through
    /// `ip netns exec`) from the repository's root.
    pub fn spawn_program(program: &std::path::Path, args: &[&str], netns: Option<&str>) -> Self {
        let verbose = std::env::var_os("POUR_E2E_VERBOSE").is_some();
        let out = || {
            if verbose {
                Stdio::inherit()
            } else {
                Stdio::null()
            }
        };
        let mut cmd = match netns {
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(program);
                c
            }
            None => Command::new(program),
        };
        let child = cmd
            .args(args)
            .current_dir(repo())
            .stdout(out())
            .stderr(out())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", program.display()));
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

/// Arrivals of every cell of a site, by cell name: estimates (instants) and
/// statuses (instant, status).
#[derive(Debug, Default)]
pub struct Heard {
    pub estimates: std::collections::HashMap<String, Vec<Instant>>,
    pub statuses: std::collections::HashMap<String, Vec<(Instant, PourStatus)>>,
}

impl Heard {
    /// The longest silence in `cell`'s estimates between `from` and `to`.
    pub fn longest_gap(&self, cell: &str, from: Instant, to: Instant) -> Duration {
        let times = self.estimates.get(cell).map(Vec::as_slice).unwrap_or(&[]);
        let mut last = from;
        let mut gap = Duration::ZERO;
        for &t in times.iter().filter(|t| **t > from && **t < to) {
            gap = gap.max(t - last);
            last = t;
        }
        gap.max(to.saturating_duration_since(last))
    }

    /// The newest status of `cell`.
    pub fn last_status(&self, cell: &str) -> Option<PourStatus> {
        self.statuses
            .get(cell)
            .and_then(|v| v.last())
            .map(|(_, s)| s.clone())
    }
}

/// Subscriptions filling a [`Heard`]; dropping it stops them.
#[derive(Debug)]
pub struct SiteWatch {
    pub heard: Arc<Mutex<Heard>>,
    _subs: Vec<Subscriber<()>>,
}

fn cell_name(key: &str) -> Option<String> {
    match keys::parse(key) {
        Ok(Key::Stream { cell, .. }) => Some(cell.cell().to_owned()),
        _ => None,
    }
}

impl SiteWatch {
    pub async fn start(session: &Session, site: &str) -> anyhow::Result<Self> {
        let heard = Arc::new(Mutex::new(Heard::default()));
        let h = heard.clone();
        let est = session
            .declare_subscriber(keys::stream_of_all_cells(Some(site), Stream::EstHeight)?)
            .callback(move |s| {
                if let (Some(c), Ok(mut h)) = (cell_name(s.key_expr().as_str()), h.lock()) {
                    h.estimates.entry(c).or_default().push(Instant::now());
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let h = heard.clone();
        let status = session
            .declare_subscriber(keys::stream_of_all_cells(Some(site), Stream::Status)?)
            .callback(move |s| {
                let key = s.key_expr().as_str();
                if let (Some(c), Ok(st), Ok(mut h)) = (
                    cell_name(key),
                    decode::<PourStatus>(key, s.payload()),
                    h.lock(),
                ) {
                    h.statuses.entry(c).or_default().push((Instant::now(), st));
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(Self {
            heard,
            _subs: vec![est, status],
        })
    }
}

/// The autopilot on site `lab` resting only 0.3 s between pours, so a test
/// sees many.
pub async fn brisk_pilot(
    session: &Session,
    ended: tokio::sync::mpsc::UnboundedSender<pour_demo::autopilot::FinishedPour>,
) -> pour_demo::pilot::Pilot {
    let cfg = pour_demo::autopilot::AutopilotConfig {
        rest_ns: 300_000_000,
    };
    pour_demo::pilot::start(session.clone(), "lab", cfg, ended)
        .await
        .expect("the autopilot starts")
}
