//! The sound of liquid falling into a container.
//!
//! Excitation: bubbles entrained where the jet plunges into the pool, each a
//! decaying sine at its Minnaert frequency 3.26 / R with a slight upward
//! glide, plus broadband jet noise; both grow with flow and impact speed, and
//! bubbles need an impact speed above the entrainment threshold. Resonator:
//! the air column is a quarter-wave pipe closed by the liquid surface (a
//! waveguide, [`Tube`]), so it resonates at f_n = (2n - 1) c / (4 L), where L
//! is H_a + beta r for a cylinder and the container's own column for any
//! other profile (`AirColumn`), with Q from radiation at the open end and
//! wall losses. A wall mode of the
//! container (falling as liquid mass loads it) is a secondary cue. The first
//! impact on a dry bottom is a loud, non-resonant splash.

use pour_features::resonance::column::AirColumn;
use pour_features::resonance::physics::QuarterWave;

use crate::container::Container;
use crate::dsp::{Biquad, Grain, OnePole, Tube, white};
use crate::material::{Liquid, WallAcoustics, wall_acoustics};
use crate::params::{AcousticParams, speed_of_sound};
use crate::rng::Rng;

/// Reference operating point for loudness: 20 ml/s falling 0.3 m.
const REF_FLOW_ML_S: f64 = 20.0;
const REF_IMPACT_M_S: f64 = 2.4;
/// Overall level so a reference pour sits near -30 dBFS at the microphone.
const LEVEL: f64 = 0.12;
/// Pool depth below which the jet hits a (nearly) dry bottom, mm.
const SPLASH_DEPTH_MM: f64 = 0.8;
/// Lowest Q of an air-column mode (physics.md: "expect broad peaks, Q about
/// 3-15"); below it the reflection fit is out of its range.
const MIN_Q: f64 = 3.0;
/// Share of a transient's click heard directly, not through the air column,
/// and the corner below which that direct part is weak (a splash crackles).
const TRANSIENT_DIRECT: f64 = 0.3;
const TRANSIENT_HIGHPASS_HZ: f64 = 2500.0;
/// Level of a bubble's ringing relative to its birth click.
const BUBBLE_RING: f64 = 0.08;

/// What the physics tells the sound synthesis, once per physics tick.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SoundDrive {
    /// Flow arriving at the target surface, ml/s.
    pub arriving_flow_ml_s: f64,
    /// Speed of the jet when it hits the surface, m/s.
    pub impact_speed_m_s: f64,
    /// Air column, mm.
    pub h_air_mm: f64,
    /// Liquid depth in the target, mm.
    pub liquid_depth_mm: f64,
    /// Liquid mass over empty-container mass (loads the wall mode).
    pub mass_ratio: f64,
}

/// Per-pour synthesiser of the sound at the container (before room and mic).
#[derive(Debug, Clone)]
pub struct PourSound {
    fs: f64,
    p: AcousticParams,
    liquid: Liquid,
    wall: WallAcoustics,
    rim_radius_m: f64,
    speed_of_sound: f64,
    column: AirColumn,
    tube: Tube,
    wall_mode: Biquad,
    jet_hp: Biquad,
    jet_lp: OnePole,
    bubbles: Vec<Grain>,
    rng: Rng,
    /// Its own stream, so that pours without transients sound as before.
    transient_rng: Rng,
    transient_prob: f64,
    /// Takes the low end off the transients heard directly.
    transient_lp: OnePole,
    drive: SoundDrive,
    bubble_prob: f64,
    jet_amp: f64,
    resonance_weight: f64,
    splash_amp: f64,
    f1: f64,
    click: f64,
}

