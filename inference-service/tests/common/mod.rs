//! What several of this crate's tests share: a simulated pour as the wire
//! messages its agents would publish.

use pour_sim::cell::{Cell, Scenario, StepOutput};
use pour_sim::wire::{WireEncoder, WireMessage};
use prost::Message;

/// The first `seconds` of `scenario`, as encoded (is_audio, bytes, arrival)
/// messages, each arriving 20 ms after its first sample; `t0_ns` is the
/// first sample's time.
pub fn encoded_pour(scenario: Scenario, t0_ns: i64, seconds: f64) -> Vec<(bool, Vec<u8>, i64)> {
    let mut enc = WireEncoder::new(scenario.mic_rate_hz, t0_ns).unwrap();
    let mut cell = Cell::new(scenario).unwrap();
    let mut out = StepOutput::default();
    let mut msgs = Vec::new();
    while cell.time_s() < seconds {
        cell.step(0.001, &mut out);
        enc.encode(&out, |m| match m {
            WireMessage::Audio(a) => {
                msgs.push((true, a.encode_to_vec(), a.first_sample_time_ns + 20_000_000))
            }
            WireMessage::Ft(f) => msgs.push((
                false,
                f.encode_to_vec(),
                f.first_sample_time_ns + 20_000_000,
            )),
            _ => {}
        })
        .unwrap();
    }
    msgs
}
