//! The paper's robot experiments (Sec. V) as condition grids.
//!
//! Where the paper does not say which container or target a study used, the
//! default of [`Condition`] (container 1, H_a 60 mm) is taken; each study's
//! `setup` says what it holds fixed.

use pour_sim::material::Liquid;
use pour_sim::source::SourceKind;

use crate::trial::{Condition, Senses, Trial};

/// One study: labelled conditions, run for each model.
#[derive(Debug, Clone)]
pub struct Study {
    /// Short name on the command line and in file names.
    pub id: &'static str,
    pub title: &'static str,
    /// What is held fixed, for the report.
    pub setup: &'static str,
    /// What the rows vary, for the table's first column.
    pub varies: &'static str,
    pub conditions: Vec<(String, Condition)>,
    /// The study reconstructs container shapes (MP-Net only).
    pub shape: bool,
}

impl Study {
    /// `trials` runs of every condition, seeds distinct across studies'
    /// conditions so no two trials share a pour.
    pub fn trials(&self, trials: usize) -> Vec<(String, Trial)> {
        let base = seed_base(self.id);
        self.conditions
            .iter()
            .enumerate()
            .flat_map(|(i, (label, c))| {
                (0..trials).map(move |k| {
                    let seed = base + 1000 * i as u64 + k as u64;
                    (
                        label.clone(),
                        Trial {
                            condition: c.clone(),
                            seed,
                        },
                    )
                })
            })
            .collect()
    }
}

fn seed_base(id: &str) -> u64 {
    // FNV-1a: stable across runs and platforms, unlike std's hasher.
    let h = id.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    });
    (h % 1000) * 1_000_000
}

fn vary(f: impl Fn(&mut Condition)) -> Condition {
    let mut c = Condition::default();
    f(&mut c);
    c
}

/// All studies, in the paper's order, then shape prediction.
pub fn all() -> Vec<Study> {
    vec![
        containers(),
        heights(),
        sources(),
        noise_levels(),
        speakers(),
        initial_fill(),
        liquids(),
        noise_kinds(),
        senses(),
        shape(),
    ]
}

/// Looks a study up by id.
pub fn by_id(id: &str) -> Option<Study> {
    all().into_iter().find(|s| s.id == id)
}

pub fn containers() -> Study {
    Study {
        id: "containers",
        title: "Target containers",
        setup: "H_a = 60 mm, robot ego-noise at 5 dB, S1 from 310 mm, water; containers 1-3 are in the training set, 4-9 are new",
        varies: "container",
        conditions: (1..=9)
            .map(|n| (n.to_string(), vary(|c| c.container = n)))
            .collect(),
        shape: false,
    }
}

/// Not the paper's: the trained containers with a sensor lost before the
/// pour (the F/T unplugged; or the sound alone, no F/T and no scale).
pub fn senses() -> Study {
    Study {
        id: "senses",
        title: "Lost sensors",
        setup: "H_a = 60 mm, robot ego-noise at 5 dB, S1 from 310 mm, water; the F/T's messages (and, sound only, the scale's) never reach the service",
        varies: "container, sensors",
        conditions: [Senses::FtDead, Senses::SoundOnly]
            .into_iter()
            .flat_map(|senses| {
                (1..=3).map(move |n| {
                    let c = vary(|c| {
                        c.container = n;
                        c.senses = senses;
                    });
                    (format!("{n}, {}", senses.label()), c)
                })
            })
            .collect(),
        shape: false,
    }
}

pub fn heights() -> Study {
    Study {
        id: "heights",
        title: "Pouring heights",
        setup: "container 2, H_a = 40 mm, ego-noise at 5 dB, S1, water (the paper's setting; training pours are from 310 mm)",
        varies: "pouring height mm",
        conditions: [310.0, 260.0, 210.0, 160.0]
            .into_iter()
            .map(|h| {
                let c = vary(|c| {
                    c.container = 2;
                    c.target_h_air_mm = 40.0;
                    c.pour_height_mm = h;
                });
                (format!("{h:.0}"), c)
            })
            .collect(),
        shape: false,
    }
}

pub fn sources() -> Study {
    Study {
        id: "sources",
        title: "Source containers",
        setup: "container 1, H_a = 60 mm, ego-noise at 5 dB, 310 mm, water; S1 (64 g bottle) is the training source, S2 a 44 g cup, S3 a 484 g jug",
        varies: "source",
        conditions: SourceKind::ALL
            .into_iter()
            .map(|s| (format!("{s:?}"), vary(|c| c.source = s)))
            .collect(),
        shape: false,
    }
}

