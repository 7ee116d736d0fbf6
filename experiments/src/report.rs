//! Tables shaped like the paper's, the targets checked against
//! them, and figures.

use std::fmt::Write as _;
use std::path::Path;

use pour_model::plots::{Chart, Series, line_chart};
use pour_sim::container::Container;

use crate::shape::{self, BANDS};
use crate::studies::Study;
use crate::study::{ModelRef, Outcome, mean_std};
use crate::trial::{FrameScore, TrialResult};

/// The paper's MP-Net volume errors at H_a = 60 mm, containers 1-9 (mean, std), ml.
pub const PAPER_MPNET_VOLUME_ML: [(f32, f32); 9] = [
    (15.8, 14.0),
    (11.5, 8.1),
    (6.3, 6.1),
    (16.6, 19.0),
    (8.2, 9.3),
    (12.8, 11.5),
    (23.7, 18.7),
    (8.5, 9.6),
    (13.9, 4.4),
];

/// The paper's AP-Net volume errors, ml.
pub const PAPER_APNET_VOLUME_ML: [(f32, f32); 9] = [
    (23.1, 8.2),
    (7.5, 8.2),
    (6.0, 4.7),
    (25.3, 14.5),
    (5.2, 2.3),
    (14.3, 10.0),
    (46.6, 70.6),
    (41.6, 10.4),
    (26.6, 45.4),
];

/// The trials of one (condition, model) cell of a table.
#[derive(Debug, Clone)]
pub struct Cell {
    pub trials: usize,
    /// Trials that did not end in Done, with why.
    pub failures: Vec<String>,
    /// |final H_a error| mean and std over the trials that ended, mm.
    pub h_abs: (f32, f32),
    /// Signed mean H_a error, mm (negative: overfilled).
    pub h_bias: f32,
    pub v_abs: (f32, f32),
}

/// Summarises the outcomes of `study`'s condition `label` under `model`.
pub fn cell(outcomes: &[Outcome], study: &str, label: &str, model: &str) -> Cell {
    let mine: Vec<&Outcome> = outcomes
        .iter()
        .filter(|o| o.job.study == study && o.job.label == label && o.job.model == model)
        .collect();
    let ended: Vec<&TrialResult> = mine.iter().filter_map(|o| o.result.as_ref().ok()).collect();
    let mut failures: Vec<String> = mine
        .iter()
        .filter_map(|o| o.result.as_ref().err().cloned())
        .collect();
    failures.extend(
        ended
            .iter()
            .filter(|r| r.outcome != pour_proto::v1::PourState::Done)
            .map(|r| format!("ended {:?}", r.outcome)),
    );
    let h: Vec<f32> = ended.iter().map(|r| r.h_error_mm.abs()).collect();
    let signed: Vec<f32> = ended.iter().map(|r| r.h_error_mm).collect();
    let v: Vec<f32> = ended.iter().map(|r| r.volume_error_ml.abs()).collect();
    Cell {
        trials: mine.len(),
        failures,
        h_abs: mean_std(&h),
        h_bias: mean_std(&signed).0,
        v_abs: mean_std(&v),
    }
}

fn pm((m, s): (f32, f32)) -> String {
    if m.is_nan() {
        "–".into()
    } else {
        format!("{m:.1} ± {s:.1}")
    }
}

/// The study's table: a row per condition, per model |ΔH_a| (mm),
/// signed bias (mm), |ΔV| (ml) and failures.
pub fn study_table(study: &Study, outcomes: &[Outcome], models: &[ModelRef]) -> String {
    let models: Vec<&ModelRef> = models
        .iter()
        .filter(|m| {
            outcomes
                .iter()
                .any(|o| o.job.study == study.id && o.job.model == m.name)
        })
        .collect();
    let paper = study.id == "containers";
    let mut s = format!("| {} |", study.varies);
    for m in &models {
        let _ = write!(
            s,
            " {0} \\|ΔH_a\\| mm | {0} bias mm | {0} \\|ΔV\\| ml |",
            m.name
        );
    }
    if paper {
        s += " paper MP-Net \\|ΔV\\| ml | paper AP-Net \\|ΔV\\| ml |";
    }
    s += "\n|---|";
    s += &"---|---|---|".repeat(models.len());
    if paper {
        s += "---|---|";
    }
    s += "\n";
    for (i, (label, _)) in study.conditions.iter().enumerate() {
        let _ = write!(s, "| {label} |");
        for m in &models {
            let c = cell(outcomes, study.id, label, &m.name);
            let failed = if c.failures.is_empty() {
                String::new()
            } else {
                format!(" ({} of {} failed)", c.failures.len(), c.trials)
            };
            let _ = write!(
                s,
                " {}{failed} | {:+.1} | {} |",
                pm(c.h_abs),
                c.h_bias,
                pm(c.v_abs)
            );
        }
        if paper {
            let _ = write!(
                s,
                " {} | {} |",
                pm(PAPER_MPNET_VOLUME_ML[i]),
                pm(PAPER_APNET_VOLUME_ML[i])
            );
        }
        s += "\n";
    }
    s
}

