//! Domain randomisation: every parameter a real cell does not pin down is
//! drawn per pour from a documented range (`docs/sim.md` lists them all, with
//! the physical reason), so a model trained here cannot lean on one value.

use crate::rng::Rng;

mod ranges;
pub use ranges::{AcousticRanges, AcousticSpans};

/// Acoustic parameters of one pour.
#[derive(Debug, Clone, PartialEq)]
pub struct AcousticParams {
    /// Air temperature, deg C (sets the speed of sound).
    pub air_temp_c: f64,
    /// Open-end correction coefficient beta in L + beta r.
    pub end_correction: f64,
    /// Multiplies the geometric/material Q of the air-column modes.
    pub q_scale: f64,
    /// Gain of the sound reaching the microphone without the cavity.
    pub direct_gain: f64,
    /// Gain of the air-column resonance relative to the excitation.
    pub cavity_gain: f64,
    /// Corner of the tube's loop low-pass over f1: how much faster the
    /// higher odd modes lose energy.
    pub tube_lowpass_ratio: f64,
    /// Bubble births per second at the reference flow and impact speed.
    pub bubble_rate: f64,
    /// Bubble radius range, mm (Minnaert: f = 3.26 / R).
    pub bubble_r_min_mm: f64,
    pub bubble_r_max_mm: f64,
    /// Q of a bubble's own ringing.
    pub bubble_q: f64,
    /// Impact speed below which a plunging jet entrains no air, m/s.
    pub entrain_speed_m_s: f64,
    /// Share of broadband jet noise in the excitation.
    pub jet_noise_gain: f64,
    /// Microphone: high-pass, low-pass corner, presence peak, gain, distance.
    pub mic_highpass_hz: f64,
    pub mic_lowpass_hz: f64,
    pub mic_peak_hz: f64,
    pub mic_peak_db: f64,
    pub mic_gain: f64,
    pub mic_distance_m: f64,
    /// Microphone self-noise, RMS full scale.
    pub mic_self_noise: f64,
    /// Room reverberation.
    pub room_rt60_s: f64,
    pub room_wet: f64,
    pub room_size: f64,
    /// Distinct transients (single large bubbles, splashes, drips) per
    /// second at the reference flow, and their click over a texture
    /// bubble's: none in the original randomisation.
    pub transient_rate_hz: f64,
    pub transient_gain: f64,
    /// Highest Q of an air-column mode (40 in the original randomisation).
    pub max_q: f64,
}

/// Flow parameters of one pour.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowParams {
    /// Weir discharge coefficient.
    pub discharge_coeff: f64,
    /// Relative standard deviation of slow flow fluctuations.
    pub irregularity: f64,
    /// Relative depth and rate of glugging (narrow mouths, spouts).
    pub glug_depth: f64,
    pub glug_hz: f64,
}

/// Force/torque sensor parameters of one pour.
#[derive(Debug, Clone, PartialEq)]
pub struct FtParams {
    /// Gripper + holder mass carried by the sensor, kg.
    pub tool_mass_kg: f64,
    /// Elevation of the sensor x/y axes above horizontal when upright, deg.
    pub axis_elevation_deg: f64,
    /// Small misalignment of the tilt axis against sensor z, deg.
    pub axis_yaw_deg: f64,
    /// Constant bias per axis (N, N, N, N·m, N·m, N·m).
    pub bias: [f64; 6],
    /// White noise standard deviation, forces N and torques N·m.
    pub force_noise_n: f64,
    pub torque_noise_nm: f64,
    /// Slosh mode of the liquid in the bottle.
    pub slosh_hz: f64,
    pub slosh_damping: f64,
    /// Lever arm from the sensor origin to the bottle axis, m.
    pub lever_m: f64,
}

/// Scale parameters of one pour.
#[derive(Debug, Clone, PartialEq)]
pub struct ScaleParams {
    /// Delay between load and displayed reading, s.
    pub delay_s: f64,
    /// Load-cell filter time constant (settling), s.
    pub settle_s: f64,
    /// Zero offset, g, and relative gain error.
    pub offset_g: f64,
    pub gain_error: f64,
    /// Reading noise before rounding, g.
    pub noise_g: f64,
    /// Phase of the 1 Hz reading clock, s.
    pub phase_s: f64,
}

/// Robot motion parameters of one pour.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotParams {
    /// Tilt speed before liquid reaches the lip, deg/s.
    pub approach_deg_s: f64,
    /// Deceleration after a stop command, deg/s^2.
    pub stop_decel_deg_s2: f64,
    /// Speed of the return to upright, deg/s.
    pub return_deg_s: f64,
    /// Controller reaction time from command to motion change, s.
    pub reaction_s: f64,
}

/// All randomised parameters of one pour.
#[derive(Debug, Clone, PartialEq)]
pub struct PourParams {
    pub acoustic: AcousticParams,
    pub flow: FlowParams,
    pub ft: FtParams,
    pub scale: ScaleParams,
    pub robot: RobotParams,
}

