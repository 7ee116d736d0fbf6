//! `pour-sim export`: any recorded pour (dataset file or live recording) as a
//! WAV and a spectrogram PNG, with the true resonance when the file has it.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use pour_proto::pcm::decode_s16le_into;
use pour_recording::PourRecording;
use pour_sim_io::export::{write_spectrogram_png, write_wav};

#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// An MCAP file holding one cell's pour.
    file: PathBuf,
    /// Output directory (created if missing).
    #[arg(long, default_value = "out/export")]
    out: PathBuf,
    /// Highest frequency in the spectrogram, Hz.
    #[arg(long, default_value_t = 4000.0)]
    max_hz: f32,
}

pub fn export(a: ExportArgs) -> Result<()> {
    let rec = PourRecording::read(&a.file)?;
    let Some(first) = rec.audio.first() else {
        bail!("{} has no audio", a.file.display());
    };
    let rate = first.sample_rate_hz;
    if rec.audio.iter().any(|f| f.sample_rate_hz != rate) {
        bail!(
            "{}: the audio changes sample rate mid-file",
            a.file.display()
        );
    }
    let t0 = first.first_sample_time_ns;
    let mut audio = Vec::new();
    let mut frame = Vec::new();
    for f in &rec.audio {
        decode_s16le_into(&f.pcm_s16le, &mut frame)
            .with_context(|| format!("audio frame {}", f.sequence))?;
        audio.extend_from_slice(&frame);
    }
    let curve: Vec<(f64, f64)> = rec
        .truth
        .iter()
        .filter(|t| t.flow_ml_s > 0.0 || t.in_flight_ml > 0.0)
        .map(|t| ((t.time_ns - t0) as f64 / 1e9, f64::from(t.f1_hz)))
        .collect();
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let stem = a
        .file
        .file_stem()
        .map_or("pour".into(), |s| s.to_string_lossy().into_owned());
    let wav = a.out.join(format!("{stem}.wav"));
    let png = a.out.join(format!("{stem}.png"));
    write_wav(&wav, &audio, rate)?;
    write_spectrogram_png(&png, &audio, rate, a.max_hz, &curve)?;
    println!(
        "{:.1} s of {rate} Hz audio; wrote {} and {}",
        audio.len() as f64 / f64::from(rate),
        wav.display(),
        png.display()
    );
    Ok(())
}
