//! Closed-loop probe cells for the sensor-to-stop latency (issue 29): a few
//! simulated cells (`pour-edge sim`, a process of its own) pour for real
//! among the load cells. Each has the robot bridge of `pour-edge robot`
//! (`robot_agent::run`) in front of an emulated UR arm, on a Zenoh session
//! of its own as a robot host has, and a pilot gives each a short pour as
//! soon as it stands empty and still.
//!
//! The legs of each stop come from stamps the system makes anyway:
//! - sensor -> service: the deciding frame's acquisition (the estimate of
//!   the same step) to its receipt (`PourStatus.stop_sent_ns`, the receipt
//!   time the controller runs on);
//! - service -> decision: receipt to the start of the engine step that
//!   decided (`PourCommand.issued_time_ns`): queueing and the batch window;
//! - decision -> bridge: the step (model call, controller) and the way out
//!   (publication queue, Zenoh) to the command's arrival on the bridge's
//!   session;
//! - bridge -> arm: the bridge's loop and TCP to the `stopj` line's arrival
//!   at the emulated arm.
//!
//! Every heartbeat takes the stop's way out, so decision -> bridge is also
//! reported over all of them.

use std::collections::HashMap;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result};
use pour_edge::emulators::ur::UrEmulator;
use pour_edge::robot_agent::{self, RobotConfig};
use pour_proto::keys::{CellId, Queryable, Stream};
use pour_proto::v1::{
    CommandKind, GroundTruth, HeightEstimate, PourCommand, PourState, PourStatus, StopCause,
    TargetReply, TargetRequest,
};
use pour_zenoh::zenoh::Session;
use pour_zenoh::zenoh::pubsub::Subscriber;
use pour_zenoh::{ZenohArgs, decode, encode, now_ns};

use crate::curve::Histogram;

/// Each pour fills this much of the air column: short pours, many stops.
const POUR_MM: f32 = 30.0;
/// A pilot asks again after this long without the pour starting.
const RETRY: Duration = Duration::from_secs(3);
const CONTAINERS: &str = "1,2,3";

/// What one probe cell's observers saw.
#[derive(Debug, Default)]
struct Seen {
    status: Option<PourStatus>,
    truth: Option<GroundTruth>,
    /// Per pour: the receipt time of the frame that decided its stop, and why.
    stops: HashMap<u64, (i64, i32)>,
    /// (pour, published) -> acquisition, of the estimates within pours.
    estimates: HashMap<(u64, i64), i64>,
    /// Commands as they arrived on the bridge's session: (command, arrival).
    commands: Vec<(PourCommand, i64)>,
    asked_ns: i64,
}

type Shared = Arc<Mutex<Vec<Seen>>>;

/// The running probe; dropping it stops everything it started.
pub struct Probe {
    cells: Vec<CellId>,
    seen: Shared,
    arms: Vec<UrEmulator>,
    sim: Child,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    _subs: Vec<Subscriber<()>>,
    _sessions: Vec<Session>,
}

impl Drop for Probe {
    fn drop(&mut self) {
        let _ = self.sim.kill();
        let _ = self.sim.wait();
        self.tasks.iter().for_each(|t| t.abort());
    }
}

fn zerr(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// Subscribes `session` to `key`, handing each decoded message to `f` with
/// the probe's record of cell `i`.
async fn watch<M: prost::Message + Default + 'static>(
    session: &Session,
    key: String,
    seen: &Shared,
    i: usize,
    f: impl Fn(&mut Seen, M, i64) + Send + Sync + 'static,
) -> Result<Subscriber<()>> {
    let seen = seen.clone();
    session
        .declare_subscriber(key)
        .callback(move |sample| {
            let at = now_ns();
            if let Ok(m) = decode::<M>(sample.key_expr().as_str(), sample.payload())
                && let Ok(mut s) = seen.lock()
                && let Some(s) = s.get_mut(i)
            {
                f(s, m, at);
            }
        })
        .await
        .map_err(zerr)
}

