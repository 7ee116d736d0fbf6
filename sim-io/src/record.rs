//! A dataset pour on disk: one [`PourSpec`] run open loop and every stream
//! written, as a real cell would publish it, to an MCAP file.

use std::io::{Seek, Write};

use pour_proto::keys::CellId;
use pour_recording::{PourWriter, WriteError};
use pour_sim::cell::{Cell, OpenLoopStop, ScenarioError, StepOutput};
use pour_sim::dataset::PourSpec;
use pour_sim::robot::RobotPhase;
use pour_sim::wire::{WireEncoder, WireMessage, pour_metadata};

/// Host time of simulated time zero for pour 0 (2026-01-01T00:00:00Z);
/// pour i starts 100 s later than pour i - 1.
pub const EPOCH_NS: i64 = 1_767_225_600_000_000_000;
/// Longest a pour may run, s.
const MAX_POUR_S: f64 = 90.0;
/// Step of the simulation loop: one 16 ms hop.
const STEP_S: f64 = 0.016;

/// Site and cell the dataset's streams are written under.
pub fn dataset_cell() -> CellId {
    CellId::new("sim", "dataset").unwrap_or_else(|e| unreachable!("constant ids are valid: {e}"))
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Resample(#[from] pour_features::resample::ResampleError),
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// What [`record_pour`] produced.
#[derive(Debug, Clone, Copy)]
pub struct Recorded {
    /// Simulated seconds.
    pub seconds: f64,
    /// Liquid in the target at the end, ml.
    pub volume_ml: f64,
    /// Why the robot was stopped: its time ran out, or the target was full
    /// (`None`: the recording hit its length limit first).
    pub stopped: Option<OpenLoopStop>,
}

/// Runs one pour open loop and writes every stream and its metadata. The
/// recording runs until the robot is upright and `tail_s` has passed.
pub fn record_pour<W: Write + Seek>(
    spec: &PourSpec,
    writer: &mut PourWriter<W>,
) -> Result<Recorded, RecordError> {
    let cell_id = dataset_cell();
    let mut cell = Cell::new(spec.scenario.clone())?;
    let t0 = EPOCH_NS + spec.index as i64 * 100_000_000_000;
    let mut encoder = WireEncoder::new(spec.scenario.mic_rate_hz, t0)?;
    let mut meta = pour_metadata(&cell, spec.recipe, spec.index, spec.stop_fraction);
    meta.site = cell_id.site().to_owned();
    meta.cell = cell_id.cell().to_owned();
    writer.write_metadata(t0 as u64, &meta)?;
    let mut driver = spec.driver();
    let mut out = StepOutput::default();
    let mut upright_since: Option<f64> = None;
    let mut failure = None;
    while cell.time_s() < MAX_POUR_S {
        driver.drive(&mut cell);
        cell.step(STEP_S, &mut out);
        encoder.encode(&out, |m| {
            if failure.is_some() {
                return;
            }
            let topic = cell_id.stream(m.stream());
            let time = m.time_ns() as u64;
            let res = match &m {
                WireMessage::Audio(x) => writer.write(&topic, time, x),
                WireMessage::Ft(x) => writer.write(&topic, time, x),
                WireMessage::Scale(x) => writer.write(&topic, time, x),
                WireMessage::Truth(x) => writer.write(&topic, time, x),
            };
            failure = res.err();
        })?;
        if let Some(e) = failure.take() {
            return Err(e.into());
        }
        let settled = driver.stopped()
            && cell.robot_phase() == RobotPhase::Upright
            && out.truth.in_flight_ml == 0.0;
        match (settled, upright_since) {
            (true, None) => upright_since = Some(cell.time_s()),
            (true, Some(t)) if cell.time_s() - t >= spec.tail_s => break,
            (false, _) => upright_since = None,
            _ => {}
        }
    }
    Ok(Recorded {
        seconds: cell.time_s(),
        volume_ml: cell.truth().target_volume_ml,
        stopped: driver.stop_reason(),
    })
}
