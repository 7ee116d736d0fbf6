//! `pour-edge robot`: the robot bridge of one cell in front of a Universal
//! Robots arm. Pour commands arrive on the cell's `cmd` key; the bridge
//! ([`crate::bridge`]) decides, the URScript link ([`crate::ur`]) acts. The
//! deadman is checked every 5 ms, and every `speedj` expires on the
//! controller by itself, so the arm stops even if this process dies.

use std::time::Duration;

use anyhow::Result;
use pour_proto::keys::{CellId, Stream};
use pour_proto::v1::{CommandKind, PourCommand};
use pour_zenoh::zenoh::Session;
use pour_zenoh::{decode, encode};

use crate::args::SiteArgs;
use crate::bridge::{Bridge, BridgeConfig, BridgeStats, CommandAuth, Motion};
use crate::shutdown;
use crate::ur::{UrLink, UrMotion};
use pour_zenoh::keyfile::CommandKeyArgs;
use pour_zenoh::now_ns;

pub const AGENT: &str = "robot";
const TICK: Duration = Duration::from_millis(5);

/// The flags of `pour-edge robot`.
#[derive(clap::Args, Debug)]
pub struct RobotArgs {
    #[command(flatten)]
    pub site: SiteArgs,
    #[command(flatten)]
    pub keys: CommandKeyArgs,
    /// Cell id.
    #[arg(long)]
    pub cell: String,
    /// The robot's secondary client interface, host:port.
    #[arg(long, default_value = "192.168.1.10:30002")]
    pub robot: String,
    /// Joint that tilts the bottle (0-5; 5 is wrist 3).
    #[arg(long, default_value_t = 5)]
    pub joint: usize,
    /// Tilt speed while pouring, rad/s.
    #[arg(long, default_value_t = 0.15)]
    pub tilt_speed: f64,
    /// Deceleration of stopj, rad/s^2.
    #[arg(long, default_value_t = 2.0)]
    pub stop_decel: f64,
}

impl RobotArgs {
    pub fn config(&self) -> Result<RobotConfig> {
        let (joint, tilt_speed) = (self.joint, self.tilt_speed);
        anyhow::ensure!(joint < 6, "--joint must be 0-5, not {joint}");
        anyhow::ensure!(
            tilt_speed.is_finite() && tilt_speed.abs() <= 1.0,
            "--tilt-speed must be within +-1 rad/s"
        );
        let cell = self.site.cell(&self.cell)?;
        let auth = CommandAuth::for_cell(self.keys.keyring()?.as_ref(), &cell)?;
        Ok(RobotConfig {
            cell,
            robot_addr: self.robot.clone(),
            motion: UrMotion {
                joint,
                speed_rad_s: tilt_speed,
                stop_decel_rad_s2: self.stop_decel,
                ..UrMotion::default()
            },
            bridge: BridgeConfig {
                auth,
                ..BridgeConfig::default()
            },
        })
    }

    /// `pour-edge robot`: bridges until Ctrl-C, then prints the report.
    pub async fn execute(self) -> Result<()> {
        let cfg = self.config()?;
        let session = pour_zenoh::open(&self.site.zenoh).await?;
        let report = run(session, cfg, shutdown::ctrl_c()).await?;
        println!("{report:?}");
        Ok(())
    }
}

#[derive(Debug, Clone)]
pub struct RobotConfig {
    pub cell: CellId,
    /// `host:port` of the robot's secondary interface.
    pub robot_addr: String,
    pub motion: UrMotion,
    pub bridge: BridgeConfig,
}

/// What the agent did, when it stops.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RobotReport {
    pub bridge: BridgeStats,
    pub malformed: u64,
    pub scripts_sent: u64,
    pub send_failures: u64,
}

async fn act(link: &mut UrLink, script: String, what: &str) {
    if let Err(e) = link.send(&script).await
        && link.failures.is_power_of_two()
    {
        tracing::error!(failures = link.failures, "{what}: {e}");
    }
}

