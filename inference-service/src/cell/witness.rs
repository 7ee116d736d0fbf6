//! What the height filter hears besides the model: the air column that the
//! first resonance implies (quarter-wave physics through the container's own
//! column) and the one that the scale under the container implies. Sans-IO.

use pour_features::resonance::column::AirColumn;
use pour_features::resonance::physics::{OPEN_RIM_BETA, QuarterWave};
use pour_geometry::ContainerShape;

use crate::align::Frame;

use super::rising::{RisingGuard, Verdict};

/// One resonance reading per this many frames the tracker moved on: its
/// 64 ms windows overlap four times, so neighbouring frames tell little
/// that is new.
const PHYSICS_EVERY: u32 = 4;

/// How far outside the container (mm) an implied air column may fall and
/// still be read as this container's: the end correction's error.
const OUT_OF_RANGE_MM: f64 = 10.0;

/// The tracker looks for f1 where an air column within this many of the
/// filter's sigmas, and this many mm more, would put it...
const BAND_SIGMAS: f64 = 4.0;
const BAND_SLACK_MM: f64 = 15.0;
/// ...with an end correction anywhere in this range (rim radii).
const BAND_BETA: (f64, f64) = (0.4, 0.8);

/// Air temperatures a cell may report, C: beyond them it is a broken or
/// hostile thermometer, not a pouring cell's air.
const AIR_TEMPERATURE_C: (f32, f32) = (-30.0, 60.0);

/// The air temperature to hear the resonance at, C: the cell's report, or
/// `default_c` when it reports none; an impossible report is an error.
pub fn air_temperature_c(reported_c: Option<f32>, default_c: f64) -> Result<f64, String> {
    match reported_c {
        None => Ok(default_c),
        Some(t) if (AIR_TEMPERATURE_C.0..=AIR_TEMPERATURE_C.1).contains(&t) => Ok(f64::from(t)),
        Some(t) => Err(format!(
            "air temperature {t} C is outside {} to {} C",
            AIR_TEMPERATURE_C.0, AIR_TEMPERATURE_C.1
        )),
    }
}

/// The resonance's witness of one cell's container.
#[derive(Debug, Clone)]
pub struct Resonance {
    column: Option<AirColumn>,
    /// The container's height, mm: a resonance implying an air column
    /// outside it is not this container's (a harmonic, the room, the bottle).
    height_mm: f64,
    temperature_c: f64,
    updated_frames: u32,
    rising: RisingGuard,
}

/// What one frame's resonance says of the air column.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Heard {
    /// Nothing new (no lock, a coasted frame, no reading due).
    Nothing,
    /// The air column (mm) and its sigma (mm).
    Air(f32, f32),
    /// The track fell during the flow: not the column.
    NotTheColumn,
}

impl Resonance {
    /// For `shape` (none: no witness) at `temperature_c`, with the open
    /// rim's end correction until a calibration says otherwise.
    pub fn new(shape: Option<&ContainerShape>, temperature_c: f64) -> Self {
        let mut r = Self {
            column: None,
            height_mm: 0.0,
            temperature_c,
            updated_frames: 0,
            rising: RisingGuard::default(),
        };
        r.set_shape(shape);
        r
    }

    /// The air's temperature, C, from the next reading on.
    pub fn set_temperature(&mut self, temperature_c: f64) {
        self.temperature_c = temperature_c;
        self.column = self
            .column
            .as_ref()
            .map(|c| c.at_temperature(temperature_c));
    }

    pub fn set_shape(&mut self, shape: Option<&ContainerShape>) {
        self.height_mm = shape.map_or(0.0, |s| s.height_mm);
        self.column = shape.map(|s| {
            let tube = QuarterWave {
                beta: OPEN_RIM_BETA,
                ..QuarterWave::new(s.rim_radius_mm())
            };
            AirColumn::new(tube.at_temperature(self.temperature_c), s.height_mm, |h| {
                s.radius_at(h)
            })
        });
    }

    /// Where the tracker should look for f1, Hz: where the air columns
    /// within [`BAND_SIGMAS`] of the filter's `estimate_mm` (and `sigma_mm`)
    /// put it; without an estimate, anywhere the container's can. None
    /// without a container.
    pub fn band_hz(&self, estimate_mm: Option<f32>, sigma_mm: Option<f32>) -> Option<(f32, f32)> {
        let column = self.column.as_ref()?;
        let (mut lo, mut hi) = (-OUT_OF_RANGE_MM, self.height_mm + OUT_OF_RANGE_MM);
        if let (Some(h), Some(s)) = (estimate_mm, sigma_mm)
            && h.is_finite()
            && s.is_finite()
        {
            let reach = BAND_SIGMAS * f64::from(s) + BAND_SLACK_MM;
            lo = lo.max(f64::from(h) - reach);
            hi = hi.min(f64::from(h) + reach);
        }
        let at = |h: f64, beta: f64| column.f1_hz_at_beta(h, beta);
        let band = (at(hi, BAND_BETA.1) as f32, at(lo, BAND_BETA.0) as f32);
        (band.0 < band.1).then_some(band)
    }

