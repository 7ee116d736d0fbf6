//! A container's end correction, learnt pour by pour. Sans-IO.
//!
//! Each pour that heard the resonance fits the offset of the air column it
//! implies (the error of the assumed end correction 0.6 r, times r) against
//! the other witnesses: a state of the height filter. The next pour of the
//! same container starts from what the earlier ones learnt instead of the
//! open rim's default, so the resonance is sharp from its first reading.

/// How far a container's offset may move from one pour to the next, mm (a
/// cup washed and dried, another liquid's meniscus): the calibration keeps
/// learning instead of freezing.
const DRIFT_PER_POUR_MM: f32 = 0.5;
/// The least standard deviation one pour's fit counts with, mm.
const MIN_POUR_STD_MM: f32 = 0.5;

/// The calibration of one container.
#[derive(Debug, Clone, PartialEq)]
pub struct EndCorrection {
    pub container_id: String,
    /// The resonance's air column less the true one, mm.
    pub offset_mm: f32,
    pub std_mm: f32,
    /// Pours it was learnt from.
    pub pours: u32,
}

impl EndCorrection {
    /// The end correction in rim radii that the offset implies for a rim
    /// of `rim_radius_mm`, from `assumed_beta`.
    pub fn beta(&self, assumed_beta: f64, rim_radius_mm: f64) -> f64 {
        assumed_beta + f64::from(self.offset_mm) / rim_radius_mm.max(1.0)
    }
}

/// What a cell has learnt of its container.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Calibration {
    current: Option<EndCorrection>,
}

impl Calibration {
    pub fn current(&self) -> Option<&EndCorrection> {
        self.current.as_ref()
    }

    /// Folds one pour's fit (offset, standard deviation; mm) into the
    /// calibration of `container_id`; another container starts afresh.
    pub fn learn(&mut self, container_id: &str, (offset, std): (f32, f32)) {
        if !offset.is_finite() || !std.is_finite() {
            return;
        }
        let std = std.max(MIN_POUR_STD_MM);
        let next = match self.current.take() {
            Some(c) if c.container_id == container_id => {
                // Precision-weighted, the old one widened by the drift.
                let w_old = 1.0 / (c.std_mm.powi(2) + DRIFT_PER_POUR_MM.powi(2));
                let w_new = 1.0 / std.powi(2);
                EndCorrection {
                    offset_mm: (w_old * c.offset_mm + w_new * offset) / (w_old + w_new),
                    std_mm: (w_old + w_new).recip().sqrt(),
                    pours: c.pours + 1,
                    ..c
                }
            }
            _ => EndCorrection {
                container_id: container_id.to_owned(),
                offset_mm: offset,
                std_mm: std,
                pours: 1,
            },
        };
        self.current = Some(next);
    }

    /// The offset and its standard deviation (mm) a pour of `container_id`
    /// starts from, if earlier pours of it were learnt.
    pub fn prior(&self, container_id: &str) -> Option<(f32, f32)> {
        let c = self
            .current
            .as_ref()
            .filter(|c| c.container_id == container_id)?;
        Some((c.offset_mm, c.std_mm.hypot(DRIFT_PER_POUR_MM)))
    }

    /// Forgets what was learnt (the operator's reset).
    pub fn reset(&mut self) {
        self.current = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pours_of_one_container_average_and_another_starts_afresh() {
        let mut c = Calibration::default();
        c.learn("c1", (4.0, 2.0));
        c.learn("c1", (2.0, 2.0));
        let (offset, std) = c.prior("c1").unwrap();
        assert!((2.9..3.1).contains(&offset), "{offset}");
        assert!(std < 2.0, "{std}");
        assert_eq!(c.current().unwrap().pours, 2);
        assert_eq!(c.prior("c2"), None);
        c.learn("c2", (-1.0, 1.0));
        assert_eq!(c.prior("c2").map(|p| p.0), Some(-1.0));
        assert_eq!(c.prior("c1"), None);
        c.learn("c2", (f32::NAN, 1.0));
        assert_eq!(c.current().unwrap().pours, 1);
        c.reset();
        assert_eq!(c.current(), None);
    }

    #[test]
    fn the_offset_reads_as_an_end_correction() {
        let e = EndCorrection {
            container_id: "c3".into(),
            offset_mm: 2.0,
            std_mm: 0.5,
            pours: 3,
        };
        // 2 mm long on a 40 mm rim: the true end correction is 0.05 r more.
        assert!((e.beta(0.6, 40.0) - 0.65).abs() < 1e-9);
    }
}
