//! Training: random clips of random pours, noise mixed in before the STFT,
//! MSE plus the monotonic term, AdamW, checkpoints with everything needed to
//! resume or export.

use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use pour_features::contract::{
    AUDIO_BINS, FT_CHANNELS, FT_VALUES, H_AIR_SCALE_MM, ModelInfo, ModelKind, Normalization,
};
use pour_features::frames::{clip_features, mpnet_stft};
use pour_features::stft::to_db;
use pour_sim::rng::Rng;

use crate::augment::{Dropout, NoiseBank, SnrMode};
use crate::bptt::{LayerGrads, LayerTrace, LayerWeights};
use crate::data::Pour;
use crate::net::{NetConfig, PourNet, Warmup, mpnet_loss};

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

/// Normalisation constants measured on (clean) training pours.
pub fn measure_normalization(pours: &[Pour]) -> Normalization {
    let stft = mpnet_stft();
    let (mut a_sum, mut a_sq, mut a_n) = (0.0f64, 0.0f64, 0usize);
    let mut f_sum = [0.0f64; FT_CHANNELS];
    let mut f_sq = [0.0f64; FT_CHANNELS];
    let mut f_n = 0usize;
    for pour in pours.iter().step_by((pours.len() / 60).max(1)) {
        for mut frame in stft.frames(&pour.audio).into_iter().step_by(4) {
            to_db(&mut frame);
            for v in frame {
                a_sum += f64::from(v);
                a_sq += f64::from(v) * f64::from(v);
                a_n += 1;
            }
        }
        for s in pour.ft.iter().step_by(4) {
            for c in 0..FT_CHANNELS {
                f_sum[c] += f64::from(s[c]);
                f_sq[c] += f64::from(s[c]) * f64::from(s[c]);
            }
            f_n += 1;
        }
    }
    let stats = |sum: f64, sq: f64, n: usize| {
        let n = n.max(1) as f64;
        let mean = sum / n;
        (
            mean as f32,
            ((sq / n - mean * mean).max(1e-12)).sqrt() as f32,
        )
    };
    let (audio_mean_db, audio_std_db) = stats(a_sum, a_sq, a_n);
    let mut norm = Normalization {
        audio_mean_db,
        audio_std_db,
        ft_mean: [0.0; FT_CHANNELS],
        ft_std: [1.0; FT_CHANNELS],
    };
    for c in 0..FT_CHANNELS {
        let (m, s) = stats(f_sum[c], f_sq[c], f_n);
        norm.ft_mean[c] = m;
        norm.ft_std[c] = s.max(1e-3);
    }
    norm
}

/// Where [`TrainConfig::long_column_share`]'s clips start, at the least.
pub const LONG_COLUMN_MM: f32 = 120.0;

/// A batch: inputs `[B, T, 257]`, `[B, T, 48]`, targets `[B, T]` in [0, 1].
#[derive(Debug)]
pub struct Batch {
    pub audio: Tensor,
    pub ft: Tensor,
    pub target: Tensor,
}

/// Draws training batches from a set of pours.
#[derive(Debug)]
pub struct Sampler<'a> {
    pub pours: &'a [Pour],
    pub cfg: &'a TrainConfig,
    pub norm: Normalization,
    pub noise: NoiseBank,
    pub device: Device,
}

