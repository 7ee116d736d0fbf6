//! The engine of one worker thread: the cells assigned to it, one model
//! (any [`Model`]; the service's is the ONNX runner), and the batching of
//! every cell's due frame into one model call.
//!
//! Messages come in as decoded-or-not payloads with the time they arrived;
//! what the world must see goes out as [`Outbound`] values. No Zenoh, no
//! clock: the service's worker loop moves bytes and time.

use std::collections::HashMap;

use pour_proto::keys::CellId;
use pour_proto::v1::{
    CellInfo, CommandKind, ContainerProfile, ContainerSpec, PourCommand, PourState, PourStatus,
    ScaleReading, TargetReply, TargetRequest, WrenchBatch,
};
use pour_proto::view::AudioFrameView;
use prost::Message;

mod course;
mod rounds;
mod slot;

use self::rounds::Round;
use self::slot::{CellSlot, Described};
pub use crate::cell::Estimate;
use crate::cell::{CellConfig, CellPipeline, SharedCalibrations};
use crate::controller::Action;
use crate::model::Model;
use crate::runner::OnnxModel;
use crate::stats::{CellStats, EngineStats};

const STATUS_PERIOD_NS: i64 = 500_000_000;
/// Validity of a robot command, ns: the robot bridge's deadman time.
pub const ROBOT_DEADLINE_NS: i64 = 250_000_000;

/// Where a query's answer goes back.
pub(crate) type Reply<T> = tokio::sync::oneshot::Sender<T>;

/// An input for one cell.
#[derive(Debug)]
pub enum Inbound {
    Audio(Vec<u8>),
    Ft(Vec<u8>),
    Scale(Vec<u8>),
    /// The cell's description (container, liquid), from its `info` queryable.
    Info(CellInfo),
    /// A target request; the reply goes back through `reply`.
    Target(TargetRequest, tokio::sync::oneshot::Sender<TargetReply>),
    /// An operator's choice of the container in the cell; it outranks the
    /// cell's `info` from then on.
    Container(ContainerSpec, tokio::sync::oneshot::Sender<TargetReply>),
    /// An operator's start, stop or abort.
    Command(
        CommandKind,
        tokio::sync::oneshot::Sender<Result<PourStatus, String>>,
    ),
    /// This worker takes the cell over; the last status another worker
    /// published for it, if any ([`crate::handover`]).
    Adopt(Option<PourStatus>),
    /// Another worker serves the cell from now on: forget it.
    Release,
    /// A `RobotState` from the cell's robot bridge (it makes no cell).
    Robot(Vec<u8>),
    /// A new cell's sensor payloads, held while it proved itself
    /// (`ingest::probation`): handled in order in one go, so that the
    /// aligner sees them as it would have live.
    Held(Vec<Inbound>),
}

impl Inbound {
    /// Bytes of sensor data this carries (what a worker's queue counts);
    /// `None` for anything else.
    pub fn data_len(&self) -> Option<usize> {
        match self {
            Inbound::Audio(b) | Inbound::Ft(b) | Inbound::Scale(b) => Some(b.len()),
            Inbound::Held(msgs) => Some(msgs.iter().filter_map(Inbound::data_len).sum()),
            _ => None,
        }
    }
}

/// An output for one cell.
#[derive(Debug, Clone, PartialEq)]
pub enum Outbound {
    /// The model's id rides shared ([`Estimate::into_message`] writes it in).
    Estimate(Estimate),
    Status(PourStatus),
    Profile(ContainerProfile),
    Robot(PourCommand),
    /// A pour ended: its summary for the pour log.
    PourEnded(PourSummary),
}

/// What the pour log keeps of a pour.
#[derive(Debug, Clone, PartialEq)]
pub struct PourSummary {
    pub status: PourStatus,
    pub profile: Option<ContainerProfile>,
    /// Final volume from the scale, if the cell has one (ml of water).
    pub scale_volume_ml: Option<f64>,
    /// Final estimated volume (through the container shape), ml.
    pub estimated_volume_ml: Option<f64>,
    /// The air column the scale's volume gives through the container shape, mm.
    pub scale_h_air_mm: Option<f64>,
    /// What a Done pour that heard its resonance fitted of its container's
    /// end correction (offset, standard deviation; mm).
    pub end_correction_fit: Option<(f32, f32)>,
    /// The pour's course ([`course`]), oldest first.
    pub course: Vec<pour_proto::v1::CoursePoint>,
}

