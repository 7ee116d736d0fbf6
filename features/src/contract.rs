//! The model contract: tensor names and shapes, feature geometry, and the
//! metadata keys through which a model file carries everything needed to
//! feed it (see `docs/model-contract.md`). Training, export and serving all
//! read these constants; nothing else spells them.

use std::collections::BTreeMap;

/// Rate of the audio the features are computed at, Hz.
pub const SAMPLE_RATE_HZ: u32 = 16_000;
/// STFT size and hop at that rate (32 ms window, 16 ms hop).
pub const N_FFT: usize = 512;
pub const HOP: usize = 256;
/// Magnitude bins per frame.
pub const AUDIO_BINS: usize = N_FFT / 2 + 1;
/// Force/torque: channels, samples per 16 ms frame at 500 Hz, values per frame.
pub const FT_RATE_HZ: u32 = 500;
pub const FT_CHANNELS: usize = 6;
pub const FT_PER_FRAME: usize = 8;
pub const FT_VALUES: usize = FT_CHANNELS * FT_PER_FRAME;
/// Early fusion: values per model frame.
pub const FRAME_VALUES: usize = AUDIO_BINS + FT_VALUES;
/// The paper's output scale: the head's [0, 1] output times this, mm.
pub const H_AIR_SCALE_MM: f32 = 150.0;

/// ONNX tensor names.
pub mod tensors {
    /// f32 [B, T, 257], normalised dB spectrogram frames.
    pub const AUDIO: &str = "audio";
    /// f32 [B, T, 48], normalised F/T frames, channel-major (6 x 8).
    pub const FT: &str = "ft";
    /// f32 [layers, B, hidden], LSTM state in.
    pub const H0: &str = "h0";
    pub const C0: &str = "c0";
    /// f32 [B, T], estimated air column, mm.
    pub const H_AIR_MM: &str = "h_air_mm";
    /// f32 [layers, B, hidden], LSTM state out.
    pub const HN: &str = "hn";
    pub const CN: &str = "cn";
}

/// Metadata keys of a model file.
pub mod keys {
    pub const KIND: &str = "pour.model.kind";
    pub const VERSION: &str = "pour.model.version";
    pub const LAYERS: &str = "pour.model.layers";
    pub const HIDDEN: &str = "pour.model.hidden";
    pub const RECIPE: &str = "pour.model.recipe";
    pub const SAMPLE_RATE: &str = "pour.features.sample_rate_hz";
    pub const N_FFT: &str = "pour.features.n_fft";
    pub const HOP: &str = "pour.features.hop";
    pub const DB_FLOOR: &str = "pour.features.db_floor_amplitude";
    pub const FT_RATE: &str = "pour.features.ft_rate_hz";
    pub const FT_PER_FRAME: &str = "pour.features.ft_per_frame";
    pub const AUDIO_MEAN: &str = "pour.norm.audio_mean_db";
    pub const AUDIO_STD: &str = "pour.norm.audio_std_db";
    pub const FT_MEAN: &str = "pour.norm.ft_mean";
    pub const FT_STD: &str = "pour.norm.ft_std";
    pub const H_AIR_SCALE: &str = "pour.model.h_air_scale_mm";
}

/// Which inputs a model listens to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ModelKind {
    /// Audio and F/T, early fusion.
    MpNet,
    /// Audio only (the F/T input is present but ignored).
    ApNet,
    /// F/T only (the audio input is present but ignored).
    FtNet,
}

impl ModelKind {
    pub const ALL: [ModelKind; 3] = [ModelKind::MpNet, ModelKind::ApNet, ModelKind::FtNet];

    pub fn name(self) -> &'static str {
        match self {
            ModelKind::MpNet => "mpnet",
            ModelKind::ApNet => "apnet",
            ModelKind::FtNet => "ftnet",
        }
    }

    pub fn parse(s: &str) -> Option<ModelKind> {
        ModelKind::ALL.into_iter().find(|k| k.name() == s)
    }

    pub fn uses_audio(self) -> bool {
        self != ModelKind::FtNet
    }

    pub fn uses_ft(self) -> bool {
        self != ModelKind::ApNet
    }
}

