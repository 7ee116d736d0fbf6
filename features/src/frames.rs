//! Model frames: normalised dB spectra and F/T blocks, one per 16 ms hop.
//!
//! Frame k spans audio samples `k*256 .. k*256 + 512` at 16 kHz, so it is
//! complete at `(k*256 + 512) / 16 kHz`; its F/T block is the 8 samples
//! acquired during its newest hop (500 Hz indices `8k + 8 .. 8k + 16` when
//! both streams start together), so a frame never uses the future.

use crate::contract::{
    AUDIO_BINS, FT_CHANNELS, FT_PER_FRAME, FT_VALUES, HOP, N_FFT, Normalization,
};
use crate::stft::{Stft, StftConfig, StreamingStft, to_db};

/// The paper's STFT at 16 kHz: planned once per process and shared (a
/// clone shares the window and the FFT plan), so a cell made or restarted
/// on a worker's hot path plans nothing.
pub fn mpnet_stft() -> Stft {
    static PLAN: std::sync::OnceLock<Stft> = std::sync::OnceLock::new();
    PLAN.get_or_init(|| {
        Stft::new(StftConfig {
            n_fft: N_FFT,
            hop: HOP,
        })
    })
    .clone()
}

/// dB then (x - mean) / std, in place, on a magnitude frame.
pub fn normalise_audio(magnitudes: &mut [f32], norm: &Normalization) {
    to_db(magnitudes);
    let inv = 1.0 / norm.audio_std_db;
    for m in magnitudes {
        *m = (*m - norm.audio_mean_db) * inv;
    }
}

/// One F/T block: exactly 8 samples, normalised per channel, channel-major
/// (`out[c * 8 + s]`). Non-finite values become the channel mean (0 after
/// normalisation).
pub fn ft_block(
    samples: &[[f32; FT_CHANNELS]; FT_PER_FRAME],
    norm: &Normalization,
) -> [f32; FT_VALUES] {
    let mut out = [0.0; FT_VALUES];
    for (s, sample) in samples.iter().enumerate() {
        for c in 0..FT_CHANNELS {
            let v = (sample[c] - norm.ft_mean[c]) / norm.ft_std[c];
            out[c * FT_PER_FRAME + s] = if v.is_finite() { v } else { 0.0 };
        }
    }
    out
}

/// Streaming audio features: 16 kHz samples in, a normalised frame out as
/// soon as its last sample arrives. Non-finite samples are replaced by
/// silence and counted.
#[derive(Debug, Clone)]
pub struct AudioFeaturizer {
    stft: StreamingStft,
    norm: Normalization,
    clean: Vec<f32>,
    frame: Vec<f32>,
    non_finite: u64,
}

impl AudioFeaturizer {
    pub fn new(norm: Normalization) -> Self {
        Self {
            stft: StreamingStft::new(mpnet_stft()),
            norm,
            clean: Vec::with_capacity(HOP),
            frame: Vec::with_capacity(AUDIO_BINS),
            non_finite: 0,
        }
    }

    /// Samples replaced because they were NaN or infinite.
    pub fn non_finite_samples(&self) -> u64 {
        self.non_finite
    }

    pub fn push(&mut self, samples: &[f32], mut on_frame: impl FnMut(&[f32])) {
        self.clean.clear();
        for &x in samples {
            if x.is_finite() {
                self.clean.push(x);
            } else {
                self.non_finite += 1;
                self.clean.push(0.0);
            }
        }
        let (norm, frame) = (&self.norm, &mut self.frame);
        self.stft.push(&self.clean, |mags| {
            frame.clear();
            frame.extend_from_slice(mags);
            normalise_audio(frame, norm);
            on_frame(frame);
        });
    }
}

/// Model inputs of a whole clip, row-major: `audio[t * 257 + b]`, `ft[t * 48 + v]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipFeatures {
    pub frames: usize,
    pub audio: Vec<f32>,
    pub ft: Vec<f32>,
}