impl PourSound {
    pub fn new(
        p: &AcousticParams,
        container: &Container,
        liquid: Liquid,
        fs: f64,
        rng: Rng,
    ) -> Self {
        let mut jet_hp = Biquad::default();
        jet_hp.set_highpass(150.0, 0.7, fs);
        let jet_lp = OnePole::new(6000.0, fs);
        let mut s = Self {
            fs,
            p: p.clone(),
            liquid,
            wall: wall_acoustics(container.material),
            rim_radius_m: container.rim_radius_mm() / 1000.0,
            speed_of_sound: speed_of_sound(p.air_temp_c),
            column: AirColumn::new(
                QuarterWave {
                    speed_of_sound_m_s: speed_of_sound(p.air_temp_c),
                    beta: p.end_correction,
                    rim_radius_mm: container.rim_radius_mm(),
                },
                container.height_mm(),
                |h| container.radius_at(h),
            ),
            tube: Tube::default(),
            wall_mode: Biquad::default(),
            jet_hp,
            jet_lp,
            bubbles: Vec::with_capacity(64),
            transient_rng: rng.fork("transients"),
            transient_prob: 0.0,
            transient_lp: OnePole::new(TRANSIENT_HIGHPASS_HZ, fs),
            rng,
            drive: SoundDrive::default(),
            bubble_prob: 0.0,
            jet_amp: 0.0,
            resonance_weight: 0.0,
            splash_amp: 0.0,
            f1: 0.0,
            click: 0.0,
        };
        s.set_drive(SoundDrive {
            h_air_mm: container.height_mm(),
            ..SoundDrive::default()
        });
        s
    }

    /// Speed of sound of this pour, m/s.
    pub fn speed_of_sound(&self) -> f64 {
        self.speed_of_sound
    }

    /// First air-column resonance for an air column, Hz.
    pub fn resonance_hz(&self, h_air_mm: f64) -> f64 {
        self.column.f1_hz(h_air_mm)
    }

    /// Current first resonance, Hz.
    pub fn f1_hz(&self) -> f64 {
        self.f1
    }

    /// Q of the first mode: radiation from the open end and wall losses.
    ///
    /// The open end reflects |R| = exp(-(kr)^2 / 2) (a fit of the
    /// Levine-Schwinger result for an unflanged pipe, kr < 1.5), and energy
    /// lost per round trip gives Q = pi / (1 - |R|^2). For small kr this is
    /// physics.md's 4 L (L + beta r) / (pi r^2); for short columns it stays
    /// higher than that small-kr limit.
    pub fn mode_q(&self, h_air_mm: f64) -> f64 {
        let l_eff = self.column.length_mm(h_air_mm) / 1000.0;
        let kr = std::f64::consts::PI * self.rim_radius_m / (2.0 * l_eff);
        let q_rad = std::f64::consts::PI / (1.0 - (-(kr * kr)).exp()).max(1e-6);
        let q = 1.0 / (1.0 / q_rad + 1.0 / self.wall.wall_q);
        (q * self.p.q_scale).clamp(MIN_Q, self.p.max_q.max(MIN_Q))
    }

    /// Retunes the resonators and excitation for the current physics state.
    pub fn set_drive(&mut self, d: SoundDrive) {
        self.drive = d;
        self.f1 = self.resonance_hz(d.h_air_mm);
        let q1 = self.mode_q(d.h_air_mm);
        self.tube
            .tune(self.f1, q1, self.p.tube_lowpass_ratio, self.fs);
        let wall_hz = self.wall.wall_mode_hz / (1.0 + 1.5 * d.mass_ratio).sqrt();
        self.wall_mode
            .set_bandpass(wall_hz, self.wall.wall_mode_q, self.fs);

        let flow = (d.arriving_flow_ml_s / REF_FLOW_ML_S).max(0.0);
        let v = d.impact_speed_m_s.max(0.0);
        let vc = self.p.entrain_speed_m_s;
        let entrain = (((v - vc) / (REF_IMPACT_M_S - vc)).max(0.0))
            .powi(2)
            .min(3.0);
        let pool = (d.liquid_depth_mm / SPLASH_DEPTH_MM).clamp(0.0, 1.0);
        let rate = self.p.bubble_rate * flow * entrain * self.liquid.bubble_factor * pool;
        self.bubble_prob = (rate / self.fs).min(0.5);
        self.jet_amp = self.p.jet_noise_gain * flow * (v / REF_IMPACT_M_S).powi(3);
        // Drips and splashes follow the stream, not its entrainment.
        self.transient_prob = (self.p.transient_rate_hz * flow.sqrt() / self.fs).min(0.01);
        self.splash_amp = if flow > 0.0 {
            2.5 * flow * (1.0 - pool) * (v / REF_IMPACT_M_S).powi(2)
        } else {
            0.0
        };
        self.resonance_weight = pool;
    }

