//! Short-time Fourier transform with a periodic Hann window and no centring
//! (frame k covers samples `k*hop .. k*hop + n_fft`), as in the MP-Net paper.
//!
//! [`Stft::frames`] (batch) and [`StreamingStft`] (one hop in, at most one
//! frame out) share [`Stft::magnitude_into`], so they give identical frames.

use std::sync::Arc;

use realfft::num_complex::Complex32;
use realfft::{RealFftPlanner, RealToComplex};

/// Frame geometry of an STFT.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StftConfig {
    pub n_fft: usize,
    pub hop: usize,
}

impl StftConfig {
    /// MP-Net at 16 kHz: 32 ms window, 16 ms hop, 257 bins of 31.25 Hz.
    pub const MPNET: StftConfig = StftConfig {
        n_fft: crate::contract::N_FFT,
        hop: crate::contract::HOP,
    };

    pub const fn bins(&self) -> usize {
        self.n_fft / 2 + 1
    }

    /// Centre frequency of `bin` at `sample_rate` Hz.
    pub fn bin_hz(&self, bin: usize, sample_rate: f32) -> f32 {
        bin as f32 * sample_rate / self.n_fft as f32
    }
}

/// Amplitude floor of [`to_db`]: fixed, so a streaming frame never depends on
/// the loudest frame of a clip (librosa's `top_db` does).
pub const DB_FLOOR_AMPLITUDE: f32 = 1e-5;

/// `20 log10(max(floor, |S|))`, in place (to about 1e-4 dB: the
/// library's logarithm was a tenth of the service's featurising).
pub fn to_db(magnitudes: &mut [f32]) {
    const DB_PER_LN: f32 = 20.0 / std::f32::consts::LN_10;
    for m in magnitudes {
        *m = DB_PER_LN * crate::approx::ln(m.max(DB_FLOOR_AMPLITUDE));
    }
}

/// The periodic Hann window of `n` samples (the paper's STFT window; the
/// resonance tracker's longer one too).
pub fn hann_window(n: usize) -> Arc<[f32]> {
    (0..n)
        .map(|i| {
            let x = std::f64::consts::TAU * i as f64 / n as f64;
            (0.5 - 0.5 * x.cos()) as f32
        })
        .collect()
}

/// A planned STFT: window and FFT, reusable across streams.
#[derive(Clone)]
pub struct Stft {
    config: StftConfig,
    window: Arc<[f32]>,
    fft: Arc<dyn RealToComplex<f32>>,
}

/// The buffers of one frame's transform, reused from frame to frame (the
/// FFT's own would be allocated every frame otherwise).
#[derive(Debug, Clone)]
pub struct StftScratch {
    input: Vec<f32>,
    spectrum: Vec<Complex32>,
    fft: Vec<Complex32>,
}

impl std::fmt::Debug for Stft {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stft")
            .field("config", &self.config)
            .finish()
    }
}

impl Stft {
    /// Panics if `n_fft` is zero or odd, or `hop` is zero or above `n_fft`.
    pub fn new(config: StftConfig) -> Self {
        assert!(
            config.n_fft >= 2 && config.n_fft.is_multiple_of(2),
            "n_fft must be even"
        );
        assert!(
            config.hop >= 1 && config.hop <= config.n_fft,
            "hop must be in 1..=n_fft"
        );
        let n = config.n_fft;
        let window = hann_window(n);
        let fft = RealFftPlanner::new().plan_fft_forward(n);
        Self {
            config,
            window,
            fft,
        }
    }

    pub fn config(&self) -> StftConfig {
        self.config
    }

    /// Buffers for [`Self::magnitude_into`].
    pub fn scratch(&self) -> StftScratch {
        StftScratch {
            input: self.fft.make_input_vec(),
            spectrum: self.fft.make_output_vec(),
            fft: self.fft.make_scratch_vec(),
        }
    }

    /// Magnitudes `|X[k]|`, k = 0..=n_fft/2, of one windowed frame of
    /// `n_fft` samples (a shorter one is zero-padded, a longer one cut),
    /// into `out`; `scratch` from [`Self::scratch`] (one made by another
    /// plan is remade, never a panic).
    pub fn magnitude_into(&self, frame: &[f32], scratch: &mut StftScratch, out: &mut Vec<f32>) {
        debug_assert_eq!(frame.len(), self.config.n_fft);
        if scratch.input.len() != self.config.n_fft
            || scratch.spectrum.len() != self.config.bins()
            || scratch.fft.len() != self.fft.get_scratch_len()
        {
            *scratch = self.scratch();
        }
        let used = frame.len().min(self.config.n_fft);
        for ((x, &v), &w) in scratch.input.iter_mut().zip(frame).zip(self.window.iter()) {
            *x = v * w;
        }
        scratch.input[used..].fill(0.0);
        self.fft
            .process_with_scratch(&mut scratch.input, &mut scratch.spectrum, &mut scratch.fft)
            .expect("buffers made by the plan");
        out.clear();
        out.extend(scratch.spectrum.iter().map(|c| c.norm_sqr().sqrt()));
    }

