//! Small signal-processing building blocks for synthesis: resonant filters
//! whose tuning may change every millisecond, decaying-sine grains, a
//! Schroeder room, and cheap noise.

use std::f64::consts::TAU;

use crate::analysis::peak_frequency;
use crate::rng::Rng;

/// Second-order IIR in direct form I (robust when coefficients move).
#[derive(Debug, Clone, Default)]
pub struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
    x: [f64; 2],
    y: [f64; 2],
}

impl Biquad {
    /// Band-pass with 0 dB peak gain at `f` (RBJ cookbook).
    pub fn set_bandpass(&mut self, f: f64, q: f64, fs: f64) {
        let w0 = TAU * (f / fs).clamp(1e-5, 0.49);
        let alpha = w0.sin() / (2.0 * q.max(0.1));
        let a0 = 1.0 + alpha;
        self.b = [alpha / a0, 0.0, -alpha / a0];
        self.a = [-2.0 * w0.cos() / a0, (1.0 - alpha) / a0];
    }

    /// Second-order high-pass at `f`.
    pub fn set_highpass(&mut self, f: f64, q: f64, fs: f64) {
        let w0 = TAU * (f / fs).clamp(1e-5, 0.49);
        let (s, c) = w0.sin_cos();
        let alpha = s / (2.0 * q);
        let a0 = 1.0 + alpha;
        self.b = [(1.0 + c) / 2.0 / a0, -(1.0 + c) / a0, (1.0 + c) / 2.0 / a0];
        self.a = [-2.0 * c / a0, (1.0 - alpha) / a0];
    }

    /// Peaking equaliser: `gain_db` at `f`.
    pub fn set_peaking(&mut self, f: f64, q: f64, gain_db: f64, fs: f64) {
        let w0 = TAU * (f / fs).clamp(1e-5, 0.49);
        let (s, c) = w0.sin_cos();
        let a = 10f64.powf(gain_db / 40.0);
        let alpha = s / (2.0 * q);
        let a0 = 1.0 + alpha / a;
        self.b = [
            (1.0 + alpha * a) / a0,
            -2.0 * c / a0,
            (1.0 - alpha * a) / a0,
        ];
        self.a = [-2.0 * c / a0, (1.0 - alpha / a) / a0];
    }

    #[inline]
    pub fn process(&mut self, x: f64) -> f64 {
        let y = self.b[0] * x + self.b[1] * self.x[0] + self.b[2] * self.x[1]
            - self.a[0] * self.y[0]
            - self.a[1] * self.y[1];
        self.x = [x, self.x[0]];
        self.y = [y, self.y[0]];
        y
    }
}

/// One-pole low-pass.
#[derive(Debug, Clone, Default)]
pub struct OnePole {
    k: f64,
    y: f64,
}

impl OnePole {
    pub fn new(cutoff_hz: f64, fs: f64) -> Self {
        Self {
            k: 1.0 - (-TAU * cutoff_hz / fs).exp(),
            y: 0.0,
        }
    }

    #[inline]
    pub fn process(&mut self, x: f64) -> f64 {
        self.y += self.k * (x - self.y);
        self.y
    }
}

/// White noise of unit variance from a uniform draw (cheaper than a normal).
#[inline]
pub fn white(rng: &mut Rng) -> f64 {
    (rng.unit() - 0.5) * 12f64.sqrt()
}

/// An exponentially decaying sine whose pitch may glide, run as a complex
/// rotator (four multiplies a sample).
#[derive(Debug, Clone)]
pub struct Grain {
    re: f64,
    im: f64,
    rot_re: f64,
    rot_im: f64,
    freq: f64,
    glide_per_block: f64,
    decay: f64,
    fs: f64,
    left: u32,
}

/// Samples between pitch updates of a grain.
const GRAIN_BLOCK: u32 = 32;

impl Grain {
    /// `q` sets the decay (tau = q / (pi f)); `glide` is the relative pitch
    /// rise over one decay time.
    pub fn new(freq: f64, amp: f64, q: f64, glide: f64, phase: f64, fs: f64) -> Self {
        let tau = q / (std::f64::consts::PI * freq);
        let decay = (-1.0 / (tau * fs)).exp();
        let life = (tau * 6.0 * fs) as u32;
        let glide_per_block = 1.0 + glide * f64::from(GRAIN_BLOCK) / (tau * fs);
        let mut g = Self {
            re: amp * phase.cos(),
            im: amp * phase.sin(),
            rot_re: 0.0,
            rot_im: 0.0,
            freq,
            glide_per_block,
            decay,
            fs,
            left: life.max(1),
        };
        g.retune();
        g
    }

    fn retune(&mut self) {
        let w = TAU * (self.freq / self.fs).min(0.49);
        self.rot_re = self.decay * w.cos();
        self.rot_im = self.decay * w.sin();
    }

    pub fn alive(&self) -> bool {
        self.left > 0
    }

