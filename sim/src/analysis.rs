//! Measuring what the simulator makes: where the dominant spectral peak is.
//! Used by the quality tests and by `pour-sim render` to report realism.

use pour_features::stft::{Stft, StftConfig};

/// Spectrogram geometry for a sample rate: 32 ms windows, 16 ms hops.
pub fn stft_for_rate(sample_rate: u32) -> StftConfig {
    let n_fft = (sample_rate as usize * 32 / 1000) & !1;
    StftConfig {
        n_fft,
        hop: n_fft / 2,
    }
}

/// Frequency (Hz) of the dominant peak of a power spectrum between `lo_hz`
/// and `hi_hz`: the centroid of the peak's lobe above half its height, so a
/// broad low-Q peak is located by all its bins, not by its noisiest one.
pub fn peak_frequency(power: &[f64], bin_hz: f64, lo_hz: f64, hi_hz: f64) -> Option<f64> {
    let lo = ((lo_hz / bin_hz).ceil() as usize).max(1);
    let hi = ((hi_hz / bin_hz) as usize).min(power.len().saturating_sub(1));
    let best = (lo..hi).max_by(|&a, &b| power[a].total_cmp(&power[b]))?;
    let half = 0.5 * power[best];
    let (mut left, mut right) = (best, best);
    while left > lo && power[left - 1] > half {
        left -= 1;
    }
    while right + 1 < hi && power[right + 1] > half {
        right += 1;
    }
    let (num, den) = (left..=right).fold((0.0, 0.0), |(n, d), b| {
        let w = power[b] - half;
        (n + b as f64 * w, d + w)
    });
    (den > 0.0).then(|| num / den * bin_hz)
}

/// Power spectrogram of `audio` with 32 ms windows and 16 ms hops.
#[derive(Debug, Clone)]
pub struct Spectrogram {
    pub frames: Vec<Vec<f64>>,
    pub bin_hz: f64,
    pub hop_s: f64,
    pub window_s: f64,
}

impl Spectrogram {
    pub fn new(audio: &[f32], sample_rate: u32) -> Self {
        let cfg = stft_for_rate(sample_rate);
        let fs = f64::from(sample_rate);
        let frames = Stft::new(cfg)
            .frames(audio)
            .into_iter()
            .map(|f| f.into_iter().map(|m| f64::from(m).powi(2)).collect())
            .collect();
        Self {
            frames,
            bin_hz: fs / cfg.n_fft as f64,
            hop_s: cfg.hop as f64 / fs,
            window_s: cfg.n_fft as f64 / fs,
        }
    }

    /// Centre time of frame `k`, s.
    pub fn centre_s(&self, k: usize) -> f64 {
        k as f64 * self.hop_s + self.window_s / 2.0
    }

    /// Per-bin median power over the chosen frames (the recording's fixed
    /// colour: source spectrum and microphone response).
    pub fn median(&self, frames: &[usize]) -> Vec<f64> {
        let bins = self.frames.first().map_or(0, Vec::len);
        (0..bins)
            .map(|b| {
                let mut v: Vec<f64> = frames.iter().map(|&k| self.frames[k][b]).collect();
                v.sort_by(f64::total_cmp);
                v.get(v.len() / 2).copied().unwrap_or(1.0).max(1e-30)
            })
            .collect()
    }

    /// Dominant peak around frame `k`: power averaged over `2 * half + 1`
    /// frames, divided by `colour`, searched in `lo_hz..hi_hz`.
    pub fn peak_near(
        &self,
        k: usize,
        half: usize,
        colour: &[f64],
        lo_hz: f64,
        hi_hz: f64,
    ) -> Option<f64> {
        let (k0, k1) = (
            k.saturating_sub(half),
            (k + half + 1).min(self.frames.len()),
        );
        let avg: Vec<f64> = colour
            .iter()
            .enumerate()
            .map(|(b, c)| (k0..k1).map(|j| self.frames[j][b]).sum::<f64>() / c)
            .collect();
        peak_frequency(&avg, self.bin_hz, lo_hz, hi_hz)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centroid_finds_a_broad_symmetric_peak_between_bins() {
        let power: Vec<f64> = (0..100)
            .map(|b| 1.0 / (1.0 + ((b as f64 - 40.3) / 6.0).powi(2)))
            .collect();
        let f = peak_frequency(&power, 10.0, 50.0, 900.0).unwrap();
        assert!((f - 403.0).abs() < 3.0, "{f}");
    }
}
