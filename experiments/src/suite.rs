//! The report of a suite run: every study's table and figure, the issue's
//! targets checked, and the runtime.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context;
use pour_sim::container::Container;

use crate::report::{self, PAPER_MPNET_VOLUME_ML};
use crate::studies::Study;
use crate::study::{ModelRef, Outcome};

/// The numeric x of a condition in a study's figure.
type XOf = fn(&crate::trial::Condition) -> f64;

/// How the outcomes came to be, for the report's header.
#[derive(Debug, Clone)]
pub struct RunInfo {
    pub trials: usize,
    pub threads: usize,
    pub seconds: f64,
    pub command: String,
}

/// A target of the issue and whether the run met it.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    pub target: String,
    pub measured: String,
    pub met: bool,
}

/// Checks the simulation targets on whichever studies were run.
pub fn verdicts(studies: &[Study], outcomes: &[Outcome], models: &[ModelRef]) -> Vec<Verdict> {
    let mut v = Vec::new();
    let Some(mpnet) = models.first() else {
        return v;
    };
    if let Some(study) = studies.iter().find(|s| s.id == "containers") {
        for (i, (label, _)) in study.conditions.iter().enumerate() {
            let c = report::cell(outcomes, study.id, label, &mpnet.name);
            let (m, s) = c.h_abs;
            if i < 3 {
                v.push(Verdict {
                    target: format!(
                        "container {label} (known): mean |ΔH_a| ≤ 2 mm, std ≤ 1.5 mm, every trial Done"
                    ),
                    measured: format!("{m:.1} ± {s:.1} mm, {} failed", c.failures.len()),
                    met: m <= 2.0 && s <= 1.5 && c.failures.is_empty(),
                });
            } else {
                v.push(Verdict {
                    target: format!("container {label} (unseen): mean |ΔH_a| ≤ 3 mm"),
                    measured: format!("{m:.1} ± {s:.1} mm, {} failed", c.failures.len()),
                    met: m <= 3.0 && c.failures.is_empty(),
                });
            }
            let paper = PAPER_MPNET_VOLUME_ML[i].0;
            v.push(Verdict {
                target: format!("container {label}: mean |ΔV| below the paper's {paper} ml"),
                measured: format!("{:.1} ml", c.v_abs.0),
                met: c.v_abs.0 < paper,
            });
        }
    }
    if let Some(study) = studies.iter().find(|s| s.id == "containers") {
        let mut f = crate::trial::FrameScore::default();
        outcomes
            .iter()
            .filter(|o| o.job.study == study.id && o.job.model == mpnet.name)
            .filter(|o| o.job.trial.condition.container <= 3)
            .filter_map(|o| o.result.as_ref().ok())
            .for_each(|r| f.add(r.frame_score()));
        let share = |n: usize| 100.0 * n as f64 / f.frames.max(1) as f64;
        v.push(Verdict {
            target: "containers 1-3: the served estimate within 5 mm on ≥ 92 % of frames".into(),
            measured: format!("{:.1} % of {} frames", share(f.within_5mm), f.frames),
            met: share(f.within_5mm) >= 92.0,
        });
        v.push(Verdict {
            target: "containers 1-3: within 2 sigma on 90-98 % of frames".into(),
            measured: format!("{:.1} %", share(f.within_2sigma)),
            met: (90.0..=98.0).contains(&share(f.within_2sigma)),
        });
    }
    if let Some(study) = studies.iter().find(|s| s.id == "senses") {
        for (label, condition) in &study.conditions {
            let c = report::cell(outcomes, study.id, label, &mpnet.name);
            let (m, s) = c.h_abs;
            let bound = match condition.senses {
                crate::trial::Senses::FtDead => 4.0,
                _ => 6.0,
            };
            v.push(Verdict {
                target: format!("container {label}: mean |ΔH_a| ≤ {bound} mm"),
                measured: format!("{m:.1} ± {s:.1} mm, {} failed", c.failures.len()),
                met: m <= bound && c.failures.is_empty(),
            });
        }
    }
    if let Some(study) = studies.iter().find(|s| s.shape) {
        for (label, condition) in &study.conditions {
            let Ok(container) = Container::builtin(condition.container) else {
                continue;
            };
            let errors = report::shape_errors(outcomes, study.id, label, &container);
            let means: Vec<f32> = errors.iter().map(|e| e.mean_mm).collect();
            let (m, _) = crate::study::mean_std(&means);
            v.push(Verdict {
                target: format!("shape of container {label}: mean radius error ≤ 1.5 mm (10-90 %)"),
                measured: format!("{m:.1} mm over {} profiles", errors.len()),
                met: m <= 1.5,
            });
        }
    }
    v
}