    /// What `frame`'s resonance says of the air column, when the tracker
    /// heard it anew and a reading is due; `flowing`: liquid is flowing in,
    /// so a track that falls is not the column.
    pub fn reading(&mut self, frame: &Frame, flowing: bool) -> Heard {
        let (Some(column), Some(r)) = (self.column.as_ref(), frame.resonance) else {
            return Heard::Nothing;
        };
        let Some(f1) = r.f1_hz else {
            self.rising.forget();
            return Heard::Nothing;
        };
        if !r.updated {
            return Heard::Nothing;
        }
        if self.rising.observe(r.frame, f1, r.sigma_hz, flowing) == Verdict::Falling {
            return Heard::NotTheColumn;
        }
        self.updated_frames += 1;
        if !self.updated_frames.is_multiple_of(PHYSICS_EVERY) {
            return Heard::Nothing;
        }
        let f1 = f64::from(f1);
        let air = column.h_air_mm(f1);
        if !(-OUT_OF_RANGE_MM..=self.height_mm + OUT_OF_RANGE_MM).contains(&air) {
            return Heard::Nothing;
        }
        let sigma = column.h_air_sigma_mm(f1, r.sigma_hz.into());
        Heard::Air(air as f32, sigma as f32)
    }
}

/// What a scale reading says of the level: the air column it implies, mm,
/// and, when the reading is absolute (the container's empty mass known),
/// how far off that can be for good, mm: the container's mass tolerance and
/// the scale's accuracy at the level's cross-section.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weighed {
    pub air_mm: f32,
    pub absolute_std_mm: Option<f32>,
}

/// How well an absolute reading knows the empty container.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassPrior {
    /// A real container's mass about its declared one, as a share (1 sd).
    pub tolerance: f64,
    /// The scale's accuracy, g (1 sd).
    pub accuracy_g: f64,
}

/// The air column a scale reading of `gross_g` implies. A container of
/// known empty mass that the scale weighed at the pour's start
/// (`gross_at_start_g`) makes the reading the level itself (absolute);
/// otherwise only the gain since the flow began (`since_onset`: what the
/// filter said the container held then, ml, and the reading then, g) is.
pub fn scale_air_mm(
    shape: &ContainerShape,
    density_g_ml: f64,
    prior: MassPrior,
    gross_g: f64,
    gross_at_start_g: Option<f64>,
    since_onset: Option<(f64, f64)>,
) -> Option<Weighed> {
    let absolute = gross_at_start_g
        .and_then(|g0| held_by_mass(shape, prior, g0, density_g_ml))
        .is_some();
    let held = match (absolute, shape.mass_g, since_onset) {
        (true, Some(mass), _) => (gross_g - mass) / density_g_ml,
        (_, _, Some((ml, g))) => ml + (gross_g - g) / density_g_ml,
        _ => return None,
    };
    let air_mm = shape.air_column_at_volume(held);
    let absolute_std_mm = match (absolute, shape.mass_g) {
        (true, Some(mass)) => {
            let grams = (prior.tolerance * mass).hypot(prior.accuracy_g);
            let level = shape.liquid_height(air_mm);
            let ml_per_mm = std::f64::consts::PI * shape.radius_at(level).powi(2) / 1000.0;
            Some((grams / density_g_ml / ml_per_mm.max(1e-3)) as f32)
        }
        _ => None,
    };
    Some(Weighed {
        air_mm: air_mm as f32,
        absolute_std_mm,
    })
}

