//! An LSTM layer with hand-written backpropagation through time on plain
//! `f32` buffers.
//!
//! Why: a 4 s clip is 251 steps, and candle's autograd records a dozen small
//! tensor ops per step and layer; their bookkeeping, not arithmetic, is what
//! made a training step slow. Here the input projection and all weight
//! gradients are single matrix products over the whole clip (ndarray /
//! matrixmultiply), and only the `[B, H] x [H, 4H]` recurrence runs per step.
//! The layout and gate order (i, f, g, o) are PyTorch's, like
//! [`crate::net::Lstm`]; a test checks the gradients against candle's autograd.
//!
//! Buffers are time-major: row `t * batch + b` holds step `t` of clip `b`,
//! and every sequence starts from the zero state (as in training).

use ndarray::linalg::general_mat_mul;
use ndarray::{ArrayView2, ArrayViewMut2};

/// One layer's weights: `w_ih` `[4H, in]`, `w_hh` `[4H, H]`, `bias` `[4H]`
/// (`b_ih + b_hh`), row-major.
#[derive(Debug, Clone)]
pub struct LayerWeights {
    pub input: usize,
    pub hidden: usize,
    pub w_ih: Vec<f32>,
    pub w_hh: Vec<f32>,
    pub bias: Vec<f32>,
}

/// What the backward pass needs from the forward pass.
#[derive(Debug, Clone)]
pub struct LayerTrace {
    pub batch: usize,
    /// The layer's input `[T*B, in]`.
    pub x: Vec<f32>,
    /// Gate activations after their nonlinearity `[T*B, 4H]`.
    pub gates: Vec<f32>,
    /// Cell states `[T*B, H]`.
    pub c: Vec<f32>,
    /// Outputs `[T*B, H]`.
    pub h: Vec<f32>,
}

/// Weight gradients of one layer (shapes as [`LayerWeights`]) and, when
/// asked for, the gradient with respect to the layer's input.
#[derive(Debug, Clone)]
pub struct LayerGrads {
    pub w_ih: Vec<f32>,
    pub w_hh: Vec<f32>,
    pub bias: Vec<f32>,
    pub x: Option<Vec<f32>>,
}

fn view(data: &[f32], rows: usize, cols: usize) -> ArrayView2<'_, f32> {
    ArrayView2::from_shape((rows, cols), data).expect("buffer matches its shape")
}