/// Which rule stopped the pours, and where the overfill guard had to.
pub fn stop_summary(outcomes: &[Outcome]) -> String {
    let mut by_cause = std::collections::BTreeMap::<&str, usize>::new();
    let mut guarded = std::collections::BTreeMap::<(&str, &str), usize>::new();
    for o in outcomes {
        let Ok(r) = &o.result else { continue };
        let cause = r.stopped_by.unwrap_or("no stop");
        *by_cause.entry(cause).or_default() += 1;
        if cause == "overfill guard" {
            *guarded
                .entry((o.job.study, o.job.model.as_str()))
                .or_default() += 1;
        }
    }
    let causes: Vec<String> = by_cause.iter().map(|(c, n)| format!("{c} {n}")).collect();
    let mut s = format!("Stopped by: {}.", causes.join(", "));
    if !guarded.is_empty() {
        let places: Vec<String> = guarded
            .iter()
            .map(|((study, model), n)| format!("{n} in {study} ({model})"))
            .collect();
        s += &format!(
            " The overfill guard (the scale weighed the target's volume before the \
             estimate reached the target) stopped {}.",
            places.join(", ")
        );
    }
    s
}

/// Every trial as a CSV row, for one's own analysis.
pub fn trials_csv(outcomes: &[Outcome]) -> String {
    let mut s = String::from(
        "study,condition,model,seed,outcome,target_h_air_mm,true_h_air_mm,h_error_mm,volume_error_ml,estimated_h_air_mm,simulated_s,stopped_by,error\n",
    );
    for o in outcomes {
        let j = &o.job;
        let _ = write!(
            s,
            "{},\"{}\",{},{},",
            j.study, j.label, j.model, j.trial.seed
        );
        match &o.result {
            Ok(r) => {
                let _ = writeln!(
                    s,
                    "{:?},{},{:.2},{:.2},{:.2},{:.2},{:.1},{},",
                    r.outcome,
                    j.trial.condition.target_h_air_mm,
                    r.true_h_air_mm,
                    r.h_error_mm,
                    r.volume_error_ml,
                    r.estimated_h_air_mm,
                    r.simulated_s,
                    r.stopped_by.unwrap_or("")
                );
            }
            Err(e) => {
                let _ = writeln!(
                    s,
                    "failed,{},,,,,,,\"{}\"",
                    j.trial.condition.target_h_air_mm,
                    e.replace('"', "'")
                );
            }
        }
    }
    s
}

