//! Listening and looking: a pour as a WAV file, and as a spectrogram PNG with
//! the true first resonance drawn over it, to judge realism at a glance.

use std::path::Path;

use plotters::prelude::*;
use pour_features::stft::{Stft, to_db};
use pour_sim::analysis::stft_for_rate;

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("writing WAV {path}: {source}")]
    Wav { path: String, source: hound::Error },
    #[error("drawing spectrogram {path}: {message}")]
    Png { path: String, message: String },
    #[error("nothing to export: {0}")]
    Empty(&'static str),
}

/// Writes mono samples in [-1, 1] as 16-bit PCM.
pub fn write_wav(path: &Path, samples: &[f32], sample_rate: u32) -> Result<(), ExportError> {
    let err = |source| ExportError::Wav {
        path: path.display().to_string(),
        source,
    };
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(path, spec).map_err(err)?;
    for &x in samples {
        let code = (x.clamp(-1.0, 1.0) * 32767.0).round() as i16;
        w.write_sample(code).map_err(err)?;
    }
    w.finalize().map_err(err)
}

/// Draws a dB spectrogram (0 to `max_hz`) of `samples` with `curve`, a list of
/// (time s, frequency Hz) points, over it in white.
pub fn write_spectrogram_png(
    path: &Path,
    samples: &[f32],
    sample_rate: u32,
    max_hz: f32,
    curve: &[(f64, f64)],
) -> Result<(), ExportError> {
    let cfg = stft_for_rate(sample_rate);
    let stft = Stft::new(cfg);
    let mut frames = stft.frames(samples);
    if frames.is_empty() {
        return Err(ExportError::Empty("audio shorter than one STFT window"));
    }
    let bin_hz = sample_rate as f32 / cfg.n_fft as f32;
    let bins = ((max_hz / bin_hz) as usize).min(cfg.bins());
    for f in &mut frames {
        to_db(f);
    }
    let top = frames
        .iter()
        .flat_map(|f| f[..bins].iter())
        .fold(f32::MIN, |a, &b| a.max(b));
    let floor = top - 70.0;
    let (w, h) = (frames.len().clamp(200, 2400) as u32, 400u32);
    let png_err = |e: &dyn std::fmt::Display| ExportError::Png {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
    root.fill(&BLACK).map_err(|e| png_err(&e))?;
    let duration = frames.len() as f64 * cfg.hop as f64 / f64::from(sample_rate);
    let mut chart = ChartBuilder::on(&root)
        .build_cartesian_2d(0.0..duration, 0.0..f64::from(max_hz))
        .map_err(|e| png_err(&e))?;
    let hop_s = cfg.hop as f64 / f64::from(sample_rate);
    let cells = frames.iter().enumerate().flat_map(|(k, f)| {
        f[..bins].iter().enumerate().map(move |(b, &db)| {
            let t0 = k as f64 * hop_s;
            let f0 = f64::from(b as f32 * bin_hz);
            let v = ((db - floor) / (top - floor)).clamp(0.0, 1.0);
            Rectangle::new(
                [(t0, f0), (t0 + hop_s, f0 + f64::from(bin_hz))],
                heat(v).filled(),
            )
        })
    });
    chart.draw_series(cells).map_err(|e| png_err(&e))?;
    chart
        .draw_series(LineSeries::new(
            curve.iter().copied(),
            WHITE.stroke_width(1),
        ))
        .map_err(|e| png_err(&e))?;
    root.present().map_err(|e| png_err(&e))
}

/// A perceptual-ish colour map from black through purple and orange to yellow.
pub fn heat(v: f32) -> RGBColor {
    let v = v.clamp(0.0, 1.0);
    let r = (255.0 * (1.5 * v).min(1.0)) as u8;
    let g = (255.0 * (v * v)) as u8;
    let b = (255.0 * (0.6 * (std::f32::consts::PI * v).sin()).max(0.0)) as u8;
    RGBColor(r, g, b)
}