impl PourParams {
    /// Draws every parameter from its documented range.
    pub fn draw(rng: &mut Rng) -> Self {
        Self::draw_in(rng, AcousticRanges::Original)
    }

    /// Draws every parameter, the acoustic ones from `ranges`.
    pub fn draw_in(rng: &mut Rng, ranges: AcousticRanges) -> Self {
        let w = ranges.spans();
        let mut u = |lo: f64, hi: f64| rng.uniform(lo, hi);
        let mut acoustic = AcousticParams {
            air_temp_c: u(17.0, 29.0),
            end_correction: u(0.58, 0.65),
            q_scale: u(w.q_scale.0, w.q_scale.1),
            direct_gain: u(w.direct_gain.0, w.direct_gain.1),
            cavity_gain: u(w.cavity_gain.0, w.cavity_gain.1),
            tube_lowpass_ratio: u(w.tube_lowpass_ratio.0, w.tube_lowpass_ratio.1),
            bubble_rate: u(w.bubble_rate.0, w.bubble_rate.1),
            bubble_r_min_mm: u(0.45, 0.7),
            bubble_r_max_mm: u(2.5, 4.5),
            bubble_q: u(8.0, 20.0),
            entrain_speed_m_s: u(0.8, 1.05),
            jet_noise_gain: u(w.jet_noise_gain.0, w.jet_noise_gain.1),
            mic_highpass_hz: u(w.mic_highpass_hz.0, w.mic_highpass_hz.1),
            mic_lowpass_hz: u(w.mic_lowpass_hz.0, w.mic_lowpass_hz.1),
            mic_peak_hz: u(2000.0, 5000.0),
            mic_peak_db: u(w.mic_peak_db.0, w.mic_peak_db.1),
            mic_gain: u(w.mic_gain.0, w.mic_gain.1),
            mic_distance_m: u(w.mic_distance_m.0, w.mic_distance_m.1),
            mic_self_noise: u(w.mic_self_noise.0, w.mic_self_noise.1),
            room_rt60_s: u(0.15, 0.6),
            room_wet: u(w.room_wet.0, w.room_wet.1),
            room_size: u(0.7, 1.3),
            transient_rate_hz: 0.0,
            transient_gain: 0.0,
            max_q: 0.0,
        };
        let flow = FlowParams {
            discharge_coeff: u(0.55, 0.68),
            irregularity: u(0.02, 0.08),
            glug_depth: u(0.05, 0.3),
            glug_hz: u(2.0, 6.0),
        };
        let ft = FtParams {
            tool_mass_kg: u(0.9, 1.2),
            axis_elevation_deg: u(40.0, 50.0),
            axis_yaw_deg: u(-4.0, 4.0),
            bias: [
                u(-2.0, 2.0),
                u(-3.0, 3.0),
                u(15.0, 23.0),
                u(-0.3, 0.3),
                u(-0.3, 0.3),
                u(-0.05, 0.05),
            ],
            force_noise_n: u(0.05, 0.3),
            torque_noise_nm: u(0.002, 0.01),
            slosh_hz: u(1.5, 3.0),
            slosh_damping: u(0.03, 0.1),
            lever_m: u(0.06, 0.1),
        };
        let scale = ScaleParams {
            delay_s: u(0.2, 0.8),
            settle_s: u(0.15, 0.5),
            offset_g: u(-1.0, 1.0),
            gain_error: u(-0.002, 0.002),
            noise_g: u(0.1, 0.5),
            phase_s: u(0.0, 1.0),
        };
        let robot = RobotParams {
            approach_deg_s: u(25.0, 40.0),
            stop_decel_deg_s2: u(150.0, 300.0),
            return_deg_s: u(35.0, 60.0),
            reaction_s: u(0.02, 0.06),
        };
        // Drawn last, so that every parameter before keeps its random number.
        acoustic.transient_rate_hz = u(w.transient_rate_hz.0, w.transient_rate_hz.1);
        acoustic.transient_gain = u(w.transient_gain.0, w.transient_gain.1);
        acoustic.max_q = u(w.max_q.0, w.max_q.1);
        Self {
            acoustic,
            flow,
            ft,
            scale,
            robot,
        }
    }
}

impl PourParams {
    /// Takes from `station` what belongs to the cell rather than the pour:
    /// the F/T sensor (tool, mounting, bias, noise, the bottle's slosh),
    /// the scale (all but its reading clock's phase), the microphone, the
    /// room and its air temperature.
    pub fn keep_station(&mut self, station: &PourParams) {
        self.ft = station.ft.clone();
        self.scale = ScaleParams {
            phase_s: self.scale.phase_s,
            ..station.scale.clone()
        };
        let (a, s) = (&mut self.acoustic, &station.acoustic);
        a.air_temp_c = s.air_temp_c;
        a.mic_highpass_hz = s.mic_highpass_hz;
        a.mic_lowpass_hz = s.mic_lowpass_hz;
        a.mic_peak_hz = s.mic_peak_hz;
        a.mic_peak_db = s.mic_peak_db;
        a.mic_gain = s.mic_gain;
        a.mic_distance_m = s.mic_distance_m;
        a.mic_self_noise = s.mic_self_noise;
        a.room_rt60_s = s.room_rt60_s;
        a.room_wet = s.room_wet;
        a.room_size = s.room_size;
    }

