//! One cell's slot in the engine: its pipeline, counters and sequence
//! numbers, and what each kind of [`Inbound`](super::Inbound) does to it.

use pour_proto::keys::CellId;
use pour_proto::v1::{
    CellInfo, CommandKind, ContainerSpec, PourStatus, RobotState, ScaleReading, TargetReply,
    TargetRequest, WrenchBatch,
};
use pour_proto::view::AudioFrameView;
use prost::Message;

use super::Reply;
use crate::cell::CellPipeline;
use crate::controller::Action;
use crate::stats::{CellStats, Drop};
use pour_geometry::ContainerShape;

pub(super) struct CellSlot {
    pub(super) pipe: CellPipeline,
    pub(super) stats: CellStats,
    pub(super) robot_seq: u64,
    pub(super) issuer: String,
    pub(super) status_seq: u64,
    pub(super) last_profile_ns: i64,
    pub(super) last_status_ns: i64,
    /// When the cell's held payloads were handled (`Inbound::Held`):
    /// estimates of data acquired before it waited out the probation and
    /// are left out of the latency statistics.
    pub(super) live_since_ns: i64,
    /// The running pour's course, for its record.
    pub(super) course: super::course::Course,
    /// The latest F/T batch, decoded into the buffers of the one before.
    pub(super) wrench: WrenchBatch,
}

/// One method per kind of [`Inbound`]: each returns what the cell was
/// told of its container, if anything, for the engine to keep.
impl CellSlot {
    /// Keeps a point of the pour's course when one is due.
    pub(super) fn note_course(&mut self, e: &pour_proto::v1::HeightEstimate, now_ns: i64) {
        if self.course.due(e.pour_id, now_ns) {
            let started_ns = self.pipe.status().pour_started_ns;
            let scale_h = self.scale_h_air_mm().map(|h| h as f32);
            self.course.push(e, now_ns, started_ns, scale_h);
        }
    }

    /// The air column the scale's poured mass gives through the container's
    /// shape (water: 1 g per ml; the liquid's density is not known here).
    pub(super) fn scale_h_air_mm(&self) -> Option<f64> {
        let shape = self.pipe.shape()?;
        Some(shape.air_column_at_volume(self.pipe.scale_poured_g()?))
    }

    /// Audio is read in place: its PCM goes from the payload to the
    /// aligner's samples with no copy in between.
    pub(super) fn audio(&mut self, cell: &CellId, bytes: &[u8], now_ns: i64) -> Option<Described> {
        match AudioFrameView::decode(bytes) {
            Ok(m) => {
                if let Err(e) = self.pipe.push_audio_view(&m, now_ns) {
                    self.stats
                        .drop(Drop::Rejected, cell, &e.to_string(), now_ns);
                }
            }
            Err(e) => self
                .stats
                .drop(Drop::Malformed, cell, &format!("audio: {e}"), now_ns),
        }
        None
    }

    /// F/T is decoded into the slot's own batch (`clear` keeps its
    /// samples' buffer): the same as `decode`, without an allocation.
    pub(super) fn ft(&mut self, cell: &CellId, bytes: &[u8], now_ns: i64) -> Option<Described> {
        self.wrench.clear();
        match self.wrench.merge(bytes) {
            Ok(()) => {
                if let Err(e) = self.pipe.push_ft(&self.wrench, now_ns) {
                    self.stats
                        .drop(Drop::Rejected, cell, &e.to_string(), now_ns);
                }
            }
            Err(e) => self
                .stats
                .drop(Drop::Malformed, cell, &format!("ft: {e}"), now_ns),
        }
        None
    }

    pub(super) fn scale(&mut self, cell: &CellId, bytes: &[u8], now_ns: i64) -> Option<Described> {
        match ScaleReading::decode(bytes) {
            Ok(m) => self.pipe.push_scale(&m, now_ns),
            Err(e) => self
                .stats
                .drop(Drop::Malformed, cell, &format!("scale: {e}"), now_ns),
        }
        None
    }

    /// The robot bridge's report (its arm moving or still).
    pub(super) fn robot(&mut self, cell: &CellId, bytes: &[u8], now_ns: i64) {
        match RobotState::decode(bytes) {
            Ok(r) => self.pipe.controller.robot_reported(r.moving, now_ns),
            Err(e) => self
                .stats
                .drop(Drop::Malformed, cell, &format!("robot: {e}"), now_ns),
        }
    }

