//! From the first resonance to the air column and back: a quarter-wave
//! resonator closed by the liquid surface, open at the rim.
//!
//! f_n = (2n - 1) c / (4 (H_a + beta r)), so H_a = c / (4 f1) - beta r. The
//! simulator takes its speed of sound from here (`sim::params` re-exports
//! it); a container that is not a cylinder adds its own column's
//! correction ([`super::column::AirColumn`], which both the simulator and
//! the service hear through).

/// Room temperature the estimators assume unless told otherwise, degrees C.
pub const DEFAULT_TEMP_C: f64 = 20.0;
/// End correction of an open, unflanged rim (0.6 r; the Sound of Water
/// paper fits about 0.62 on real containers).
pub const OPEN_RIM_BETA: f64 = 0.6;

/// Speed of sound in dry air at `temp_c` degrees C, m/s:
/// c = 331.3 sqrt(1 + T / 273.15).
pub fn speed_of_sound(temp_c: f64) -> f64 {
    331.3 * (1.0 + temp_c / 273.15).sqrt()
}

/// The air column of one container at one temperature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuarterWave {
    /// Speed of sound, m/s.
    pub speed_of_sound_m_s: f64,
    /// End correction, in rim radii.
    pub beta: f64,
    /// Rim (opening) radius, mm.
    pub rim_radius_mm: f64,
}

impl QuarterWave {
    /// An open rim of `rim_radius_mm` at [`DEFAULT_TEMP_C`], beta [`OPEN_RIM_BETA`].
    pub fn new(rim_radius_mm: f64) -> Self {
        Self {
            speed_of_sound_m_s: speed_of_sound(DEFAULT_TEMP_C),
            beta: OPEN_RIM_BETA,
            rim_radius_mm,
        }
    }

    /// The same rim at another temperature.
    pub fn at_temperature(self, temp_c: f64) -> Self {
        Self {
            speed_of_sound_m_s: speed_of_sound(temp_c),
            ..self
        }
    }

    /// The end correction beta r, mm.
    pub fn end_correction_mm(&self) -> f64 {
        self.beta * self.rim_radius_mm
    }

    /// First resonance of an air column of `h_air_mm`, Hz (a column
    /// below zero is taken as empty: the resonance of the end correction).
    pub fn f1_hz(&self, h_air_mm: f64) -> f64 {
        let l_m = (h_air_mm.max(0.0) + self.end_correction_mm()) / 1000.0;
        self.speed_of_sound_m_s / (4.0 * l_m)
    }

    /// The n-th mode (n = 1, 2, 3 give f1, 3 f1, 5 f1), Hz.
    pub fn mode_hz(&self, n: u32, h_air_mm: f64) -> f64 {
        f64::from(2 * n.max(1) - 1) * self.f1_hz(h_air_mm)
    }

    /// Air column from a first resonance, mm: c / (4 f1) - beta r. Not
    /// clamped: a negative column says f1 is above what this rim can give,
    /// which a consumer should see rather than have hidden.
    pub fn h_air_mm(&self, f1_hz: f64) -> f64 {
        1000.0 * self.speed_of_sound_m_s / (4.0 * f1_hz) - self.end_correction_mm()
    }

    /// One sigma of [`Self::h_air_mm`] from one sigma of f1, mm:
    /// |dH/df| sigma_f = c / (4 f1^2) sigma_f (first order, the beta r term
    /// being a constant of the container).
    pub fn h_air_sigma_mm(&self, f1_hz: f64, f1_sigma_hz: f64) -> f64 {
        1000.0 * self.speed_of_sound_m_s / (4.0 * f1_hz * f1_hz) * f1_sigma_hz.abs()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_known_column_resonates_where_the_hand_calculation_says() {
        // 20 C: c = 331.3 sqrt(1 + 20/273.15) = 343.2146 m/s.
        // H_a = 100 mm, r = 31.5 mm, beta 0.6: L = 0.1 + 0.0189 = 0.1189 m,
        // f1 = 343.2146 / (4 * 0.1189) = 721.646 Hz.
        assert!((speed_of_sound(20.0) - 343.2146).abs() < 1e-3);
        let tube = QuarterWave::new(31.5);
        assert!(
            (tube.f1_hz(100.0) - 721.646).abs() < 1e-2,
            "{}",
            tube.f1_hz(100.0)
        );
        assert!((tube.mode_hz(2, 100.0) - 3.0 * 721.646).abs() < 3e-2);
        assert!((tube.mode_hz(3, 100.0) - 5.0 * 721.646).abs() < 5e-2);
    }

    #[test]
    fn column_and_resonance_round_trip() {
        for temp in [0.0, 20.0, 35.0] {
            let tube = QuarterWave::new(25.0).at_temperature(temp);
            for h in [5.0, 40.0, 100.0, 180.0] {
                let back = tube.h_air_mm(tube.f1_hz(h));
                assert!((back - h).abs() < 1e-9, "{temp} C, {h} mm -> {back}");
            }
        }
        // Warmer air is faster, so the same column sings higher.
        let cold = QuarterWave::new(25.0).at_temperature(0.0);
        assert!(QuarterWave::new(25.0).f1_hz(80.0) > cold.f1_hz(80.0));
    }

    #[test]
    fn sigma_of_the_column_is_the_slope_times_sigma_of_f1() {
        let tube = QuarterWave::new(31.5);
        let f = tube.f1_hz(100.0);
        let df = 0.01;
        let slope = (tube.h_air_mm(f - df) - tube.h_air_mm(f + df)) / (2.0 * df);
        let sigma = tube.h_air_sigma_mm(f, 5.0);
        assert!(
            (sigma - 5.0 * slope).abs() < 1e-6 * sigma,
            "{sigma} vs {}",
            5.0 * slope
        );
        // About 0.165 mm per Hz at 722 Hz: one 31.25 Hz STFT bin is 5 mm.
        assert!((sigma / 5.0 - 0.1648).abs() < 1e-3, "{}", sigma / 5.0);
    }
}