/// Engine settings.
#[derive(Debug, Clone, Copy)]
pub struct EngineConfig {
    pub cell: CellConfig,
    /// Cells silent this long (and not pouring) are dropped.
    pub idle_timeout_ns: i64,
    /// Live profiles go out this often while pouring.
    pub profile_period_ns: i64,
    /// Most cells this engine keeps; a message for a new cell beyond them is
    /// refused (counted), so invented cell ids cannot exhaust memory.
    pub max_cells: usize,
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self {
            cell: CellConfig::default(),
            idle_timeout_ns: 30_000_000_000,
            profile_period_ns: 500_000_000,
            max_cells: 1024,
        }
    }
}

/// One worker's cells and model.
pub struct Engine<M: Model = OnnxModel> {
    cfg: EngineConfig,
    model: M,
    cells: HashMap<CellId, CellSlot>,
    pub stats: EngineStats,
    /// Names this engine in its robot commands; with the slot number below it
    /// tells a robot bridge that a restarted counter is a new sender.
    issuer: String,
    slots_made: u64,
    containers: HashMap<CellId, Described>,
    /// The worker id on every status (empty when unsharded).
    worker: String,
    /// The model's id, shared by every cell's estimates.
    model_id: std::sync::Arc<str>,
    /// The containers' end corrections, shared with the service's other
    /// workers and kept by its pour log.
    calibrations: SharedCalibrations,
    /// Buffers of [`Self::run_due`] and [`Self::tick`], kept from round to
    /// round: a round in the steady state allocates nothing.
    round: Round,
    tick_ids: Vec<CellId>,
    /// What a cell's controller asks for, on its way to [`Self::apply`].
    actions: Vec<Action>,
}

impl<M: Model> std::fmt::Debug for Engine<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Engine")
            .field("model", &self.model.id())
            .field("cells", &self.cells.len())
            .finish()
    }
}

impl<M: Model> Engine<M> {
    pub fn new(cfg: EngineConfig, model: M) -> Self {
        let model_id = model.id().into();
        Self {
            cfg,
            model,
            cells: HashMap::new(),
            stats: EngineStats::default(),
            issuer: "pour-inference".into(),
            slots_made: 0,
            containers: HashMap::new(),
            worker: String::new(),
            model_id,
            calibrations: SharedCalibrations::default(),
            round: Round::default(),
            tick_ids: Vec::new(),
            actions: Vec::new(),
        }
    }

    /// Shares the service's book of end corrections (else the engine keeps
    /// its own, for as long as it runs).
    pub fn with_calibrations(mut self, book: SharedCalibrations) -> Self {
        self.calibrations = book;
        self
    }

    /// Names the worker on every status this engine publishes.
    pub fn with_worker(mut self, worker: &str) -> Self {
        worker.clone_into(&mut self.worker);
        self
    }

    /// Sets the issuer written into robot commands (unique per process and worker).
    pub fn with_issuer(mut self, issuer: String) -> Self {
        self.issuer = issuer;
        self
    }

    pub fn cells(&self) -> impl Iterator<Item = (&CellId, &CellStats)> {
        self.cells.iter().map(|(id, s)| (id, &s.stats))
    }

    pub fn cell_count(&self) -> usize {
        self.cells.len()
    }

    pub fn status(&self, cell: &CellId) -> Option<&PourStatus> {
        self.cells.get(cell).map(|s| s.pipe.status())
    }

    pub fn align_stats(&self, cell: &CellId) -> Option<crate::align::AlignStats> {
        self.cells.get(cell).map(|s| s.pipe.align_stats())
    }

    fn slot(&mut self, cell: &CellId) -> &mut CellSlot {
        let (cfg, model) = (self.cfg.cell, &self.model);
        let (issuer, made, model_id) = (&self.issuer, &mut self.slots_made, &self.model_id);
        let containers = &self.containers;
        // A clone of the id counts a reference; the shape is cloned only
        // for a new slot.
        self.cells.entry(cell.clone()).or_insert_with(|| {
            tracing::info!(%cell, "new cell");
            *made += 1;
            let shape = containers.get(cell).map(|d| d.shape.clone());
            CellSlot {
                pipe: CellPipeline::new(
                    cfg,
                    model.norm(),
                    shape,
                    model.zero_state(),
                    model_id.clone(),
                ),
                stats: CellStats::default(),
                robot_seq: 0,
                issuer: format!("{issuer}#{made}"),
                status_seq: 0,
                live_since_ns: i64::MIN,
                course: course::Course::default(),
                last_profile_ns: 0,
                last_status_ns: 0,
                wrench: WrenchBatch::default(),
            }
        })
    }

