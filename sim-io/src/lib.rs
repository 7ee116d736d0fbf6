//! The simulator's shell: everything of `pour-sim` that touches files, and
//! the `pour-sim` command. The physics stays pure in `pour_sim`.
//!
//! Layout:
//! - [`record`]: a dataset pour run and written to MCAP.
//! - `export`: a pour as a WAV file and a spectrogram PNG (feature `cli`,
//!   on by default; the agents build without it).
//! - [`container_file`]: user-defined containers in JSON files.
//! - [`noise_file`]: recorded noise from WAV files (`wav:PATH`).
//! - [`wav_file`]: WAV files as mono samples (recordings, noise).
//! - [`sound_stats`]: the statistics of a pour's sound that matter to the
//!   estimator, measured alike on real and simulated sound (`compare-real`).
//! - `src/bin/pour-sim`: the command (`render`, `generate`, `export`).

pub mod container_file;
#[cfg(feature = "cli")]
pub mod export;
pub mod noise_file;
pub mod record;
pub mod sound_stats;
pub mod wav_file;
