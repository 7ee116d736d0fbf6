//! Noise augmentation as in MP-Net: noise mixed into the waveform before the
//! STFT at a drawn SNR, with SNR_dB = 10 log10((A_s / (alpha A_n))^2) on RMS
//! amplitudes; and modality dropout, so a model degrades gracefully when a
//! sensor dies.

use pour_features::contract::SAMPLE_RATE_HZ;
use pour_sim::noise::{NoiseKind, NoiseSource, mixing_gain};
use pour_sim::rng::Rng;

/// How a training run draws its SNR.
#[derive(Debug, Clone, PartialEq)]
pub enum SnrMode {
    /// No noise (MP-Net*, AP-Net*).
    Clean,
    /// One of the listed SNRs per clip; `None` entries mean clean.
    Mixed(Vec<Option<f64>>),
}

impl SnrMode {
    /// The reference "mixed" mode: {0, 5, 10, 15, 20 dB, clean}.
    pub fn paper_mixed() -> Self {
        SnrMode::Mixed(vec![
            Some(0.0),
            Some(5.0),
            Some(10.0),
            Some(15.0),
            Some(20.0),
            None,
        ])
    }

    /// The paper's whole augmentation range, -20..20 dB in 5 dB steps, and
    /// clean: one model for every SNR of Fig. 7 (b) instead of one per SNR.
    pub fn wide() -> Self {
        let mut options: Vec<Option<f64>> = (-4..=4).map(|k| Some(5.0 * f64::from(k))).collect();
        options.push(None);
        SnrMode::Mixed(options)
    }

    /// The low band of the paper's range, -20..-5 dB in 5 dB steps, no clean
    /// clips: the models that answer Fig. 7 (b) below 0 dB, the paper's one
    /// model per SNR traded for one per band.
    pub fn low() -> Self {
        SnrMode::Mixed((-4..=-1).map(|k| Some(5.0 * f64::from(k))).collect())
    }

    /// Always the same SNR.
    pub fn fixed(snr_db: f64) -> Self {
        SnrMode::Mixed(vec![Some(snr_db)])
    }

    pub fn draw(&self, rng: &mut Rng) -> Option<f64> {
        match self {
            SnrMode::Clean => None,
            SnrMode::Mixed(options) if options.is_empty() => None,
            SnrMode::Mixed(options) => options[rng.below(options.len())],
        }
    }
}

/// Pre-rendered noise at 16 kHz, one clip per kind (robot ego-noise with a
/// varying joint speed, PR2-like, babble, music).
#[derive(Debug, Clone)]
pub struct NoiseBank {
    clips: Vec<(String, Vec<f32>)>,
}

impl NoiseBank {
    pub fn new(seconds: f64, seed: u64) -> Self {
        let fs = f64::from(SAMPLE_RATE_HZ);
        let kinds = [
            NoiseKind::EgoNoise,
            NoiseKind::Pr2,
            NoiseKind::Babble,
            NoiseKind::Music,
        ];
        let clips = kinds
            .into_iter()
            .enumerate()
            .map(|(i, kind)| {
                let name = kind.name().to_owned();
                let mut src = NoiseSource::new(kind, fs, Rng::new(seed.wrapping_add(i as u64)));
                let n = (seconds * fs) as usize;
                let clip = (0..n)
                    .map(|k| {
                        // The arm speeds up and slows down every few seconds.
                        let speed = 12.0 * (1.0 + (k as f64 / fs * 0.7).sin());
                        src.next_sample(speed) as f32
                    })
                    .collect();
                (name, clip)
            })
            .collect();
        Self { clips }
    }

    /// A bank of one kind only (for evaluation per noise type).
    pub fn only(&self, kind: &str) -> Option<NoiseBank> {
        let clips: Vec<_> = self.clips.iter().filter(|c| c.0 == kind).cloned().collect();
        (!clips.is_empty()).then_some(NoiseBank { clips })
    }

    /// One bank per kind of noise in this one.
    pub fn kinds(&self) -> Vec<NoiseBank> {
        self.clips
            .iter()
            .map(|c| NoiseBank {
                clips: vec![c.clone()],
            })
            .collect()
    }

    /// Mixes noise into `signal` at `snr_db`, from a random clip and offset.
    pub fn mix(&self, signal: &mut [f32], snr_db: f64, rng: &mut Rng) {
        let (_, noise) = &self.clips[rng.below(self.clips.len())];
        if noise.is_empty() || signal.is_empty() {
            return;
        }
        let start = rng.below(noise.len());
        let seg = |i: usize| noise[(start + i) % noise.len()];
        let rms = |xs: &mut dyn Iterator<Item = f32>| {
            let (s, n) = xs.fold((0.0f64, 0usize), |(s, n), x| {
                (s + f64::from(x) * f64::from(x), n + 1)
            });
            (s / n.max(1) as f64).sqrt()
        };
        let a_s = rms(&mut signal.iter().copied());
        let a_n = rms(&mut (0..signal.len()).map(seg));
        let alpha = mixing_gain(a_s, a_n, snr_db) as f32;
        for (i, x) in signal.iter_mut().enumerate() {
            *x += alpha * seg(i);
        }
    }
}

/// Which input a clip loses, if any.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dropout {
    None,
    Audio,
    Ft,
}

impl Dropout {
    /// Blanks one modality with probability `p` (each equally likely).
    pub fn draw(p: f64, rng: &mut Rng) -> Dropout {
        if !rng.chance(p) {
            Dropout::None
        } else if rng.chance(0.5) {
            Dropout::Audio
        } else {
            Dropout::Ft
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mixing_reaches_the_requested_snr() {
        let bank = NoiseBank::new(3.0, 1);
        let mut rng = Rng::new(2);
        let clean: Vec<f32> = (0..16_000).map(|i| (i as f32 * 0.1).sin() * 0.1).collect();
        for snr in [-5.0, 0.0, 10.0] {
            let mut mixed = clean.clone();
            bank.mix(&mut mixed, snr, &mut rng);
            let p =
                |xs: &mut dyn Iterator<Item = f32>| xs.map(|x| f64::from(x).powi(2)).sum::<f64>();
            let signal = p(&mut clean.iter().copied());
            let noise = p(&mut mixed.iter().zip(&clean).map(|(m, c)| m - c));
            let got = 10.0 * (signal / noise).log10();
            assert!((got - snr).abs() < 0.05, "asked {snr}, got {got}");
        }
    }

    #[test]
    fn the_low_band_draws_every_snr_below_zero_and_nothing_else() {
        let mut rng = Rng::new(3);
        let mut seen: Vec<i64> = (0..400)
            .map(|_| {
                SnrMode::low()
                    .draw(&mut rng)
                    .expect("the low band has no clean clips")
            })
            .map(|snr| snr as i64)
            .collect();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen, vec![-20, -15, -10, -5]);
    }
}