    /// Takes one input; never panics on bad bytes (they are counted).
    pub fn handle(
        &mut self,
        cell: &CellId,
        msg: Inbound,
        now_ns: i64,
        out: &mut Vec<(CellId, Outbound)>,
    ) {
        if let Inbound::Robot(bytes) = &msg {
            self.robot_state(cell, bytes, now_ns);
            return;
        }
        if let Inbound::Held(msgs) = msg {
            for m in msgs {
                self.handle(cell, m, now_ns, out);
            }
            if let Some(slot) = self.cells.get_mut(cell) {
                slot.live_since_ns = now_ns;
            }
            return;
        }
        if !self.cells.contains_key(cell) && !self.admits(cell, &msg) {
            return;
        }
        let chosen = self.containers.get(cell).is_some_and(|d| d.chosen);
        let starts = matches!(msg, Inbound::Target(..) | Inbound::Command(..));
        let learnt = if starts { self.learnt(cell) } else { None };
        let slot = self.slot(cell);
        if starts {
            // A pour that starts now starts from what the book knows.
            slot.pipe.set_calibration(learnt);
        }
        slot.stats.messages += 1;
        if !matches!(msg, Inbound::Audio(_) | Inbound::Ft(_) | Inbound::Scale(_)) {
            // Word about a cell keeps it, as data does (which stamps it itself).
            slot.pipe.last_seen_ns = slot.pipe.last_seen_ns.max(now_ns);
        }
        let mut actions = Vec::new();
        let described = match msg {
            Inbound::Audio(bytes) => slot.audio(cell, &bytes, now_ns),
            Inbound::Ft(bytes) => slot.ft(cell, &bytes, now_ns),
            Inbound::Scale(bytes) => slot.scale(cell, &bytes, now_ns),
            Inbound::Info(info) => {
                slot.air_temperature(cell, &info, now_ns);
                (!chosen).then(|| slot.info(cell, &info, now_ns)).flatten()
            }
            Inbound::Target(req, reply) => slot.target(req, reply, now_ns, &mut actions),
            Inbound::Container(spec, reply) => slot.container(cell, &spec, reply, &mut actions),
            Inbound::Command(kind, reply) => slot.command(kind, reply, now_ns, &mut actions),
            Inbound::Adopt(previous) => slot.adopt(cell, previous, now_ns, &mut actions),
            Inbound::Release => {
                tracing::info!(%cell, "cell released to another worker");
                self.cells.remove(cell);
                self.containers.remove(cell);
                return;
            }
            Inbound::Robot(_) | Inbound::Held(_) => None,
        };
        if let Some(d) = described {
            self.containers.insert(cell.clone(), d);
        }
        self.apply(cell, &mut actions, now_ns, out);
    }

    /// The robot bridge's report of a cell this engine serves: it ends the
    /// repetition of a stop.
    fn robot_state(&mut self, cell: &CellId, bytes: &[u8], now_ns: i64) {
        if let Some(slot) = self.cells.get_mut(cell) {
            slot.robot(cell, bytes, now_ns);
        }
    }

    /// Whether a message for a cell not yet kept makes one: only a
    /// well-formed sensor payload or an operator's word does, and only
    /// below `max_cells`.
    fn admits(&mut self, cell: &CellId, msg: &Inbound) -> bool {
        let well_formed = match msg {
            Inbound::Audio(b) => AudioFrameView::decode(b).is_ok(),
            Inbound::Ft(b) => WrenchBatch::decode(b.as_slice()).is_ok(),
            Inbound::Scale(b) => ScaleReading::decode(b.as_slice()).is_ok(),
            Inbound::Release | Inbound::Robot(_) | Inbound::Held(_) => false,
            _ => true,
        };
        if !well_formed {
            self.stats.unadmitted += 1;
            return false;
        }
        if self.cells.len() >= self.cfg.max_cells {
            self.stats.cells_refused += 1;
            if self.stats.cells_refused.is_power_of_two() {
                tracing::warn!(%cell, max = self.cfg.max_cells, refused = self.stats.cells_refused, "too many cells: refused");
            }
            return false;
        }
        true
    }

    /// What the book knows of the container in `cell`.
    fn learnt(&self, cell: &CellId) -> Option<crate::cell::EndCorrection> {
        let id = match self.cells.get(cell).and_then(|s| s.pipe.shape()) {
            Some(shape) => shape.id.clone(),
            None => self.containers.get(cell)?.shape.id.clone(),
        };
        self.calibrations.lock().ok()?.get(&id).cloned()
    }

