//! How wide the acoustic randomisation is. `Original` is the randomisation
//! the committed models were trained on; `Widened` stretches each parameter
//! that `docs/results/sim-vs-real.md` (`pour-sim compare-real`) found too
//! narrow for real recordings: real resonances stand further above their
//! floor, their 3rd and 5th modes are weaker, their spectra are darker or
//! brighter, they are louder, their flow is full of distinct transients
//! (single bubbles, splashes, drips) and their background is closer.
//!
//! Both draw the same random numbers in the same order, so a seed's pour
//! differs between them only by where each value falls in its span.

/// The spans of the parameters that the widening touches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcousticSpans {
    pub q_scale: (f64, f64),
    pub direct_gain: (f64, f64),
    pub cavity_gain: (f64, f64),
    pub tube_lowpass_ratio: (f64, f64),
    pub bubble_rate: (f64, f64),
    pub jet_noise_gain: (f64, f64),
    pub mic_highpass_hz: (f64, f64),
    pub mic_lowpass_hz: (f64, f64),
    pub mic_peak_db: (f64, f64),
    pub mic_gain: (f64, f64),
    pub mic_distance_m: (f64, f64),
    pub mic_self_noise: (f64, f64),
    pub room_wet: (f64, f64),
    /// Highest Q of an air-column mode: real pouring lines can be sharper
    /// than the unflanged-pipe fit allows.
    pub max_q: (f64, f64),
    /// Distinct transients per second at the reference flow.
    pub transient_rate_hz: (f64, f64),
    /// A transient's click over a texture bubble's.
    pub transient_gain: (f64, f64),
}

/// Which acoustic randomisation a scenario draws from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum AcousticRanges {
    /// The ranges of `docs/sim.md`, which the committed models learnt.
    #[default]
    Original,
    /// Widened to cover the real recordings of `docs/results/sim-vs-real.md`.
    Widened,
}

impl std::str::FromStr for AcousticRanges {
    type Err = String;

    fn from_str(name: &str) -> Result<Self, String> {
        Self::parse(name)
            .ok_or_else(|| format!("unknown acoustics {name:?}; one of {}", Self::NAMES))
    }
}

impl AcousticRanges {
    pub const NAMES: &'static str = "original, widened";

    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "original" => Some(Self::Original),
            "widened" => Some(Self::Widened),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Original => "original",
            Self::Widened => "widened",
        }
    }

    pub fn spans(self) -> &'static AcousticSpans {
        match self {
            Self::Original => &ORIGINAL,
            Self::Widened => &WIDENED,
        }
    }
}

const ORIGINAL: AcousticSpans = AcousticSpans {
    q_scale: (1.3, 1.7),
    direct_gain: (0.08, 0.15),
    cavity_gain: (1.4, 2.2),
    tube_lowpass_ratio: (1.6, 2.6),
    bubble_rate: (500.0, 1100.0),
    jet_noise_gain: (0.25, 0.5),
    mic_highpass_hz: (50.0, 140.0),
    mic_lowpass_hz: (6500.0, 11000.0),
    mic_peak_db: (-2.0, 2.0),
    mic_gain: (0.7, 1.4),
    mic_distance_m: (0.3, 0.7),
    mic_self_noise: (2e-5, 8e-5),
    room_wet: (0.04, 0.2),
    max_q: (40.0, 40.0),
    transient_rate_hz: (0.0, 0.0),
    transient_gain: (0.0, 0.0),
};

const WIDENED: AcousticSpans = AcousticSpans {
    q_scale: (1.3, 6.0),
    direct_gain: (0.02, 0.3),
    cavity_gain: (1.4, 5.0),
    tube_lowpass_ratio: (0.6, 2.6),
    bubble_rate: (200.0, 1100.0),
    jet_noise_gain: (0.1, 0.5),
    mic_highpass_hz: (50.0, 200.0),
    mic_lowpass_hz: (800.0, 11000.0),
    mic_peak_db: (-3.0, 8.0),
    mic_gain: (0.7, 4.0),
    mic_distance_m: (0.15, 0.7),
    mic_self_noise: (2e-5, 3e-4),
    room_wet: (0.04, 0.35),
    max_q: (40.0, 100.0),
    transient_rate_hz: (0.0, 60.0),
    transient_gain: (3.0, 10.0),
};

#[cfg(test)]
mod tests {
    use super::*;

    /// Every widened span holds the original one: a widened simulator still
    /// makes every pour the original could (a transient's gain is moot at
    /// the original's rate of none).
    #[test]
    fn the_widened_spans_hold_the_original_ones() {
        let (o, w) = (&ORIGINAL, &WIDENED);
        let pairs = [
            (o.q_scale, w.q_scale),
            (o.direct_gain, w.direct_gain),
            (o.cavity_gain, w.cavity_gain),
            (o.tube_lowpass_ratio, w.tube_lowpass_ratio),
            (o.bubble_rate, w.bubble_rate),
            (o.jet_noise_gain, w.jet_noise_gain),
            (o.mic_highpass_hz, w.mic_highpass_hz),
            (o.mic_lowpass_hz, w.mic_lowpass_hz),
            (o.mic_peak_db, w.mic_peak_db),
            (o.mic_gain, w.mic_gain),
            (o.mic_distance_m, w.mic_distance_m),
            (o.mic_self_noise, w.mic_self_noise),
            (o.room_wet, w.room_wet),
            (o.max_q, w.max_q),
            (o.transient_rate_hz, w.transient_rate_hz),
        ];
        for (i, (a, b)) in pairs.iter().enumerate() {
            assert!(b.0 <= a.0 && a.1 <= b.1, "span {i}: {a:?} not within {b:?}");
        }
        for name in ["original", "widened"] {
            assert_eq!(
                AcousticRanges::parse(name).map(AcousticRanges::name),
                Some(name)
            );
        }
    }
}
