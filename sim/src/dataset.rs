//! Dataset recipes: which pours make the paper's training set and the
//! held-out sets. Pure: a recipe is a list of [`PourSpec`]s; `pour_sim_io`
//! runs and writes them (`pour-sim generate`).

use crate::cell::{OpenLoop, Scenario};
use crate::container::{Container, ContainerError};
use crate::material::Liquid;
use crate::noise::{NoiseConfig, NoiseKind};
use crate::rng::Rng;
use crate::source::SourceKind;

/// One pour of a dataset.
#[derive(Debug, Clone)]
pub struct PourSpec {
    pub recipe: &'static str,
    pub index: u64,
    pub scenario: Scenario,
    /// Start the robot at this time, s (the recording starts before the scale moves).
    pub start_s: f64,
    /// Stop when the target is this fraction full: for a timed pour, the
    /// guard against overflowing it.
    pub stop_fraction: f64,
    /// A timed pour stops this long after the start, s, unless the guard
    /// stops it first; `None`: the fill fraction alone stops it.
    pub pour_s: Option<f64>,
    /// Keep recording this long after the robot is upright again, s.
    pub tail_s: f64,
}

/// How long a timed dataset pour lasts, s: drawn independently of the
/// target, so the pour's length (and the bottle's loss of mass, which the
/// F/T sensor feels) says nothing about the room the target had.
pub const POUR_S: (f64, f64) = (8.0, 22.0);
/// A timed pour is stopped before the target overflows.
pub const OVERFLOW_GUARD: f64 = 0.95;

/// The named recipes, with what they hold.
pub const RECIPES: &[(&str, &str)] = &[
    (
        "train",
        "the paper's 300 pours: 100 each into containers 1-3, water, S1, 310 mm, clean",
    ),
    (
        "train-full",
        "300 pours like train (new seeds), half of them poured until 88-98 % full",
    ),
    (
        "heldout",
        "30 more pours into containers 1-3 (new seeds), for evaluation",
    ),
    (
        "heldout-containers",
        "10 pours into each of the unseen containers 4-9",
    ),
    (
        "heldout-liquids",
        "10 pours of orange juice and of milk into each of containers 1-3",
    ),
    (
        "heldout-heights",
        "10 pours into container 2 from 260, 210 and 160 mm",
    ),
    (
        "heldout-noise",
        "10 pours into containers 1-3 with ego, pr2, babble and music noise at 5 dB",
    ),
    (
        "heldout-sources",
        "10 pours into containers 1-3 from S2, S3 and S1 with a spout",
    ),
];

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RecipeError {
    #[error(
        "unknown recipe {0:?}; known: train, train-full, heldout, heldout-containers, heldout-liquids, heldout-heights, heldout-noise, heldout-sources, custom"
    )]
    Unknown(String),
    #[error(transparent)]
    Container(#[from] ContainerError),
}

/// Knobs of a custom recipe (`generate --pours N --containers 1,2,3`).
#[derive(Debug, Clone)]
pub struct Custom {
    pub pours: usize,
    pub containers: Vec<Container>,
}

/// Base seed of each recipe, so recipes never share a pour.
fn recipe_seed(recipe: &str) -> u64 {
    recipe.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// The pours of `recipe`, seeded from `seed`.
pub fn recipe(
    name: &str,
    seed: u64,
    custom: Option<&Custom>,
) -> Result<Vec<PourSpec>, RecipeError> {
    let recipe: &'static str = match name {
        "custom" => "custom",
        _ => RECIPES
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(n, _)| *n)
            .ok_or_else(|| RecipeError::Unknown(name.to_owned()))?,
    };
    let mut rng = Rng::new(seed ^ recipe_seed(recipe));
    let known = || {
        (1..=3)
            .map(Container::builtin)
            .collect::<Result<Vec<_>, _>>()
    };
    // (container, variation) pairs; each becomes one pour.
    let mut plan: Vec<(Container, Variation)> = Vec::new();
    let each =
        |cs: Vec<Container>, n: usize, v: Variation, plan: &mut Vec<(Container, Variation)>| {
            for c in cs {
                for _ in 0..n {
                    plan.push((c.clone(), v.clone()));
                }
            }
        };
    match recipe {
        "train" => each(known()?, 100, Variation::default(), &mut plan),
        "train-full" => {
            let v = Variation {
                near_full_share: 0.5,
                ..Default::default()
            };
            each(known()?, 100, v, &mut plan)
        }
        "heldout" => each(known()?, 10, Variation::default(), &mut plan),
        "heldout-containers" => {
            let unseen = (4..=9)
                .map(Container::builtin)
                .collect::<Result<Vec<_>, _>>()?;
            each(unseen, 10, Variation::default(), &mut plan)
        }
        "heldout-liquids" => {
            for liquid in [Liquid::ORANGE_JUICE, Liquid::MILK] {
                each(
                    known()?,
                    10,
                    Variation {
                        liquid,
                        ..Default::default()
                    },
                    &mut plan,
                );
            }
        }
        "heldout-heights" => {
            for height in [260.0, 210.0, 160.0] {
                let v = Variation {
                    height: Some(height),
                    ..Default::default()
                };
                each(vec![Container::builtin(2)?], 10, v, &mut plan);
            }
        }
        "heldout-noise" => {
            for kind in [
                NoiseKind::EgoNoise,
                NoiseKind::Pr2,
                NoiseKind::Babble,
                NoiseKind::Music,
            ] {
                let v = Variation {
                    noise: Some(kind),
                    ..Default::default()
                };
                each(known()?, 10, v, &mut plan);
            }
        }
        "heldout-sources" => {
            for (source, spout) in [
                (SourceKind::S2, false),
                (SourceKind::S3, false),
                (SourceKind::S1, true),
            ] {
                let v = Variation {
                    source,
                    spout,
                    ..Default::default()
                };
                each(known()?, 10, v, &mut plan);
            }
        }
        _ => {
            let c = custom.cloned().unwrap_or(Custom {
                pours: 10,
                containers: known()?,
            });
            let n = c.containers.len().max(1);
            for i in 0..c.pours {
                if let Some(container) = c.containers.get(i % n) {
                    plan.push((container.clone(), Variation::default()));
                }
            }
        }
    }
    Ok(plan
        .into_iter()
        .enumerate()
        .map(|(index, (container, v))| v.spec(recipe, index as u64, container, &mut rng))
        .collect())
}

