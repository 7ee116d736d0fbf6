//! Running studies: every (model, trial) pair on a pool of threads.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::studies::Study;
use crate::trial::{self, Trial, TrialResult};

/// One model of a comparison.
#[derive(Debug, Clone)]
pub struct ModelRef {
    pub name: String,
    pub path: PathBuf,
    /// The studies this model takes part in (empty: all), as the paper
    /// compares AP-Net* in its noise study only.
    pub only_in: Vec<String>,
}

impl ModelRef {
    pub fn takes_part_in(&self, study: &str) -> bool {
        self.only_in.is_empty() || self.only_in.iter().any(|s| s == study)
    }
}

/// One pour to run.
#[derive(Debug, Clone)]
pub struct Job {
    pub study: &'static str,
    /// The condition's row label.
    pub label: String,
    pub model: String,
    pub model_path: PathBuf,
    pub trial: Trial,
    pub trace: bool,
}

/// A finished job.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub job: Job,
    pub result: Result<TrialResult, String>,
}

/// The jobs of `study`: `trials` per condition for every model (a shape
/// study runs the first model only; it is about the reconstruction).
pub fn jobs(study: &Study, models: &[ModelRef], trials: usize) -> Vec<Job> {
    let models = if study.shape {
        &models[..1.min(models.len())]
    } else {
        models
    };
    let runs = study.trials(trials);
    models
        .iter()
        .filter(|m| m.takes_part_in(study.id))
        .flat_map(|m| {
            runs.iter().enumerate().map(move |(i, (label, t))| Job {
                study: study.id,
                label: label.clone(),
                model: m.name.clone(),
                model_path: m.path.clone(),
                trial: t.clone(),
                // The first trial of the first condition: the figure of a
                // pour; every containers trial: the frame-by-frame table.
                trace: i == 0 || study.id == "containers",
            })
        })
        .collect()
}

/// Runs `jobs` on `threads` threads, calling `done` after each; outcomes
/// come back in the order of `jobs`.
pub fn run_all(jobs: Vec<Job>, threads: usize, done: impl Fn() + Sync) -> Vec<Outcome> {
    let next = AtomicUsize::new(0);
    let finished = Mutex::new(Vec::with_capacity(jobs.len()));
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = jobs.get(i) else { break };
                    let result = trial::run(&job.model_path, &job.trial, job.trace)
                        .map_err(|e| format!("{e:#}"));
                    if let Ok(mut f) = finished.lock() {
                        f.push((i, result));
                    }
                    done();
                }
            });
        }
    });
    let mut finished = finished.into_inner().unwrap_or_default();
    finished.sort_by_key(|f| f.0);
    finished
        .into_iter()
        .map(|(i, result)| Outcome {
            job: jobs[i].clone(),
            result,
        })
        .collect()
}

/// Mean and (population) standard deviation; NaN for no values.
pub fn mean_std(xs: &[f32]) -> (f32, f32) {
    if xs.is_empty() {
        return (f32::NAN, f32::NAN);
    }
    let n = xs.len() as f32;
    let mean = xs.iter().sum::<f32>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / n;
    (mean, var.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_spread() {
        let (m, s) = mean_std(&[1.0, 3.0]);
        assert_eq!((m, s), (2.0, 1.0));
        assert!(mean_std(&[]).0.is_nan());
    }
}