    #[inline]
    pub fn next_sample(&mut self) -> f64 {
        let out = self.im;
        let re = self.re * self.rot_re - self.im * self.rot_im;
        self.im = self.re * self.rot_im + self.im * self.rot_re;
        self.re = re;
        self.left = self.left.saturating_sub(1);
        if self.left.is_multiple_of(GRAIN_BLOCK) && self.glide_per_block != 1.0 {
            self.freq *= self.glide_per_block;
            self.retune();
        }
        out
    }
}

/// A quarter-wave tube as a digital waveguide: a fractional delay of one
/// round trip (closed end +1, open end -R) with a one-pole low-pass in the
/// loop, so odd harmonics f_n = (2n - 1) / (2 D) resonate and higher ones are
/// damped more, as radiation loss grows with frequency.
#[derive(Debug, Clone)]
pub struct Tube {
    buf: Vec<f64>,
    write: usize,
    delay: f64,
    reflection: f64,
    lp_k: f64,
    lp_y: f64,
    norm: f64,
}

const TUBE_BUF: usize = 4096;

impl Default for Tube {
    fn default() -> Self {
        Self {
            buf: vec![0.0; TUBE_BUF],
            write: 0,
            delay: 10.0,
            reflection: 0.0,
            lp_k: 1.0,
            lp_y: 0.0,
            norm: 1.0,
        }
    }
}

impl Tube {
    /// Tunes the fundamental to `f1` with quality `q`; the loop low-pass
    /// corner sits at `lp_ratio * f1`.
    pub fn tune(&mut self, f1: f64, q: f64, lp_ratio: f64, fs: f64) {
        let fc = lp_ratio * f1;
        let k = 1.0 - (-TAU * fc / fs).exp();
        // Exact response of the discrete one-pole k / (1 - (1 - k) z^-1) at f1.
        let w = TAU * f1 / fs;
        let (re, im) = (1.0 - (1.0 - k) * w.cos(), (1.0 - k) * w.sin());
        let lp_gain = k / (re * re + im * im).sqrt();
        let lp_delay = im.atan2(re) / w;
        // Round-trip gain G for the wanted -3 dB Q of a feedback comb,
        // Q = pi sqrt(G) / (2 (1 - G)), solved for sqrt(G).
        let q = q.max(0.5);
        let pi = std::f64::consts::PI;
        let s = (-pi + (pi * pi + 16.0 * q * q).sqrt()) / (4.0 * q);
        let g = s * s;
        // R may exceed 1: the loop is only at -1 phase at the odd modes,
        // where R times the low-pass stays below 1.
        self.reflection = g.min(0.995) / lp_gain;
        self.delay = (fs / (2.0 * f1) - lp_delay).clamp(1.0, (TUBE_BUF - 2) as f64);
        self.lp_k = k;
        // The loop gain falls with frequency, which pulls a broad peak's
        // centre below the phase resonance; one correction puts it on f1.
        if let Some(centre) = self.lobe_centre_hz(f1, fs) {
            self.delay = (self.delay * centre / f1).clamp(1.0, (TUBE_BUF - 2) as f64);
        }
        // Unit gain at resonance, so loudness does not follow Q.
        self.norm = 1.0 - g;
    }

    /// |H(f)| of the loop as tuned (before the output normalisation).
    pub fn magnitude(&self, f: f64, fs: f64) -> f64 {
        let w = TAU * f / fs;
        let k = self.lp_k;
        // LP(w) = k / (1 - (1 - k) e^{-jw}); loop = R LP(w) e^{-j w D}.
        let (dr, di) = (1.0 - (1.0 - k) * w.cos(), (1.0 - k) * w.sin());
        let den = dr * dr + di * di;
        let (lr, li) = (k * dr / den, -k * di / den);
        let (c, s) = ((w * self.delay).cos(), -(w * self.delay).sin());
        let (gr, gi) = (
            self.reflection * (lr * c - li * s),
            self.reflection * (lr * s + li * c),
        );
        1.0 / ((1.0 + gr).powi(2) + gi * gi).sqrt()
    }

    /// Centre of the resonance lobe near `f1` (see [`peak_frequency`]).
    fn lobe_centre_hz(&self, f1: f64, fs: f64) -> Option<f64> {
        let step = f1 * 0.01;
        let power: Vec<f64> = (0..=150)
            .map(|i| self.magnitude(step * f64::from(i), fs).powi(2))
            .collect();
        peak_frequency(&power, step, 0.5 * f1, 1.5 * f1)
    }

    #[inline]
    pub fn process(&mut self, x: f64) -> f64 {
        let pos = self.write as f64 + TUBE_BUF as f64 - self.delay;
        let i = pos.floor() as usize;
        let frac = pos - pos.floor();
        let a = self.buf[i % TUBE_BUF];
        let b = self.buf[(i + 1) % TUBE_BUF];
        let delayed = a + (b - a) * frac;
        self.lp_y += self.lp_k * (delayed - self.lp_y);
        let y = x - self.reflection * self.lp_y;
        self.buf[self.write] = y;
        self.write = (self.write + 1) % TUBE_BUF;
        y * self.norm
    }
}