/// Normalisation constants: (x - mean) / std, per input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normalization {
    pub audio_mean_db: f32,
    pub audio_std_db: f32,
    pub ft_mean: [f32; FT_CHANNELS],
    pub ft_std: [f32; FT_CHANNELS],
}

impl Normalization {
    /// The MP-Net reference configuration (recorded on the authors' cell).
    pub const PAPER: Normalization = Normalization {
        audio_mean_db: -29.5745,
        audio_std_db: 13.0787,
        ft_mean: [-0.8145, -27.8388, 19.2890, -0.4812, -0.9128, 0.0077],
        ft_std: [2.7483, 3.4679, 2.1909, 0.1906, 0.1407, 0.1319],
    };
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ContractError {
    #[error("model metadata lacks {0:?}")]
    Missing(&'static str),
    #[error("model metadata {key:?} = {value:?} is not valid: {why}")]
    Invalid {
        key: &'static str,
        value: String,
        why: &'static str,
    },
    #[error(
        "model metadata {key:?} = {value} does not match this build's feature code ({expected})"
    )]
    Mismatch {
        key: &'static str,
        value: String,
        expected: String,
    },
}

/// Everything a model file says about how to feed it.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    pub kind: ModelKind,
    pub version: String,
    pub layers: usize,
    pub hidden: usize,
    pub recipe: String,
    pub norm: Normalization,
    pub h_air_scale_mm: f32,
}

