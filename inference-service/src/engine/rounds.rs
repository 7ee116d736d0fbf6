//! The engine's model calls: every cell with a waiting frame gives one to
//! a round, the streaming cells' frames go to the model as one batch, and
//! each estimate goes through its cell's controller.
//!
//! A round that orders a robot to stop can end the call
//! ([`Engine::run_due_until_stop`]), so that the shell sends the stop before
//! the next model call: under load a call runs many rounds, and a stop that
//! waited for all of them would reach its robot late.

use pour_proto::keys::CellId;
use pour_proto::v1::CommandKind;

use super::{Engine, Outbound};
use crate::align::Frame;
use crate::cell::Mode;
use crate::model::{Model, StepBatch};

/// One round of [`Engine::run_due`]: the cells with a frame, their frames,
/// and the streaming ones' batch.
#[derive(Debug, Default)]
pub(super) struct Round {
    ids: Vec<CellId>,
    frames: Vec<Frame>,
    /// Indices into `ids` of the streaming cells, in batch order.
    streaming: Vec<usize>,
    batch: StepBatch,
}

impl Round {
    fn clear(&mut self) {
        self.ids.clear();
        self.frames.clear();
        self.streaming.clear();
        self.batch.clear();
    }
}

/// A command that halts a robot (not a start or a heartbeat).
fn halts(out: &(CellId, Outbound)) -> bool {
    matches!(&out.1, Outbound::Robot(c)
        if c.kind == CommandKind::Stop as i32 || c.kind == CommandKind::Abort as i32)
}

impl<M: Model> Engine<M> {
    /// Cells with a frame waiting.
    pub fn due(&self) -> usize {
        self.cells
            .values()
            .filter(|s| s.pipe.frames_waiting() > 0)
            .count()
    }

    /// Runs the model on every waiting frame: streaming cells are stacked
    /// into one batch per round (one frame per cell), window cells run alone.
    pub fn run_due(
        &mut self,
        now_ns: i64,
        out: &mut Vec<(CellId, Outbound)>,
    ) -> Result<(), M::Error> {
        while self.run_due_until_stop(now_ns, out)? {}
        Ok(())
    }

    /// As [`Self::run_due`], but returns after the first round that orders
    /// a robot to stop or abort: true then (frames may still wait; call
    /// again once the stop is on its way), false once none waits.
    pub fn run_due_until_stop(
        &mut self,
        now_ns: i64,
        out: &mut Vec<(CellId, Outbound)>,
    ) -> Result<bool, M::Error> {
        let mut round = std::mem::take(&mut self.round);
        let r = self.run_rounds(&mut round, now_ns, out);
        self.round = round;
        r
    }

    fn run_rounds(
        &mut self,
        round: &mut Round,
        now_ns: i64,
        out: &mut Vec<(CellId, Outbound)>,
    ) -> Result<bool, M::Error> {
        loop {
            let before = out.len();
            self.run_round(round, now_ns, out)?;
            if round.ids.is_empty() {
                return Ok(false);
            }
            if out[before..].iter().any(halts) {
                return Ok(true);
            }
        }
    }

    /// One frame of every cell that has one.
    fn run_round(
        &mut self,
        round: &mut Round,
        now_ns: i64,
        out: &mut Vec<(CellId, Outbound)>,
    ) -> Result<(), M::Error> {
        round.clear();
        for (id, slot) in self.cells.iter_mut() {
            if let Some(f) = slot.pipe.next_frame() {
                round.ids.push(id.clone());
                round.frames.push(f);
            }
        }
        for (i, (id, frame)) in round.ids.iter().zip(&round.frames).enumerate() {
            let Some(slot) = self.cells.get_mut(id) else {
                continue;
            };
            match slot.pipe.mode() {
                Mode::Streaming => {
                    round.batch.push(&frame.audio, &frame.ft, &slot.pipe.state);
                    round.streaming.push(i);
                }
                Mode::Window { .. } => {
                    if let Some((a, f, n)) = slot.pipe.window_due(frame) {
                        let y = self.model.window(&a, &f, n)?;
                        let h = y.last().copied().unwrap_or(f32::NAN);
                        self.publish_estimate(id, frame, h, now_ns, out);
                    }
                }
            }
        }
        if round.streaming.is_empty() {
            return Ok(());
        }
        self.model.step_batch(&mut round.batch)?;
        self.stats.batch(round.streaming.len());
        for (b, (&i, &h)) in round.streaming.iter().zip(&round.batch.y).enumerate() {
            let id = &round.ids[i];
            if let Some(slot) = self.cells.get_mut(id) {
                round.batch.state_into(b, &mut slot.pipe.state);
            }
            self.publish_estimate(id, &round.frames[i], h, now_ns, out);
        }
        Ok(())
    }

    fn publish_estimate(
        &mut self,
        id: &CellId,
        frame: &Frame,
        h: f32,
        now_ns: i64,
        out: &mut Vec<(CellId, Outbound)>,
    ) {
        let Some(slot) = self.cells.get_mut(id) else {
            return;
        };
        let mut actions = std::mem::take(&mut self.actions);
        if let Some(e) = slot.pipe.on_estimate_into(frame, h, now_ns, &mut actions) {
            slot.note_course(&e, now_ns);
            if e.acquisition_time_ns >= slot.live_since_ns {
                slot.stats.estimate(now_ns - e.acquisition_time_ns);
            }
            out.push((id.clone(), Outbound::Estimate(e)));
        }
        self.apply(id, &mut actions, now_ns, out);
        self.actions = actions;
    }
}
