//! `pour-sim`: render simulated pours to listen to and look at.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use pour_sim::{Cell, Container, Liquid, NoiseConfig, OpenLoop, Scenario, SourceKind, StepOutput};
use pour_sim_io::container_file::read_container;
use pour_sim_io::export::{write_spectrogram_png, write_wav};
use pour_sim_io::noise_file::parse_noise;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Simulated MP-Net pouring cell: render pours as WAV and spectrogram PNG"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Simulate one open-loop pour and write `pour.wav` and `spectrogram.png`
    /// (the true first resonance drawn in white) into --out.
    Render(RenderArgs),
}

#[derive(clap::Args, Debug)]
pub struct RenderArgs {
    /// Built-in container 1-9 (or c1-c9), or a path to a container JSON file.
    #[arg(long, default_value = "1")]
    container: String,
    /// water, orange_juice or milk.
    #[arg(long, default_value = "water")]
    liquid: String,
    /// Source container S1, S2 or S3.
    #[arg(long, default_value = "S1")]
    source: String,
    /// Pour through a spout.
    #[arg(long)]
    spout: bool,
    /// Bottle mouth above the scale plane, mm (160-310).
    #[arg(long, default_value_t = 310.0)]
    height: f64,
    /// Stop when the target is this fraction full.
    #[arg(long, default_value_t = 0.9)]
    fill: f64,
    /// Noise kind (ego, pr2, babble, music, wav:PATH); clean if absent.
    #[arg(long)]
    noise: Option<String>,
    /// SNR of the noise, dB.
    #[arg(long, default_value_t = 5.0)]
    snr: f64,
    /// Microphone rate, 44100 or 48000 Hz.
    #[arg(long, default_value_t = 44_100)]
    rate: u32,
    /// Seconds to simulate.
    #[arg(long, default_value_t = 45.0)]
    seconds: f64,
    /// Highest frequency in the spectrogram, Hz.
    #[arg(long, default_value_t = 5000.0)]
    max_hz: f32,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory (created if missing).
    #[arg(long, default_value = "out/render")]
    out: PathBuf,
}

/// A built-in container by number, or a container JSON file.
pub fn container(spec: &str) -> Result<Container> {
    match Container::builtin_by_name(spec) {
        Ok(c) => Ok(c),
        Err(_) => Ok(read_container(std::path::Path::new(spec))?),
    }
}

pub fn render(a: RenderArgs) -> Result<()> {
    let mut s = Scenario::new(container(&a.container)?, a.seed);
    s.liquid = Liquid::by_name(&a.liquid)?;
    s.source = SourceKind::parse(&a.source)
        .with_context(|| format!("unknown source {:?}; known: S1, S2, S3", a.source))?;
    s.spout = a.spout;
    s.pour_height_mm = a.height;
    s.mic_rate_hz = a.rate;
    if let Some(kind) = &a.noise {
        s.noise = Some(NoiseConfig {
            kind: parse_noise(kind)?,
            snr_db: a.snr,
            speaker_distances_m: vec![1.0],
        });
    }
    let mut cell = Cell::new(s)?;
    let mut driver = OpenLoop::new(0.5, a.fill);
    let mut out = StepOutput::default();
    let mut audio = Vec::new();
    let mut curve = Vec::new();
    let steps = (a.seconds * 64.0) as usize;
    for _ in 0..steps {
        driver.drive(&mut cell);
        cell.step(1.0 / 64.0, &mut out);
        audio.extend_from_slice(&out.audio);
        if out.truth.flow_ml_s > 0.0 || out.truth.in_flight_ml > 0.0 {
            curve.push((out.truth.time_s, out.truth.f1_hz));
        }
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let wav = a.out.join("pour.wav");
    let png = a.out.join("spectrogram.png");
    write_wav(&wav, &audio, a.rate)?;
    write_spectrogram_png(&png, &audio, a.rate, a.max_hz, &curve)?;
    let t = cell.truth();
    println!(
        "{}: poured {:.0} ml, final H_a {:.1} mm; wrote {} and {}",
        cell.scenario().container.name,
        t.target_volume_ml,
        t.h_air_mm,
        wav.display(),
        png.display()
    );
    Ok(())
}
