//! The sample encoding of `AudioFrame.pcm_s16le`: mono, signed 16-bit,
//! little-endian, full scale 32767.

/// Scale between a sample in [-1, 1] and an s16 code.
pub const FULL_SCALE: f32 = 32767.0;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PcmError {
    #[error("s16le payload has an odd length of {0} bytes")]
    OddLength(usize),
}

/// Encodes samples in [-1, 1]; out-of-range values saturate and NaN becomes
/// silence, so a glitch upstream costs one sample, not a frame.
pub fn encode_s16le(samples: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(samples.len() * 2);
    for &x in samples {
        let code = if x.is_nan() {
            0
        } else {
            (x * FULL_SCALE).round().clamp(-32768.0, 32767.0) as i16
        };
        out.extend_from_slice(&code.to_le_bytes());
    }
    out
}

/// Decodes a payload into `out` (cleared first), samples in [-1, 1].
pub fn decode_s16le_into(bytes: &[u8], out: &mut Vec<f32>) -> Result<(), PcmError> {
    if !bytes.len().is_multiple_of(2) {
        return Err(PcmError::OddLength(bytes.len()));
    }
    out.clear();
    out.extend(
        bytes
            .chunks_exact(2)
            .map(|b| f32::from(i16::from_le_bytes([b[0], b[1]])) / FULL_SCALE),
    );
    Ok(())
}

/// Decodes a payload, samples in [-1, 1].
pub fn decode_s16le(bytes: &[u8]) -> Result<Vec<f32>, PcmError> {
    let mut out = Vec::with_capacity(bytes.len() / 2);
    decode_s16le_into(bytes, &mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_within_one_code() {
        let xs: Vec<f32> = (0..1000).map(|i| ((i as f32) * 0.01).sin() * 0.9).collect();
        let back = decode_s16le(&encode_s16le(&xs)).unwrap();
        for (a, b) in xs.iter().zip(&back) {
            assert!((a - b).abs() <= 1.0 / FULL_SCALE);
        }
    }

    #[test]
    fn saturates_and_silences_nan() {
        let bytes = encode_s16le(&[2.0, -2.0, f32::NAN, f32::INFINITY]);
        assert_eq!(bytes, [0xff, 0x7f, 0x00, 0x80, 0x00, 0x00, 0xff, 0x7f]);
    }

    #[test]
    fn odd_payload_is_an_error() {
        assert_eq!(decode_s16le(&[1, 2, 3]), Err(PcmError::OddLength(3)));
    }
}
