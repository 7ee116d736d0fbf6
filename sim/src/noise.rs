//! Interfering sound at the microphone, and its mixing at a chosen SNR.
//!
//! Mixing follows MP-Net: SNR_dB = 10 log10((A_s / (alpha A_n))^2) with RMS
//! amplitudes, so alpha = (A_s / A_n) 10^(-SNR/20). A_s is the RMS of this
//! pour's sound at its nominal flow, measured once when the cell is built (a
//! loudspeaker plays at a constant level, it does not follow the pour), and
//! A_n the RMS of the noise generator, measured the same way. The SNR holds
//! for a loudspeaker 1 m from the microphone; others scale with 1 / distance.

use std::f64::consts::TAU;

use crate::dsp::{Biquad, OnePole, white};
use crate::rng::Rng;

/// What kind of noise plays.
#[derive(Debug, Clone, PartialEq)]
pub enum NoiseKind {
    /// UR-like arm: servo whine following joint speed, fans, mains hum.
    EgoNoise,
    /// PR2-like mobile robot: loud broadband fans, whine and hum.
    Pr2,
    /// Several people talking (voice-like babble).
    Babble,
    /// Piano-like music.
    Music,
    /// Samples of a WAV file (mono or mixed to mono), looped.
    Wav(Vec<f32>, u32),
}

