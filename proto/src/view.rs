//! Borrowed decoding of the one hot message whose owned decode must copy:
//! an [`AudioFrameView`] points into the payload instead of copying its
//! PCM into a `Vec` (prost's `bytes` fields always allocate). The service
//! reads 62.5 of these a second per cell; everything else decodes owned.
//!
//! It accepts exactly what [`AudioFrame::decode`] accepts (the same field
//! rules, unknown fields skipped by prost's own `skip_field`) and reads the
//! same values; `tests` checks that against prost on mutated payloads.

use prost::encoding::{DecodeContext, WireType, check_wire_type, decode_key, decode_varint};

use crate::v1::AudioFrame;

/// Why a payload is not an `AudioFrame`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ViewError {
    #[error("{0}")]
    Decode(#[from] prost::DecodeError),
    #[error("a length-delimited field runs past the end of the payload")]
    Truncated,
    #[error("invalid string value: data is not UTF-8 encoded")]
    Utf8,
}

/// The fields of an `AudioFrame`, borrowed from its encoded payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AudioFrameView<'a> {
    pub pcm_s16le: &'a [u8],
    pub sample_rate_hz: u32,
    pub first_sample_time_ns: i64,
    pub sequence: u64,
    pub first_sample_index: u64,
    pub device: &'a str,
}

impl<'a> From<&'a AudioFrame> for AudioFrameView<'a> {
    fn from(m: &'a AudioFrame) -> Self {
        Self {
            pcm_s16le: &m.pcm_s16le,
            sample_rate_hz: m.sample_rate_hz,
            first_sample_time_ns: m.first_sample_time_ns,
            sequence: m.sequence,
            first_sample_index: m.first_sample_index,
            device: &m.device,
        }
    }
}

impl<'a> AudioFrameView<'a> {
    /// Reads an encoded `AudioFrame` without copying it; the last
    /// occurrence of a field wins, as in protobuf.
    pub fn decode(payload: &'a [u8]) -> Result<Self, ViewError> {
        let mut buf = payload;
        let mut m = Self::default();
        while !buf.is_empty() {
            let (tag, wire_type) = decode_key(&mut buf)?;
            match tag {
                1 => m.pcm_s16le = delimited(wire_type, &mut buf)?,
                2 => m.sample_rate_hz = varint(wire_type, &mut buf)? as u32,
                3 => m.first_sample_time_ns = varint(wire_type, &mut buf)? as i64,
                4 => m.sequence = varint(wire_type, &mut buf)?,
                5 => m.first_sample_index = varint(wire_type, &mut buf)?,
                6 => {
                    let bytes = delimited(wire_type, &mut buf)?;
                    m.device = std::str::from_utf8(bytes).map_err(|_| ViewError::Utf8)?;
                }
                _ => {
                    prost::encoding::skip_field(wire_type, tag, &mut buf, DecodeContext::default())?
                }
            }
        }
        Ok(m)
    }
}

fn varint(wire_type: WireType, buf: &mut &[u8]) -> Result<u64, ViewError> {
    check_wire_type(WireType::Varint, wire_type)?;
    Ok(decode_varint(buf)?)
}

/// A length-delimited field's bytes, and `buf` past them.
fn delimited<'a>(wire_type: WireType, buf: &mut &'a [u8]) -> Result<&'a [u8], ViewError> {
    check_wire_type(WireType::LengthDelimited, wire_type)?;
    let len = decode_varint(buf)?;
    let len = usize::try_from(len).map_err(|_| ViewError::Truncated)?;
    if len > buf.len() {
        return Err(ViewError::Truncated);
    }
    let (field, rest) = buf.split_at(len);
    *buf = rest;
    Ok(field)
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    fn agree(payload: &[u8]) {
        let owned = AudioFrame::decode(payload);
        let view = AudioFrameView::decode(payload);
        match (&owned, &view) {
            (Ok(o), Ok(v)) => assert_eq!(AudioFrameView::from(o), *v, "{payload:?}"),
            (Err(_), Err(_)) => {}
            _ => panic!("prost {owned:?} but the view {view:?} on {payload:?}"),
        }
    }

    /// A small deterministic generator (no dependency for one test).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> u64 {
            self.0 = self
                .0
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            self.0 >> 33
        }
    }

    #[test]
    fn the_view_reads_what_prost_reads_and_refuses_what_it_refuses() {
        let frame = AudioFrame {
            pcm_s16le: (0..512u32).map(|i| (i * 7) as u8).collect(),
            sample_rate_hz: 16_000,
            first_sample_time_ns: -1_700_000_000_000_000_000,
            sequence: 42,
            first_sample_index: u64::MAX - 3,
            device: "sim@44100Hz".into(),
        };
        let good = frame.encode_to_vec();
        agree(&good);
        assert_eq!(
            AudioFrameView::decode(&good).unwrap(),
            AudioFrameView::from(&frame)
        );
        agree(&AudioFrame::default().encode_to_vec());
        // A repeated field (the last wins) and an unknown one (skipped).
        let mut twice = good.clone();
        twice.extend(
            AudioFrame {
                sequence: 7,
                device: "b".into(),
                ..AudioFrame::default()
            }
            .encode_to_vec(),
        );
        twice.extend([0x3a, 0x02, 0xff, 0xfe, 0x40, 0x05, 0x4d, 1, 2, 3, 4]);
        agree(&twice);
        assert_eq!(AudioFrameView::decode(&twice).unwrap().sequence, 7);
        // Wrong wire types, bad UTF-8, truncation, and random mutations.
        agree(&[0x10, 0x80]);
        agree(&[0x0d, 1, 2, 3, 4]);
        agree(&[0x32, 0x02, 0xc3, 0x28]);
        agree(&[0x0a, 0x05, 1, 2]);
        agree(&[0x00]);
        let mut rng = Lcg(7);
        for _ in 0..20_000 {
            let mut p = if rng.next().is_multiple_of(2) {
                good.clone()
            } else {
                twice.clone()
            };
            for _ in 0..1 + rng.next() % 4 {
                // Mostly where the fields are, not inside the PCM.
                let at = match rng.next() % 3 {
                    0 => (rng.next() as usize) % p.len(),
                    1 => (rng.next() as usize) % p.len().min(12),
                    _ => p.len() - 1 - (rng.next() as usize) % p.len().min(40),
                };
                match rng.next() % 3 {
                    0 => p[at] = rng.next() as u8,
                    1 => p.truncate(at),
                    _ => p.insert(at, rng.next() as u8),
                }
                if p.is_empty() {
                    break;
                }
            }
            agree(&p);
        }
    }
}