    /// Timers: controller heartbeats and stalls, live profiles, idle cells.
    pub fn tick(&mut self, now_ns: i64, out: &mut Vec<(CellId, Outbound)>) {
        let mut ids = std::mem::take(&mut self.tick_ids);
        let mut actions = std::mem::take(&mut self.actions);
        ids.clear();
        ids.extend(self.cells.keys().cloned());
        for id in ids.drain(..) {
            let Some(slot) = self.cells.get_mut(&id) else {
                continue;
            };
            slot.pipe.tick(now_ns, &mut actions);
            let pouring = slot.pipe.pouring();
            // Status at 2 Hz besides every change, so late joiners see it.
            if now_ns - slot.last_status_ns >= STATUS_PERIOD_NS {
                actions.push(Action::Status);
            }
            if pouring && now_ns - slot.last_profile_ns >= self.cfg.profile_period_ns {
                slot.last_profile_ns = now_ns;
                if let Some(p) = slot.pipe.profile_message(now_ns, false) {
                    out.push((id.clone(), Outbound::Profile(p)));
                }
            }
            self.apply(&id, &mut actions, now_ns, out);
        }
        self.tick_ids = ids;
        self.actions = actions;
        let timeout = self.cfg.idle_timeout_ns;
        self.cells.retain(|id, slot| {
            // An armed target waits for its cell however long it is silent.
            let keep = slot.pipe.busy() || now_ns - slot.pipe.last_seen_ns < timeout;
            if !keep {
                tracing::info!(%id, "cell idle, dropped");
            }
            keep
        });
    }

    fn apply(
        &mut self,
        id: &CellId,
        actions: &mut Vec<Action>,
        now_ns: i64,
        out: &mut Vec<(CellId, Outbound)>,
    ) {
        let Some(slot) = self.cells.get_mut(id) else {
            // Emptied all the same: the buffer serves the next cell.
            actions.clear();
            return;
        };
        for a in actions.drain(..) {
            match a {
                Action::Robot(kind) => {
                    slot.robot_seq += 1;
                    out.push((
                        id.clone(),
                        Outbound::Robot(PourCommand {
                            kind: kind as i32,
                            pour_id: slot.pipe.status().pour_id,
                            issued_time_ns: now_ns,
                            // The robot stops on its own if nothing newer comes
                            // by then: its deadman time (heartbeats every 40 ms).
                            deadline_ns: now_ns + ROBOT_DEADLINE_NS,
                            sequence: slot.robot_seq,
                            issuer: slot.issuer.clone(),
                            // Signed on the way out, with the cell's key.
                            mac: Vec::new(),
                        }),
                    ));
                }
                Action::Status => {
                    slot.last_status_ns = now_ns;
                    slot.status_seq += 1;
                    let mut s = slot.pipe.status().clone();
                    s.end_correction = slot.pipe.shape().and_then(|shape| {
                        let book = self.calibrations.lock().ok()?;
                        let c = book.get(&shape.id)?;
                        Some(c.to_proto(Some(shape.rim_radius_mm())))
                    });
                    s.sequence = slot.status_seq;
                    s.time_ns = now_ns;
                    s.worker.clone_from(&self.worker);
                    out.push((id.clone(), Outbound::Status(s)));
                }
                Action::PourEnded => {
                    let profile = slot.pipe.profile_message(now_ns, true);
                    if let Some(p) = &profile {
                        out.push((id.clone(), Outbound::Profile(p.clone())));
                    }
                    let status = slot.pipe.status().clone();
                    let shape = slot.pipe.shape();
                    let estimated_volume_ml = shape
                        .map(|s| s.volume_at(s.liquid_height(f64::from(status.final_h_air_mm))));
                    // Water: 1 g per ml (the liquid's density is not known here).
                    let scale_volume_ml = slot.pipe.scale_poured_g();
                    let scale_h_air_mm = slot.scale_h_air_mm();
                    // A pour that ended as planned teaches the book its
                    // container's end correction.
                    let end_correction_fit = slot
                        .pipe
                        .end_correction_fit()
                        .filter(|_| status.state == PourState::Done as i32);
                    if let (Some(fit), Some(shape), Ok(mut book)) =
                        (end_correction_fit, shape, self.calibrations.lock())
                    {
                        book.learn(&shape.id, fit);
                    }
                    out.push((
                        id.clone(),
                        Outbound::PourEnded(PourSummary {
                            scale_volume_ml,
                            scale_h_air_mm,
                            estimated_volume_ml,
                            end_correction_fit,
                            course: slot.course.take(status.pour_id),
                            status,
                            profile,
                        }),
                    ));
                }
            }
        }
    }
}
