//! Training batches: random clips of random pours, noise mixed in before
//! the STFT, modality dropout; and the normalisation constants they are
//! scaled with, measured on the training pours.

use candle_core::{Device, Tensor};
use pour_features::contract::{AUDIO_BINS, FT_CHANNELS, FT_VALUES, H_AIR_SCALE_MM, Normalization};
use pour_features::frames::{clip_features, mpnet_stft};
use pour_features::stft::to_db;
use pour_sim::rng::Rng;

use super::TrainConfig;
use crate::augment::{Dropout, NoiseBank};
use crate::data::Pour;

/// Normalisation constants measured on (clean) training pours.
pub fn measure_normalization(pours: &[Pour]) -> Normalization {
    let stft = mpnet_stft();
    let (mut a_sum, mut a_sq, mut a_n) = (0.0f64, 0.0f64, 0usize);
    let mut f_sum = [0.0f64; FT_CHANNELS];
    let mut f_sq = [0.0f64; FT_CHANNELS];
    let mut f_n = 0usize;
    for pour in pours.iter().step_by((pours.len() / 60).max(1)) {
        for mut frame in stft.frames(&pour.audio).into_iter().step_by(4) {
            to_db(&mut frame);
            for v in frame {
                a_sum += f64::from(v);
                a_sq += f64::from(v) * f64::from(v);
                a_n += 1;
            }
        }
        for s in pour.ft.iter().step_by(4) {
            for c in 0..FT_CHANNELS {
                f_sum[c] += f64::from(s[c]);
                f_sq[c] += f64::from(s[c]) * f64::from(s[c]);
            }
            f_n += 1;
        }
    }
    let stats = |sum: f64, sq: f64, n: usize| {
        let n = n.max(1) as f64;
        let mean = sum / n;
        (
            mean as f32,
            ((sq / n - mean * mean).max(1e-12)).sqrt() as f32,
        )
    };
    let (audio_mean_db, audio_std_db) = stats(a_sum, a_sq, a_n);
    let mut norm = Normalization {
        audio_mean_db,
        audio_std_db,
        ft_mean: [0.0; FT_CHANNELS],
        ft_std: [1.0; FT_CHANNELS],
    };
    for c in 0..FT_CHANNELS {
        let (m, s) = stats(f_sum[c], f_sq[c], f_n);
        norm.ft_mean[c] = m;
        norm.ft_std[c] = s.max(1e-3);
    }
    norm
}

/// Where [`TrainConfig::long_column_share`]'s clips start, at the least.
pub const LONG_COLUMN_MM: f32 = 120.0;

/// A batch: inputs `[B, T, 257]`, `[B, T, 48]`, targets `[B, T]` in [0, 1].
#[derive(Debug)]
pub struct Batch {
    pub audio: Tensor,
    pub ft: Tensor,
    pub target: Tensor,
}

/// Draws training batches from a set of pours.
#[derive(Debug)]
pub struct Sampler<'a> {
    pub pours: &'a [Pour],
    pub cfg: &'a TrainConfig,
    pub norm: Normalization,
    pub noise: NoiseBank,
    pub device: Device,
}

impl Sampler<'_> {
    /// A batch of `batch` random clips of `frames` frames (noise and dropout per clip).
    pub fn batch(&self, frames: usize, batch: usize, rng: &mut Rng) -> candle_core::Result<Batch> {
        let (cfg, norm, noise, device) = (self.cfg, &self.norm, &self.noise, &self.device);
        let mut audio = Vec::with_capacity(batch * frames * AUDIO_BINS);
        let mut ft = Vec::with_capacity(batch * frames * FT_VALUES);
        let mut target = Vec::with_capacity(batch * frames);
        let silence = (20.0 * pour_features::stft::DB_FLOOR_AMPLITUDE.log10() - norm.audio_mean_db)
            / norm.audio_std_db;
        let mut filled = 0;
        while filled < batch {
            // Drawn once per clip (and only when asked), so other recipes
            // draw the very clips they always did.
            let long_column = cfg.long_column_share > 0.0 && rng.chance(cfg.long_column_share);
            let Some((pour, start)) = self.draw_clip(frames, long_column, rng) else {
                continue;
            };
            let (a, f) = pour.clip(start, frames);
            let mut a = a.to_vec();
            if let Some(snr) = cfg.snr.draw(rng) {
                noise.mix(&mut a, snr, rng);
            }
            let feats = clip_features(&a, f, norm);
            if feats.frames < frames {
                continue;
            }
            match Dropout::draw(cfg.modality_dropout, rng) {
                Dropout::None => {
                    audio.extend_from_slice(&feats.audio[..frames * AUDIO_BINS]);
                    ft.extend_from_slice(&feats.ft[..frames * FT_VALUES]);
                }
                Dropout::Audio => {
                    audio.extend(std::iter::repeat_n(silence, frames * AUDIO_BINS));
                    ft.extend_from_slice(&feats.ft[..frames * FT_VALUES]);
                }
                Dropout::Ft => {
                    audio.extend_from_slice(&feats.audio[..frames * AUDIO_BINS]);
                    ft.extend(std::iter::repeat_n(0.0, frames * FT_VALUES));
                }
            }
            target.extend(
                pour.h_air_mm[start..start + frames]
                    .iter()
                    .map(|h| h / H_AIR_SCALE_MM),
            );
            filled += 1;
        }
        Ok(Batch {
            audio: Tensor::from_vec(audio, (batch, frames, AUDIO_BINS), device)?,
            ft: Tensor::from_vec(ft, (batch, frames, FT_VALUES), device)?,
            target: Tensor::from_vec(target, (batch, frames), device)?,
        })
    }
}

