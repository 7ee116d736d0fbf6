//! `pour-sim`: the simulated pouring cell on the command line.
//!
//! - `render`: one pour as a WAV (to listen to) and a spectrogram PNG with
//!   the true resonance drawn over it (to judge realism at a glance).
//! - `generate`: a dataset, one MCAP file per pour, from a recipe.
//! - `export`: any recorded pour as a WAV and a spectrogram PNG.

mod compare;
mod export;
mod generate;
mod render;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Simulated MP-Net pouring cell: datasets, WAV and spectrogram renders"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Simulate one open-loop pour and write `pour.wav` and `spectrogram.png`
    /// (the true first resonance drawn in white) into --out.
    Render(render::RenderArgs),
    /// Generate a dataset: one MCAP file per pour (audio at 16 kHz, F/T,
    /// scale, ground truth and the pour's metadata in the pour.v1 schemas).
    Generate(generate::GenerateArgs),
    /// Write a recorded pour (an MCAP file) as a WAV and a spectrogram PNG,
    /// with the true resonance drawn when the file carries ground truth.
    Export(export::ExportArgs),
    /// Measure real recordings and simulated pours with the same statistics
    /// (resonance salience, harmonics, tilt, clicks, level) and write a
    /// markdown report with spectrograms and where real falls outside.
    CompareReal(compare::CompareArgs),
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Render(a) => render::render(a),
        Command::Generate(a) => generate::generate(a),
        Command::Export(a) => export::export(a),
        Command::CompareReal(a) => compare::compare(a),
    }
}