/// The served estimate frame by frame in `study`, per condition and model:
/// the share of frames (once it carries a sigma) within 5 mm of the truth
/// and within 2 sigma of it (an honest sigma: 90-98 %).
pub fn frame_table(study: &Study, outcomes: &[Outcome], models: &[ModelRef]) -> String {
    let models: Vec<&ModelRef> = models
        .iter()
        .filter(|m| m.takes_part_in(study.id))
        .collect();
    let mut s = format!("| {} |", study.varies);
    let mut rule = String::from("|---|");
    for m in &models {
        let _ = write!(s, " {0} within 5 mm | {0} within 2 sigma |", m.name);
        rule += "---|---|";
    }
    s += &format!("\n{rule}\n");
    for (label, _) in &study.conditions {
        let _ = write!(s, "| {label} |");
        for m in &models {
            let mut f = FrameScore::default();
            outcomes
                .iter()
                .filter(|o| {
                    o.job.study == study.id && o.job.label == *label && o.job.model == m.name
                })
                .filter_map(|o| o.result.as_ref().ok())
                .for_each(|r| f.add(r.frame_score()));
            let share = |n: usize| 100.0 * n as f64 / f.frames.max(1) as f64;
            let _ = write!(
                s,
                " {:.1} % | {:.1} % |",
                share(f.within_5mm),
                share(f.within_2sigma)
            );
        }
        s += "\n";
    }
    s
}

/// The shape study's table: mean radius error per container and band.
pub fn shape_table(study: &Study, outcomes: &[Outcome]) -> String {
    let mut s = String::from("| container | trials with a profile | 10-90 % mm |");
    for (a, b) in BANDS {
        let _ = write!(s, " {:.0}-{:.0} % mm |", a * 100.0, b * 100.0);
    }
    s += "\n|---|---|---|---|---|---|---|\n";
    for (label, condition) in &study.conditions {
        let Ok(container) = Container::builtin(condition.container) else {
            continue;
        };
        let errors = shape_errors(outcomes, study.id, label, &container);
        let trials = outcomes
            .iter()
            .filter(|o| o.job.study == study.id && o.job.label == *label)
            .count();
        let mean: Vec<f32> = errors.iter().map(|e| e.mean_mm).collect();
        let _ = write!(
            s,
            "| {label} | {} of {trials} | {} |",
            errors.len(),
            pm(mean_std(&mean))
        );
        for band in 0..BANDS.len() {
            let b: Vec<f32> = errors.iter().map(|e| e.bands_mm[band]).collect();
            let _ = write!(s, " {} |", pm(mean_std(&b)));
        }
        s += "\n";
    }
    s
}

/// The radius errors of the final profiles of a shape condition.
pub fn shape_errors(
    outcomes: &[Outcome],
    study: &str,
    label: &str,
    container: &Container,
) -> Vec<shape::ShapeError> {
    outcomes
        .iter()
        .filter(|o| o.job.study == study && o.job.label == label)
        .filter_map(|o| o.result.as_ref().ok()?.profile.as_ref())
        .filter_map(|p| shape::shape_error(p, container))
        .collect()
}

