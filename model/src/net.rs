//! MP-Net and its baselines in candle: a unidirectional (causal) 2-layer LSTM
//! over the fused frames and the paper's height predictor,
//! FC -> BN -> ReLU -> FC -> BN -> ReLU -> FC -> ReLU, hidden sizes halving,
//! output in [0, 1] scaled to mm.

use candle_core::{D, Result, Tensor};
use candle_nn::{BatchNorm, BatchNormConfig, Init, Linear, Module, ModuleT, VarBuilder};
use pour_features::contract::{AUDIO_BINS, FT_VALUES, H_AIR_SCALE_MM, ModelKind};

use crate::bptt::LayerWeights;

/// Shape of a network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NetConfig {
    pub kind: ModelKind,
    pub layers: usize,
    pub hidden: usize,
}

impl NetConfig {
    /// The reference demo's shape: 2 layers of 64.
    pub fn paper(kind: ModelKind) -> Self {
        Self {
            kind,
            layers: 2,
            hidden: 64,
        }
    }

    /// Values per frame the LSTM reads.
    pub fn input_dim(&self) -> usize {
        match self.kind {
            ModelKind::MpNet => AUDIO_BINS + FT_VALUES,
            ModelKind::ApNet => AUDIO_BINS,
            ModelKind::FtNet => FT_VALUES,
        }
    }
}

/// LSTM state of one layer: `h`, `c` are `[B, hidden]`.
#[derive(Debug, Clone)]
pub struct LstmState {
    pub h: Tensor,
    pub c: Tensor,
}

/// One LSTM layer in PyTorch's layout (gates i, f, g, o; `w_ih` [4H, in],
/// `w_hh` [4H, H], two biases), with the input projection of the whole
/// sequence done in one matrix product before the recurrence.
#[derive(Debug, Clone)]
pub struct Lstm {
    pub w_ih: Tensor,
    pub w_hh: Tensor,
    pub b_ih: Tensor,
    pub b_hh: Tensor,
    pub hidden: usize,
}

impl Lstm {
    fn new(input: usize, hidden: usize, vb: VarBuilder) -> Result<Self> {
        let k = 1.0 / (hidden as f64).sqrt();
        let init = Init::Uniform { lo: -k, up: k };
        Ok(Self {
            w_ih: vb.get_with_hints((4 * hidden, input), "weight_ih", init)?,
            w_hh: vb.get_with_hints((4 * hidden, hidden), "weight_hh", init)?,
            b_ih: vb.get_with_hints(4 * hidden, "bias_ih", init)?,
            b_hh: vb.get_with_hints(4 * hidden, "bias_hh", init)?,
            hidden,
        })
    }

    fn zero_state(&self, b: usize, device: &candle_core::Device) -> Result<LstmState> {
        let z = Tensor::zeros((b, self.hidden), candle_core::DType::F32, device)?;
        Ok(LstmState { h: z.clone(), c: z })
    }

    /// One step per input (`[B, in]` each) -> one output `[B, H]` per step
    /// and the last state. Steps stay separate tensors: slicing a tensor of
    /// the graph per step would make backpropagation quadratic in T.
    fn forward(&self, inputs: &[Tensor], init: &LstmState) -> Result<(Vec<Tensor>, LstmState)> {
        let hd = self.hidden;
        let bias = (&self.b_ih + &self.b_hh)?;
        let w_ih_t = self.w_ih.t()?;
        let w_hh_t = self.w_hh.t()?;
        let mut state = init.clone();
        let mut outputs = Vec::with_capacity(inputs.len());
        for x in inputs {
            let gates = (x.matmul(&w_ih_t)?.broadcast_add(&bias)? + state.h.matmul(&w_hh_t)?)?;
            let ifo = candle_nn::ops::sigmoid(&gates)?;
            let i_g = ifo.narrow(1, 0, hd)?;
            let f_g = ifo.narrow(1, hd, hd)?;
            let o_g = ifo.narrow(1, 3 * hd, hd)?;
            let g_g = gates.narrow(1, 2 * hd, hd)?.tanh()?;
            let c = ((f_g * &state.c)? + (i_g * g_g)?)?;
            let h = (o_g * c.tanh()?)?;
            outputs.push(h.clone());
            state = LstmState { h, c };
        }
        Ok((outputs, state))
    }
}

/// FC -> BN -> ReLU, the head's repeated block.
#[derive(Debug, Clone)]
struct Block {
    fc: Linear,
    bn: BatchNorm,
}