    /// The air temperature of the cell's own description: its thermometer
    /// counts whoever chose the container.
    pub(super) fn air_temperature(&mut self, cell: &CellId, info: &CellInfo, now_ns: i64) {
        if let Err(e) = self.pipe.set_air_temperature(info.air_temperature_c) {
            self.stats.drop(Drop::Rejected, cell, &e, now_ns);
        }
    }

    /// The cell's own description (an operator's choice outranks it: the
    /// engine does not call this then).
    pub(super) fn info(
        &mut self,
        cell: &CellId,
        info: &CellInfo,
        now_ns: i64,
    ) -> Option<Described> {
        match info.container.as_ref().map(ContainerShape::from_spec) {
            Some(Ok(shape)) => {
                self.pipe.set_shape(Some(shape.clone()));
                Some(Described {
                    shape,
                    chosen: false,
                })
            }
            Some(Err(e)) => {
                self.stats
                    .drop(Drop::Rejected, cell, &format!("container: {e}"), now_ns);
                None
            }
            None => {
                self.pipe.set_shape(None);
                None
            }
        }
    }

    pub(super) fn target(
        &mut self,
        req: TargetRequest,
        reply: Reply<TargetReply>,
        now_ns: i64,
        actions: &mut Vec<Action>,
    ) -> Option<Described> {
        let result = match req.target {
            Some(t) => self
                .pipe
                .set_target(t, now_ns, actions)
                .map_err(|e| e.to_string()),
            None => Err("the request has no target".to_owned()),
        };
        let result = result.and_then(|mm| {
            if req.start {
                self.pipe
                    .command(CommandKind::Start, now_ns, actions)
                    .map(|()| mm)
                    .map_err(|e| e.to_string())
            } else {
                Ok(mm)
            }
        });
        let state = self.pipe.pour_state() as i32;
        let _ = reply.send(match result {
            Ok(mm) => TargetReply {
                accepted: true,
                target_h_air_mm: mm,
                error: String::new(),
                state,
            },
            Err(error) => TargetReply {
                accepted: false,
                target_h_air_mm: 0.0,
                error,
                state,
            },
        });
        None
    }

    /// An operator's choice of container, refused while a pour is armed or
    /// under way.
    pub(super) fn container(
        &mut self,
        cell: &CellId,
        spec: &ContainerSpec,
        reply: Reply<TargetReply>,
        actions: &mut Vec<Action>,
    ) -> Option<Described> {
        let state = self.pipe.pour_state();
        let result = if self.pipe.busy() {
            Err(format!(
                "the cell is {}: the container can change only between pours",
                format!("{state:?}").to_lowercase()
            ))
        } else {
            ContainerShape::from_spec(spec).map_err(|e| format!("container: {e}"))
        };
        let (described, error) = match result {
            Ok(shape) => {
                tracing::info!(%cell, container = %shape.id, "container chosen");
                self.pipe.set_shape(Some(shape.clone()));
                actions.push(Action::Status);
                let chosen = Described {
                    shape,
                    chosen: true,
                };
                (Some(chosen), String::new())
            }
            Err(e) => (None, e),
        };
        let _ = reply.send(TargetReply {
            accepted: described.is_some(),
            target_h_air_mm: 0.0,
            error,
            state: state as i32,
        });
        described
    }

    pub(super) fn command(
        &mut self,
        kind: CommandKind,
        reply: Reply<Result<PourStatus, String>>,
        now_ns: i64,
        actions: &mut Vec<Action>,
    ) -> Option<Described> {
        let r = self.pipe.command(kind, now_ns, actions);
        let status = self.pipe.status().clone();
        let _ = reply.send(r.map(|()| status).map_err(|e| e.to_string()));
        None
    }

    pub(super) fn adopt(
        &mut self,
        cell: &CellId,
        previous: Option<PourStatus>,
        now_ns: i64,
        actions: &mut Vec<Action>,
    ) -> Option<Described> {
        tracing::info!(%cell, from = previous.as_ref().map(|p| p.worker.as_str()), "cell adopted");
        if let Some(p) = previous {
            self.pipe.adopt(&p, now_ns, actions);
        }
        actions.push(Action::Status);
        None
    }
}

/// What the engine knows of a cell's container; it outlives the cell's slot
/// (a cell silent for a while comes back with it).
#[derive(Debug, Clone)]
pub(super) struct Described {
    pub(super) shape: ContainerShape,
    /// Chosen by an operator: the cell's info no longer counts.
    pub(super) chosen: bool,
}