    fn spawn_bubble(&mut self) {
        let r_mm = self
            .rng
            .log_uniform(self.p.bubble_r_min_mm, self.p.bubble_r_max_mm);
        let f = 3.26 / (r_mm / 1000.0);
        if f >= 0.45 * self.fs {
            return;
        }
        let amp = (r_mm).sqrt() * self.rng.uniform(0.3, 1.0);
        let q = self.p.bubble_q / self.liquid.damping_factor;
        let glide = self.rng.uniform(0.02, 0.12);
        let phase = self.rng.uniform(0.0, std::f64::consts::TAU);
        self.bubbles
            .push(Grain::new(f, amp, q, glide, phase, self.fs));
        self.click += amp * if self.rng.chance(0.5) { 1.0 } else { -1.0 };
    }

    /// Next sample of the sound leaving the container.
    #[inline]
    pub fn next_sample(&mut self) -> f64 {
        if self.bubble_prob > 0.0 && self.rng.unit() < self.bubble_prob {
            self.spawn_bubble();
        }
        // A drip or splash is heard at the surface as well as through the
        // air column it excites.
        let mut transient = 0.0;
        if self.transient_prob > 0.0 && self.transient_rng.unit() < self.transient_prob {
            let a = self.p.transient_gain * self.transient_rng.uniform(0.5, 1.5);
            transient = if self.transient_rng.chance(0.5) {
                a
            } else {
                -a
            };
            self.click += transient;
        }
        // A bubble's birth (pinch-off) is a broadband click, then it rings.
        let mut bubbles = self.click;
        self.click = 0.0;
        for g in &mut self.bubbles {
            bubbles += BUBBLE_RING * g.next_sample();
        }
        self.bubbles.retain(Grain::alive);
        let noise = white(&mut self.rng);
        let jet = self.jet_lp.process(self.jet_hp.process(noise)) * self.jet_amp * 2.0;
        let splash = noise * self.splash_amp;
        let e = bubbles + jet;
        let cavity = self.p.cavity_gain * self.tube.process(e);
        let wall = self.wall_mode.process(e) * self.wall.wall_mode_gain * 0.7;
        let out = self.p.direct_gain * e
            + self.resonance_weight * cavity
            + wall
            + splash * 0.3
            + (transient - self.transient_lp.process(transient)) * TRANSIENT_DIRECT;
        out * LEVEL
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::Spectrogram;
    use crate::params::PourParams;

    /// With the drive held still, the long-run spectrum peaks at f1.
    #[test]
    fn a_held_air_column_peaks_at_its_quarter_wave_frequency() {
        let fs = 48_000.0;
        let container = Container::builtin(1).unwrap();
        let params = PourParams::draw(&mut Rng::new(5)).acoustic;
        for h_air in [100.0, 60.0, 30.0, 15.0] {
            let mut s = PourSound::new(&params, &container, Liquid::WATER, fs, Rng::new(9));
            s.set_drive(SoundDrive {
                arriving_flow_ml_s: 20.0,
                impact_speed_m_s: 2.2,
                h_air_mm: h_air,
                liquid_depth_mm: 127.0 - h_air,
                mass_ratio: 1.0,
            });
            let x: Vec<f32> = (0..(fs as usize * 4))
                .map(|_| s.next_sample() as f32)
                .collect();
            let spec = Spectrogram::new(&x, 48_000);
            let all: Vec<usize> = (0..spec.frames.len()).collect();
            let flat = vec![1.0; spec.frames[0].len()];
            let peak = spec
                .peak_near(all.len() / 2, all.len(), &flat, 150.0, 5000.0)
                .unwrap();
            let f1 = s.f1_hz();
            assert!(
                (peak - f1).abs() / f1 < 0.015,
                "H_a {h_air}: peak {peak} Hz, f1 {f1:.0} Hz, Q {:.1}",
                s.mode_q(h_air)
            );
        }
    }
}
