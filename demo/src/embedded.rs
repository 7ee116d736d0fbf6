//! The whole site in one process: simulated cells, the inference service,
//! the gateway and the autopilot, each on its own Zenoh session linked on
//! loopback (as separate processes would be), the service's session being
//! the one others connect to.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use pour_edge::bridge::{BridgeConfig, CommandAuth};
use pour_edge::sim_agent;
use pour_edge::simcell::{SimCell, SimCellConfig, container, noise_config};
use pour_inference::service::{self, Service, ServiceConfig};
use pour_proto::auth::{CommandKey, Keyring};
use pour_proto::keys::CellId;
use pour_web::api::{AppState, HttpConfig, router};
use pour_web::auth::{Auth, RateLimiter};
use pour_web::foxglove::{Bridge, Listen};
use pour_web::link::Link;
use pour_zenoh::ZenohArgs;
use tokio::sync::mpsc::UnboundedReceiver;

use crate::autopilot::{AutopilotConfig, FinishedPour};

/// What the demo runs.
#[derive(Debug, Clone)]
pub struct DemoConfig {
    pub site: String,
    /// (cell id, container: built-in number, name or JSON file).
    pub cells: Vec<(String, String)>,
    /// Noise kind (`none`, `ego`, `pr2`, `babble`, `music`, `wav:PATH`) and SNR, dB.
    pub noise: String,
    pub snr_db: f64,
    pub liquid: String,
    pub seed: u64,
    /// A finished pour's container is emptied this long after the robot is upright.
    pub repeat_after_s: f64,
    /// Set targets and start pours by itself.
    pub autopilot: Option<AutopilotConfig>,
    /// The service's Zenoh session: it listens (the demo's other sessions
    /// connect to its first endpoint; port 0: a free one) and may connect to
    /// more. Multicast scouting is always off: loopback only unless told.
    pub zenoh: ZenohArgs,
    pub http: SocketAddr,
    pub model: PathBuf,
    pub ui: PathBuf,
    pub pour_log: Option<PathBuf>,
    /// The Foxglove bridge: by default at 127.0.0.1:8765, skipped with a
    /// warning when the port is taken (the demo still starts).
    pub foxglove: Listen,
}

impl Default for DemoConfig {
    fn default() -> Self {
        Self {
            site: "demo".into(),
            cells: [("c1", "1"), ("c2", "2"), ("c3", "3"), ("c6", "6")]
                .map(|(c, k)| (c.to_owned(), k.to_owned()))
                .to_vec(),
            noise: "ego".into(),
            snr_db: 5.0,
            liquid: "water".into(),
            seed: 1,
            repeat_after_s: 3.0,
            autopilot: Some(AutopilotConfig::default()),
            zenoh: ZenohArgs {
                listen: vec!["tcp/127.0.0.1:7447".into()],
                ..ZenohArgs::loopback()
            },
            http: "127.0.0.1:8080"
                .parse()
                .unwrap_or(SocketAddr::from(([127, 0, 0, 1], 8080))),
            model: PathBuf::from("models/mpnet.onnx"),
            ui: PathBuf::from("web/ui"),
            pour_log: None,
            foxglove: Listen::default(),
        }
    }
}

/// The running demo; [`Demo::shutdown`] stops it.
#[derive(Debug)]
pub struct Demo {
    /// The dashboard.
    pub url: String,
    /// Where other Zenoh participants (agents, clients) can connect.
    pub zenoh_endpoint: String,
    /// Every pour that ends, as the autopilot saw it.
    pub pours: UnboundedReceiver<FinishedPour>,
    pub cells: Vec<CellId>,
    /// The Foxglove bridge, when it runs.
    pub foxglove: Option<Bridge>,
    stop: Arc<AtomicBool>,
    sim: Option<std::thread::JoinHandle<Result<Vec<sim_agent::Finished>>>>,
    server: tokio::task::JoinHandle<()>,
    _service: Service,
    _pilot: Option<crate::pilot::Pilot>,
}

/// A concrete endpoint for `listen` (port 0 becomes a free port).
fn concrete(listen: &str) -> Result<String> {
    if listen.ends_with(":0") {
        return pour_zenoh::free_loopback_endpoint().context("finding a free port");
    }
    Ok(listen.to_owned())
}