impl Block {
    /// The block's linear layer with its batch norm (inference mode) folded
    /// in: `W' = s W`, `b' = s (b - mean) + beta`, `s = gamma / sqrt(var + eps)`.
    fn folded(&self) -> Result<(Tensor, Tensor)> {
        let w = self.fc.weight();
        let b = match self.fc.bias() {
            Some(b) => b.clone(),
            None => Tensor::zeros(w.dim(0)?, w.dtype(), w.device())?,
        };
        let s = (self.bn.running_var() + self.bn.eps())?.sqrt()?.recip()?;
        let (s, beta) = match self.bn.weight_and_bias() {
            Some((gamma, beta)) => ((s * gamma)?, beta.clone()),
            None => (s.clone(), s.zeros_like()?),
        };
        let w = w.broadcast_mul(&s.unsqueeze(1)?)?;
        let b = ((b - self.bn.running_mean())? * &s)?.add(&beta)?;
        Ok((w, b))
    }

    fn new(i: usize, o: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            fc: candle_nn::linear(i, o, vb.pp("fc"))?,
            bn: candle_nn::batch_norm(o, BatchNormConfig::default(), vb.pp("bn"))?,
        })
    }

    fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        self.bn.forward_t(&self.fc.forward(x)?, train)?.relu()
    }
}

/// The last FC layer: its ReLU output would be dead from the first step if
/// the initial weights made it negative for every input, so the bias starts
/// at 0.5, the middle of the [0, 1] output range.
fn output_layer(inputs: usize, vb: VarBuilder) -> Result<Linear> {
    let bound = 1.0 / (inputs as f64).sqrt();
    let w = vb.get_with_hints(
        (1, inputs),
        "weight",
        Init::Uniform {
            lo: -bound,
            up: bound,
        },
    )?;
    let b = vb.get_with_hints(1, "bias", Init::Const(0.5))?;
    Ok(Linear::new(w, Some(b)))
}

/// A pouring network: encoder LSTMs and the height predictor.
#[derive(Debug, Clone)]
pub struct PourNet {
    pub config: NetConfig,
    pub lstms: Vec<Lstm>,
    block1: Block,
    block2: Block,
    out: Linear,
}

impl PourNet {
    pub fn new(config: NetConfig, vb: VarBuilder) -> Result<Self> {
        let mut lstms = Vec::with_capacity(config.layers);
        for layer in 0..config.layers {
            let input = if layer == 0 {
                config.input_dim()
            } else {
                config.hidden
            };
            lstms.push(Lstm::new(
                input,
                config.hidden,
                vb.pp(format!("lstm.{layer}")),
            )?);
        }
        let h = config.hidden;
        Ok(Self {
            block1: Block::new(h, h / 2, vb.pp("head.1"))?,
            block2: Block::new(h / 2, h / 4, vb.pp("head.2"))?,
            out: output_layer(h / 4, vb.pp("head.out"))?,
            lstms,
            config,
        })
    }

    /// The head as three plain linear layers `(W [out, in], b [out])`, batch
    /// norms folded in, each followed by ReLU (for export).
    pub fn folded_head(&self) -> Result<Vec<(Tensor, Tensor)>> {
        let out_b = match self.out.bias() {
            Some(b) => b.clone(),
            None => Tensor::zeros(1, self.out.weight().dtype(), self.out.weight().device())?,
        };
        Ok(vec![
            self.block1.folded()?,
            self.block2.folded()?,
            (self.out.weight().clone(), out_b),
        ])
    }

    /// The LSTM input for this kind from the two contract inputs.
    pub fn select_input(&self, audio: &Tensor, ft: &Tensor) -> Result<Tensor> {
        match self.config.kind {
            ModelKind::MpNet => Tensor::cat(&[audio, ft], D::Minus1),
            ModelKind::ApNet => Ok(audio.clone()),
            ModelKind::FtNet => Ok(ft.clone()),
        }
    }

    /// Zero state for a batch of `b`.
    pub fn zero_state(&self, b: usize) -> Result<Vec<LstmState>> {
        let device = self.out.weight().device();
        self.lstms.iter().map(|l| l.zero_state(b, device)).collect()
    }

