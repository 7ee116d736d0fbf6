//! Recorded noise: a WAV file played into the cell (`--noise wav:PATH`).

use std::path::Path;

use pour_sim::noise::{NoiseError, NoiseKind};

use crate::wav_file::read_wav_mono;

/// Parses "ego", "pr2", "babble", "music" or "wav:PATH" (the file is read).
pub fn parse_noise(s: &str) -> Result<NoiseKind, NoiseError> {
    match s.strip_prefix("wav:") {
        Some(path) => read_noise_wav(Path::new(path)),
        None => NoiseKind::parse(s),
    }
}

/// Loads a WAV file as a noise source.
pub fn read_noise_wav(path: &Path) -> Result<NoiseKind, NoiseError> {
    let wav = read_wav_mono(path)
        .map_err(|e| NoiseError::Wav(path.display().to_string(), e.to_string()))?;
    if wav.samples.iter().all(|&x| x == 0.0) {
        return Err(NoiseError::Wav(
            path.display().to_string(),
            "no non-silent samples".into(),
        ));
    }
    Ok(NoiseKind::Wav(wav.samples, wav.sample_rate_hz))
}

#[cfg(test)]
mod tests {
    use std::f64::consts::TAU;

    use pour_sim::noise::NoiseSource;
    use pour_sim::rng::Rng;

    use super::*;

    #[test]
    fn a_wav_file_plays_looped_at_the_microphone_rate() {
        let dir = std::env::temp_dir().join(format!("pour-sim-noise-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("tone.wav");
        let tone: Vec<f32> = (0..8000)
            .map(|i| (TAU * 440.0 * i as f64 / 8000.0).sin() as f32 * 0.5)
            .collect();
        crate::export::write_wav(&path, &tone, 8000).unwrap();
        let kind = parse_noise(&format!("wav:{}", path.display())).unwrap();
        let mut src = NoiseSource::new(kind, 48_000.0, Rng::new(1));
        // Three seconds from a one-second file: it loops, at the right pitch.
        let out: Vec<f64> = (0..144_000).map(|_| src.next_sample(0.0)).collect();
        let crossings = out.windows(2).filter(|w| w[0] <= 0.0 && w[1] > 0.0).count();
        assert!(
            (crossings as f64 - 1320.0).abs() < 10.0,
            "{crossings} upward crossings"
        );
        let rms = (out.iter().map(|x| x * x).sum::<f64>() / out.len() as f64).sqrt();
        assert!((rms - 0.5 / 2f64.sqrt()).abs() < 0.01, "{rms}");
        std::fs::write(dir.join("silent.wav"), b"RIFF").unwrap();
        assert!(read_noise_wav(&dir.join("silent.wav")).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_missing_wav_file_is_a_wav_error() {
        assert!(matches!(
            parse_noise("wav:/nonexistent.wav"),
            Err(NoiseError::Wav(..))
        ));
        assert!(matches!(
            parse_noise("fan"),
            Err(NoiseError::UnknownKind(_))
        ));
    }
}
