//! Training: the loop (AdamW on MSE plus the monotonic term, a cosine
//! learning rate, an optional weight average) and its configuration.
//!
//! - [`sampler`]: batches of random clips, and the normalisation constants.
//! - [`backprop`]: a batch's loss and gradients, its clips in parallel shards.
//! - [`checkpoint`]: a trained model saved and loaded (safetensors + JSON).

mod backprop;
mod checkpoint;
mod sampler;

pub use backprop::{loss_and_grads, predict_mm};
pub use checkpoint::{Trained, load, save, save_weights};
pub use sampler::{Batch, LONG_COLUMN_MM, Sampler, measure_normalization};

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use pour_features::contract::{H_AIR_SCALE_MM, ModelInfo, ModelKind, Normalization};
use pour_sim::rng::Rng;

use crate::augment::{NoiseBank, SnrMode};
use crate::data::Pour;
use crate::net::{NetConfig, PourNet, Warmup};

/// How to train one model.
#[derive(Debug, Clone)]
pub struct TrainConfig {
    pub net: NetConfig,
    pub snr: SnrMode,
    pub steps: usize,
    pub batch: usize,
    /// Frames per clip (251: the paper's 4 s).
    pub clip_frames: usize,
    /// Every `long_every`-th batch uses clips `long_factor` times longer, so a
    /// model run statefully over a whole pour stays accurate (0: never).
    pub long_every: usize,
    pub long_factor: usize,
    pub learning_rate: f64,
    /// The cosine decay ends at this fraction of `learning_rate`.
    pub lr_floor: f64,
    /// Decay of an exponential moving average of the weights, which is what
    /// training returns (0: the last weights). Why: accuracy came mostly at
    /// the end of the cosine decay, which points at gradient noise; an
    /// average takes some of it out (tried on MP-Net: no better, see
    /// docs/results/fig7-notes.md).
    pub ema_decay: f64,
    pub alpha: f64,
    /// Extra loss weight on each clip's first frames (see [`Warmup`]).
    pub warmup: Warmup,
    /// Probability that a clip loses its audio or its F/T.
    pub modality_dropout: f64,
    /// Share of clips that start where the air column is at least
    /// [`LONG_COLUMN_MM`]: only the tallest container has such columns, and
    /// models read them low (their estimates shrink towards the middle).
    pub long_column_share: f64,
    pub seed: u64,
    /// Steps between checkpoints (0: none).
    pub checkpoint_every: usize,
}

impl TrainConfig {
    pub fn new(kind: ModelKind) -> Self {
        Self {
            net: NetConfig::paper(kind),
            snr: SnrMode::paper_mixed(),
            steps: 3000,
            batch: 32,
            clip_frames: 251,
            long_every: 4,
            long_factor: 4,
            learning_rate: 2e-3,
            lr_floor: 0.1,
            ema_decay: 0.0,
            alpha: 0.01,
            warmup: Warmup::NONE,
            modality_dropout: 0.0,
            long_column_share: 0.0,
            seed: 1,
            checkpoint_every: 500,
        }
    }
}

/// What a training run reports as it goes.
pub trait Progress {
    fn step(&mut self, step: usize, loss: f32);
    /// Every `checkpoint_every` steps: the weights so far.
    fn checkpoint(&mut self, _step: usize, _weights: &VarMap, _info: &ModelInfo) {}
}

impl Progress for () {
    fn step(&mut self, _: usize, _: f32) {}
}