    /// Runs `[B, T, .]` inputs from `state` (zero when `None`); returns the
    /// head's output in [0, 1] units `[B, T]` and the state after the last frame.
    pub fn forward_unit(
        &self,
        audio: &Tensor,
        ft: &Tensor,
        state: Option<&[LstmState]>,
        train: bool,
    ) -> Result<(Tensor, Vec<LstmState>)> {
        let mut x = self.select_input(audio, ft)?;
        let (b, t, _) = x.dims3()?;
        let zero;
        let state = match state {
            Some(s) => s,
            None => {
                zero = self.zero_state(b)?;
                &zero
            }
        };
        // Inputs are data, so slicing them per step costs nothing in backprop.
        let mut steps: Vec<Tensor> = (0..t)
            .map(|i| x.narrow(1, i, 1)?.squeeze(1)?.contiguous())
            .collect::<Result<_>>()?;
        let mut last = Vec::with_capacity(self.lstms.len());
        for (lstm, init) in self.lstms.iter().zip(state) {
            let (y, s) = lstm.forward(&steps, init)?;
            steps = y;
            last.push(s);
        }
        x = Tensor::stack(&steps, 1)?;
        Ok((self.head_unit(&x, train)?, last))
    }

    /// The height predictor on LSTM outputs `[B, T, H]` -> `[B, T]` in [0, 1].
    pub fn head_unit(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let (b, t, _) = x.dims3()?;
        let flat = x.reshape((b * t, self.config.hidden))?;
        let y = self.block1.forward(&flat, train)?;
        let y = self.block2.forward(&y, train)?;
        let y = self.out.forward(&y)?.relu()?;
        y.reshape((b, t))
    }

    /// The LSTM weights as plain buffers for [`crate::bptt`].
    pub fn layer_weights(&self) -> Result<Vec<LayerWeights>> {
        self.lstms
            .iter()
            .map(|l| {
                let (g4, input) = l.w_ih.dims2()?;
                Ok(LayerWeights {
                    input,
                    hidden: g4 / 4,
                    w_ih: l.w_ih.flatten_all()?.to_vec1()?,
                    w_hh: l.w_hh.flatten_all()?.to_vec1()?,
                    bias: (&l.b_ih + &l.b_hh)?.to_vec1()?,
                })
            })
            .collect()
    }

    /// As [`forward_unit`](Self::forward_unit), in mm of air column.
    pub fn forward_mm(
        &self,
        audio: &Tensor,
        ft: &Tensor,
        state: Option<&[LstmState]>,
    ) -> Result<(Tensor, Vec<LstmState>)> {
        let (y, s) = self.forward_unit(audio, ft, state, false)?;
        Ok(((y * f64::from(H_AIR_SCALE_MM))?, s))
    }
}

/// Extra weight on the squared errors of a clip's first frames: a causal
/// network starting from a zero state has heard least there, and those
/// frames are a small share of the loss (`weight` 1: the paper's plain MSE).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Warmup {
    pub frames: usize,
    pub weight: f64,
}

impl Warmup {
    pub const NONE: Self = Self {
        frames: 0,
        weight: 1.0,
    };

    /// Per-frame weights of a `t`-frame clip, scaled to a mean of 1 so the
    /// loss keeps its size and the learning rate its meaning.
    fn frame_weights(&self, t: usize) -> Option<Vec<f32>> {
        if self.frames == 0 || self.weight == 1.0 || t == 0 {
            return None;
        }
        let early = self.frames.min(t);
        let mean = (early as f64 * self.weight + (t - early) as f64) / t as f64;
        Some(
            (0..t)
                .map(|i| (if i < early { self.weight } else { 1.0 } / mean) as f32)
                .collect(),
        )
    }
}

/// MSE (weighted by `warmup`) plus alpha times the summed rises (the air
/// column only shrinks while pouring), both on [0, 1] units; `pred` and
/// `target` are `[B, T]`.
pub fn mpnet_loss(pred: &Tensor, target: &Tensor, alpha: f64, warmup: Warmup) -> Result<Tensor> {
    let t = pred.dim(1)?;
    let sq = (pred - target)?.sqr()?;
    let mse = match warmup.frame_weights(t) {
        Some(w) => sq
            .broadcast_mul(&Tensor::from_vec(w, (1, t), pred.device())?)?
            .mean_all()?,
        None => sq.mean_all()?,
    };
    if t < 2 || alpha == 0.0 {
        return Ok(mse);
    }
    let rise = (pred.narrow(1, 1, t - 1)? - pred.narrow(1, 0, t - 1)?)?.relu()?;
    let mono = rise.sum(1)?.mean_all()?;
    mse + (mono * alpha)?
}