/// A small Schroeder reverberator: four combs into two all-passes.
#[derive(Debug, Clone)]
pub struct Room {
    combs: Vec<(Vec<f64>, usize, f64)>,
    allpasses: Vec<(Vec<f64>, usize)>,
    wet: f64,
}

impl Room {
    /// `rt60` in seconds; `wet` is the reverberant share of the output.
    pub fn new(rt60: f64, wet: f64, size: f64, fs: f64) -> Self {
        let comb_ms = [29.7, 37.1, 41.1, 43.7];
        let combs = comb_ms
            .iter()
            .map(|ms| {
                let n = ((ms * size / 1000.0) * fs).max(1.0) as usize;
                let delay_s = n as f64 / fs;
                let g = 10f64.powf(-3.0 * delay_s / rt60.max(0.01));
                (vec![0.0; n], 0, g)
            })
            .collect();
        let allpasses = [5.0, 1.7]
            .iter()
            .map(|ms| (vec![0.0; ((ms / 1000.0) * fs).max(1.0) as usize], 0))
            .collect();
        Self {
            combs,
            allpasses,
            wet,
        }
    }

    #[inline]
    pub fn process(&mut self, x: f64) -> f64 {
        let mut acc = 0.0;
        for (buf, i, g) in &mut self.combs {
            let y = buf[*i];
            buf[*i] = x + y * *g;
            *i = (*i + 1) % buf.len();
            acc += y;
        }
        let mut y = acc * 0.25;
        for (buf, i) in &mut self.allpasses {
            let d = buf[*i];
            let v = y + 0.7 * d;
            buf[*i] = v;
            *i = (*i + 1) % buf.len();
            y = d - 0.7 * v;
        }
        x * (1.0 - self.wet) + y * self.wet
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gain_at(mut f: impl FnMut(f64) -> f64, freq: f64, fs: f64) -> f64 {
        let n = (fs * 0.5) as usize;
        let mut peak: f64 = 0.0;
        for i in 0..n {
            let y = f((TAU * freq * i as f64 / fs).sin());
            if i > n / 2 {
                peak = peak.max(y.abs());
            }
        }
        peak
    }

    #[test]
    fn bandpass_peaks_at_its_centre() {
        let fs = 48_000.0;
        let mut bp = Biquad::default();
        bp.set_bandpass(1000.0, 10.0, fs);
        let at = gain_at(|x| bp.process(x), 1000.0, fs);
        let mut bp2 = Biquad::default();
        bp2.set_bandpass(1000.0, 10.0, fs);
        let off = gain_at(|x| bp2.process(x), 1300.0, fs);
        assert!((at - 1.0).abs() < 0.02 && off < 0.3, "{at} {off}");
    }

    #[test]
    fn tube_resonates_at_odd_harmonics_only() {
        let fs = 48_000.0;
        let gain = |f: f64| {
            let mut t = Tube::default();
            t.tune(500.0, 12.0, 2.0, fs);
            gain_at(|x| t.process(x), f, fs)
        };
        let (f1, f2, f3) = (gain(500.0), gain(1000.0), gain(1500.0));
        assert!((f1 - 1.0).abs() < 0.1, "{f1}");
        assert!(f2 < 0.3 * f1 && f3 > f2 && f3 < f1, "{f1} {f2} {f3}");
        let off = gain(560.0);
        assert!(off < 0.6 * f1, "{off}");
        // Even a broad resonance peaks on its tuning, with the asked-for width.
        for q in [4.0, 8.0, 20.0] {
            let mut t = Tube::default();
            t.tune(1500.0, q, 2.0, fs);
            let response: Vec<(f64, f64)> = (500..2500)
                .map(|f| (f64::from(f), t.magnitude(f64::from(f), fs)))
                .collect();
            let (peak, top) = response
                .iter()
                .copied()
                .fold((0.0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
            assert!((peak - 1500.0).abs() < 15.0, "Q {q}: peak {peak}");
            let above: Vec<f64> = response
                .iter()
                .filter(|r| r.1 >= top / 2f64.sqrt())
                .map(|r| r.0)
                .collect();
            let width = above.last().unwrap() - above[0];
            let measured_q = 1500.0 / width;
            assert!(
                (measured_q - q).abs() / q < 0.2,
                "Q {q}: measured {measured_q:.1}"
            );
        }
    }

    #[test]
    fn grain_decays_and_dies() {
        let mut g = Grain::new(2000.0, 1.0, 10.0, 0.0, 1.0, 48_000.0);
        let first: f64 = (0..48).map(|_| g.next_sample().abs()).fold(0.0, f64::max);
        let mut n = 48;
        while g.alive() {
            g.next_sample();
            n += 1;
        }
        let tau = 10.0 / (std::f64::consts::PI * 2000.0);
        assert!(first > 0.5 && (n as f64 - 6.0 * tau * 48_000.0).abs() < 2.0);
    }
}
