//! Seeded initial weights. candle draws `Init` hints from its CPU generator,
//! which cannot be seeded, so two trainings with the same seed started from
//! different weights (and a short test training sometimes barely moved).
//! [`seeded_varmap`] builds the network's variables from our own generator
//! instead, one stream per variable name so the draws do not depend on the
//! order the layers are built in.

use std::sync::Mutex;

use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap, init::NormalOrUniform};
use pour_sim::rng::Rng;

/// A `VarMap` backend whose new variables are drawn from a seeded [`Rng`].
struct SeededVars {
    map: VarMap,
    root: Mutex<Rng>,
}

/// Values of `n` elements drawn for `init` from `rng`, as candle would draw them.
fn draw(init: Init, shape: &Shape, rng: &mut Rng) -> Vec<f32> {
    let n = shape.elem_count();
    let uniform = |lo: f64, up: f64, rng: &mut Rng| -> Vec<f32> {
        (0..n).map(|_| rng.uniform(lo, up) as f32).collect()
    };
    let normal = |mean: f64, std: f64, rng: &mut Rng| -> Vec<f32> {
        (0..n).map(|_| (mean + std * rng.normal()) as f32).collect()
    };
    match init {
        Init::Const(c) => vec![c as f32; n],
        Init::Uniform { lo, up } => uniform(lo, up, rng),
        Init::Randn { mean, stdev } => normal(mean, stdev, rng),
        Init::Kaiming {
            dist,
            fan,
            non_linearity,
        } => {
            let std = non_linearity.gain() / (fan.for_shape(shape) as f64).sqrt();
            match dist {
                NormalOrUniform::Uniform => {
                    let bound = 3f64.sqrt() * std;
                    uniform(-bound, bound, rng)
                }
                NormalOrUniform::Normal => normal(0.0, std, rng),
            }
        }
    }
}

impl SimpleBackend for SeededVars {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let mut vars = self
            .map
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("variable map poisoned".into()))?;
        if let Some(v) = vars.get(name) {
            if v.shape() != &s {
                candle_core::bail!("shape mismatch on {name}: {s:?} <> {:?}", v.shape())
            }
            return Ok(v.as_tensor().clone());
        }
        let mut rng = self
            .root
            .lock()
            .map_err(|_| candle_core::Error::Msg("generator poisoned".into()))?
            .fork(name);
        let values = Tensor::from_vec(draw(h, &s, &mut rng), s, dev)?.to_dtype(dtype)?;
        let var = Var::from_tensor(&values)?;
        let t = var.as_tensor().clone();
        vars.insert(name.to_owned(), var);
        Ok(t)
    }

    fn get_unchecked(&self, _: &str, _: DType, _: &Device) -> Result<Tensor> {
        candle_core::bail!("seeded variables are created with a shape and an init")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.map
            .data()
            .lock()
            .map(|v| v.contains_key(name))
            .unwrap_or(false)
    }
}

/// A variable map and a builder that fills it with weights drawn from `seed`.
pub fn seeded_varmap(seed: u64, dtype: DType, device: &Device) -> (VarMap, VarBuilder<'static>) {
    let map = VarMap::new();
    let backend = SeededVars {
        map: map.clone(),
        root: Mutex::new(Rng::new(seed ^ 0x7765_6967_6874)),
    };
    let vb = VarBuilder::from_backend(Box::new(backend), dtype, device.clone());
    (map, vb)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::{NetConfig, PourNet};
    use pour_features::contract::ModelKind;

    fn weights(seed: u64) -> Vec<(String, Vec<f32>)> {
        let (map, vb) = seeded_varmap(seed, DType::F32, &Device::Cpu);
        PourNet::new(NetConfig::paper(ModelKind::MpNet), vb).unwrap();
        let vars = map.data().lock().unwrap();
        let mut out: Vec<_> = vars
            .iter()
            .map(|(k, v)| (k.clone(), v.flatten_all().unwrap().to_vec1().unwrap()))
            .collect();
        out.sort_by(|a, b| a.0.cmp(&b.0));
        out
    }

    #[test]
    fn a_seed_gives_the_same_weights_and_another_seed_others() {
        let a = weights(5);
        assert_eq!(a, weights(5));
        let b = weights(6);
        let lstm = |w: &[(String, Vec<f32>)]| w.iter().find(|v| v.0 == "lstm.0.weight_ih").cloned();
        assert_ne!(lstm(&a), lstm(&b));
        // The hints are kept: LSTM weights within +-1/sqrt(64), batch-norm
        // scales 1, the output bias 0.5.
        let (_, w) = lstm(&a).unwrap();
        assert!(w.iter().all(|x| x.abs() <= 0.125) && w.iter().any(|x| x.abs() > 0.1));
        let get = |name: &str| a.iter().find(|v| v.0 == name).unwrap().1.clone();
        assert!(get("head.1.bn.weight").iter().all(|x| *x == 1.0));
        assert_eq!(get("head.out.bias"), vec![0.5]);
        let fc = get("head.1.fc.weight");
        let var = fc.iter().map(|x| x * x).sum::<f32>() / fc.len() as f32;
        assert!((var - 2.0 / 64.0).abs() < 0.006, "Kaiming variance {var}");
    }
}
