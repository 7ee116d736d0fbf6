//! The served estimator over a recorded pour (`pour_inference::offline`, the
//! core of `pour-model track`): a simulated pour's sound, with and without
//! its F/T, against the simulator's truth.

use std::path::PathBuf;

use pour_features::contract::SAMPLE_RATE_HZ;
use pour_features::resample::resample;
use pour_inference::cell::CellConfig;
use pour_inference::offline::{TrackRow, track};
use pour_inference::runner::OnnxModel;
use pour_sim::cell::{Cell, OpenLoop, Scenario, StepOutput};
use pour_sim::container::Container;
use pour_sim::noise::{NoiseConfig, NoiseKind};

fn model() -> OnnxModel {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/mpnet.onnx");
    OnnxModel::load(&path).expect("the committed model loads")
}

/// A pour into `container` stopped 85 % full: its sound at 16 kHz, its F/T
/// at 500 Hz, and the true air column at the end of every 16 ms.
struct Recorded {
    audio: Vec<f32>,
    ft: Vec<[f32; 6]>,
    truth: Vec<(f64, f64, bool)>,
    container: Container,
}

fn record(container: usize, seed: u64, noise: Option<NoiseKind>) -> Recorded {
    let c = Container::builtin(container).unwrap();
    let mut s = Scenario::new(c.clone(), seed).fill_the_bottle();
    s.noise = noise.map(|kind| NoiseConfig {
        kind,
        snr_db: 10.0,
        speaker_distances_m: vec![1.0],
    });
    let fs = s.mic_rate_hz;
    let mut cell = Cell::new(s).unwrap();
    let mut driver = OpenLoop::new(0.5, 0.85);
    let (mut audio, mut ft, mut truth) = (Vec::new(), Vec::new(), Vec::new());
    let mut out = StepOutput::default();
    while cell.time_s() < 45.0 {
        driver.drive(&mut cell);
        cell.step(0.016, &mut out);
        audio.extend_from_slice(&out.audio);
        ft.extend_from_slice(&out.ft);
        let t = out.truth;
        truth.push((
            t.time_s,
            t.h_air_mm,
            t.flow_ml_s > 0.0 || t.in_flight_ml > 0.0,
        ));
        if driver.stopped() && t.tilt_deg == 0.0 && t.in_flight_ml == 0.0 {
            break;
        }
    }
    Recorded {
        audio: resample(&audio, fs, SAMPLE_RATE_HZ).unwrap(),
        ft,
        truth,
        container: c,
    }
}

/// Over the frames where liquid lands: mean |error| (mm), and the share of
/// frames within two of their stated sigmas.
fn judge(rec: &Recorded, rows: &[TrackRow]) -> (f64, f64) {
    let (mut err, mut within, mut n) = (0.0, 0, 0);
    for r in rows {
        let i = rec.truth.partition_point(|t| t.0 < r.t_s);
        let Some(&(_, h, landing)) = rec.truth.get(i) else {
            continue;
        };
        if !landing || r.sigma_mm <= 0.0 {
            continue;
        }
        let e = (f64::from(r.h_air_mm) - h).abs();
        err += e;
        within += usize::from(e <= 2.0 * f64::from(r.sigma_mm));
        n += 1;
    }
    assert!(n > 200, "only {n} frames with flow and an estimate");
    if std::env::var_os("TRACE").is_some() {
        for r in rows.iter().step_by(31) {
            let i = rec
                .truth
                .partition_point(|t| t.0 < r.t_s)
                .min(rec.truth.len() - 1);
            eprintln!(
                "{:.2} s truth {:.1} served {:.1} ± {:.1} raw {:.1} f1 {:.0} w {:.2}/{:.2}",
                r.t_s,
                rec.truth[i].1,
                r.h_air_mm,
                r.sigma_mm,
                r.raw_h_air_mm,
                r.f1_hz,
                r.weight_model,
                r.weight_physics
            );
        }
    }
    (err / n as f64, within as f64 / n as f64)
}

#[test]
fn a_pour_with_its_ft_is_tracked_within_a_few_mm() {
    let rec = record(1, 3, Some(NoiseKind::EgoNoise));
    let shape = rec.container.shape().clone();
    let rows = track(
        &mut model(),
        shape,
        CellConfig::default(),
        &rec.audio,
        Some(&rec.ft),
    )
    .unwrap();
    let (mae, covered) = judge(&rec, &rows);
    println!(
        "with F/T: mean |error| {mae:.2} mm, {:.1} % within 2 sigma",
        covered * 100.0
    );
    assert!(mae < 6.0, "mean |error| {mae:.2} mm");
}

#[test]
fn a_pour_heard_without_ft_rests_on_the_resonance() {
    let rec = record(3, 5, None);
    let shape = rec.container.shape().clone();
    let rows = track(&mut model(), shape, CellConfig::default(), &rec.audio, None).unwrap();
    let (mae, covered) = judge(&rec, &rows);
    let physics = rows.iter().map(|r| r.weight_physics).fold(0.0f32, f32::max);
    println!(
        "without F/T: mean |error| {mae:.2} mm, {:.1} % within 2 sigma, physics weight up to {physics:.2}",
        covered * 100.0
    );
    assert!(physics > 0.5, "the resonance never carried the estimate");
    assert!(mae < 10.0, "mean |error| {mae:.2} mm");
}
