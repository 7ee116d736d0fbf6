//! Pours as training data: audio at 16 kHz, F/T on the audio's clock, and the
//! true air column at every model frame, read from pour.v1 MCAP files
//! (simulated datasets and recordings share the layout).

use std::path::{Path, PathBuf};

use pour_features::contract::{FT_CHANNELS, FT_PER_FRAME, FT_RATE_HZ, HOP, N_FFT, SAMPLE_RATE_HZ};
use pour_proto::pcm::decode_s16le_into;
use pour_proto::v1::{ContainerSpec, PourMetadata};
use pour_recording::{PourRecording, ReadError};

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("{path}: {problem}")]
    Invalid { path: String, problem: String },
    #[error("no .mcap files in {0}")]
    Empty(String),
    #[error("listing {path}: {source}")]
    List {
        path: String,
        source: std::io::Error,
    },
}

/// One pour, aligned for training.
#[derive(Debug, Clone)]
pub struct Pour {
    pub name: String,
    pub metadata: Option<PourMetadata>,
    /// Mono audio at 16 kHz.
    pub audio: Vec<f32>,
    /// F/T at 500 Hz; `ft[i]` was acquired `i / 500` s after `audio[0]`.
    pub ft: Vec<[f32; FT_CHANNELS]>,
    /// True air column at the completion time of each model frame, mm.
    pub h_air_mm: Vec<f32>,
    /// Liquid was flowing at the source lip at each frame.
    pub flowing: Vec<bool>,
}

impl Pour {
    pub fn frames(&self) -> usize {
        self.h_air_mm.len()
    }

    pub fn container(&self) -> Option<&ContainerSpec> {
        self.metadata.as_ref().and_then(|m| m.container.as_ref())
    }

    pub fn container_id(&self) -> &str {
        self.container().map_or("", |c| c.id.as_str())
    }

    /// Sample ranges of audio and F/T behind frames `start .. start + len`
    /// (what `features::frames::clip_features` needs to rebuild exactly them).
    pub fn clip_ranges(
        &self,
        start: usize,
        len: usize,
    ) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let a0 = (start * HOP).min(self.audio.len());
        let a1 = (start * HOP + len.saturating_sub(1) * HOP + N_FFT).min(self.audio.len());
        let f0 = (start * FT_PER_FRAME).min(self.ft.len());
        let f1 = ((start + len + 1) * FT_PER_FRAME).min(self.ft.len());
        (a0..a1, f0..f1)
    }

    /// Audio and F/T behind frames `start .. start + len`.
    pub fn clip(&self, start: usize, len: usize) -> (&[f32], &[[f32; FT_CHANNELS]]) {
        let (a, f) = self.clip_ranges(start, len);
        (&self.audio[a], &self.ft[f])
    }
}

/// Linear interpolation in a time series sorted by time.
fn interpolate(series: &[(i64, f32)], t: i64) -> f32 {
    let i = series.partition_point(|s| s.0 < t);
    if i == 0 {
        return series[0].1;
    }
    if i >= series.len() {
        return series[series.len() - 1].1;
    }
    let (t0, v0) = series[i - 1];
    let (t1, v1) = series[i];
    let f = (t - t0) as f64 / (t1 - t0).max(1) as f64;
    (f64::from(v0) + f * f64::from(v1 - v0)) as f32
}