/// What a recipe changes from the training cell.
#[derive(Debug, Clone)]
struct Variation {
    liquid: Liquid,
    source: SourceKind,
    spout: bool,
    height: Option<f64>,
    noise: Option<NoiseKind>,
    /// Share of the pours poured until 88-98 % full instead of timed: few
    /// timed pours reach the last 15 mm, and a model trained on them lags
    /// there (shape pours go to 90 % full).
    near_full_share: f64,
}

impl Default for Variation {
    fn default() -> Self {
        Self {
            liquid: Liquid::WATER,
            source: SourceKind::S1,
            spout: false,
            height: None,
            noise: None,
            near_full_share: 0.0,
        }
    }
}

impl Variation {
    fn spec(
        self,
        recipe: &'static str,
        index: u64,
        container: Container,
        rng: &mut Rng,
    ) -> PourSpec {
        // Random initial fill (the paper's random clip start) up to 40 mm or a third of the height.
        let max_fill = (container.height_mm() / 3.0).min(40.0);
        let initial_fill_mm = if rng.chance(0.4) {
            0.0
        } else {
            rng.uniform(0.0, max_fill)
        };
        let mut s = Scenario::new(container, rng.next_u64());
        s.liquid = self.liquid;
        s.source = self.source;
        s.spout = self.spout;
        s.pour_height_mm = self.height.unwrap_or(310.0);
        s.initial_fill_mm = initial_fill_mm;
        s.mic_rate_hz = if rng.chance(0.5) { 44_100 } else { 48_000 };
        s.noise = self.noise.map(|kind| NoiseConfig {
            kind,
            snr_db: 5.0,
            speaker_distances_m: vec![rng.uniform(0.8, 1.5)],
        });
        let mut spec = PourSpec {
            recipe,
            index,
            scenario: s,
            start_s: rng.uniform(0.3, 1.5),
            // Timed pours stop at any level: a model must hold its estimate
            // through the silence after any stop, not learn "silence after
            // a pour means full".
            stop_fraction: OVERFLOW_GUARD,
            pour_s: Some(rng.uniform(POUR_S.0, POUR_S.1)),
            tail_s: rng.uniform(2.0, 4.0),
        };
        // Drawn last and only when asked, so the other recipes' pours stay
        // as they were.
        if self.near_full_share > 0.0 && rng.chance(self.near_full_share) {
            spec.stop_fraction = rng.uniform(0.88, 0.98);
            spec.pour_s = None;
        }
        spec
    }
}

impl PourSpec {
    /// The open-loop driver that runs this pour.
    pub fn driver(&self) -> OpenLoop {
        match self.pour_s {
            Some(p) => OpenLoop::timed(self.start_s, p, self.stop_fraction),
            None => OpenLoop::new(self.start_s, self.stop_fraction),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn train_is_the_papers_300_pours_and_recipes_are_reproducible() {
        let train = recipe("train", 1, None).unwrap();
        assert_eq!(train.len(), 300);
        for n in 1..=3 {
            let id = format!("c{n}");
            assert_eq!(
                train
                    .iter()
                    .filter(|p| p.scenario.container.id == id)
                    .count(),
                100
            );
        }
        let again = recipe("train", 1, None).unwrap();
        assert!(
            train
                .iter()
                .zip(&again)
                .all(|(a, b)| a.scenario.seed == b.scenario.seed)
        );
        let other = recipe("heldout", 1, None).unwrap();
        assert!(
            other
                .iter()
                .all(|p| train.iter().all(|t| t.scenario.seed != p.scenario.seed))
        );
    }

    #[test]
    fn train_full_stops_half_its_pours_near_full_and_train_stays_as_it_was() {
        let full = recipe("train-full", 1, None).unwrap();
        assert_eq!(full.len(), 300);
        let near = full.iter().filter(|p| p.pour_s.is_none()).count();
        assert!(
            (120..=180).contains(&near),
            "{near} pours until nearly full"
        );
        assert!(
            full.iter()
                .filter(|p| p.pour_s.is_none())
                .all(|p| (0.88..=0.98).contains(&p.stop_fraction))
        );
        let train = recipe("train", 1, None).unwrap();
        assert!(train.iter().all(|p| p.pour_s.is_some()));
    }

    #[test]
    fn every_named_recipe_builds_valid_cells() {
        for (name, _) in RECIPES {
            let pours = recipe(name, 3, None).unwrap();
            assert!(!pours.is_empty());
            for p in pours.iter().step_by(7) {
                crate::Cell::new(p.scenario.clone()).unwrap_or_else(|e| panic!("{name}: {e}"));
            }
        }
        assert!(matches!(
            recipe("nope", 0, None),
            Err(RecipeError::Unknown(_))
        ));
    }
}
