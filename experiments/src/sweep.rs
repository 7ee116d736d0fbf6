//! A validation sweep: many pours over containers and targets on seeds that
//! no study and no test uses, summarised per container. Estimator and
//! controller settings are chosen on it, so that the studies (and the
//! closed-loop tests) stay a held-out check of the choice.

use std::fmt::Write as _;
use std::path::Path;

use crate::study::{self, Job, Outcome};
use crate::trial::{Condition, FrameScore, Trial};

/// Seeds of the sweep start here: the studies' seeds are below 10^9
/// (`studies::seed_base`), the tests' below 10^7.
pub const SEED_BASE: u64 = 5_000_000_000;

/// What to sweep.
#[derive(Debug, Clone)]
pub struct Sweep {
    pub containers: Vec<usize>,
    pub targets_mm: Vec<f32>,
    /// Instead of `targets_mm`, one target per container at this share of
    /// its height (0.1: the shape study's pours to about 90 % full).
    pub target_share: Option<f64>,
    /// Pours per (container, target).
    pub seeds: usize,
    pub noise: String,
    pub snr_db: f64,
    pub stop_probability: f32,
    pub senses: crate::trial::Senses,
    /// The height filter's settings to try.
    pub height: pour_inference::height::HeightConfig,
    /// The simulator's acoustic randomisation to pour in.
    pub acoustics: pour_sim::params::AcousticRanges,
}

/// The jobs of a sweep with the model at `model`.
pub fn jobs(sweep: &Sweep, model: &Path) -> Vec<Job> {
    let mut jobs = Vec::new();
    for (ci, &container) in sweep.containers.iter().enumerate() {
        let targets = match sweep.target_share {
            Some(share) => {
                let height = pour_sim::container::Container::builtin(container)
                    .map_or(100.0, |c| c.height_mm());
                vec![(share * height) as f32]
            }
            None => sweep.targets_mm.clone(),
        };
        for (ti, &target) in targets.iter().enumerate() {
            for k in 0..sweep.seeds {
                let seed = SEED_BASE + 1_000_000 * ci as u64 + 1000 * ti as u64 + k as u64;
                let condition = Condition {
                    container,
                    target_h_air_mm: target,
                    noise: sweep.noise.clone(),
                    snr_db: sweep.snr_db,
                    stop_probability: sweep.stop_probability,
                    senses: sweep.senses,
                    height: sweep.height,
                    acoustics: sweep.acoustics,
                    ..Condition::default()
                };
                jobs.push(Job {
                    study: "sweep",
                    label: format!("container {container}, {target} mm"),
                    model: "model".into(),
                    model_path: model.to_owned(),
                    trial: Trial { condition, seed },
                    trace: true,
                });
            }
        }
    }
    jobs
}

/// Per container (and over all): pours, bias (reached - target), mean and
/// worst |error|, the share within 5 mm; and of the frames once flowing,
/// the share within 5 mm and within 2 sigma of the truth, and the factor
/// that would put 95 % of them within 2 sigma (the 95th percentile of
/// |error| / sigma over 2: below 1, the stated sigma is too wide), and the
/// mean radius error of the reconstructed profiles over 10-90 % of the
/// height, as a Markdown table.
pub fn summary(outcomes: &[Outcome]) -> String {
    let mut rows: Vec<Row> = Vec::new();
    let mut all = Row::default();
    let mut failed = 0;
    for o in outcomes {
        let Ok(r) = &o.result else {
            failed += 1;
            continue;
        };
        let name = format!("container {}", o.job.trial.condition.container);
        let shape = pour_sim::container::Container::builtin(o.job.trial.condition.container)
            .ok()
            .zip(r.profile.as_ref())
            .and_then(|(c, p)| crate::shape::shape_error(p, &c))
            .map(|e| e.mean_mm);
        let row = match rows.iter().position(|row| row.name == name) {
            Some(i) => &mut rows[i],
            None => {
                rows.push(Row {
                    name,
                    ..Row::default()
                });
                let last = rows.len() - 1;
                &mut rows[last]
            }
        };
        row.add(r, shape);
        all.add(r, shape);
    }
    all.name = "all".into();
    rows.push(all);
    let mut out = String::from(
        "| | pours | bias mm | mean abs mm | worst abs mm | within 5 mm \
         | frames within 5 mm | frames within 2 sigma | sigma x for 95 % \
         | profile 10-90 % mm |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let share = |n: usize, of: usize| 100.0 * n as f64 / of.max(1) as f64;
    for Row {
        name,
        errors: e,
        frames: f,
        z,
        shapes,
    } in &mut rows
    {
        let (bias, _) = study::mean_std(e);
        let abs: Vec<f32> = e.iter().map(|x| x.abs()).collect();
        let (mean_abs, _) = study::mean_std(&abs);
        let worst = abs.iter().copied().fold(0.0f32, f32::max);
        let within = abs.iter().filter(|a| **a <= 5.0).count();
        let _ = writeln!(
            out,
            "| {name} | {} | {bias:+.2} | {mean_abs:.2} | {worst:.2} | {within} of {} \
             | {:.1} % | {:.1} % | {:.2} | {} |",
            e.len(),
            e.len(),
            share(f.within_5mm, f.frames),
            share(f.within_2sigma, f.frames),
            percentile(z, 0.95) / 2.0,
            match shapes.len() {
                0 => "-".to_owned(),
                n => format!("{:.2} ({n})", study::mean_std(shapes).0),
            },
        );
    }
    if failed > 0 {
        let _ = writeln!(out, "\n{failed} pours failed to run.");
    }
    out.push_str(&worst_pours(outcomes, 5));
    out
}

/// The `n` pours furthest from their targets beyond 5 mm, each with the seed
/// that `pour-experiments trace` replays it from.
fn worst_pours(outcomes: &[Outcome], n: usize) -> String {
    let mut worst: Vec<(&Outcome, f32)> = outcomes
        .iter()
        .filter_map(|o| Some((o, o.result.as_ref().ok()?.h_error_mm)))
        .filter(|(_, e)| e.abs() > 5.0)
        .collect();
    worst.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
    let mut out = String::new();
    for (o, e) in worst.iter().take(n) {
        let c = &o.job.trial.condition;
        let _ = writeln!(
            out,
            "{}beyond 5 mm: {e:+.2} mm, --container {} --target {} --seed {}",
            if out.is_empty() { "\n" } else { "" },
            c.container,
            c.target_h_air_mm,
            o.job.trial.seed
        );
    }
    out
}

/// One row of the summary: a container's pours, or all of them.
#[derive(Default)]
struct Row {
    name: String,
    errors: Vec<f32>,
    frames: FrameScore,
    z: Vec<f32>,
    /// Mean radius errors (10-90 %) of the pours that fitted a profile.
    shapes: Vec<f32>,
}

impl Row {
    fn add(&mut self, r: &crate::trial::TrialResult, shape: Option<f32>) {
        self.errors.push(r.h_error_mm);
        self.frames.add(r.frame_score());
        self.z.extend(r.z_scores());
        self.shapes.extend(shape);
    }
}

/// The `q` quantile of `v` (sorted in place; NaN when empty).
fn percentile(v: &mut [f32], q: f32) -> f32 {
    if v.is_empty() {
        return f32::NAN;
    }
    v.sort_by(f32::total_cmp);
    let i = ((v.len() - 1) as f32 * q).round() as usize;
    v[i]
}
