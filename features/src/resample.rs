//! Resampling to the model's 16 kHz with anti-aliasing (rubato's FFT
//! resampler). The streaming form trims the resampler's delay, so output
//! sample j is input time j / 16 kHz (within half an output sample) and
//! sample-count timestamps stay valid through it.

use audioadapter_buffers::direct::InterleavedSlice;
use rubato::{Fft, FixedSync, Resampler as _};

/// The rate every model input is computed at: the contract's, under the
/// name the resampler's callers read it by.
pub use crate::contract::SAMPLE_RATE_HZ as MODEL_RATE_HZ;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ResampleError {
    #[error("cannot resample from {from} Hz to {to} Hz: {reason}")]
    Construction { from: u32, to: u32, reason: String },
    #[error("resampling failed: {0}")]
    Process(String),
}

/// Streaming mono resampler: push any number of samples, receive output as
/// soon as a 20 ms input chunk is complete.
pub struct StreamingResampler {
    from: u32,
    to: u32,
    inner: Option<Fft<f32>>,
    chunk: usize,
    pending: Vec<f32>,
    out: Vec<f32>,
    /// Output samples still to drop (the resampler's delay).
    skip: usize,
}

impl std::fmt::Debug for StreamingResampler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamingResampler")
            .field("from", &self.from)
            .field("to", &self.to)
            .finish()
    }
}

impl StreamingResampler {
    /// A resampler from `from` Hz to `to` Hz (a pass-through when equal).
    pub fn new(from: u32, to: u32) -> Result<Self, ResampleError> {
        let err = |reason: String| ResampleError::Construction { from, to, reason };
        if from == 0 || to == 0 {
            return Err(err("rates must be positive".into()));
        }
        let chunk = (from as usize / 50).max(1);
        let (inner, skip, out_max) = if from == to {
            (None, 0, chunk)
        } else {
            let r = Fft::<f32>::new(from as usize, to as usize, chunk, 1, FixedSync::Input)
                .map_err(|e| err(e.to_string()))?;
            let skip = r.output_delay();
            let out_max = r.output_frames_max();
            (Some(r), skip, out_max)
        };
        Ok(Self {
            from,
            to,
            inner,
            chunk,
            pending: Vec::with_capacity(chunk),
            out: vec![0.0; out_max],
            skip,
        })
    }

    pub fn input_rate(&self) -> u32 {
        self.from
    }

    pub fn output_rate(&self) -> u32 {
        self.to
    }

    /// Feeds samples; calls `emit` with each block of resampled output.
    pub fn push(
        &mut self,
        samples: &[f32],
        mut emit: impl FnMut(&[f32]),
    ) -> Result<(), ResampleError> {
        let Some(inner) = self.inner.as_mut() else {
            emit(samples);
            return Ok(());
        };
        let mut rest = samples;
        while !rest.is_empty() {
            let take = (self.chunk - self.pending.len()).min(rest.len());
            self.pending.extend_from_slice(&rest[..take]);
            rest = &rest[take..];
            if self.pending.len() < self.chunk {
                break;
            }
            let input = InterleavedSlice::new(&self.pending[..], 1, self.chunk)
                .map_err(|e| ResampleError::Process(e.to_string()))?;
            let frames = self.out.len();
            let mut output = InterleavedSlice::new_mut(&mut self.out[..], 1, frames)
                .map_err(|e| ResampleError::Process(e.to_string()))?;
            let (_, produced) = inner
                .process_into_buffer(&input, &mut output, None)
                .map_err(|e| ResampleError::Process(e.to_string()))?;
            self.pending.clear();
            let drop = self.skip.min(produced);
            self.skip -= drop;
            if produced > drop {
                emit(&self.out[drop..produced]);
            }
        }
        Ok(())
    }
}

/// Resamples a whole clip; the output has `len * to / from` samples (rounded
/// down), aligned with the input within half an output sample.
pub fn resample(samples: &[f32], from: u32, to: u32) -> Result<Vec<f32>, ResampleError> {
    let mut r = StreamingResampler::new(from, to)?;
    let want = (samples.len() as u64 * u64::from(to) / u64::from(from)) as usize;
    let mut out = Vec::with_capacity(want + 1024);
    r.push(samples, |b| out.extend_from_slice(b))?;
    // Flush the delay line with silence, then cut to the exact length.
    let pad = vec![0.0; from as usize / 5];
    while out.len() < want {
        r.push(&pad, |b| out.extend_from_slice(b))?;
    }
    out.truncate(want);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(f: f32, rate: u32, n: usize) -> Vec<f32> {
        (0..n)
            .map(|i| (std::f32::consts::TAU * f * i as f32 / rate as f32).sin())
            .collect()
    }

    /// Amplitude and delay (in 16 kHz samples) of a 1 kHz sine after resampling.
    fn gain_and_delay(from: u32) -> (f64, f64) {
        let x = sine(1000.0, from, from as usize);
        let y = resample(&x, from, MODEL_RATE_HZ).unwrap();
        assert_eq!(y.len(), 16_000);
        let (mut s, mut c) = (0.0f64, 0.0f64);
        for (i, v) in y.iter().enumerate().take(14_000).skip(2000) {
            let t = std::f64::consts::TAU * 1000.0 * i as f64 / 16_000.0;
            s += f64::from(*v) * t.sin();
            c += f64::from(*v) * t.cos();
        }
        let amp = 2.0 * (s * s + c * c).sqrt() / 12_000.0;
        let delay = -c.atan2(s) / (std::f64::consts::TAU * 1000.0) * 16_000.0;
        (amp, delay)
    }

    #[test]
    fn a_sine_keeps_its_amplitude_and_time_within_half_a_sample() {
        for from in [44_100, 48_000] {
            let (amp, delay) = gain_and_delay(from);
            assert!((amp - 1.0).abs() < 0.01, "{from}: gain {amp}");
            assert!(delay.abs() < 0.5, "{from}: delay {delay} samples");
        }
    }

    #[test]
    fn content_above_8_khz_is_removed() {
        let x = sine(10_000.0, 48_000, 48_000);
        let y = resample(&x, 48_000, MODEL_RATE_HZ).unwrap();
        let rms = (y[2000..14_000].iter().map(|v| v * v).sum::<f32>() / 12_000.0).sqrt();
        assert!(rms < 0.01, "alias rms {rms}");
    }

    #[test]
    fn chunking_does_not_change_the_output() {
        let x = sine(700.0, 44_100, 30_000);
        let whole = resample(&x, 44_100, MODEL_RATE_HZ).unwrap();
        let mut r = StreamingResampler::new(44_100, MODEL_RATE_HZ).unwrap();
        let mut parts = Vec::new();
        for c in x.chunks(333) {
            r.push(c, |b| parts.extend_from_slice(b)).unwrap();
        }
        assert!(parts.len() > 9000);
        assert_eq!(&parts[..], &whole[..parts.len()]);
    }

    #[test]
    fn equal_rates_pass_through_and_zero_is_refused() {
        let x = sine(500.0, 16_000, 1000);
        assert_eq!(resample(&x, 16_000, 16_000).unwrap(), x);
        assert!(StreamingResampler::new(0, 16_000).is_err());
    }
}