fn join(xs: &[f32]) -> String {
    xs.iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

impl ModelInfo {
    /// The metadata properties written into a model file.
    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let pairs: [(&str, String); 16] = [
            (keys::KIND, self.kind.name().into()),
            (keys::VERSION, self.version.clone()),
            (keys::LAYERS, self.layers.to_string()),
            (keys::HIDDEN, self.hidden.to_string()),
            (keys::RECIPE, self.recipe.clone()),
            (keys::SAMPLE_RATE, SAMPLE_RATE_HZ.to_string()),
            (keys::N_FFT, N_FFT.to_string()),
            (keys::HOP, HOP.to_string()),
            (keys::DB_FLOOR, crate::stft::DB_FLOOR_AMPLITUDE.to_string()),
            (keys::FT_RATE, FT_RATE_HZ.to_string()),
            (keys::FT_PER_FRAME, FT_PER_FRAME.to_string()),
            (keys::AUDIO_MEAN, self.norm.audio_mean_db.to_string()),
            (keys::AUDIO_STD, self.norm.audio_std_db.to_string()),
            (keys::FT_MEAN, join(&self.norm.ft_mean)),
            (keys::FT_STD, join(&self.norm.ft_std)),
            (keys::H_AIR_SCALE, self.h_air_scale_mm.to_string()),
        ];
        pairs.into_iter().map(|(k, v)| (k.to_owned(), v)).collect()
    }

    /// Reads and checks the metadata of a model file: every key present,
    /// the feature geometry equal to this build's, the constants finite.
    pub fn from_metadata(meta: &BTreeMap<String, String>) -> Result<Self, ContractError> {
        let get = |key: &'static str| {
            meta.get(key)
                .map(String::as_str)
                .ok_or(ContractError::Missing(key))
        };
        let invalid = |key: &'static str, value: &str, why| ContractError::Invalid {
            key,
            value: value.to_owned(),
            why,
        };
        let number = |key: &'static str| -> Result<f32, ContractError> {
            let v = get(key)?;
            v.parse::<f32>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| invalid(key, v, "not a finite number"))
        };
        let count = |key: &'static str| -> Result<usize, ContractError> {
            let v = get(key)?;
            v.parse::<usize>()
                .ok()
                .filter(|&n| n > 0)
                .ok_or_else(|| invalid(key, v, "not a positive integer"))
        };
        let must_equal = |key: &'static str, expected: f64| -> Result<(), ContractError> {
            let v = number(key)?;
            if (f64::from(v) - expected).abs() > 1e-9 * expected.abs().max(1.0) {
                return Err(ContractError::Mismatch {
                    key,
                    value: v.to_string(),
                    expected: expected.to_string(),
                });
            }
            Ok(())
        };
        must_equal(keys::SAMPLE_RATE, f64::from(SAMPLE_RATE_HZ))?;
        must_equal(keys::N_FFT, N_FFT as f64)?;
        must_equal(keys::HOP, HOP as f64)?;
        must_equal(keys::DB_FLOOR, f64::from(crate::stft::DB_FLOOR_AMPLITUDE))?;
        must_equal(keys::FT_RATE, f64::from(FT_RATE_HZ))?;
        must_equal(keys::FT_PER_FRAME, FT_PER_FRAME as f64)?;
        let six =
            |key: &'static str, positive: bool| -> Result<[f32; FT_CHANNELS], ContractError> {
                let v = get(key)?;
                let xs: Vec<f32> = v.split(',').filter_map(|x| x.trim().parse().ok()).collect();
                let ok = xs.len() == FT_CHANNELS
                    && xs.iter().all(|x| x.is_finite() && (!positive || *x > 0.0));
                if !ok {
                    return Err(invalid(
                        key,
                        v,
                        "needs 6 finite comma-separated numbers (std > 0)",
                    ));
                }
                let mut out = [0.0; FT_CHANNELS];
                out.copy_from_slice(&xs);
                Ok(out)
            };
        let kind_s = get(keys::KIND)?;
        let kind = ModelKind::parse(kind_s)
            .ok_or_else(|| invalid(keys::KIND, kind_s, "not mpnet, apnet or ftnet"))?;
        let audio_std_db = number(keys::AUDIO_STD)?;
        if audio_std_db <= 0.0 {
            return Err(invalid(
                keys::AUDIO_STD,
                &audio_std_db.to_string(),
                "must be positive",
            ));
        }
        Ok(ModelInfo {
            kind,
            version: get(keys::VERSION)?.to_owned(),
            layers: count(keys::LAYERS)?,
            hidden: count(keys::HIDDEN)?,
            recipe: get(keys::RECIPE)?.to_owned(),
            norm: Normalization {
                audio_mean_db: number(keys::AUDIO_MEAN)?,
                audio_std_db,
                ft_mean: six(keys::FT_MEAN, false)?,
                ft_std: six(keys::FT_STD, true)?,
            },
            h_air_scale_mm: number(keys::H_AIR_SCALE)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info() -> ModelInfo {
        ModelInfo {
            kind: ModelKind::MpNet,
            version: "1".into(),
            layers: 2,
            hidden: 64,
            recipe: "train".into(),
            norm: Normalization::PAPER,
            h_air_scale_mm: H_AIR_SCALE_MM,
        }
    }

    #[test]
    fn metadata_round_trips() {
        let m = info().to_metadata();
        assert_eq!(ModelInfo::from_metadata(&m).unwrap(), info());
    }

    #[test]
    fn broken_metadata_names_what_is_wrong() {
        let mut m = info().to_metadata();
        m.remove(keys::FT_STD);
        assert_eq!(
            ModelInfo::from_metadata(&m),
            Err(ContractError::Missing(keys::FT_STD))
        );
        let mut m = info().to_metadata();
        m.insert(keys::N_FFT.into(), "1024".into());
        let e = ModelInfo::from_metadata(&m).unwrap_err();
        assert!(
            matches!(
                e,
                ContractError::Mismatch {
                    key: keys::N_FFT,
                    ..
                }
            ),
            "{e}"
        );
        let mut m = info().to_metadata();
        m.insert(keys::KIND.into(), "resnet".into());
        assert!(
            ModelInfo::from_metadata(&m)
                .unwrap_err()
                .to_string()
                .contains("resnet")
        );
        let mut m = info().to_metadata();
        m.insert(keys::FT_STD.into(), "1,2,3".into());
        assert!(matches!(
            ModelInfo::from_metadata(&m),
            Err(ContractError::Invalid { .. })
        ));
        let mut m = info().to_metadata();
        m.insert(keys::AUDIO_MEAN.into(), "NaN".into());
        assert!(matches!(
            ModelInfo::from_metadata(&m),
            Err(ContractError::Invalid { .. })
        ));
    }
}