impl NoiseKind {
    pub fn name(&self) -> &'static str {
        match self {
            NoiseKind::EgoNoise => "ego",
            NoiseKind::Pr2 => "pr2",
            NoiseKind::Babble => "babble",
            NoiseKind::Music => "music",
            NoiseKind::Wav(..) => "wav",
        }
    }

    /// Parses "ego", "pr2", "babble" or "music". "wav:PATH" names a file,
    /// which the shell reads (`pour_sim_io::noise_file::parse_noise`).
    pub fn parse(s: &str) -> Result<NoiseKind, NoiseError> {
        match s {
            "ego" | "ego-noise" => Ok(NoiseKind::EgoNoise),
            "pr2" => Ok(NoiseKind::Pr2),
            "babble" | "voice" => Ok(NoiseKind::Babble),
            "music" | "piano" => Ok(NoiseKind::Music),
            _ => Err(NoiseError::UnknownKind(s.to_owned())),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NoiseError {
    #[error("unknown noise kind {0:?}; known: ego, pr2, babble, music, wav:PATH")]
    UnknownKind(String),
    #[error("noise WAV {0}: {1}")]
    Wav(String, String),
}

/// Noise played into the cell: kind, level and loudspeaker positions.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseConfig {
    pub kind: NoiseKind,
    /// SNR at the microphone for a loudspeaker 1 m away, dB.
    pub snr_db: f64,
    /// Loudspeaker distances from the microphone, m (robot ego-noise: the arm).
    pub speaker_distances_m: Vec<f64>,
}

/// A running noise generator at the microphone's rate.
#[derive(Debug, Clone)]
pub struct NoiseSource {
    kind: NoiseKind,
    fs: f64,
    rng: Rng,
    t: u64,
    hum_hz: f64,
    whine_phase: f64,
    servo_hz: f64,
    fan_lp: OnePole,
    fan_hp: Biquad,
    fan_gain: f64,
    whine_gain: f64,
    voices: Vec<Voice>,
    notes: Vec<(f64, f64, f64, f64)>,
    wav_pos: f64,
}

#[derive(Debug, Clone)]
struct Voice {
    pitch: f64,
    phase: f64,
    formants: [Biquad; 2],
    syllable_left: u32,
    envelope: f64,
    talking: bool,
}

const VOWELS: [(f64, f64); 5] = [
    (730.0, 1090.0),
    (530.0, 1840.0),
    (270.0, 2290.0),
    (570.0, 840.0),
    (300.0, 870.0),
];

impl NoiseSource {
    pub fn new(kind: NoiseKind, fs: f64, mut rng: Rng) -> Self {
        let hum_hz = if rng.chance(0.5) { 50.0 } else { 60.0 };
        let (fan_cut, fan_gain, whine_gain) = match kind {
            NoiseKind::Pr2 => (rng.uniform(1500.0, 3500.0), 1.0, 0.35),
            _ => (rng.uniform(800.0, 2000.0), 0.35, 0.6),
        };
        let mut fan_hp = Biquad::default();
        fan_hp.set_highpass(120.0, 0.7, fs);
        let voices = (0..4)
            .map(|_| Voice {
                pitch: rng.uniform(95.0, 230.0),
                phase: 0.0,
                formants: Default::default(),
                syllable_left: 0,
                envelope: 0.0,
                talking: true,
            })
            .collect();
        Self {
            servo_hz: rng.uniform(150.0, 400.0),
            kind,
            fs,
            rng,
            t: 0,
            hum_hz,
            whine_phase: 0.0,
            fan_lp: OnePole::new(fan_cut, fs),
            fan_hp,
            fan_gain,
            whine_gain,
            voices,
            notes: Vec::new(),
            wav_pos: 0.0,
        }
    }

    /// Next sample; `joint_speed_deg_s` drives the robot's motor whine.
    pub fn next_sample(&mut self, joint_speed_deg_s: f64) -> f64 {
        self.t += 1;
        match &self.kind {
            NoiseKind::EgoNoise | NoiseKind::Pr2 => self.robot(joint_speed_deg_s),
            NoiseKind::Babble => self.babble(),
            NoiseKind::Music => self.music(),
            NoiseKind::Wav(samples, rate) => {
                let step = f64::from(*rate) / self.fs;
                let n = samples.len();
                let i = self.wav_pos as usize % n;
                let frac = self.wav_pos.fract();
                let x =
                    f64::from(samples[i]) * (1.0 - frac) + f64::from(samples[(i + 1) % n]) * frac;
                self.wav_pos = (self.wav_pos + step) % n as f64;
                x
            }
        }
    }

    fn robot(&mut self, joint_speed: f64) -> f64 {
        let t = self.t as f64 / self.fs;
        let hum: f64 = (1..=3)
            .map(|k| (TAU * self.hum_hz * k as f64 * t).sin() / k as f64)
            .sum();
        let fan = self
            .fan_lp
            .process(self.fan_hp.process(white(&mut self.rng)));
        // Gear whine: pitch proportional to joint speed, plus a constant servo tone.
        let whine_hz = 40.0 * joint_speed.abs() + self.servo_hz;
        self.whine_phase = (self.whine_phase + TAU * whine_hz / self.fs) % TAU;
        let moving = (joint_speed.abs() / 20.0).min(1.5);
        let whine =
            self.whine_phase.sin() * (0.3 + moving) + 0.4 * (3.0 * self.whine_phase).sin() * moving;
        0.15 * hum + self.fan_gain * fan * 3.0 + self.whine_gain * whine * 0.5
    }

    fn babble(&mut self) -> f64 {
        let fs = self.fs;
        let mut out = 0.0;
        for v in &mut self.voices {
            if v.syllable_left == 0 {
                v.syllable_left = (self.rng.uniform(0.12, 0.3) * fs) as u32;
                v.talking = self.rng.chance(0.8);
                let (f1, f2) = VOWELS[self.rng.below(VOWELS.len())];
                v.formants[0].set_bandpass(f1, 8.0, fs);
                v.formants[1].set_bandpass(f2, 10.0, fs);
                v.pitch *= self.rng.uniform(0.93, 1.07);
                v.pitch = v.pitch.clamp(85.0, 260.0);
            }
            v.syllable_left -= 1;
            let target = if v.talking { 1.0 } else { 0.0 };
            v.envelope += (target - v.envelope) * (30.0 / fs);
            v.phase += v.pitch / fs;
            let pulse = if v.phase >= 1.0 {
                v.phase -= 1.0;
                1.0
            } else {
                0.0
            };
            let src = pulse * 4.0 + 0.05 * white(&mut self.rng);
            out += (v.formants[0].process(src) + 0.6 * v.formants[1].process(src)) * v.envelope;
        }
        out
    }

    fn music(&mut self) -> f64 {
        if self.rng.unit() < 3.0 / self.fs {
            // A note of a C-major scale in octaves 3-5: (freq, amp, phase time, decay).
            let steps = [0, 2, 4, 5, 7, 9, 11];
            let semis = steps[self.rng.below(7)] + 12 * self.rng.below(3) as i32;
            let f = 130.81 * 2f64.powf(f64::from(semis) / 12.0);
            let decay = self.rng.uniform(0.4, 1.2);
            self.notes.push((f, self.rng.uniform(0.5, 1.0), 0.0, decay));
        }
        let mut out = 0.0;
        for (f, amp, t, decay) in &mut self.notes {
            let env = *amp * (-*t / *decay).exp();
            let mut s = 0.0;
            for h in 1..=6 {
                let hf = *f * f64::from(h) * (1.0 + 0.0004 * f64::from(h * h));
                if hf < 0.45 * self.fs {
                    s += (TAU * hf * *t).sin() / f64::from(h);
                }
            }
            out += env * s;
            *t += 1.0 / self.fs;
        }
        self.notes.retain(|n| n.2 < 5.0 * n.3);
        out * 0.3
    }
}

/// RMS of a generator over `seconds`, for level calibration.
pub fn measure_rms(mut next: impl FnMut() -> f64, fs: f64, seconds: f64) -> f64 {
    let n = (fs * seconds) as usize;
    let sum: f64 = (0..n).map(|_| next().powi(2)).sum();
    (sum / n.max(1) as f64).sqrt()
}

/// The alpha of MP-Net's mixing equation.
pub fn mixing_gain(signal_rms: f64, noise_rms: f64, snr_db: f64) -> f64 {
    if noise_rms <= 0.0 {
        return 0.0;
    }
    signal_rms / noise_rms * 10f64.powf(-snr_db / 20.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mixing_gain_gives_the_requested_snr() {
        let a = mixing_gain(0.1, 0.5, 5.0);
        let snr = 10.0 * (0.1f64 / (a * 0.5)).powi(2).log10();
        assert!((snr - 5.0).abs() < 1e-9);
    }

    #[test]
    fn every_kind_makes_finite_nonsilent_sound() {
        for kind in [
            NoiseKind::EgoNoise,
            NoiseKind::Pr2,
            NoiseKind::Babble,
            NoiseKind::Music,
        ] {
            let mut src = NoiseSource::new(kind.clone(), 16_000.0, Rng::new(4));
            let rms = measure_rms(|| src.next_sample(20.0), 16_000.0, 2.0);
            assert!(rms.is_finite() && rms > 1e-3, "{kind:?} {rms}");
        }
        assert!(matches!(
            NoiseKind::parse("fan"),
            Err(NoiseError::UnknownKind(_))
        ));
    }
}
