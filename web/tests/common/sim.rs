//! A site on loopback Zenoh for the dashboard's tests: the real inference
//! service with the committed model, and cell `c1` simulated in closed loop
//! (container 1, water) on its own thread until the site is dropped.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use pour_edge::bridge::BridgeConfig;
use pour_edge::sim_agent;
use pour_edge::simcell::{SimCell, SimCellConfig, container};
use pour_inference::service::{self, ServiceConfig};
use pour_proto::keys::CellId;
use pour_web::api::{AppState, HttpConfig, router};
use pour_web::auth::{Auth, RateLimiter};
use pour_web::link::Link;
use pour_zenoh::now_ns;
use pour_zenoh::zenoh::Session;

use super::browser::repo;

pub struct SimSite {
    /// The session of the service and the simulated cell.
    pub hub: Session,
    /// The gateway's session.
    pub gw: Session,
    pub stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    _svc: service::Service,
}

impl SimSite {
    /// The site, its service keeping its pour log at `pour_log` if given.
    pub async fn start(seed: u64, pour_log: Option<PathBuf>) -> Self {
        let (hub, gw) = pour_zenoh::loopback_pair().await.unwrap();
        let svc = service::start(
            hub.clone(),
            ServiceConfig {
                site: Some("lab".into()),
                model: repo().join("models/mpnet.onnx"),
                pour_log,
                ..ServiceConfig::default()
            },
        )
        .await
        .expect("the service starts (ORT_DYLIB_PATH set by make test)");
        let sim = SimCell::new(
            SimCellConfig {
                container: container("1").unwrap(),
                liquid: pour_sim::material::Liquid::WATER,
                noise: None,
                seed,
                repeat_after_s: None,
                bridge: BridgeConfig::default(),
            },
            now_ns(),
        )
        .unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (stop, s) = (stop.clone(), hub.clone());
            let id = CellId::new("lab", "c1").unwrap();
            std::thread::spawn(move || {
                let _ = sim_agent::run(&s, vec![(id, sim)], &stop);
            })
        };
        Self {
            hub,
            gw,
            stop,
            thread: Some(thread),
            _svc: svc,
        }
    }

    /// The gateway's router over this site, every call open.
    pub async fn app(&self, ui: bool) -> axum::Router {
        let link = Link::start(self.gw.clone(), "lab").await.unwrap();
        let state = Arc::new(AppState {
            link,
            auth: Auth::open(),
            limiter: RateLimiter::new(10, 5.0),
        });
        let http = HttpConfig {
            ui_dir: ui.then(|| repo().join("web/ui")),
            ..HttpConfig::default()
        };
        router(state, &http)
    }

    /// The gateway with the dashboard, served on a loopback port.
    pub async fn serve_ui(&self) -> std::net::SocketAddr {
        let app = self.app(true).await;
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        tokio::spawn(async move { axum::serve(listener, app).await });
        addr
    }
}

impl Drop for SimSite {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