impl Sampler<'_> {
    /// A batch of `batch` random clips of `frames` frames (noise and dropout per clip).
    pub fn batch(&self, frames: usize, batch: usize, rng: &mut Rng) -> candle_core::Result<Batch> {
        let (cfg, norm, noise, device) = (self.cfg, &self.norm, &self.noise, &self.device);
        let mut audio = Vec::with_capacity(batch * frames * AUDIO_BINS);
        let mut ft = Vec::with_capacity(batch * frames * FT_VALUES);
        let mut target = Vec::with_capacity(batch * frames);
        let silence = (20.0 * pour_features::stft::DB_FLOOR_AMPLITUDE.log10() - norm.audio_mean_db)
            / norm.audio_std_db;
        let mut filled = 0;
        while filled < batch {
            // Drawn once per clip (and only when asked), so other recipes
            // draw the very clips they always did.
            let long_column = cfg.long_column_share > 0.0 && rng.chance(cfg.long_column_share);
            let Some((pour, start)) = self.draw_clip(frames, long_column, rng) else {
                continue;
            };
            let (a, f) = pour.clip(start, frames);
            let mut a = a.to_vec();
            if let Some(snr) = cfg.snr.draw(rng) {
                noise.mix(&mut a, snr, rng);
            }
            let feats = clip_features(&a, f, norm);
            if feats.frames < frames {
                continue;
            }
            match Dropout::draw(cfg.modality_dropout, rng) {
                Dropout::None => {
                    audio.extend_from_slice(&feats.audio[..frames * AUDIO_BINS]);
                    ft.extend_from_slice(&feats.ft[..frames * FT_VALUES]);
                }
                Dropout::Audio => {
                    audio.extend(std::iter::repeat_n(silence, frames * AUDIO_BINS));
                    ft.extend_from_slice(&feats.ft[..frames * FT_VALUES]);
                }
                Dropout::Ft => {
                    audio.extend_from_slice(&feats.audio[..frames * AUDIO_BINS]);
                    ft.extend(std::iter::repeat_n(0.0, frames * FT_VALUES));
                }
            }
            target.extend(
                pour.h_air_mm[start..start + frames]
                    .iter()
                    .map(|h| h / H_AIR_SCALE_MM),
            );
            filled += 1;
        }
        Ok(Batch {
            audio: Tensor::from_vec(audio, (batch, frames, AUDIO_BINS), device)?,
            ft: Tensor::from_vec(ft, (batch, frames, FT_VALUES), device)?,
            target: Tensor::from_vec(target, (batch, frames), device)?,
        })
    }
}

impl Sampler<'_> {
    /// A random pour and clip start; with `long_column`, one whose first
    /// frame's air column is at least [`LONG_COLUMN_MM`] (none if a thousand
    /// draws find no such clip).
    fn draw_clip(&self, frames: usize, long_column: bool, rng: &mut Rng) -> Option<(&Pour, usize)> {
        for _ in 0..1000 {
            let pour = &self.pours[rng.below(self.pours.len())];
            if pour.frames() < frames {
                // Another draw: a long-column clip is drawn until found.
                if long_column {
                    continue;
                }
                return None;
            }
            let start = rng.below(pour.frames() - frames + 1);
            if !long_column || pour.h_air_mm[start] >= LONG_COLUMN_MM {
                return Some((pour, start));
            }
        }
        None
    }
}

/// Clips per batch are split into this many shards, each run through the
/// LSTMs on its own thread (fixed, so a seed gives the same model anywhere).
const SHARDS: usize = 2;

/// One shard's pass through the LSTM stack: each layer's trace.
struct Shard {
    batch: usize,
    traces: Vec<LayerTrace>,
}

impl Shard {
    /// Runs `x` (`[b, T, in]`) through the layers by hand ([`crate::bptt`]).
    fn forward(weights: &[LayerWeights], x: &Tensor) -> candle_core::Result<Shard> {
        let batch = x.dim(0)?;
        let mut input = time_major(x)?;
        let mut traces = Vec::with_capacity(weights.len());
        for w in weights {
            let trace = w.forward(input, batch);
            input = trace.h.clone();
            traces.push(trace);
        }
        Ok(Shard { batch, traces })
    }

    /// The top layer's outputs as `[b, T, H]`.
    fn top(&self, hidden: usize, device: &Device) -> candle_core::Result<Tensor> {
        let h = self.traces.last().map_or(&[][..], |t| &t.h[..]);
        let frames = h.len() / (self.batch * hidden).max(1);
        Tensor::from_slice(h, (frames, self.batch, hidden), device)?
            .transpose(0, 1)?
            .contiguous()
    }

    /// Backpropagates `d_top` (`[b, T, H]`) to weight gradients per layer.
    fn backward(
        &self,
        weights: &[LayerWeights],
        d_top: &Tensor,
    ) -> candle_core::Result<Vec<LayerGrads>> {
        let mut dh = time_major(d_top)?;
        let mut grads = Vec::with_capacity(weights.len());
        for (layer, (w, trace)) in weights.iter().zip(&self.traces).enumerate().rev() {
            let mut g = w.backward(trace, &dh, layer > 0);
            if let Some(dx) = g.x.take() {
                dh = dx;
            }
            grads.push(g);
        }
        grads.reverse();
        Ok(grads)
    }
}

/// `(start, len)` of each shard of a batch of `batch`.
fn shard_ranges(batch: usize) -> Vec<(usize, usize)> {
    let n = SHARDS.min(batch).max(1);
    (0..n)
        .map(|k| (k * batch / n, (k + 1) * batch / n - k * batch / n))
        .collect()
}