/// Reads one pour file.
pub fn load_pour(path: &Path) -> Result<Pour, DataError> {
    let invalid = |problem: String| DataError::Invalid {
        path: path.display().to_string(),
        problem,
    };
    let rec = PourRecording::read(path)?;
    if rec.audio.is_empty() {
        return Err(invalid("no audio".into()));
    }
    if rec.ft.is_empty() {
        return Err(invalid("no force/torque".into()));
    }
    if rec.truth.len() < 2 {
        return Err(invalid(
            "no ground truth (GroundTruth messages) to learn from".into(),
        ));
    }
    // Audio on its sample clock; lost frames become silence.
    let first = &rec.audio[0];
    let t0 = first.first_sample_time_ns;
    let mut audio = Vec::new();
    let mut frame = Vec::new();
    for a in &rec.audio {
        if a.sample_rate_hz != SAMPLE_RATE_HZ {
            return Err(invalid(format!(
                "audio at {} Hz; expected {SAMPLE_RATE_HZ} Hz",
                a.sample_rate_hz
            )));
        }
        decode_s16le_into(&a.pcm_s16le, &mut frame)
            .map_err(|e| invalid(format!("audio frame {}: {e}", a.sequence)))?;
        let at = (a.first_sample_index - first.first_sample_index) as usize;
        if at > audio.len() {
            audio.resize(at, 0.0);
        }
        audio.truncate(at);
        audio.extend_from_slice(&frame);
    }
    // F/T re-indexed to the audio's start; gaps and the lead-in hold the nearest sample.
    let ft_rate = f64::from(FT_RATE_HZ);
    let mut ft: Vec<[f32; FT_CHANNELS]> = Vec::new();
    for b in &rec.ft {
        if (f64::from(b.sample_rate_hz) - ft_rate).abs() > 1e-3 {
            return Err(invalid(format!(
                "F/T at {} Hz; expected {FT_RATE_HZ} Hz",
                b.sample_rate_hz
            )));
        }
        let offset = ((b.first_sample_time_ns - t0) as f64 * ft_rate / 1e9).round() as i64;
        for (j, w) in b.samples.iter().enumerate() {
            let i = offset + j as i64;
            if i < 0 {
                continue;
            }
            let v = w.to_array();
            let i = i as usize;
            let fill = ft.last().copied().unwrap_or(v);
            if i > ft.len() {
                ft.resize(i, fill);
            }
            ft.truncate(i);
            ft.push(v);
        }
    }
    let frames = if audio.len() >= N_FFT {
        (audio.len() - N_FFT) / HOP + 1
    } else {
        0
    };
    if frames == 0 {
        return Err(invalid("audio shorter than one frame".into()));
    }
    let truth: Vec<(i64, f32)> = rec.truth.iter().map(|t| (t.time_ns, t.h_air_mm)).collect();
    let flow: Vec<(i64, f32)> = rec.truth.iter().map(|t| (t.time_ns, t.flow_ml_s)).collect();
    if truth.iter().any(|t| !t.1.is_finite()) {
        return Err(invalid("ground truth holds non-finite values".into()));
    }
    let frame_end = |k: usize| {
        t0 + (((k * HOP + N_FFT) as f64) * 1e9 / f64::from(SAMPLE_RATE_HZ)).round() as i64
    };
    Ok(Pour {
        name: path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
        metadata: rec.metadata,
        h_air_mm: (0..frames)
            .map(|k| interpolate(&truth, frame_end(k)))
            .collect(),
        flowing: (0..frames)
            .map(|k| interpolate(&flow, frame_end(k)) > 0.0)
            .collect(),
        audio,
        ft,
    })
}

/// Every `.mcap` file in a directory, sorted by name.
pub fn list_pours(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let entries = std::fs::read_dir(dir).map_err(|source| DataError::List {
        path: dir.display().to_string(),
        source,
    })?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(DataError::Empty(dir.display().to_string()));
    }
    Ok(files)
}

/// Base seeds [`dataset_name`] tries (the scripts and model cards use 1).
const DATASET_SEEDS: std::ops::RangeInclusive<u64> = 0..=100;

/// The dataset `pours` came from, by name rather than by where it lies on
/// this machine (models record it, so their metadata names no local path):
/// "pour-sim recipe train seed 1" when every pour is of one simulated recipe
/// whose base seed is found, else "pour-sim recipe NAME", else "directory NAME".
pub fn dataset_name(pours: &[Pour], dir: &Path) -> String {
    let recipe = pours
        .first()
        .and_then(|p| p.metadata.as_ref())
        .map(|m| m.recipe.as_str())
        .filter(|r| !r.is_empty())
        .filter(|r| {
            pours
                .iter()
                .all(|p| p.metadata.as_ref().is_some_and(|m| m.recipe == *r))
        });
    let Some(recipe) = recipe else {
        let name = dir.file_name().unwrap_or(dir.as_os_str());
        return format!("directory {}", name.to_string_lossy());
    };
    match pours[0].metadata.as_ref().and_then(base_seed) {
        Some(seed) => format!("pour-sim recipe {recipe} seed {seed}"),
        None => format!("pour-sim recipe {recipe}"),
    }
}

/// The `pour-sim generate --seed` that gives this pour of its recipe.
fn base_seed(meta: &PourMetadata) -> Option<u64> {
    DATASET_SEEDS.into_iter().find(|&seed| {
        pour_sim::dataset::recipe(&meta.recipe, seed, None).is_ok_and(|specs| {
            specs
                .iter()
                .any(|s| s.index == meta.pour_index && s.scenario.seed == meta.seed)
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pour_of(recipe: &str, index: u64, seed: u64) -> Pour {
        Pour {
            name: format!("pour-{index:04}.mcap"),
            metadata: Some(PourMetadata {
                recipe: recipe.into(),
                pour_index: index,
                seed,
                ..Default::default()
            }),
            audio: Vec::new(),
            ft: Vec::new(),
            h_air_mm: Vec::new(),
            flowing: Vec::new(),
        }
    }

    #[test]
    fn dataset_name_is_the_recipe_and_its_seed_not_the_path() {
        let specs = pour_sim::dataset::recipe("train", 1, None).unwrap();
        let pours: Vec<Pour> = specs[..3]
            .iter()
            .map(|s| pour_of("train", s.index, s.scenario.seed))
            .collect();
        let dir = Path::new("/somewhere/data/train");
        assert_eq!(dataset_name(&pours, dir), "pour-sim recipe train seed 1");
        let unknown = [pour_of("train", 0, 12345)];
        assert_eq!(dataset_name(&unknown, dir), "pour-sim recipe train");
        let mixed = [pours[0].clone(), pour_of("heldout", 0, 1)];
        assert_eq!(dataset_name(&mixed, dir), "directory train");
    }
}