impl Probe {
    /// Starts `count` probe cells `probe-N` of `site` against the service
    /// listening on `endpoint`; `session` is the bench's own.
    pub async fn start(
        session: &Session,
        site: &str,
        endpoint: &str,
        count: usize,
    ) -> Result<Probe> {
        let cells: Vec<CellId> = (0..count)
            .map(|i| CellId::new(site, &format!("probe-{i}")))
            .collect::<Result<_, _>>()?;
        let names: Vec<&str> = cells.iter().map(|c| c.cell()).collect();
        let sim = Command::new(env!("CARGO_BIN_EXE_pour-edge"))
            .args(["sim", "--site", site, "--cells", &names.join(",")])
            .args([
                "--containers",
                CONTAINERS,
                "--repeat-after",
                "0.5",
                "--insecure-lab",
            ])
            .args([
                "--mode",
                "peer",
                "--no-multicast-scouting",
                "--connect",
                endpoint,
            ])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .spawn()
            .context("starting pour-edge sim")?;
        let seen: Shared = Arc::new(Mutex::new((0..count).map(|_| Seen::default()).collect()));
        let (mut subs, mut sessions, mut arms, mut tasks) = (vec![], vec![], vec![], vec![]);
        for (i, cell) in cells.iter().enumerate() {
            subs.push(watch(session, cell.stream(Stream::Status), &seen, i, on_status).await?);
            subs.push(
                watch(session, cell.stream(Stream::Truth), &seen, i, |s, t, _| {
                    s.truth = Some(t)
                })
                .await?,
            );
            subs.push(
                watch(
                    session,
                    cell.stream(Stream::EstHeight),
                    &seen,
                    i,
                    on_estimate,
                )
                .await?,
            );
            // The bridge's own session, as on a robot host: a peer that
            // does not listen (a client's traffic would be routed by the
            // service's session, which a site's router does instead).
            let bridge = pour_zenoh::open(&ZenohArgs {
                mode: Some("peer".into()),
                connect: vec![endpoint.to_owned()],
                no_multicast_scouting: true,
                ..ZenohArgs::default()
            })
            .await?;
            subs.push(
                watch(&bridge, cell.stream(Stream::Cmd), &seen, i, |s, c, at| {
                    s.commands.push((c, at))
                })
                .await?,
            );
            let arm = UrEmulator::start().await?;
            let cfg = RobotConfig {
                cell: cell.clone(),
                robot_addr: arm.addr.to_string(),
                motion: Default::default(),
                bridge: Default::default(),
            };
            let s = bridge.clone();
            tasks.push(tokio::spawn(async move {
                if let Err(e) = robot_agent::run(s, cfg, std::future::pending()).await {
                    eprintln!("capacity: a probe's robot bridge stopped: {e}");
                }
            }));
            arms.push(arm);
            sessions.push(bridge);
        }
        tasks.push(tokio::spawn(pilot(
            session.clone(),
            cells.clone(),
            seen.clone(),
        )));
        Ok(Probe {
            cells,
            seen,
            arms,
            sim,
            tasks,
            _subs: subs,
            _sessions: sessions,
        })
    }

    /// The legs of the stops decided within `from_ns..to_ns`.
    pub fn legs(&self, from_ns: i64, to_ns: i64) -> Legs {
        let mut legs = Legs::default();
        let Ok(seen) = self.seen.lock() else {
            return legs;
        };
        for (s, arm) in seen.iter().zip(&self.arms) {
            let lines = arm.lines();
            for (cmd, arrived) in &s.commands {
                let issued = cmd.issued_time_ns;
                if !(from_ns..to_ns).contains(&issued) {
                    continue;
                }
                let kind = CommandKind::try_from(cmd.kind).unwrap_or(CommandKind::Unspecified);
                if kind == CommandKind::Heartbeat {
                    legs.heartbeat_to_bridge.record(arrived - issued);
                }
                legs.stop(s, cmd, *arrived, &lines);
            }
        }
        legs
    }