/// Runs `f(shard, start, len)` for every shard, each on its own thread, in order.
fn per_shard<T: Send>(
    batch: usize,
    f: impl Fn(usize, usize, usize) -> candle_core::Result<T> + Sync,
) -> candle_core::Result<Vec<T>> {
    let ranges = shard_ranges(batch);
    let f = &f;
    std::thread::scope(|scope| {
        let handles: Vec<_> = ranges
            .iter()
            .enumerate()
            .map(|(k, &(start, len))| scope.spawn(move || f(k, start, len)))
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .map_err(|_| candle_core::Error::Msg("an LSTM shard thread panicked".into()))?
            })
            .collect()
    })
}

/// The kind's input through the LSTM stack: the weights used, each shard's
/// traces, and the top outputs `[B, T, H]`.
fn lstm_stack(
    net: &PourNet,
    audio: &Tensor,
    ft: &Tensor,
) -> candle_core::Result<(Vec<LayerWeights>, Vec<Shard>, Tensor)> {
    let x = net.select_input(audio, ft)?;
    let weights = net.layer_weights()?;
    let shards = per_shard(x.dim(0)?, |_, start, len| {
        Shard::forward(&weights, &x.narrow(0, start, len)?)
    })?;
    let tops = shards
        .iter()
        .map(|s| s.top(net.config.hidden, x.device()))
        .collect::<candle_core::Result<Vec<_>>>()?;
    Ok((weights, shards, Tensor::cat(&tops, 0)?))
}

/// `[B, T, C]` -> time-major `[T*B*C]`.
fn time_major(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.transpose(0, 1)?.contiguous()?.flatten_all()?.to_vec1()
}

/// Inference from a zero state in mm `[B, T]`, as
/// [`PourNet::forward_mm`] but with the fast LSTM.
pub fn predict_mm(net: &PourNet, audio: &Tensor, ft: &Tensor) -> candle_core::Result<Tensor> {
    let (_, _, top) = lstm_stack(net, audio, ft)?;
    net.head_unit(&top, false)? * f64::from(H_AIR_SCALE_MM)
}

/// The loss of one batch and its gradients: the LSTMs by hand
/// ([`crate::bptt`], fast, shards in parallel), the head and the loss by
/// candle's autograd.
pub fn loss_and_grads(
    net: &PourNet,
    b: &Batch,
    alpha: f64,
    warmup: Warmup,
) -> candle_core::Result<(f32, GradStore)> {
    let device = b.target.device();
    let (weights, shards, top) = lstm_stack(net, &b.audio, &b.ft)?;
    let top = Var::from_tensor(&top)?;
    let pred = net.head_unit(top.as_tensor(), true)?;
    let loss = mpnet_loss(&pred, &b.target, alpha, warmup)?;
    let mut grads = loss.backward()?;
    let d_top = grads
        .remove(top.as_tensor())
        .ok_or_else(|| candle_core::Error::Msg("no gradient reached the LSTM output".into()))?;
    let per = per_shard(d_top.dim(0)?, |k, start, len| {
        shards[k].backward(&weights, &d_top.narrow(0, start, len)?)
    })?;
    for (layer, (lstm, w)) in net.lstms.iter().zip(&weights).enumerate() {
        let g4 = 4 * w.hidden;
        let sum = |pick: fn(&LayerGrads) -> &Vec<f32>| -> Vec<f32> {
            let mut acc = pick(&per[0][layer]).clone();
            for shard in &per[1..] {
                for (a, v) in acc.iter_mut().zip(pick(&shard[layer])) {
                    *a += v;
                }
            }
            acc
        };
        grads.insert(
            &lstm.w_ih,
            Tensor::from_vec(sum(|g| &g.w_ih), (g4, w.input), device)?,
        );
        grads.insert(
            &lstm.w_hh,
            Tensor::from_vec(sum(|g| &g.w_hh), (g4, w.hidden), device)?,
        );
        let bias = Tensor::from_vec(sum(|g| &g.bias), g4, device)?;
        grads.insert(&lstm.b_ih, bias.clone());
        grads.insert(&lstm.b_hh, bias);
    }
    Ok((loss.to_scalar::<f32>()?, grads))
}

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

#[cfg(test)]
mod tests {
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

    /// A pour of `frames` frames whose air column falls linearly from `from_mm` to `to_mm`.
    fn ramp_pour(frames: usize, from_mm: f32, to_mm: f32) -> Pour {
        let step = (to_mm - from_mm) / (frames - 1) as f32;
        Pour {
            name: format!("ramp {from_mm}-{to_mm}"),
            metadata: None,
            audio: vec![
                0.0;
                (frames - 1) * pour_features::contract::HOP + pour_features::contract::N_FFT
            ],
            ft: vec![[0.0; FT_CHANNELS]; (frames + 1) * pour_features::contract::FT_PER_FRAME],
            h_air_mm: (0..frames).map(|k| from_mm + step * k as f32).collect(),
            flowing: vec![true; frames],
        }
    }

