//! Containers' end corrections, learnt pour by pour. Sans-IO.
//!
//! Each pour that heard the resonance fits the offset of the air column it
//! implies (the error of the assumed end correction 0.6 r, times r) against
//! the other witnesses: a state of the height filter. The next pour of the
//! same container starts from what the earlier ones learnt instead of the
//! open rim's default, so the resonance is sharp from its first reading.
//! The book is the site's, by container id: the pour log keeps it across
//! restarts (every worker folds every pour record into it the same way),
//! the workers' engines share it, and an operator can reset a container.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use pour_features::resonance::physics::OPEN_RIM_BETA;

/// How far a container's offset may move from one pour to the next, mm (a
/// cup washed and dried, another liquid's meniscus): the calibration keeps
/// learning instead of freezing.
const DRIFT_PER_POUR_MM: f32 = 0.5;
/// The largest offset a fit may claim, mm: an end correction 0.6 r off on
/// a 50 mm rim.
const MAX_OFFSET_MM: f32 = 30.0;
/// The least standard deviation one pour's fit counts with, mm.
const MIN_POUR_STD_MM: f32 = 0.5;

/// The calibration of one container.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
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

    /// One pour's fit (offset, standard deviation; mm) of `container_id`
    /// folded into what earlier pours of it learnt (`previous`; another
    /// container's does not count). `None` for a fit that is not finite.
    pub fn fold(
        previous: Option<&EndCorrection>,
        container_id: &str,
        (offset, std): (f32, f32),
    ) -> Option<EndCorrection> {
        // A record's fit comes over the wire: one no pour could have made
        // (a meter off, or no spread) teaches nothing.
        let plausible = offset.abs() <= MAX_OFFSET_MM && std > 0.0 && std <= MAX_OFFSET_MM;
        if !plausible || container_id.is_empty() {
            return None;
        }
        let std = std.max(MIN_POUR_STD_MM);
        Some(match previous.filter(|c| c.container_id == container_id) {
            Some(c) => {
                // Precision-weighted, the old one widened by the drift.
                let w_old = 1.0 / (c.std_mm.powi(2) + DRIFT_PER_POUR_MM.powi(2));
                let w_new = 1.0 / std.powi(2);
                EndCorrection {
                    offset_mm: (w_old * c.offset_mm + w_new * offset) / (w_old + w_new),
                    std_mm: (w_old + w_new).recip().sqrt(),
                    pours: c.pours + 1,
                    container_id: container_id.to_owned(),
                }
            }
            None => EndCorrection {
                container_id: container_id.to_owned(),
                offset_mm: offset,
                std_mm: std,
                pours: 1,
            },
        })
    }

    /// As a message, with the end correction it implies for a rim of
    /// `rim_radius_mm` (0 when the rim is not known).
    pub fn to_proto(&self, rim_radius_mm: Option<f64>) -> pour_proto::v1::EndCorrection {
        pour_proto::v1::EndCorrection {
            container_id: self.container_id.clone(),
            offset_mm: self.offset_mm,
            std_mm: self.std_mm,
            pours: self.pours,
            beta: rim_radius_mm.map_or(0.0, |r| self.beta(OPEN_RIM_BETA, r) as f32),
        }
    }

    /// The offset and its standard deviation (mm) the next pour starts
    /// from: what was learnt, widened by a pour's drift.
    pub fn prior(&self) -> (f32, f32) {
        (self.offset_mm, self.std_mm.hypot(DRIFT_PER_POUR_MM))
    }
}

/// What a site has learnt of its containers, by container id.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Calibrations {
    by_container: HashMap<String, EndCorrection>,
}

/// The book as the workers of one service share it.
pub type SharedCalibrations = Arc<Mutex<Calibrations>>;

impl Calibrations {
    /// A book of what the pour log kept.
    pub fn from_learnt(learnt: impl IntoIterator<Item = EndCorrection>) -> Self {
        Self {
            by_container: learnt
                .into_iter()
                .map(|c| (c.container_id.clone(), c))
                .collect(),
        }
    }

    pub fn get(&self, container_id: &str) -> Option<&EndCorrection> {
        self.by_container.get(container_id)
    }

    /// Every container's calibration, by id.
    pub fn all(&self) -> Vec<EndCorrection> {
        let mut all: Vec<_> = self.by_container.values().cloned().collect();
        all.sort_by(|a, b| a.container_id.cmp(&b.container_id));
        all
    }

    /// Folds one pour's fit into the calibration of `container_id`.
    pub fn learn(&mut self, container_id: &str, fit: (f32, f32)) -> Option<&EndCorrection> {
        let next = EndCorrection::fold(self.get(container_id), container_id, fit)?;
        self.by_container.insert(container_id.to_owned(), next);
        self.get(container_id)
    }

    /// Forgets what was learnt of `container_id` (the operator's reset);
    /// whether there was anything.
    pub fn reset(&mut self, container_id: &str) -> bool {
        self.by_container.remove(container_id).is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pours_of_one_container_average_and_another_keeps_its_own() {
        let mut c = Calibrations::default();
        c.learn("c1", (4.0, 2.0));
        c.learn("c1", (2.0, 2.0));
        let (offset, std) = c.get("c1").unwrap().prior();
        assert!((2.9..3.1).contains(&offset), "{offset}");
        assert!(std < 2.0, "{std}");
        assert_eq!(c.get("c1").unwrap().pours, 2);
        assert_eq!(c.get("c2"), None);
        c.learn("c2", (-1.0, 1.0));
        assert_eq!(c.get("c2").map(|p| p.offset_mm), Some(-1.0));
        assert_eq!(c.get("c1").unwrap().pours, 2);
        assert!(c.learn("c2", (f32::NAN, 1.0)).is_none());
        assert_eq!(c.get("c2").unwrap().pours, 1);
        assert!(c.reset("c1"));
        assert!(!c.reset("c1"));
        assert_eq!(c.get("c1"), None);
        assert_eq!(c.all().len(), 1);
    }

    #[test]
    fn a_book_rebuilt_from_what_was_kept_is_the_same_book() {
        let mut c = Calibrations::default();
        c.learn("c3", (1.5, 1.0));
        c.learn("c7", (-2.0, 3.0));
        assert_eq!(Calibrations::from_learnt(c.all()), c);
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