/// Writes the figures into `figures` (a directory) and returns the
/// Markdown report; figure links are relative to the report in `figures`'
/// parent.
pub fn document(
    studies: &[Study],
    outcomes: &[Outcome],
    models: &[ModelRef],
    info: &RunInfo,
    figures: &Path,
) -> anyhow::Result<String> {
    std::fs::create_dir_all(figures).with_context(|| format!("creating {}", figures.display()))?;
    let dir = figures
        .file_name()
        .map_or_else(String::new, |d| format!("{}/", d.to_string_lossy()));
    std::fs::write(figures.join("trials.csv"), trials_csv(outcomes))
        .with_context(|| format!("writing {}", figures.join("trials.csv").display()))?;
    let names: Vec<&str> = models.iter().map(|m| m.name.as_str()).collect();
    let mut s = String::from("# Robot experiments in simulation\n\n");
    let _ = writeln!(
        s,
        "The paper's Sec. V studies, closed loop (simulated cell, the wire bytes, the \
         inference engine with the ONNX model through ort, the pour controller, the robot \
         bridge), {} trials per condition, models {}. Errors are final values against the \
         simulator's ground truth: ΔH_a = reached − target air column (negative: \
         overfilled), ΔV = volume in the target − the target's volume.\n",
        info.trials,
        names.join(", ")
    );
    let _ = writeln!(
        s,
        "Made by `{}`: {} pours on {} threads in {:.0} s.\n",
        info.command,
        outcomes.len(),
        info.threads,
        info.seconds
    );
    let _ = writeln!(s, "Every trial: [{dir}trials.csv]({dir}trials.csv).\n");
    let _ = writeln!(s, "{}\n", stop_summary(outcomes));
    let verdicts = verdicts(studies, outcomes, models);
    if !verdicts.is_empty() {
        s += "## Targets\n\n| target | measured | met |\n|---|---|---|\n";
        for v in &verdicts {
            let _ = writeln!(
                s,
                "| {} | {} | {} |",
                v.target,
                v.measured,
                if v.met { "yes" } else { "**no**" }
            );
        }
        s += "\nWhy the missed ones are missed: [experiments-notes.md](experiments-notes.md).\n\n";
    }
    for study in studies {
        let _ = writeln!(s, "## {}\n\n{}.\n", study.title, study.setup);
        if study.shape {
            s += &report::shape_table(study, outcomes);
            for (label, c) in &study.conditions {
                let Ok(container) = Container::builtin(c.container) else {
                    continue;
                };
                let file = format!("shape-{label}.png");
                let title = format!("Container {label}: true and reconstructed profile");
                report::shape_figure(
                    &figures.join(&file),
                    &title,
                    &container,
                    outcomes,
                    study.id,
                    label,
                )?;
                let _ = write!(s, "\n![{title}]({dir}{file})");
            }
            s += "\n\n";
            continue;
        }
        s += &report::study_table(study, outcomes, models);
        if study.id == "containers" {
            let _ = writeln!(
                s,
                "\nThe served estimate frame by frame, once it carries a sigma \
                 (the flow established), against the simulator's truth:\n"
            );
            s += &report::frame_table(study, outcomes, models);
        }
        let x: Option<(&str, XOf)> = match study.id {
            "containers" => Some(("container", |c| c.container as f64)),
            "heights" => Some(("pouring height (mm)", |c| c.pour_height_mm)),
            "initial-fill" => Some(("initial liquid height (mm)", |c| c.initial_fill_mm)),
            "noise-levels" => Some(("SNR (dB), mean over the targets 40-80 mm", |c| c.snr_db)),
            _ => None,
        };
        if let Some((x_label, x_of)) = x {
            let file = format!("{}.png", study.id);
            report::error_figure(&figures.join(&file), study, outcomes, models, x_label, x_of)?;
            let _ = write!(s, "\n![{}]({dir}{file})\n", study.title);
        }
        s += "\n";
    }
    if let Some(o) = outcomes
        .iter()
        .find(|o| o.job.trace && o.job.study == "containers")
        && let Ok(r) = &o.result
    {
        let file = "trace.png";
        let title = format!(
            "One pour: container 1, target {} mm",
            o.job.trial.condition.target_h_air_mm
        );
        report::trace_figure(&figures.join(file), &title, r)?;
        let _ = writeln!(s, "## One pour\n\n![{title}]({dir}{file})\n");
    }
    let failures: Vec<&Outcome> = outcomes.iter().filter(|o| o.result.is_err()).collect();
    if !failures.is_empty() {
        s += "## Trials that did not end\n\n";
        for o in failures {
            let _ = writeln!(
                s,
                "- {} {} {} seed {}: {}",
                o.job.study,
                o.job.label,
                o.job.model,
                o.job.trial.seed,
                o.result.as_ref().err().map_or("", |e| e.as_str())
            );
        }
    }
    Ok(s)
}
