//! How one frame's power spectrum is estimated: one Hann window, or the
//! average of K sine tapers (a multitaper estimate).
//!
//! Why several tapers: a resonance driven by turbulence is narrowband noise,
//! and one window's periodogram of it scatters by 100 % from bin to bin (a
//! chi-square with 2 degrees of freedom), so its peak wanders by a good part
//! of the resonance's width from frame to frame. K orthogonal tapers give K
//! nearly independent looks at the same samples; their mean scatters by
//! 1/sqrt(K) for a resolution a little coarser than Hann's.
//!
//! Why sine tapers: taper k, sin(pi k (n + 1) / (N + 1)), is two complex
//! exponentials, so its spectrum on a grid of 1 / (2 (N + 1)) cycles is the
//! difference of the rectangular window's spectrum k bins either side
//! (Riedel and Sidorenko, 1995). One zero-padded FFT of the unwindowed
//! samples gives every taper; what K costs is a few multiply-adds per bin.

use std::sync::Arc;

use realfft::num_complex::Complex32;

/// The window applied before the FFT, and how bins become power.
#[derive(Debug, Clone)]
pub(crate) enum Taper {
    Hann(Arc<[f32]>),
    /// K sine tapers: `phase[k - 1]` is exp(i pi k / (N + 1)).
    Sine {
        phase: Arc<[Complex32]>,
    },
}

impl Taper {
    /// `tapers` 0 is one Hann window of `window` samples; K > 0 sine tapers
    /// need `fft_len` = 2 (`window` + 1) (checked by the plan).
    pub(crate) fn new(tapers: usize, window: usize) -> Self {
        if tapers == 0 {
            return Self::Hann(crate::stft::hann_window(window));
        }
        let step = std::f64::consts::PI / (window + 1) as f64;
        let phase = (1..=tapers)
            .map(|k| {
                let (s, c) = (k as f64 * step).sin_cos();
                Complex32::new(c as f32, s as f32)
            })
            .collect();
        Self::Sine { phase }
    }

    /// Copies `samples` into the FFT's input, windowed when one window is
    /// the estimate, and zero-pads the rest.
    pub(crate) fn load(&self, samples: &[f32], input: &mut [f32]) {
        let n = samples.len();
        match self {
            Self::Hann(w) => {
                for ((x, &v), &w) in input.iter_mut().zip(samples).zip(w.iter()) {
                    *x = v * w;
                }
            }
            Self::Sine { .. } => input[..n].copy_from_slice(samples),
        }
        input[n..].fill(0.0);
    }

    /// The power of every bin from the FFT's output.
    pub(crate) fn power(&self, spectrum: &[Complex32], power: &mut [f32]) {
        match self {
            Self::Hann(_) => {
                for (p, c) in power.iter_mut().zip(spectrum) {
                    *p = c.norm_sqr();
                }
            }
            Self::Sine { phase } => sine_power(phase, spectrum, power),
        }
    }
}

/// The mean power of K sine tapers from one FFT: bin m is the difference
/// of its neighbours m - k and m + k turned by taper k's phase. The edges
/// fold by the real signal's symmetry; the interior, where no neighbour
/// folds, runs as a plain loop over the spectrum (the tracker's hot loop).
fn sine_power(phase: &[Complex32], spectrum: &[Complex32], power: &mut [f32]) {
    let last = spectrum.len() - 1;
    let k_max = phase.len();
    // Bin m's neighbour m + j, folded: X[-j] = conj X[j], X[L - j] = conj X[j].
    let at = |j: isize| -> Complex32 {
        if j < 0 {
            spectrum[(-j) as usize].conj()
        } else if j as usize > last {
            spectrum[2 * last - j as usize].conj()
        } else {
            spectrum[j as usize]
        }
    };
    let scale = 0.25 / k_max as f32;
    let folded = |m: usize| -> f32 {
        let m = m as isize;
        let mut sum = 0.0;
        for (k, &e) in phase.iter().enumerate() {
            let k = k as isize + 1;
            sum += (e * at(m - k) - e.conj() * at(m + k)).norm_sqr();
        }
        sum * scale
    };
    let n = power.len().min(spectrum.len());
    if n <= 2 * k_max {
        for (m, p) in power[..n].iter_mut().enumerate() {
            *p = folded(m);
        }
        return;
    }
    for m in (0..k_max).chain(n - k_max..n) {
        power[m] = folded(m);
    }
    let interior = &mut power[k_max..n - k_max];
    interior.fill(0.0);
    for (k, &e) in phase.iter().enumerate() {
        let k = k + 1;
        let below = &spectrum[k_max - k..];
        let above = &spectrum[k_max + k..];
        for ((p, &lo), &hi) in interior.iter_mut().zip(below).zip(above) {
            *p += (e * lo - e.conj() * hi).norm_sqr();
        }
    }
    for p in interior {
        *p *= scale;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use realfft::RealFftPlanner;

    /// The shortcut is each taper's own windowed FFT, averaged.
    #[test]
    fn sine_tapers_from_one_fft_equal_each_tapers_own() {
        let (n, tapers) = (63usize, 3usize);
        let len = 2 * (n + 1);
        let samples: Vec<f32> = (0..n)
            .map(|i| ((i * 7919 % 101) as f32 / 50.0 - 1.0) + (0.3 * i as f32).sin())
            .collect();
        let fft = RealFftPlanner::<f32>::new().plan_fft_forward(len);
        let taper = Taper::new(tapers, n);
        let mut input = fft.make_input_vec();
        let mut spectrum = fft.make_output_vec();
        taper.load(&samples, &mut input);
        fft.process(&mut input, &mut spectrum).unwrap();
        let mut fast = vec![0.0; spectrum.len()];
        taper.power(&spectrum, &mut fast);

        let mut slow = vec![0.0f32; spectrum.len()];
        for k in 1..=tapers {
            let mut input = fft.make_input_vec();
            for (i, x) in input[..n].iter_mut().enumerate() {
                let arg = std::f32::consts::PI * (k * (i + 1)) as f32 / (n + 1) as f32;
                *x = samples[i] * arg.sin();
            }
            let mut out = fft.make_output_vec();
            fft.process(&mut input, &mut out).unwrap();
            for (s, c) in slow.iter_mut().zip(&out) {
                *s += c.norm_sqr() / tapers as f32;
            }
        }
        for (m, (a, b)) in fast.iter().zip(&slow).enumerate() {
            assert!((a - b).abs() <= 1e-3 * b.max(1.0), "bin {m}: {a} vs {b}");
        }
    }
}