    pub fn cells(&self) -> usize {
        self.cells.len()
    }
}

fn on_status(s: &mut Seen, st: PourStatus, _: i64) {
    if st.stop_sent_ns > 0 && st.pour_id != 0 {
        s.stops
            .entry(st.pour_id)
            .or_insert((st.stop_sent_ns, st.stop_cause));
    }
    s.status = Some(st);
}

fn on_estimate(s: &mut Seen, e: HeightEstimate, _: i64) {
    if e.pour_id != 0 {
        s.estimates
            .insert((e.pour_id, e.published_time_ns), e.acquisition_time_ns);
    }
}

/// The stop legs, and decision -> bridge of every heartbeat.
#[derive(Debug, Default)]
pub struct Legs {
    pub stops: usize,
    pub sensor_to_service: Histogram,
    pub service_to_decision: Histogram,
    pub decision_to_bridge: Histogram,
    pub bridge_to_arm: Histogram,
    pub total: Histogram,
    pub heartbeat_to_bridge: Histogram,
    /// Stops decided on a frame whose estimate the bench did not hear.
    pub unmatched: usize,
}

impl Legs {
    /// `cmd`, if it is the first STOP of a pour that an estimate decided.
    fn stop(
        &mut self,
        s: &Seen,
        cmd: &PourCommand,
        arrived: i64,
        lines: &[pour_edge::emulators::ur::Received],
    ) {
        if cmd.kind != CommandKind::Stop as i32 {
            return;
        }
        let Some(&(received, cause)) = s.stops.get(&cmd.pour_id) else {
            return;
        };
        let decided_on_a_frame = [StopCause::Target, StopCause::OverfillGuard]
            .iter()
            .any(|c| *c as i32 == cause);
        let first = s
            .commands
            .iter()
            .find(|(c, _)| c.pour_id == cmd.pour_id && c.kind == CommandKind::Stop as i32);
        if !decided_on_a_frame || first.is_none_or(|(c, _)| c.sequence != cmd.sequence) {
            return;
        }
        let issued = cmd.issued_time_ns;
        let (Some(&acquired), Some(arm)) = (
            s.estimates.get(&(cmd.pour_id, issued)),
            lines
                .iter()
                .find(|l| l.time_ns >= arrived && l.line.starts_with("stopj")),
        ) else {
            self.unmatched += 1;
            return;
        };
        self.stops += 1;
        self.sensor_to_service.record(received - acquired);
        self.service_to_decision.record(issued - received);
        self.decision_to_bridge.record(arrived - issued);
        self.bridge_to_arm.record(arm.time_ns - arrived);
        self.total.record(arm.time_ns - acquired);
    }
}

/// Gives each probe cell a short pour whenever it stands empty and still.
async fn pilot(session: Session, cells: Vec<CellId>, seen: Shared) {
    let mut every = tokio::time::interval(Duration::from_millis(100));
    loop {
        every.tick().await;
        let now = now_ns();
        let due: Vec<(CellId, f32)> = match seen.lock() {
            Ok(mut seen) => cells
                .iter()
                .zip(seen.iter_mut())
                .filter_map(|(cell, s)| {
                    let h = ready(s, now)?;
                    s.asked_ns = now;
                    Some((cell.clone(), h))
                })
                .collect(),
            Err(_) => return,
        };
        for (cell, h) in due {
            tokio::spawn(set_target(session.clone(), cell, h));
        }
    }
}

/// The target of the next pour, if the cell is ready for one.
fn ready(s: &Seen, now_ns: i64) -> Option<f32> {
    let state = PourState::try_from(s.status.as_ref()?.state).ok()?;
    let idle = matches!(
        state,
        PourState::Idle | PourState::Done | PourState::Aborted | PourState::Fault
    );
    let t = s.truth.as_ref()?;
    let still = t.tilt_deg.abs() < 1.0 && t.flow_ml_s == 0.0 && t.in_flight_ml == 0.0;
    let empty = t.target_volume_ml < 1.0;
    let asked_lately = now_ns - s.asked_ns < RETRY.as_nanos() as i64;
    (idle && still && empty && !asked_lately).then_some(t.h_air_mm - POUR_MM)
}