    /// Number of whole frames in `len` samples.
    pub fn frame_count(&self, len: usize) -> usize {
        if len < self.config.n_fft {
            0
        } else {
            (len - self.config.n_fft) / self.config.hop + 1
        }
    }

    /// Magnitude frames of a whole signal (batch API).
    pub fn frames(&self, signal: &[f32]) -> Vec<Vec<f32>> {
        let mut scratch = self.scratch();
        (0..self.frame_count(signal.len()))
            .map(|k| {
                let start = k * self.config.hop;
                let mut out = Vec::with_capacity(self.config.bins());
                self.magnitude_into(
                    &signal[start..start + self.config.n_fft],
                    &mut scratch,
                    &mut out,
                );
                out
            })
            .collect()
    }
}

/// Streaming STFT of one signal: feed samples, get each frame as soon as its
/// last sample has arrived. Frames are those of [`Stft::frames`] on the
/// concatenated input.
#[derive(Debug, Clone)]
pub struct StreamingStft {
    stft: Stft,
    /// The last `n_fft` samples (fewer at the start).
    window: Vec<f32>,
    /// Samples received since the last frame was emitted (or since the start).
    since_frame: usize,
    started: bool,
    /// Buffers reused from frame to frame: no allocation per hop.
    scratch: StftScratch,
    out: Vec<f32>,
}

impl StreamingStft {
    pub fn new(stft: Stft) -> Self {
        let n = stft.config.n_fft;
        Self {
            window: Vec::with_capacity(2 * n),
            since_frame: 0,
            started: false,
            scratch: stft.scratch(),
            out: Vec::with_capacity(stft.config.bins()),
            stft,
        }
    }

    pub fn config(&self) -> StftConfig {
        self.stft.config
    }

    /// Appends samples and calls `on_frame` with every frame they complete.
    pub fn push(&mut self, samples: &[f32], mut on_frame: impl FnMut(&[f32])) {
        let StftConfig { n_fft, hop } = self.stft.config;
        let mut rest = samples;
        // A run of samples at a time, up to the next frame or the point
        // where the window is compacted (the same frames as one by one).
        while !rest.is_empty() {
            let to_frame = if self.started {
                hop - self.since_frame
            } else {
                n_fft - self.window.len()
            };
            let to_full = 2 * n_fft - self.window.len();
            let n = rest.len().min(to_full).min(to_frame);
            debug_assert!(n > 0, "a frame or the compaction is always ahead");
            self.window.extend_from_slice(&rest[..n]);
            self.since_frame += n;
            rest = &rest[n..];
            if self.window.len() >= n_fft && n == to_frame {
                let start = self.window.len() - n_fft;
                self.stft
                    .magnitude_into(&self.window[start..], &mut self.scratch, &mut self.out);
                on_frame(&self.out);
                self.started = true;
                self.since_frame = 0;
            }
            if self.window.len() == 2 * n_fft {
                self.window.drain(..n_fft);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sine_peaks_in_its_bin_with_expected_amplitude() {
        let stft = Stft::new(StftConfig::MPNET);
        let f = stft.config().bin_hz(40, 16_000.0); // 1250 Hz, on a bin centre
        let x: Vec<f32> = (0..4096)
            .map(|i| (std::f32::consts::TAU * f * i as f32 / 16_000.0).sin())
            .collect();
        for frame in stft.frames(&x) {
            let (k, &peak) = frame
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .unwrap();
            assert_eq!(k, 40);
            // Hann window sum is n/2; a unit sine puts half of that in its bin.
            assert!((peak - 128.0).abs() < 0.5, "{peak}");
        }
    }

    #[test]
    fn streaming_equals_batch_for_any_chunking() {
        let stft = Stft::new(StftConfig::MPNET);
        let x: Vec<f32> = (0..5000)
            .map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5)
            .collect();
        let batch = stft.frames(&x);
        for chunk in [1, 100, 256, 777, 5000] {
            let mut s = StreamingStft::new(stft.clone());
            let mut got = Vec::new();
            for c in x.chunks(chunk) {
                s.push(c, |f| got.push(f.to_vec()));
            }
            assert_eq!(got, batch, "chunk {chunk}");
        }
        assert_eq!(batch.len(), (5000 - 512) / 256 + 1);
    }

    #[test]
    fn db_uses_a_fixed_floor() {
        let mut m = vec![0.0, 1.0, 10.0];
        to_db(&mut m);
        assert_eq!(m, vec![-100.0, 0.0, 20.0]);
    }
}