/// Trains a model from scratch on `pours`.
pub fn train(
    pours: &[Pour],
    cfg: &TrainConfig,
    norm: Normalization,
    recipe: &str,
    progress: &mut dyn Progress,
) -> candle_core::Result<Trained> {
    let device = Device::Cpu;
    let (varmap, vb) = crate::init::seeded_varmap(cfg.seed, DType::F32, &device);
    let net = PourNet::new(cfg.net, vb)?;
    let mut opt = AdamW::new(
        varmap.all_vars(),
        ParamsAdamW {
            lr: cfg.learning_rate,
            weight_decay: 1e-4,
            ..ParamsAdamW::default()
        },
    )?;
    let sampler = Sampler {
        pours,
        cfg,
        norm,
        noise: NoiseBank::new(30.0, cfg.seed ^ 0x006e_6f69_7365),
        device: device.clone(),
    };
    let info = ModelInfo {
        kind: cfg.net.kind,
        version: "1".into(),
        layers: cfg.net.layers,
        hidden: cfg.net.hidden,
        recipe: recipe.to_owned(),
        norm,
        h_air_scale_mm: H_AIR_SCALE_MM,
    };
    let shape_of = |step: usize| {
        let long = cfg.long_every > 0 && step % cfg.long_every == cfg.long_every - 1;
        if long {
            (
                cfg.clip_frames * cfg.long_factor,
                (cfg.batch / cfg.long_factor).max(1),
            )
        } else {
            (cfg.clip_frames, cfg.batch)
        }
    };
    // Checkpoints hold the last weights, so with averaging they say so.
    let checkpoint_info = if cfg.ema_decay > 0.0 {
        ModelInfo {
            recipe: format!("{recipe}; checkpoint of the last weights, not their average"),
            ..info.clone()
        }
    } else {
        info.clone()
    };
    let mut average = (cfg.ema_decay > 0.0)
        .then(|| WeightAverage::new(&varmap))
        .transpose()?;
    // Batches are drawn on their own thread, ahead of the step that uses
    // them (the same sequence as drawing them in line: one rng, in order).
    let (tx, rx) = std::sync::mpsc::sync_channel::<candle_core::Result<Batch>>(2);
    let sampler = &sampler;
    std::thread::scope(|scope| -> candle_core::Result<()> {
        scope.spawn(move || {
            let mut rng = Rng::new(cfg.seed);
            for step in 0..cfg.steps {
                let (frames, batch) = shape_of(step);
                if tx.send(sampler.batch(frames, batch, &mut rng)).is_err() {
                    break;
                }
            }
        });
        for step in 0..cfg.steps {
            opt.set_learning_rate(cosine_lr(cfg, step));
            let b = rx
                .recv()
                .map_err(|_| candle_core::Error::Msg("the batch sampler stopped".into()))??;
            let (loss, grads) = loss_and_grads(&net, &b, cfg.alpha, cfg.warmup)?;
            opt.step(&grads)?;
            if let Some(avg) = average.as_mut() {
                avg.update(cfg.ema_decay)?;
            }
            progress.step(step, loss);
            if cfg.checkpoint_every > 0 && (step + 1) % cfg.checkpoint_every == 0 {
                progress.checkpoint(step + 1, &varmap, &checkpoint_info);
            }
        }
        Ok(())
    })?;
    if let Some(avg) = average {
        avg.install()?;
    }
    Ok(Trained { varmap, net, info })
}

/// Cosine decay from `learning_rate` to `lr_floor` of it over the run.
fn cosine_lr(cfg: &TrainConfig, step: usize) -> f64 {
    let progress = step as f64 / cfg.steps.max(1) as f64;
    let cosine = 0.5 * (1.0 + (std::f64::consts::PI * progress).cos());
    cfg.learning_rate * (cfg.lr_floor + (1.0 - cfg.lr_floor) * cosine)
}

/// An exponential moving average of every variable (batch-norm running
/// statistics included, so they follow the averaged weights).
struct WeightAverage {
    vars: Vec<(Var, Tensor)>,
}

impl WeightAverage {
    fn new(varmap: &VarMap) -> candle_core::Result<Self> {
        let vars = varmap
            .all_vars()
            .into_iter()
            .map(|v| {
                let copy = v.as_tensor().copy()?;
                Ok((v, copy))
            })
            .collect::<candle_core::Result<_>>()?;
        Ok(Self { vars })
    }

    fn update(&mut self, decay: f64) -> candle_core::Result<()> {
        for (var, avg) in &mut self.vars {
            *avg = ((&*avg * decay)? + (var.as_tensor() * (1.0 - decay))?)?;
        }
        Ok(())
    }

    /// Puts the average into the variables.
    fn install(self) -> candle_core::Result<()> {
        for (var, avg) in &self.vars {
            var.set(avg)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use candle_nn::VarBuilder;

    use super::*;

    #[test]
    fn learning_rate_decays_from_the_rate_to_its_floor() {
        let mut cfg = TrainConfig::new(ModelKind::MpNet);
        cfg.steps = 1000;
        cfg.lr_floor = 0.02;
        assert!((cosine_lr(&cfg, 0) - 2e-3).abs() < 1e-12);
        assert!((cosine_lr(&cfg, 500) - 2e-3 * 0.51).abs() < 1e-9);
        assert!((cosine_lr(&cfg, 999) - 4e-5).abs() < 1e-7);
    }

    #[test]
    fn weight_average_is_what_install_leaves_in_the_variables() {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let w = vb
            .get_with_hints(2, "w", candle_nn::Init::Const(0.0))
            .unwrap();
        let var = varmap.all_vars().pop().unwrap();
        let mut avg = WeightAverage::new(&varmap).unwrap();
        for value in [1.0f32, 2.0] {
            var.set(&Tensor::new(&[value, -value], &Device::Cpu).unwrap())
                .unwrap();
            avg.update(0.5).unwrap();
        }
        avg.install().unwrap();
        // 0 -> 0.5 * 0 + 0.5 * 1 = 0.5 -> 0.5 * 0.5 + 0.5 * 2 = 1.25.
        assert_eq!(w.to_vec1::<f32>().unwrap(), [1.25, -1.25]);
    }
}
