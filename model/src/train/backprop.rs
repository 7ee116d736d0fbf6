//! The gradients of one batch, data-parallel: the clips split into shards,
//! each run through the LSTMs by hand ([`crate::bptt`]) on its own thread,
//! the head and the loss by candle's autograd.

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor, Var};
use pour_features::contract::H_AIR_SCALE_MM;

use super::Batch;
use crate::bptt::{LayerGrads, LayerTrace, LayerWeights};
use crate::net::{PourNet, Warmup, mpnet_loss};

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

#[cfg(test)]
mod tests {
    use candle_core::DType;
    use candle_nn::{VarBuilder, VarMap};
    use pour_features::contract::{AUDIO_BINS, FT_VALUES, ModelKind};

    use super::*;
    use crate::net::NetConfig;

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