    /// The air column (mm) at the first frame of every clip of a batch.
    fn clip_starts_mm(share: f64, pours: &[Pour]) -> Vec<f32> {
        let mut cfg = TrainConfig::new(ModelKind::MpNet);
        cfg.snr = SnrMode::Clean;
        cfg.long_column_share = share;
        let sampler = Sampler {
            pours,
            cfg: &cfg,
            norm: measure_normalization(pours),
            noise: NoiseBank::new(1.0, 1),
            device: Device::Cpu,
        };
        let b = sampler.batch(20, 64, &mut Rng::new(3)).unwrap();
        let first = b.target.narrow(1, 0, 1).unwrap().flatten_all().unwrap();
        first
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|u| u * H_AIR_SCALE_MM)
            .collect()
    }

    #[test]
    fn long_column_share_starts_that_share_of_clips_in_long_air_columns() {
        // One short pour (skipped for 20-frame clips), a shallow one that never
        // has a long column, and a tall one with a fifth of its frames above 120 mm.
        let pours = [
            ramp_pour(10, 150.0, 140.0),
            ramp_pour(200, 60.0, 20.0),
            ramp_pour(200, 145.0, 20.0),
        ];
        let long = |mm: &[f32]| mm.iter().filter(|h| **h >= LONG_COLUMN_MM).count();
        let even = clip_starts_mm(0.0, &pours);
        let all_long = clip_starts_mm(1.0, &pours);
        assert_eq!(even.len(), 64);
        assert!(long(&even) < 20, "{} of 64 clips start long", long(&even));
        assert_eq!(long(&all_long), 64, "{all_long:?}");
        let half = long(&clip_starts_mm(0.5, &pours));
        assert!(
            (24..=48).contains(&half),
            "{half} of 64 with a share of 0.5"
        );
    }

    #[test]
    fn hand_written_gradients_equal_candle_autograd() {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
        let net = PourNet::new(NetConfig::paper(ModelKind::MpNet), vb).unwrap();
        let (batch, frames) = (3, 9);
        let warmup = Warmup {
            frames: 3,
            weight: 2.0,
        };
        let b = Batch {
            audio: Tensor::randn(0f32, 1.0, (batch, frames, AUDIO_BINS), &dev).unwrap(),
            ft: Tensor::randn(0f32, 1.0, (batch, frames, FT_VALUES), &dev).unwrap(),
            target: Tensor::rand(0f32, 1.0, (batch, frames), &dev).unwrap(),
        };
        let fast_mm = predict_mm(&net, &b.audio, &b.ft).unwrap();
        let (candle_mm, _) = net.forward_mm(&b.audio, &b.ft, None).unwrap();
        let diff = crate::net::max_abs_diff(&fast_mm, &candle_mm);
        assert!(diff < 1e-3, "inference differs by {diff} mm");
        let (fast_loss, fast) = loss_and_grads(&net, &b, 0.01, warmup).unwrap();
        let (pred, _) = net.forward_unit(&b.audio, &b.ft, None, true).unwrap();
        let loss = mpnet_loss(&pred, &b.target, 0.01, warmup).unwrap();
        let reference = loss.backward().unwrap();
        assert!((fast_loss - loss.to_scalar::<f32>().unwrap()).abs() < 1e-5);
        let mut compared = 0;
        for var in varmap.all_vars() {
            let t = var.as_tensor();
            // Batch-norm running statistics live in the varmap but take no gradient.
            let Some(r) = reference.get(t) else {
                assert!(fast.get(t).is_none());
                continue;
            };
            let a = fast.get(t).expect("every trained parameter has a gradient");
            let scale: f32 = r.abs().unwrap().max_all().unwrap().to_scalar().unwrap();
            let diff = crate::net::max_abs_diff(a, r);
            assert!(
                // A bias before batch norm has a zero gradient up to rounding.
                diff <= 1e-4 * scale + 1e-6,
                "shape {:?}: diff {diff}, scale {scale}",
                t.dims()
            );
            compared += 1;
        }
        // 4 per LSTM layer, 4 per head block (fc, bn), 2 for the output layer.
        assert_eq!(compared, 2 * 4 + 2 * 4 + 2);
    }
}