/// The liquid (ml) that a scale reading `gross_g` shows in a container of
/// known empty mass, if the reading fits it: a tared scale, or one under
/// something else, reads far below the container's own mass.
fn held_by_mass(
    shape: &ContainerShape,
    prior: MassPrior,
    gross_g: f64,
    density_g_ml: f64,
) -> Option<f64> {
    let mass = shape.mass_g?;
    let held = (gross_g - mass) / density_g_ml;
    let slack = 5.0 + 0.01 * shape.volume_ml() + 3.0 * prior.tolerance * mass;
    (-slack..=shape.volume_ml() + slack)
        .contains(&held)
        .then(|| held.clamp(0.0, shape.volume_ml()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use pour_proto::v1::{ContainerSpec, ProfilePoint};

    fn cylinder(mass_g: f32) -> ContainerShape {
        let p = |h| ProfilePoint {
            height_mm: h,
            radius_mm: 30.0,
        };
        ContainerShape::from_spec(&ContainerSpec {
            height_mm: 100.0,
            profile: vec![p(0.0), p(100.0)],
            mass_g,
            ..ContainerSpec::default()
        })
        .unwrap()
    }

    const PRIOR: MassPrior = MassPrior {
        tolerance: 0.02,
        accuracy_g: 1.0,
    };

    /// What the witness hears of a tracked f1 of `f1_hz[k]` in frame
    /// `from + k`.
    fn heard(witness: &mut Resonance, from: u64, f1_hz: &[f32], flowing: bool) -> Vec<Heard> {
        f1_hz
            .iter()
            .zip(from..)
            .map(|(&f1, k)| {
                let resonance = pour_features::resonance::ResonanceFrame {
                    frame: k,
                    f1_hz: Some(f1),
                    sigma_hz: 5.0,
                    updated: true,
                    raw_f1_hz: Some(f1),
                    salience_db: 25.0,
                    h3_db: None,
                    h5_db: None,
                };
                let frame = Frame {
                    index: k,
                    t_ns: 0,
                    received_ns: 0,
                    audio: [0.0; pour_features::contract::AUDIO_BINS],
                    ft: [0.0; pour_features::contract::FT_VALUES],
                    ft_held: false,
                    resonance: Some(resonance),
                };
                witness.reading(&frame, flowing)
            })
            .collect()
    }

    /// Every resonance reading of a steady `f1_hz` over 40 frames.
    fn readings(witness: &mut Resonance, f1_hz: f32) -> Vec<f32> {
        heard(witness, 0, &[f1_hz; 40], false)
            .into_iter()
            .filter_map(|h| match h {
                Heard::Air(air, _) => Some(air),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_tapered_cup_is_read_through_its_own_column() {
        // Radius 28 mm at the bottom to 40 mm at the rim, 100 mm tall.
        let p = |h: f32| ProfilePoint {
            height_mm: h,
            radius_mm: 28.0 + 0.12 * h,
        };
        let cup = ContainerShape::from_spec(&ContainerSpec {
            height_mm: 100.0,
            profile: vec![p(0.0), p(100.0)],
            ..ContainerSpec::default()
        })
        .unwrap();
        let column = AirColumn::new(QuarterWave::new(40.0), 100.0, |h| cup.radius_at(h));
        let f1 = column.f1_hz(60.0) as f32;
        let air = readings(&mut Resonance::new(Some(&cup), 20.0), f1);
        assert!((air[0] - 60.0).abs() < 0.1, "{air:?}");
        // The cylinder of its rim would have read it millimetres short.
        let short = 60.0 - QuarterWave::new(40.0).h_air_mm(f64::from(f1));
        assert!(short > 2.0, "{short}");
    }

    #[test]
    fn a_track_that_falls_during_the_flow_is_not_the_column() {
        let c = cylinder(0.0);
        let mut witness = Resonance::new(Some(&c), 20.0);
        // A whine held before the flow, slowing by 0.5 % a frame once it
        // flows: refused within a few readings, and none of them lengthens
        // the column by more than the guard allows.
        let steady = heard(&mut witness, 0, &[1300.0; 40], false);
        let before = steady.iter().rev().find_map(|h| match h {
            Heard::Air(a, _) => Some(*a),
            _ => None,
        });
        let falling: Vec<f32> = (0..30).map(|k| 1300.0 * 0.995f32.powi(k)).collect();
        let during = heard(&mut witness, 40, &falling, true);
        let refused = during.iter().position(|h| *h == Heard::NotTheColumn);
        assert!(refused.is_some_and(|k| k <= 12), "{during:?}");
        assert!(
            during[refused.unwrap()..]
                .iter()
                .all(|h| *h == Heard::NotTheColumn)
        );
        for h in &during[..refused.unwrap()] {
            if let Heard::Air(a, _) = h {
                assert!(*a < before.unwrap() + 4.0, "{a} after {before:?}");
            }
        }
        // The same course before any liquid flows is not judged.
        let mut witness = Resonance::new(Some(&c), 20.0);
        let idle = heard(&mut witness, 0, &falling, false);
        assert!(!idle.contains(&Heard::NotTheColumn));
    }

    #[test]
    fn the_reported_air_temperature_sets_the_speed_of_sound() {
        let c = cylinder(200.0);
        // The f1 of a 60 mm column in air at 30 C (speed of sound 349 m/s).
        let hot = QuarterWave::new(30.0).at_temperature(30.0);
        let f1 = hot.f1_hz(60.0) as f32;
        let mut witness = Resonance::new(Some(&c), 20.0);
        let at_20 = readings(&mut witness, f1);
        witness.set_temperature(30.0);
        let at_30 = readings(&mut witness, f1);
        assert!((at_30[0] - 60.0).abs() < 0.05, "{at_30:?}");
        // Heard at 20 C, the same pitch is a column 1.7 % shorter with
        // its end correction (78 mm): 1.3 mm too short.
        assert!((at_20[0] - 58.7).abs() < 0.1, "{at_20:?}");
    }

    #[test]
    fn an_impossible_air_temperature_is_refused() {
        assert_eq!(air_temperature_c(None, 20.0), Ok(20.0));
        assert_eq!(air_temperature_c(Some(-5.0), 20.0), Ok(-5.0));
        for t in [f32::NAN, f32::INFINITY, -40.0, 300.0] {
            let e = air_temperature_c(Some(t), 20.0).unwrap_err();
            assert!(e.contains("outside"), "{t}: {e}");
        }
    }

    #[test]
    fn a_container_of_known_mass_is_weighed_absolutely() {
        let c = cylinder(200.0);
        // 200 g empty, 10 ml at the start; now 200 + 141.4 g: half full.
        let half = c.volume_ml() / 2.0;
        let w = scale_air_mm(
            &c,
            1.0,
            PRIOR,
            200.0 + half,
            Some(210.0),
            Some((0.0, 210.0)),
        );
        let w = w.unwrap();
        assert!((w.air_mm - 50.0).abs() < 0.01, "{w:?}");
        // 2 % of 200 g and 1 g of the scale: 4.12 g over 2.83 ml per mm.
        let std = w.absolute_std_mm.unwrap();
        assert!((std - 1.457).abs() < 0.01, "{std}");
    }

    #[test]
    fn a_heavier_container_than_declared_within_its_tolerance_is_still_absolute() {
        // 12 g (6 %) over the declared 200 g, and 3 ml in it.
        let c = cylinder(200.0);
        let w = scale_air_mm(&c, 1.0, PRIOR, 215.0, Some(215.0), Some((0.0, 215.0)));
        assert!(w.unwrap().absolute_std_mm.is_some());
    }

    #[test]
    fn a_tared_scale_or_an_unknown_mass_counts_only_the_gain() {
        // A tared scale reads 0 g with the 200 g container on it.
        let c = cylinder(200.0);
        let gain = c.volume_ml() / 4.0;
        let w = scale_air_mm(&c, 1.0, PRIOR, gain, Some(0.0), Some((0.0, 0.0))).unwrap();
        assert!(
            w.absolute_std_mm.is_none() && (w.air_mm - 75.0).abs() < 0.01,
            "{w:?}"
        );
        let unknown = cylinder(0.0);
        let w = scale_air_mm(&unknown, 1.0, PRIOR, 300.0, Some(250.0), Some((0.0, 250.0)));
        assert!(w.unwrap().absolute_std_mm.is_none());
        let none = scale_air_mm(&unknown, 1.0, PRIOR, 300.0, Some(250.0), None);
        assert_eq!(none, None);
    }

    #[test]
    fn the_band_follows_the_estimate_and_without_one_spans_the_container() {
        let c = cylinder(0.0);
        let r = Resonance::new(Some(&c), 20.0);
        let tube = QuarterWave::new(30.0);
        let (lo, hi) = r.band_hz(None, None).unwrap();
        // Anywhere from a full container to an empty one, any end correction.
        assert!(f64::from(lo) < tube.f1_hz(100.0) && f64::from(hi) > tube.f1_hz(0.0));
        let (lo, hi) = r.band_hz(Some(60.0), Some(2.0)).unwrap();
        let (lo, hi) = (f64::from(lo), f64::from(hi));
        assert!(lo < tube.f1_hz(60.0) && tube.f1_hz(60.0) < hi);
        // 60 mm +- (4 sigma + 15 mm): columns of 30 or 90 mm are out.
        assert!(tube.f1_hz(90.0) < lo && hi < tube.f1_hz(30.0), "{lo} {hi}");
        assert_eq!(
            Resonance::new(None, 20.0).band_hz(Some(60.0), Some(2.0)),
            None
        );
    }
}
