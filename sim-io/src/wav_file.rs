//! WAV files read as one channel of samples in [-1, 1]: a microphone's
//! recording, or noise to play into a cell. Any common rate, 8-32 bit
//! integer or float samples, any number of channels (averaged).

use std::path::Path;

/// What reading a WAV file can fail with.
#[derive(Debug, thiserror::Error)]
pub enum WavError {
    #[error("{path}: {message}")]
    Read { path: String, message: String },
    #[error("{path}: no samples")]
    Empty { path: String },
}

/// A mono recording and its rate.
#[derive(Debug, Clone, PartialEq)]
pub struct MonoWav {
    pub samples: Vec<f32>,
    pub sample_rate_hz: u32,
}

/// Reads `path`, averaging its channels; non-finite samples are dropped.
pub fn read_wav_mono(path: &Path) -> Result<MonoWav, WavError> {
    let err = |e: hound::Error| WavError::Read {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let mut reader = hound::WavReader::open(path).map_err(err)?;
    let spec = reader.spec();
    let channels = usize::from(spec.channels.max(1));
    let raw: Vec<f32> = match spec.sample_format {
        hound::SampleFormat::Float => reader
            .samples::<f32>()
            .collect::<Result<_, _>>()
            .map_err(err)?,
        hound::SampleFormat::Int => {
            let scale = (1u64 << (spec.bits_per_sample.clamp(1, 32) - 1)) as f32;
            reader
                .samples::<i32>()
                .map(|s| s.map(|v| v as f32 / scale))
                .collect::<Result<_, _>>()
                .map_err(err)?
        }
    };
    let samples: Vec<f32> = raw
        .chunks(channels)
        .map(|c| c.iter().sum::<f32>() / channels as f32)
        .filter(|x| x.is_finite())
        .collect();
    if samples.is_empty() {
        return Err(WavError::Empty {
            path: path.display().to_string(),
        });
    }
    Ok(MonoWav {
        samples,
        sample_rate_hz: spec.sample_rate,
    })
}