    /// Takes from `same` the resonance of the container itself, its rim's
    /// end correction, its modes' Q and how fast its higher modes lose
    /// energy: a container keeps its rim from one pour to the next.
    pub fn keep_container(&mut self, same: &PourParams) {
        let (a, c) = (&mut self.acoustic, &same.acoustic);
        a.end_correction = c.end_correction;
        a.q_scale = c.q_scale;
        a.max_q = c.max_q;
        a.tube_lowpass_ratio = c.tube_lowpass_ratio;
    }
}

/// Speed of sound in air at `temp_c`, m/s: the estimator's own formula, so
/// the simulated resonance and the physics estimate cannot drift apart.
pub use pour_features::resonance::physics::speed_of_sound;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_are_reproducible_and_vary_between_seeds() {
        let a = PourParams::draw(&mut Rng::new(1));
        assert_eq!(a, PourParams::draw(&mut Rng::new(1)));
        assert_ne!(a, PourParams::draw(&mut Rng::new(2)));
        assert!((speed_of_sound(20.0) - 343.2).abs() < 0.3);
    }

    #[test]
    fn a_station_keeps_its_sensors_and_room_across_pours() {
        let station = PourParams::draw(&mut Rng::new(7));
        let mut pour = PourParams::draw(&mut Rng::new(8));
        let own = pour.clone();
        pour.keep_station(&station);
        assert_eq!(pour.ft, station.ft);
        assert_eq!(pour.scale.offset_g, station.scale.offset_g);
        assert_eq!(pour.scale.phase_s, own.scale.phase_s);
        assert_eq!(pour.acoustic.mic_gain, station.acoustic.mic_gain);
        assert_eq!(pour.acoustic.air_temp_c, station.acoustic.air_temp_c);
        // The pour's own: its flow, bubbles, the container's resonance.
        assert_eq!(pour.flow, own.flow);
        assert_eq!(pour.acoustic.bubble_rate, own.acoustic.bubble_rate);
        assert_eq!(pour.acoustic.end_correction, own.acoustic.end_correction);
        assert_eq!(pour.robot, own.robot);
        // The container's rim is the container's.
        let container = PourParams::draw(&mut Rng::new(9));
        pour.keep_container(&container);
        assert_eq!(
            pour.acoustic.end_correction,
            container.acoustic.end_correction
        );
        assert_eq!(
            pour.acoustic.tube_lowpass_ratio,
            container.acoustic.tube_lowpass_ratio
        );
        assert_eq!(pour.acoustic.bubble_rate, own.acoustic.bubble_rate);
        assert_eq!(pour.ft, station.ft);
    }

    /// A seed draws the same random numbers under either randomisation: the
    /// parameters that are not widened keep their values, the widened ones
    /// their place in the span.
    #[test]
    fn widening_moves_only_the_widened_parameters_and_keeps_their_place() {
        for seed in 1..20 {
            let o = PourParams::draw(&mut Rng::new(seed));
            let w = PourParams::draw_in(&mut Rng::new(seed), AcousticRanges::Widened);
            assert_eq!(
                (&o.flow, &o.ft, &o.scale, &o.robot),
                (&w.flow, &w.ft, &w.scale, &w.robot)
            );
            assert_eq!(o.acoustic.end_correction, w.acoustic.end_correction);
            assert_eq!(o.acoustic.bubble_q, w.acoustic.bubble_q);
            assert_eq!(o.acoustic.room_rt60_s, w.acoustic.room_rt60_s);
            let (so, sw) = (
                AcousticRanges::Original.spans(),
                AcousticRanges::Widened.spans(),
            );
            let place = |x: f64, (lo, hi): (f64, f64)| (x - lo) / (hi - lo);
            for (x, y, a, b) in [
                (
                    o.acoustic.q_scale,
                    w.acoustic.q_scale,
                    so.q_scale,
                    sw.q_scale,
                ),
                (
                    o.acoustic.mic_gain,
                    w.acoustic.mic_gain,
                    so.mic_gain,
                    sw.mic_gain,
                ),
                (
                    o.acoustic.tube_lowpass_ratio,
                    w.acoustic.tube_lowpass_ratio,
                    so.tube_lowpass_ratio,
                    sw.tube_lowpass_ratio,
                ),
            ] {
                assert!((place(x, a) - place(y, b)).abs() < 1e-9, "seed {seed}");
            }
            assert_eq!(o.acoustic.transient_rate_hz, 0.0);
            assert!(w.acoustic.transient_gain >= sw.transient_gain.0);
        }
    }
}