fn view_mut(data: &mut [f32], rows: usize, cols: usize) -> ArrayViewMut2<'_, f32> {
    ArrayViewMut2::from_shape((rows, cols), data).expect("buffer matches its shape")
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `tanh` through one `exp` (glibc's `tanhf` was a sixth of a training step).
fn tanh(x: f32) -> f32 {
    // Beyond |x| = 15, tanh is +-1 in f32; clamping keeps exp finite.
    2.0 / (1.0 + (-2.0 * x.clamp(-15.0, 15.0)).exp()) - 1.0
}

impl LayerWeights {
    /// Runs the layer over `x` (`[T*B, in]`, time-major) from the zero state.
    pub fn forward(&self, x: Vec<f32>, batch: usize) -> LayerTrace {
        let (hd, g4) = (self.hidden, 4 * self.hidden);
        assert_eq!(x.len() % (batch * self.input), 0, "input is [T*B, in]");
        let n = x.len() / self.input;
        let steps = n / batch;
        let mut gates = vec![0.0f32; n * g4];
        for row in gates.chunks_exact_mut(g4) {
            row.copy_from_slice(&self.bias);
        }
        general_mat_mul(
            1.0,
            &view(&x, n, self.input),
            &view(&self.w_ih, g4, self.input).t(),
            1.0,
            &mut view_mut(&mut gates, n, g4),
        );
        let mut c = vec![0.0f32; n * hd];
        let mut h = vec![0.0f32; n * hd];
        let w_hh_t = view(&self.w_hh, g4, hd).reversed_axes();
        let step_len = batch * hd;
        for t in 0..steps {
            let g_t = &mut gates[t * batch * g4..(t + 1) * batch * g4];
            let (c_before, c_rest) = c.split_at_mut(t * step_len);
            let c_t = &mut c_rest[..step_len];
            let c_prev = (t > 0).then(|| &c_before[(t - 1) * step_len..]);
            let (h_before, h_rest) = h.split_at_mut(t * step_len);
            if t > 0 {
                let h_prev = &h_before[(t - 1) * step_len..];
                general_mat_mul(
                    1.0,
                    &view(h_prev, batch, hd),
                    &w_hh_t,
                    1.0,
                    &mut view_mut(g_t, batch, g4),
                );
            }
            let h_t = &mut h_rest[..step_len];
            for b in 0..batch {
                let g = &mut g_t[b * g4..(b + 1) * g4];
                for j in 0..hd {
                    let i_g = sigmoid(g[j]);
                    let f_g = sigmoid(g[hd + j]);
                    let g_g = tanh(g[2 * hd + j]);
                    let o_g = sigmoid(g[3 * hd + j]);
                    let prev = c_prev.map_or(0.0, |cp| cp[b * hd + j]);
                    let cell = f_g * prev + i_g * g_g;
                    c_t[b * hd + j] = cell;
                    h_t[b * hd + j] = o_g * tanh(cell);
                    g[j] = i_g;
                    g[hd + j] = f_g;
                    g[2 * hd + j] = g_g;
                    g[3 * hd + j] = o_g;
                }
            }
        }
        LayerTrace {
            batch,
            x,
            gates,
            c,
            h,
        }
    }

    /// Backpropagates `dh` (the loss gradient with respect to every output,
    /// `[T*B, H]`) through the whole sequence.
    pub fn backward(&self, trace: &LayerTrace, dh: &[f32], want_dx: bool) -> LayerGrads {
        let (hd, g4, batch) = (self.hidden, 4 * self.hidden, trace.batch);
        let n = trace.h.len() / hd;
        assert_eq!(dh.len(), n * hd, "dh is [T*B, H]");
        let steps = n / batch;
        let step_len = batch * hd;
        let mut da = vec![0.0f32; n * g4];
        let mut dh_next = vec![0.0f32; step_len];
        let mut dc_next = vec![0.0f32; step_len];
        let w_hh = view(&self.w_hh, g4, hd);
        for t in (0..steps).rev() {
            for b in 0..batch {
                let r = t * batch + b;
                let g = &trace.gates[r * g4..(r + 1) * g4];
                let d = &mut da[r * g4..(r + 1) * g4];
                for j in 0..hd {
                    let k = b * hd + j;
                    let (i_g, f_g, g_g, o_g) = (g[j], g[hd + j], g[2 * hd + j], g[3 * hd + j]);
                    let tc = tanh(trace.c[r * hd + j]);
                    let dh_k = dh[r * hd + j] + dh_next[k];
                    let dc = dc_next[k] + dh_k * o_g * (1.0 - tc * tc);
                    let prev = if t > 0 {
                        trace.c[(r - batch) * hd + j]
                    } else {
                        0.0
                    };
                    d[j] = dc * g_g * i_g * (1.0 - i_g);
                    d[hd + j] = dc * prev * f_g * (1.0 - f_g);
                    d[2 * hd + j] = dc * i_g * (1.0 - g_g * g_g);
                    d[3 * hd + j] = dh_k * tc * o_g * (1.0 - o_g);
                    dc_next[k] = dc * f_g;
                }
            }
            if t > 0 {
                let da_t = &da[t * batch * g4..(t + 1) * batch * g4];
                general_mat_mul(
                    1.0,
                    &view(da_t, batch, g4),
                    &w_hh,
                    0.0,
                    &mut view_mut(&mut dh_next, batch, hd),
                );
            }
        }
        let mut w_ih = vec![0.0f32; g4 * self.input];
        general_mat_mul(
            1.0,
            &view(&da, n, g4).t(),
            &view(&trace.x, n, self.input),
            0.0,
            &mut view_mut(&mut w_ih, g4, self.input),
        );
        // Step t's recurrence read h_{t-1}: pair rows t >= 1 of `da` with rows t-1 of `h`.
        let mut w_hh_grad = vec![0.0f32; g4 * hd];
        if steps > 1 {
            let m = n - batch;
            general_mat_mul(
                1.0,
                &view(&da[batch * g4..], m, g4).t(),
                &view(&trace.h[..m * hd], m, hd),
                0.0,
                &mut view_mut(&mut w_hh_grad, g4, hd),
            );
        }
        let mut bias = vec![0.0f32; g4];
        for row in da.chunks_exact(g4) {
            for (acc, v) in bias.iter_mut().zip(row) {
                *acc += v;
            }
        }
        let x = want_dx.then(|| {
            let mut dx = vec![0.0f32; n * self.input];
            general_mat_mul(
                1.0,
                &view(&da, n, g4),
                &view(&self.w_ih, g4, self.input),
                0.0,
                &mut view_mut(&mut dx, n, self.input),
            );
            dx
        });
        LayerGrads {
            w_ih,
            w_hh: w_hh_grad,
            bias,
            x,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn weights(input: usize, hidden: usize, seed: u64) -> LayerWeights {
        let mut rng = pour_sim::rng::Rng::new(seed);
        let mut v = |n: usize| -> Vec<f32> {
            (0..n)
                .map(|_| (rng.uniform(-0.4, 0.4)) as f32)
                .collect::<Vec<_>>()
        };
        LayerWeights {
            input,
            hidden,
            w_ih: v(4 * hidden * input),
            w_hh: v(4 * hidden * hidden),
            bias: v(4 * hidden),
        }
    }

    /// Sum of `h * probe`: a scalar whose gradient with respect to `h` is `probe`.
    fn objective(w: &LayerWeights, x: &[f32], batch: usize, probe: &[f32]) -> f64 {
        let tr = w.forward(x.to_vec(), batch);
        tr.h.iter()
            .zip(probe)
            .map(|(h, p)| f64::from(*h) * f64::from(*p))
            .sum()
    }

    #[test]
    fn gradients_match_finite_differences() {
        let (input, hidden, batch, steps) = (5, 3, 2, 6);
        let w = weights(input, hidden, 1);
        let mut rng = pour_sim::rng::Rng::new(2);
        let x: Vec<f32> = (0..steps * batch * input)
            .map(|_| rng.uniform(-1.0, 1.0) as f32)
            .collect();
        let probe: Vec<f32> = (0..steps * batch * hidden)
            .map(|_| rng.uniform(-1.0, 1.0) as f32)
            .collect();
        let tr = w.forward(x.clone(), batch);
        let g = w.backward(&tr, &probe, true);
        let eps = 1e-2f32;
        let check = |name: &str, analytic: f32, plus: f64, minus: f64| {
            let numeric = (plus - minus) / (2.0 * f64::from(eps));
            assert!(
                (f64::from(analytic) - numeric).abs() < 2e-3 + 1e-2 * numeric.abs(),
                "{name}: analytic {analytic} numeric {numeric}"
            );
        };
        for k in [0, 7, 19, 33, 59] {
            let (mut p, mut m) = (w.clone(), w.clone());
            p.w_ih[k] += eps;
            m.w_ih[k] -= eps;
            let (fp, fm) = (
                objective(&p, &x, batch, &probe),
                objective(&m, &x, batch, &probe),
            );
            check("w_ih", g.w_ih[k], fp, fm);
        }
        for k in [0, 5, 17, 35] {
            let (mut p, mut m) = (w.clone(), w.clone());
            p.w_hh[k] += eps;
            m.w_hh[k] -= eps;
            let (fp, fm) = (
                objective(&p, &x, batch, &probe),
                objective(&m, &x, batch, &probe),
            );
            check("w_hh", g.w_hh[k], fp, fm);
        }
        for k in [0, 4, 11] {
            let (mut p, mut m) = (w.clone(), w.clone());
            p.bias[k] += eps;
            m.bias[k] -= eps;
            let (fp, fm) = (
                objective(&p, &x, batch, &probe),
                objective(&m, &x, batch, &probe),
            );
            check("bias", g.bias[k], fp, fm);
        }
        let dx = g.x.expect("asked for dx");
        for k in [0, 9, 31, 59] {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[k] += eps;
            xm[k] -= eps;
            let (fp, fm) = (
                objective(&w, &xp, batch, &probe),
                objective(&w, &xm, batch, &probe),
            );
            check("x", dx[k], fp, fm);
        }
    }
}