/// The simulated cells, each bridge holding its cell's key from `keys`.
fn sim_cells(cfg: &DemoConfig, keys: &mut Keyring) -> Result<Vec<(CellId, SimCell)>> {
    let noise = noise_config(&cfg.noise, cfg.snr_db)?;
    let liquid = pour_sim::material::Liquid::by_name(&cfg.liquid)?;
    let mut cells = Vec::new();
    for (i, (cell, spec)) in cfg.cells.iter().enumerate() {
        let id = CellId::new(&cfg.site, cell)?;
        let key = CommandKey::generate()?;
        keys.insert(id.clone(), key.clone());
        let auth = CommandAuth::Key {
            cell: id.clone(),
            key,
        };
        let sim = SimCell::new(
            SimCellConfig {
                container: container(spec).with_context(|| format!("container {spec:?}"))?,
                liquid,
                noise: noise.clone(),
                seed: cfg.seed.wrapping_add(i as u64 * 1_000_003),
                repeat_after_s: Some(cfg.repeat_after_s),
                bridge: BridgeConfig {
                    auth,
                    ..BridgeConfig::default()
                },
            },
            pour_zenoh::now_ns(),
        )?;
        cells.push((id, sim));
    }
    Ok(cells)
}

/// Starts everything; returns once the dashboard is listening.
pub async fn start(cfg: DemoConfig) -> Result<Demo> {
    anyhow::ensure!(
        cfg.model.is_file(),
        "no model at {} (run from the repository's root, or give --model)",
        cfg.model.display()
    );
    // Fresh keys every run, held in memory: only this service's commands
    // move the demo's robots, whoever else reaches its Zenoh port.
    let mut keys = Keyring::default();
    let cells = sim_cells(&cfg, &mut keys)?;
    let ids: Vec<CellId> = cells.iter().map(|(id, _)| id.clone()).collect();
    let mut hub_args = cfg.zenoh.clone();
    let first = hub_args
        .listen
        .first()
        .map_or("tcp/127.0.0.1:0", |s| s.as_str());
    let endpoint = concrete(first)?;
    match hub_args.listen.first_mut() {
        Some(l) => l.clone_from(&endpoint),
        None => hub_args.listen.push(endpoint.clone()),
    }
    hub_args.mode.get_or_insert_with(|| "peer".into());
    hub_args.no_multicast_scouting = true;
    let hub = pour_zenoh::open(&hub_args)
        .await
        .with_context(|| format!("listening on {endpoint} (is another demo running?)"))?;
    let joining_args = ZenohArgs::loopback_connecting(vec![endpoint.clone()]);
    let joining = || pour_zenoh::open(&joining_args);

    let service = service::start(
        hub,
        ServiceConfig {
            site: Some(cfg.site.clone()),
            model: cfg.model.clone(),
            pour_log: cfg.pour_log.clone(),
            command_keys: Some(Arc::new(keys)),
            ..ServiceConfig::default()
        },
    )
    .await
    .context("starting the inference service (ONNX Runtime: `make demo` sets ORT_DYLIB_PATH)")?;

    let gateway = joining().await?;
    let link = Link::start(gateway.clone(), &cfg.site).await?;
    let foxglove = pour_web::foxglove::start_as(cfg.foxglove, gateway, &cfg.site).await?;
    let state = Arc::new(AppState {
        link,
        auth: Auth::open(),
        limiter: RateLimiter::new(10, 5.0),
    });
    let http = HttpConfig {
        cors_origins: vec![],
        ui_dir: Some(cfg.ui.clone()),
        ..HttpConfig::default()
    };
    let listener = tokio::net::TcpListener::bind(cfg.http)
        .await
        .with_context(|| format!("binding {} (is another demo running?)", cfg.http))?;
    let addr = listener.local_addr()?;
    let app = router(state, &http);
    let limits = pour_web::serve::ConnectionLimits::default();
    let server = tokio::spawn(pour_web::serve::serve(
        listener,
        app,
        limits,
        std::future::pending(),
    ));

    let (tx, pours) = tokio::sync::mpsc::unbounded_channel();
    let pilot = match cfg.autopilot {
        Some(a) => Some(crate::pilot::start(joining().await?, &cfg.site, a, tx).await?),
        None => None,
    };

    let sim_session = joining().await?;
    let stop = Arc::new(AtomicBool::new(false));
    let sim = {
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("pour-sim".into())
            .spawn(move || sim_agent::run(&sim_session, cells, &stop))?
    };
    Ok(Demo {
        url: format!("http://{addr}/"),
        zenoh_endpoint: endpoint,
        pours,
        cells: ids,
        foxglove,
        stop,
        sim: Some(sim),
        server,
        _service: service,
        _pilot: pilot,
    })
}

impl Demo {
    /// Stops the cells (their robots first), then the rest.
    pub async fn shutdown(mut self) -> Result<Vec<sim_agent::Finished>> {
        self.stop.store(true, Ordering::Relaxed);
        let finished = match self.sim.take() {
            Some(t) => tokio::task::spawn_blocking(move || t.join())
                .await?
                .map_err(|_| anyhow::anyhow!("the simulation thread panicked"))??,
            None => Vec::new(),
        };
        self.server.abort();
        Ok(finished)
    }
}

impl Drop for Demo {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.server.abort();
    }
}