/// Mean |ΔH_a| per condition, one line per model, for a study whose
/// conditions have a numeric x (`x_of` gives it; equal x are averaged).
pub fn error_figure(
    path: &Path,
    study: &Study,
    outcomes: &[Outcome],
    models: &[ModelRef],
    x_label: &str,
    x_of: impl Fn(&crate::trial::Condition) -> f64,
) -> anyhow::Result<()> {
    let mut series = Vec::new();
    let mut y_max: f64 = 5.0;
    let xs: Vec<f64> = study.conditions.iter().map(|(_, c)| x_of(c)).collect();
    for (k, m) in models.iter().enumerate() {
        // Conditions that share an x (several targets at one SNR) are averaged.
        let mut points: Vec<(f64, f64, usize)> = Vec::new();
        for ((label, _), &x) in study.conditions.iter().zip(&xs) {
            let y = f64::from(cell(outcomes, study.id, label, &m.name).h_abs.0);
            if !y.is_finite() {
                continue;
            }
            match points.iter_mut().find(|p| p.0 == x) {
                Some(p) => {
                    p.1 += y;
                    p.2 += 1;
                }
                None => points.push((x, y, 1)),
            }
        }
        let points: Vec<(f64, f64)> = points
            .into_iter()
            .map(|(x, y, n)| (x, y / n as f64))
            .collect();
        if points.is_empty() {
            continue;
        }
        y_max = points.iter().fold(y_max, |a, p| a.max(p.1 * 1.1));
        series.push(Series {
            label: m.name.clone(),
            points,
            emphasised: k == 0,
        });
    }
    let (lo, hi) = xs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let pad = ((hi - lo) * 0.05).max(0.5);
    let chart = Chart {
        title: study.title,
        x_label,
        y_label: "mean |final H_a error| (mm)",
        x: (lo - pad, hi + pad),
        y: (0.0, y_max),
    };
    line_chart(path, &chart, &series)
}

/// True and reconstructed radius against height for one container.
pub fn shape_figure(
    path: &Path,
    title: &str,
    container: &Container,
    outcomes: &[Outcome],
    study: &str,
    label: &str,
) -> anyhow::Result<()> {
    let height = container.height_mm();
    let grid = |f: &dyn Fn(f64) -> f64| -> Vec<(f64, f64)> {
        (0..=50)
            .map(|k| {
                let h = height * f64::from(k) / 50.0;
                (h, f(h))
            })
            .collect()
    };
    let mut series = vec![Series {
        label: "true".into(),
        points: grid(&|h| container.radius_at(h)),
        emphasised: true,
    }];
    let profiles = outcomes
        .iter()
        .filter(|o| o.job.study == study && o.job.label == label)
        .filter_map(|o| o.result.as_ref().ok()?.profile.clone());
    for (i, p) in profiles.enumerate() {
        series.push(Series {
            label: format!("trial {}", i + 1),
            points: grid(&|h| shape::fitted_radius(&p, h)),
            emphasised: false,
        });
    }
    let r_max = container.profile().iter().fold(0.0_f64, |a, p| a.max(p.1)) * 1.4;
    let chart = Chart {
        title,
        x_label: "liquid height (mm)",
        y_label: "inner radius (mm)",
        x: (0.0, height),
        y: (0.0, r_max),
    };
    line_chart(path, &chart, &series)
}

/// Estimate and truth over one pour.
pub fn trace_figure(path: &Path, title: &str, result: &TrialResult) -> anyhow::Result<()> {
    let pick = |f: fn(&crate::trial::TracePoint) -> f32| -> Vec<(f64, f64)> {
        result
            .trace
            .iter()
            .filter(|p| f(p).is_finite())
            .map(|p| (f64::from(p.t_s), f64::from(f(p))))
            .collect()
    };
    let series = [
        Series {
            label: "simulator truth".into(),
            points: pick(|p| p.truth_mm),
            emphasised: true,
        },
        Series {
            label: "MP-Net estimate".into(),
            points: pick(|p| p.estimate_mm),
            emphasised: false,
        },
    ];
    let t_max = result.trace.last().map_or(1.0, |p| f64::from(p.t_s));
    let y_max = series
        .iter()
        .flat_map(|s| s.points.iter())
        .fold(10.0_f64, |a, p| a.max(p.1))
        * 1.05;
    let chart = Chart {
        title,
        x_label: "time (s)",
        y_label: "air column H_a (mm)",
        x: (0.0, t_max),
        y: (0.0, y_max),
    };
    line_chart(path, &chart, &series)
}
