//! When a pour's flow counts as established: the filter, the scale's
//! witness and the profile start from that moment, not from the tilt.

use crate::align::Frame;
use crate::controller::loudness;
use pour_proto::v1::PourState;

use super::CellPipeline;

impl CellPipeline {
    /// Takes `frame`'s evidence of a flow; whether the flow is established.
    pub(super) fn observe_onset(&mut self, frame: &Frame) -> bool {
        // The flow counts as established once the F/T has shown the onset
        // for `onset_hold_ns` without a break: the fast approach tilt alone
        // moves |F| past the threshold for a moment (accelerations, slosh).
        let active = self.pour_throughout
            || matches!(
                self.controller.state(),
                PourState::Pouring | PourState::Stopping
            );
        // Without F/T (and no scale), the sound is the evidence: the
        // tracker has locked on an air column's resonance, and the frames
        // are louder than the room was since the start (a motor's whine
        // locks the tracker too, before any liquid flows; a recording may
        // begin mid-pour, with no room before it).
        self.quiet.listen(frame.t_ns, loudness(&frame.audio));
        let heard = frame.ft_held
            && self.start_weight.mass_g().is_none()
            && (self.pour_throughout || self.quiet.loud())
            && frame.resonance.is_some_and(|r| r.f1_hz.is_some());
        let onset = active
            && (heard
                || self
                    .flow_evidence_g()
                    .is_some_and(|g| g >= self.cfg.flow_onset_g));
        self.onset_since_ns = match (onset, self.onset_since_ns) {
            (true, Some(t)) => Some(t),
            (true, None) => Some(frame.t_ns),
            (false, _) => None,
        };
        let established = self.flow_established(frame.t_ns);
        if established {
            self.start_weight.hold();
        }
        established
    }

    /// The flow's onset has held long enough to count (F/T, scale or sound).
    pub(super) fn flow_established(&self, t_ns: i64) -> bool {
        self.onset_since_ns
            .is_some_and(|t| t_ns - t >= self.cfg.onset_hold_ns)
    }
}
