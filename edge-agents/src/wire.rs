//! The four streams of a cell's [`WireMessage`]s, in one order, and their
//! encoding on the wire. Sans-IO.

use pour_proto::keys::Stream;
use pour_sim::wire::WireMessage;

/// A cell's streams; [`slot`] is a message's index here.
pub const STREAMS: [Stream; 4] = [Stream::Audio, Stream::Ft, Stream::Scale, Stream::Truth];

/// The index of `msg`'s stream in [`STREAMS`].
pub fn slot(msg: &WireMessage) -> usize {
    match msg {
        WireMessage::Audio(_) => 0,
        WireMessage::Ft(_) => 1,
        WireMessage::Scale(_) => 2,
        WireMessage::Truth(_) => 3,
    }
}

/// `msg`'s protobuf bytes, as published.
pub fn encode(msg: &WireMessage) -> Vec<u8> {
    match msg {
        WireMessage::Audio(x) => pour_zenoh::encode(x),
        WireMessage::Ft(x) => pour_zenoh::encode(x),
        WireMessage::Scale(x) => pour_zenoh::encode(x),
        WireMessage::Truth(x) => pour_zenoh::encode(x),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pour_proto::v1::{GroundTruth, ScaleReading};

    #[test]
    fn slots_follow_the_streams() {
        let scale = WireMessage::Scale(ScaleReading::default());
        let truth = WireMessage::Truth(GroundTruth::default());
        assert_eq!(STREAMS[slot(&scale)], scale.stream());
        assert_eq!(STREAMS[slot(&truth)], truth.stream());
    }
}