pub fn noise_levels() -> Study {
    let mut conditions = Vec::new();
    for snr in [-5.0, 0.0, 5.0, 10.0, 15.0, 20.0] {
        for target in [40.0, 50.0, 60.0, 70.0, 80.0] {
            let c = vary(|c| {
                c.snr_db = snr;
                c.target_h_air_mm = target;
            });
            conditions.push((format!("{snr:.0} dB, {target:.0} mm"), c));
        }
    }
    Study {
        id: "noise-levels",
        title: "Noise levels and targets",
        setup: "container 1, ego-noise from one loudspeaker at 1 m, S1 from 310 mm, water",
        varies: "SNR, target H_a",
        conditions,
        shape: false,
    }
}

/// Two loudspeakers; SNR 5 dB is calibrated for one at 1 m, so closer pairs
/// are louder (effective SNR in the label).
pub fn speakers() -> Study {
    let pairs: [(f64, f64); 6] = [
        (0.5, 0.5),
        (0.5, 1.0),
        (1.0, 1.0),
        (0.5, 2.0),
        (1.0, 2.0),
        (2.0, 2.0),
    ];
    Study {
        id: "speakers",
        title: "Loudspeaker positions",
        setup: "container 1, H_a = 60 mm, ego-noise from two loudspeakers, 5 dB for one loudspeaker at 1 m, S1 from 310 mm, water",
        varies: "loudspeakers m (effective SNR)",
        conditions: pairs
            .into_iter()
            .map(|(a, b)| {
                let effective = 5.0 - 20.0 * (1.0 / a + 1.0 / b).log10();
                let c = vary(|c| c.speakers_m = vec![a, b]);
                (format!("{a} + {b} ({effective:.1} dB)"), c)
            })
            .collect(),
        shape: false,
    }
}

pub fn initial_fill() -> Study {
    Study {
        id: "initial-fill",
        title: "Initial liquid heights",
        setup: "container 1, H_a = 60 mm, ego-noise at 5 dB, S1 from 310 mm, water",
        varies: "initial liquid mm",
        conditions: [0.0, 10.0, 20.0, 30.0, 40.0]
            .into_iter()
            .map(|h| (format!("{h:.0}"), vary(|c| c.initial_fill_mm = h)))
            .collect(),
        shape: false,
    }
}

pub fn liquids() -> Study {
    Study {
        id: "liquids",
        title: "Liquids",
        setup: "container 1, H_a = 60 mm, ego-noise at 5 dB, S1 from 310 mm; the models were trained on water only",
        varies: "liquid",
        conditions: Liquid::ALL
            .into_iter()
            .map(|l| (l.name.to_owned(), vary(|c| c.liquid = l)))
            .collect(),
        shape: false,
    }
}

pub fn noise_kinds() -> Study {
    let kinds = [
        ("ego", "UR ego-noise"),
        ("pr2", "PR2 ego-noise"),
        ("babble", "voices"),
        ("music", "piano music"),
    ];
    Study {
        id: "noise-kinds",
        title: "Noise types",
        setup: "container 1, H_a = 60 mm, 5 dB from one loudspeaker at 1 m, S1 from 310 mm, water; the models were trained with UR ego-noise, PR2 noise and voices (see docs/sim.md)",
        varies: "noise",
        conditions: kinds
            .into_iter()
            .map(|(k, label)| (label.to_owned(), vary(|c| c.noise = k.to_owned())))
            .collect(),
        shape: false,
    }
}

/// Pours stopped at about 90 % full (H_a = 10 % of the height).
pub fn shape() -> Study {
    Study {
        id: "shape",
        title: "Shape prediction",
        setup: "pours to about 90 % full (H_a = 10 % of the container's height), ego-noise at 5 dB, S1 from 310 mm, water; MP-Net",
        varies: "container",
        conditions: [1, 2, 4, 5, 6, 7]
            .into_iter()
            .map(|n| {
                let height =
                    pour_sim::container::Container::builtin(n).map_or(100.0, |c| c.height_mm());
                let c = vary(|c| {
                    c.container = n;
                    c.target_h_air_mm = (0.1 * height) as f32;
                });
                (n.to_string(), c)
            })
            .collect(),
        shape: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_study_of_the_paper_is_there_with_its_grid() {
        let sizes: Vec<(&str, usize)> = all().iter().map(|s| (s.id, s.conditions.len())).collect();
        assert_eq!(
            sizes,
            [
                ("containers", 9),
                ("heights", 4),
                ("sources", 3),
                ("noise-levels", 30),
                ("speakers", 6),
                ("initial-fill", 5),
                ("liquids", 3),
                ("noise-kinds", 4),
                ("senses", 6),
                ("shape", 6),
            ]
        );
    }

    #[test]
    fn no_two_trials_share_a_seed() {
        let mut seeds: Vec<u64> = all()
            .iter()
            .flat_map(|s| s.trials(5))
            .map(|(_, t)| t.seed)
            .collect();
        let n = seeds.len();
        seeds.sort_unstable();
        seeds.dedup();
        assert_eq!(seeds.len(), n);
    }
}