/// The largest |a - b| over two tensors of one shape: how the tests compare
/// two computations that should agree.
#[cfg(test)]
pub(crate) fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .and_then(|d| d.abs()?.max_all()?.to_scalar())
        .unwrap_or_else(|e| panic!("tensors do not compare: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::VarMap;

    fn net(kind: ModelKind) -> PourNet {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        PourNet::new(NetConfig::paper(kind), vb).unwrap()
    }

    #[test]
    fn shapes_follow_the_contract_for_every_kind() {
        let dev = Device::Cpu;
        let audio = Tensor::randn(0f32, 1.0, (3, 20, AUDIO_BINS), &dev).unwrap();
        let ft = Tensor::randn(0f32, 1.0, (3, 20, FT_VALUES), &dev).unwrap();
        for kind in ModelKind::ALL {
            let (y, state) = net(kind).forward_mm(&audio, &ft, None).unwrap();
            assert_eq!(y.dims(), &[3, 20]);
            assert_eq!(state.len(), 2);
            assert_eq!(state[0].h.dims(), &[3, 64]);
            let v: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
            assert!(v.iter().all(|x| x.is_finite() && *x >= 0.0));
        }
    }

    #[test]
    fn running_in_pieces_with_the_state_equals_one_run() {
        let dev = Device::Cpu;
        let n = net(ModelKind::MpNet);
        let audio = Tensor::randn(0f32, 1.0, (2, 30, AUDIO_BINS), &dev).unwrap();
        let ft = Tensor::randn(0f32, 1.0, (2, 30, FT_VALUES), &dev).unwrap();
        let (whole, _) = n.forward_mm(&audio, &ft, None).unwrap();
        let (a, s) = n
            .forward_mm(
                &audio.narrow(1, 0, 11).unwrap(),
                &ft.narrow(1, 0, 11).unwrap(),
                None,
            )
            .unwrap();
        let (b, _) = n
            .forward_mm(
                &audio.narrow(1, 11, 19).unwrap(),
                &ft.narrow(1, 11, 19).unwrap(),
                Some(&s),
            )
            .unwrap();
        let pieces = Tensor::cat(&[a, b], 1).unwrap();
        let diff = max_abs_diff(&whole, &pieces);
        assert!(diff < 1e-4, "{diff}");
    }

    #[test]
    fn the_monotonic_term_charges_only_rises() {
        let dev = Device::Cpu;
        let target = Tensor::new(&[[0.5f32, 0.5, 0.5]], &dev).unwrap();
        let falling = Tensor::new(&[[0.6f32, 0.5, 0.4]], &dev).unwrap();
        let rising = Tensor::new(&[[0.4f32, 0.5, 0.6]], &dev).unwrap();
        let lf: f32 = mpnet_loss(&falling, &target, 0.01, Warmup::NONE)
            .unwrap()
            .to_scalar()
            .unwrap();
        let lr: f32 = mpnet_loss(&rising, &target, 0.01, Warmup::NONE)
            .unwrap()
            .to_scalar()
            .unwrap();
        let mse = (0.01 + 0.0 + 0.01) / 3.0;
        assert!((lf - mse).abs() < 1e-6, "{lf}");
        assert!((lr - (mse + 0.01 * 0.2)).abs() < 1e-6, "{lr}");
    }

    #[test]
    fn the_warmup_weight_charges_early_errors_more_and_keeps_the_mean() {
        let dev = Device::Cpu;
        let target = Tensor::new(&[[0.5f32; 4]], &dev).unwrap();
        let early = Tensor::new(&[[0.7f32, 0.5, 0.5, 0.5]], &dev).unwrap();
        let late = Tensor::new(&[[0.5f32, 0.5, 0.5, 0.3]], &dev).unwrap();
        let loss = |p: &Tensor, w: Warmup| -> f32 {
            mpnet_loss(p, &target, 0.0, w).unwrap().to_scalar().unwrap()
        };
        let w = Warmup {
            frames: 1,
            weight: 3.0,
        };
        // Weights 3, 1, 1, 1 over their mean 1.5: 2 and 2/3.
        assert!((loss(&early, w) - 0.04 * 2.0 / 4.0).abs() < 1e-6);
        assert!((loss(&late, w) - 0.04 * (2.0 / 3.0) / 4.0).abs() < 1e-6);
        assert!((loss(&late, Warmup::NONE) - 0.01).abs() < 1e-6);
        // An even error costs what plain MSE charges.
        let even = Tensor::new(&[[0.6f32; 4]], &dev).unwrap();
        assert!((loss(&even, w) - loss(&even, Warmup::NONE)).abs() < 1e-6);
    }
}
