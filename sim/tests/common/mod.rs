//! Runs whole simulated pours for the integration tests.

#![allow(dead_code)]

use pour_sim::{Cell, OpenLoop, Scenario, StepOutput, Truth};

/// Everything one open-loop pour produced.
pub struct Recording {
    pub audio: Vec<f32>,
    pub sample_rate: u32,
    pub ft: Vec<[f32; 6]>,
    pub scale: Vec<(f64, f64)>,
    /// Ground truth every 1/64 s, at the end of each step.
    pub truth: Vec<Truth>,
    pub cell: Cell,
}

pub const STEP_S: f64 = 1.0 / 64.0;

/// Pours open loop: start at 0.5 s, stop at `stop_fraction` full, run `seconds`.
pub fn record(scenario: Scenario, stop_fraction: f64, seconds: f64) -> Recording {
    let sample_rate = scenario.mic_rate_hz;
    let mut cell = Cell::new(scenario).expect("valid scenario");
    let mut driver = OpenLoop::new(0.5, stop_fraction);
    let mut out = StepOutput::default();
    let mut rec = Recording {
        audio: Vec::new(),
        sample_rate,
        ft: Vec::new(),
        scale: Vec::new(),
        truth: Vec::new(),
        cell: cell.clone(),
    };
    for _ in 0..(seconds / STEP_S) as usize {
        driver.drive(&mut cell);
        cell.step(STEP_S, &mut out);
        rec.audio.extend_from_slice(&out.audio);
        rec.ft.extend_from_slice(&out.ft);
        rec.scale
            .extend(out.scale.iter().map(|s| (s.time_s, s.mass_g)));
        rec.truth.push(out.truth);
    }
    rec.cell = cell;
    rec
}

impl Recording {
    /// Truth of the first step ending at or after time `t`.
    pub fn truth_at(&self, t: f64) -> Truth {
        let i = self.truth.partition_point(|s| s.time_s < t);
        self.truth[i.min(self.truth.len() - 1)]
    }

    /// Whether liquid is landing in the target at time `t` (the sound exists
    /// only then; the lip flow leads it by the fall time).
    pub fn landing_at(&self, t: f64) -> bool {
        let i = self
            .truth
            .partition_point(|s| s.time_s < t)
            .clamp(1, self.truth.len() - 1);
        let (a, b) = (self.truth[i - 1], self.truth[i]);
        (b.target_volume_ml - a.target_volume_ml) / (b.time_s - a.time_s) > 0.5
    }

    /// First and last time with outflow at the source lip.
    pub fn flow_span(&self) -> (f64, f64) {
        let flowing: Vec<f64> = self
            .truth
            .iter()
            .filter(|t| t.flow_ml_s > 0.05)
            .map(|t| t.time_s)
            .collect();
        (flowing[0], *flowing.last().unwrap())
    }

    /// RMS of the audio between two times.
    pub fn rms_between(&self, t0: f64, t1: f64) -> f64 {
        let fs = f64::from(self.sample_rate);
        let a = &self.audio[(t0 * fs) as usize..(t1 * fs) as usize];
        (a.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>() / a.len() as f64).sqrt()
    }
}