impl Sampler<'_> {
    /// A random pour and clip start; with `long_column`, one whose first
    /// frame's air column is at least [`LONG_COLUMN_MM`] (none if a thousand
    /// draws find no such clip).
    fn draw_clip(&self, frames: usize, long_column: bool, rng: &mut Rng) -> Option<(&Pour, usize)> {
        for _ in 0..1000 {
            let pour = &self.pours[rng.below(self.pours.len())];
            if pour.frames() < frames {
                // Another draw: a long-column clip is drawn until found.
                if long_column {
                    continue;
                }
                return None;
            }
            let start = rng.below(pour.frames() - frames + 1);
            if !long_column || pour.h_air_mm[start] >= LONG_COLUMN_MM {
                return Some((pour, start));
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use pour_features::contract::ModelKind;

    use super::*;
    use crate::augment::SnrMode;

    /// A pour of `frames` frames whose air column falls linearly from `from_mm` to `to_mm`.
    fn ramp_pour(frames: usize, from_mm: f32, to_mm: f32) -> Pour {
        let step = (to_mm - from_mm) / (frames - 1) as f32;
        Pour {
            name: format!("ramp {from_mm}-{to_mm}"),
            metadata: None,
            audio: vec![
                0.0;
                (frames - 1) * pour_features::contract::HOP + pour_features::contract::N_FFT
            ],
            ft: vec![[0.0; FT_CHANNELS]; (frames + 1) * pour_features::contract::FT_PER_FRAME],
            h_air_mm: (0..frames).map(|k| from_mm + step * k as f32).collect(),
            flowing: vec![true; frames],
        }
    }

    /// The air column (mm) at the first frame of every clip of a batch.
    fn clip_starts_mm(share: f64, pours: &[Pour]) -> Vec<f32> {
        let mut cfg = TrainConfig::new(ModelKind::MpNet);
        cfg.snr = SnrMode::Clean;
        cfg.long_column_share = share;
        let sampler = Sampler {
            pours,
            cfg: &cfg,
            norm: measure_normalization(pours),
            noise: NoiseBank::new(1.0, 1),
            device: Device::Cpu,
        };
        let b = sampler.batch(20, 64, &mut Rng::new(3)).unwrap();
        let first = b.target.narrow(1, 0, 1).unwrap().flatten_all().unwrap();
        first
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|u| u * H_AIR_SCALE_MM)
            .collect()
    }

    #[test]
    fn long_column_share_starts_that_share_of_clips_in_long_air_columns() {
        // One short pour (skipped for 20-frame clips), a shallow one that never
        // has a long column, and a tall one with a fifth of its frames above 120 mm.
        let pours = [
            ramp_pour(10, 150.0, 140.0),
            ramp_pour(200, 60.0, 20.0),
            ramp_pour(200, 145.0, 20.0),
        ];
        let long = |mm: &[f32]| mm.iter().filter(|h| **h >= LONG_COLUMN_MM).count();
        let even = clip_starts_mm(0.0, &pours);
        let all_long = clip_starts_mm(1.0, &pours);
        assert_eq!(even.len(), 64);
        assert!(long(&even) < 20, "{} of 64 clips start long", long(&even));
        assert_eq!(long(&all_long), 64, "{all_long:?}");
        let half = long(&clip_starts_mm(0.5, &pours));
        assert!(
            (24..=48).contains(&half),
            "{half} of 64 with a share of 0.5"
        );
    }
}