/// Features of a clip whose 16 kHz audio and 500 Hz F/T start at the same
/// instant. Missing F/T at the end holds the last sample.
pub fn clip_features(
    audio_16k: &[f32],
    ft: &[[f32; FT_CHANNELS]],
    norm: &Normalization,
) -> ClipFeatures {
    let mut featurizer = AudioFeaturizer::new(*norm);
    let mut audio = Vec::with_capacity(audio_16k.len() / HOP * AUDIO_BINS);
    featurizer.push(audio_16k, |f| audio.extend_from_slice(f));
    let frames = audio.len() / AUDIO_BINS;
    let mut ft_out = Vec::with_capacity(frames * FT_VALUES);
    let last = ft.last().copied().unwrap_or(norm.ft_mean);
    for k in 0..frames {
        let mut block = [[0.0; FT_CHANNELS]; FT_PER_FRAME];
        for (s, slot) in block.iter_mut().enumerate() {
            *slot = ft.get(FT_PER_FRAME * (k + 1) + s).copied().unwrap_or(last);
        }
        ft_out.extend_from_slice(&ft_block(&block, norm));
    }
    ClipFeatures {
        frames,
        audio,
        ft: ft_out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_seconds_and_a_window_make_the_papers_251_frames() {
        // Uncentred frames: 4 s give 249 (librosa's centring pads to 251).
        let ft = vec![[0.0; 6]; 2000];
        let f = clip_features(&vec![0.01; 64_000], &ft, &Normalization::PAPER);
        assert_eq!(f.frames, 249);
        // 4 s plus one window: the paper's n = 251.
        let f = clip_features(&vec![0.01; 64_000 + 512], &ft, &Normalization::PAPER);
        assert_eq!(f.frames, 251);
        assert_eq!(f.audio.len(), 251 * 257);
        assert_eq!(f.ft.len(), 251 * 48);
    }

    #[test]
    fn ft_blocks_are_causal_channel_major_and_normalised() {
        let norm = Normalization::PAPER;
        // Sample i carries value i on channel 0, so the block shows which samples it took.
        let ft: Vec<[f32; 6]> = (0..100)
            .map(|i| {
                let mut s = norm.ft_mean;
                s[0] += i as f32 * norm.ft_std[0];
                s
            })
            .collect();
        let f = clip_features(&vec![0.0; 16_000], &ft, &norm);
        let frame = |k: usize| &f.ft[k * 48..(k + 1) * 48];
        let close = |got: &[f32], first: f32| {
            got.iter()
                .enumerate()
                .all(|(i, v)| (v - first - i as f32).abs() < 1e-4)
        };
        assert!(close(&frame(0)[..8], 8.0), "{:?}", &frame(0)[..8]);
        assert!(close(&frame(3)[..8], 32.0), "{:?}", &frame(3)[..8]);
        assert!(frame(3)[8..].iter().all(|v| v.abs() < 1e-5));
        // Past the end of the F/T stream the last sample is held.
        assert!(frame(20)[..8].iter().all(|&v| (v - 99.0).abs() < 1e-4));
    }

    #[test]
    fn non_finite_input_is_silenced_and_counted() {
        let mut fz = AudioFeaturizer::new(Normalization::PAPER);
        let mut x = vec![0.1; 1024];
        x[100] = f32::NAN;
        x[200] = f32::INFINITY;
        let mut frames = Vec::new();
        fz.push(&x, |f| frames.push(f.to_vec()));
        assert_eq!(fz.non_finite_samples(), 2);
        assert!(frames.iter().flatten().all(|v| v.is_finite()));
        let mut bad = [[1.0; 6]; 8];
        bad[2][3] = f32::NAN;
        assert!(
            ft_block(&bad, &Normalization::PAPER)
                .iter()
                .all(|v| v.is_finite())
        );
    }
}