async fn set_target(session: Session, cell: CellId, h_air_mm: f32) {
    let replies = session
        .get(cell.queryable(Queryable::Target))
        .payload(encode(&TargetRequest::start_at_h_air_mm(h_air_mm)))
        .timeout(Duration::from_secs(2))
        .await;
    let Ok(replies) = replies else { return };
    if let Ok(reply) = replies.recv_async().await
        && let Ok(sample) = reply.result()
        && let Ok(r) = decode::<TargetReply>("target reply", sample.payload())
        && !r.accepted
    {
        eprintln!(
            "capacity: {cell}: target {h_air_mm:.0} mm refused: {}",
            r.error
        );
    }
}

/// One cell count's stop legs, p50 and p99 (ms) each: what crosses from a
/// count's own process to the table.
#[derive(Debug, Clone, PartialEq)]
pub struct StopRow {
    pub cells: usize,
    pub stops: usize,
    pub unmatched: usize,
    pub heartbeats: u64,
    /// sensor -> service, service -> decision, decision -> bridge,
    /// bridge -> arm, sensor -> arm, and heartbeats' decision -> bridge.
    pub legs: [(f64, f64); 6],
}

pub const STOP_TABLE_HEADER: &str = "| cells | stops | sensor -> service | service -> decision | decision -> bridge | bridge -> arm | sensor -> arm | heartbeats: decision -> bridge |\n|---|---|---|---|---|---|---|---|";

impl StopRow {
    pub fn new(cells: usize, legs: &Legs) -> Self {
        let p = |h: &Histogram| (h.percentile_ms(50.0), h.percentile_ms(99.0));
        StopRow {
            cells,
            stops: legs.stops,
            unmatched: legs.unmatched,
            heartbeats: legs.heartbeat_to_bridge.count(),
            legs: [
                p(&legs.sensor_to_service),
                p(&legs.service_to_decision),
                p(&legs.decision_to_bridge),
                p(&legs.bridge_to_arm),
                p(&legs.total),
                p(&legs.heartbeat_to_bridge),
            ],
        }
    }

    /// p50 / p99 in ms per leg; the heartbeats' with their count.
    pub fn to_markdown(&self) -> String {
        let cell = |(p50, p99): (f64, f64)| format!("{p50:.2} / {p99:.2}");
        let mut s = format!("| {} | {} |", self.cells, self.stops);
        for leg in &self.legs[..5] {
            s.push_str(&format!(" {} |", cell(*leg)));
        }
        s + &format!(" {} ({}) |", cell(self.legs[5]), self.heartbeats)
    }

    pub fn to_csv(&self) -> String {
        let mut s = format!(
            "stops,{},{},{},{}",
            self.cells, self.stops, self.unmatched, self.heartbeats
        );
        for (p50, p99) in &self.legs {
            s.push_str(&format!(",{p50:.3},{p99:.3}"));
        }
        s
    }

    pub fn from_csv(line: &str) -> Result<StopRow> {
        let f: Vec<&str> = line.trim().split(',').collect();
        anyhow::ensure!(
            f.len() == 17 && f[0] == "stops",
            "not a row of stop legs: {line:?}"
        );
        let num = |i: usize| -> Result<f64> {
            f[i].parse()
                .with_context(|| format!("field {i} of {line:?}"))
        };
        let mut legs = [(0.0, 0.0); 6];
        for (k, leg) in legs.iter_mut().enumerate() {
            *leg = (num(5 + 2 * k)?, num(6 + 2 * k)?);
        }
        Ok(StopRow {
            cells: num(1)? as usize,
            stops: num(2)? as usize,
            unmatched: num(3)? as usize,
            heartbeats: num(4)? as u64,
            legs,
        })
    }
}