/// Publishes the bridge's [`RobotState`](pour_proto::v1::RobotState) when
/// one is due (or `periodic`); true if it did.
async fn report_state(session: &Session, key: &str, bridge: &mut Bridge, periodic: bool) -> bool {
    let Some(state) = bridge.report(now_ns(), periodic) else {
        return false;
    };
    if let Err(e) = session.put(key, encode(&state)).await {
        tracing::warn!("publishing the robot's state: {e}");
    }
    true
}

/// Runs until `shutdown` resolves (in `pour-edge`: [`crate::shutdown::ctrl_c`]).
pub async fn run(
    session: Session,
    cfg: RobotConfig,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<RobotReport> {
    let sub = session
        .declare_subscriber(cfg.cell.stream(Stream::Cmd))
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to commands: {e}"))?;
    let _token = session
        .liveliness()
        .declare_token(cfg.cell.liveliness(AGENT)?)
        .await
        .map_err(|e| anyhow::anyhow!("declaring a liveliness token: {e}"))?;
    let robot_key = cfg.cell.stream(Stream::Robot);
    let mut bridge = Bridge::new(cfg.bridge.clone());
    let mut link = UrLink::new(cfg.robot_addr.clone());
    if let Err(e) = link.ensure_connected().await {
        tracing::warn!("{e} (will retry on the first command)");
    }
    let mut report = RobotReport::default();
    let mut status = crate::status::StatusPublisher::new(&cfg.cell, AGENT)?;
    let mut last_report_ns = i64::MIN;
    let mut tick = tokio::time::interval(TICK);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            sample = sub.recv_async() => {
                let Ok(sample) = sample else { break };
                let cmd = match decode::<PourCommand>(sample.key_expr().as_str(), sample.payload()) {
                    Ok(c) => c,
                    Err(e) => {
                        report.malformed += 1;
                        if report.malformed.is_power_of_two() {
                            tracing::warn!(count = report.malformed, "{e}");
                        }
                        continue;
                    }
                };
                let accepted_before = bridge.stats.accepted;
                match bridge.on_command(&cmd, now_ns()) {
                    Some((Motion::Start, _)) => act(&mut link, cfg.motion.speedj(), "start").await,
                    Some((Motion::Stop, _)) => act(&mut link, cfg.motion.stopj(), "stop").await,
                    None => {
                        // A fresh heartbeat renews the controller-side time limit.
                        let renewed = bridge.stats.accepted > accepted_before
                            && cmd.kind == CommandKind::Heartbeat as i32
                            && bridge.moving();
                        if renewed {
                            act(&mut link, cfg.motion.speedj(), "heartbeat").await;
                        }
                    }
                }
                if let Some(why) = bridge.refused.take() {
                    tracing::warn!(cell = %cfg.cell, issuer = %cmd.issuer, ?why, "command refused");
                }
                report_state(&session, &robot_key, &mut bridge, false).await;
            }
            _ = tick.tick() => {
                report.bridge = bridge.stats;
                report.scripts_sent = link.sent;
                report.send_failures = link.failures;
                let state = if bridge.moving() { "moving" } else { "idle" };
                status.maybe_publish(&session, state, &report);
                if let Some((Motion::Stop, reason)) = bridge.tick(now_ns()) {
                    tracing::warn!(cell = %cfg.cell, ?reason, "no heartbeat: stopping the robot");
                    act(&mut link, cfg.motion.stopj(), "deadman stop").await;
                }
                let periodic = now_ns().saturating_sub(last_report_ns) >= 1_000_000_000;
                if report_state(&session, &robot_key, &mut bridge, periodic).await {
                    last_report_ns = now_ns();
                }
            }
        }
    }
    if bridge.moving() {
        act(&mut link, cfg.motion.stopj(), "stop at shutdown").await;
    }
    report.bridge = bridge.stats;
    report.scripts_sent = link.sent;
    report.send_failures = link.failures;
    Ok(report)
}
