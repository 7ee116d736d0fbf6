//! A trained model on disk: weights as safetensors, the model info as JSON
//! next to them (what `export` and `eval` load, and what checkpoints write).

use std::path::Path;

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use pour_features::contract::ModelInfo;

use crate::net::{NetConfig, PourNet};

/// A trained model: weights, shape and the constants it was trained with.
pub struct Trained {
    pub varmap: VarMap,
    pub net: PourNet,
    pub info: ModelInfo,
}

impl std::fmt::Debug for Trained {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trained").field("info", &self.info).finish()
    }
}

/// Saves weights (safetensors) and the model info (JSON) side by side.
pub fn save(trained: &Trained, path: &Path) -> anyhow::Result<()> {
    save_weights(&trained.varmap, &trained.info, path)
}

/// As [`save`], from the parts (for checkpoints during training).
pub fn save_weights(varmap: &VarMap, info: &ModelInfo, path: &Path) -> anyhow::Result<()> {
    varmap.save(path)?;
    let meta = serde_json::to_string_pretty(&info.to_metadata())?;
    std::fs::write(path.with_extension("json"), meta)?;
    Ok(())
}

/// Loads what [`save`] wrote.
pub fn load(path: &Path) -> anyhow::Result<Trained> {
    let meta_path = path.with_extension("json");
    let text = std::fs::read_to_string(&meta_path)
        .map_err(|e| anyhow::anyhow!("reading {}: {e}", meta_path.display()))?;
    let meta: std::collections::BTreeMap<String, String> = serde_json::from_str(&text)?;
    let info = ModelInfo::from_metadata(&meta)?;
    let mut varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let net = PourNet::new(
        NetConfig {
            kind: info.kind,
            layers: info.layers,
            hidden: info.hidden,
        },
        vb,
    )?;
    varmap
        .load(path)
        .map_err(|e| anyhow::anyhow!("loading weights {}: {e}", path.display()))?;
    Ok(Trained { varmap, net, info })
}
