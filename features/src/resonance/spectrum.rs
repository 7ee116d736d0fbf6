//! One frame's comb candidates: a windowed (`taper`), zero-padded real FFT, a
//! background floor, the most salient peaks, and for each peak the combs
//! f1, 3 f1, 5 f1 it can belong to (as the 1st, 3rd or 5th tooth).
//!
//! The background is a floor under the peaks, not an average over them: the
//! power spectrum is averaged in sixth-octave bands and each band's floor is
//! the second lowest band within an octave either side. A resonance's own
//! skirts (a Lorentzian falls only as 1/df^2) and its harmonics would lift a
//! local mean or median and hide how far the resonance stands out.

use std::sync::Arc;

use realfft::num_complex::Complex32;
use realfft::{RealFftPlanner, RealToComplex};

use super::taper::Taper;
use crate::contract::{HOP, N_FFT, SAMPLE_RATE_HZ};

/// The spectral analysis of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpectrumConfig {
    /// Analysis window, samples at 16 kHz. Longer than the model's 512 for
    /// sharper peaks; it ends where the model's frame ends, so it is causal.
    pub window: usize,
    /// FFT length, at least `window` (the rest is zero padding), even.
    pub fft_len: usize,
    /// Search range of f1, Hz.
    pub min_hz: f32,
    pub max_hz: f32,
    /// How far the 3rd and 5th teeth may sit from 3 f1 and 5 f1, relative
    /// (a real rim's end correction falls with frequency, so its modes are
    /// not exact odd multiples).
    pub harmonic_tolerance: f32,
    /// Peaks per frame taken as candidate teeth (the most salient).
    pub max_peaks: usize,
    /// 0: one Hann window; K > 0: the mean of K sine tapers, which needs
    /// `fft_len` = 2 (`window` + 1) (`taper.rs` says why).
    pub tapers: usize,
}

impl Default for SpectrumConfig {
    /// 64 ms sine window zero-padded to 2048 (7.8 Hz bins), f1 in
    /// 150 Hz - 4 kHz, teeth within 4 %, 8 peaks (chosen on the validation
    /// sweeps: docs/resonance.md).
    fn default() -> Self {
        Self {
            window: 1023,
            fft_len: 2048,
            min_hz: 150.0,
            max_hz: 4000.0,
            harmonic_tolerance: 0.04,
            max_peaks: 8,
            tapers: 1,
        }
    }
}

/// One hypothesis for this frame's first resonance: a comb over f1, 3 f1, 5 f1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Comb {
    /// First resonance, Hz (from the 1st tooth's interpolated peak when it is
    /// heard, else from the strongest tooth divided by its order).
    pub f1_hz: f32,
    /// Sum of the teeth's heights above the floor less 6 dB (each clamped
    /// to 0..60 dB first, weighted 1, 0.8, 0.6), less 0.2 per dB by which
    /// the strongest tooth stands above the first: ranks hypotheses. A
    /// tooth at the noise's level counts against its comb, a tooth above
    /// Nyquist not at all, so f1 / 3 does not win on the strength of f1.
    pub score: f32,
    /// Power of the teeth over the floor's power at them, dB.
    pub salience_db: f32,
    /// 3rd and 5th tooth relative to the 1st, dB (None above Nyquist).
    pub h3_db: Option<f32>,
    pub h5_db: Option<f32>,
    /// Each heard tooth's interpolated peak divided by its order, Hz.
    pub tooth_f1_hz: [Option<f32>; 3],
    /// How much each heard tooth tells about f1: its order (a mode's
    /// bandwidth grows as its frequency, so n f1 places f1 about sqrt(n)
    /// times better) times the share of its power above the floor.
    pub tooth_weight: [f32; 3],
}

/// Weights of the teeth in [`Comb::score`].
const TOOTH_WEIGHT: [f32; 3] = [1.0, 0.8, 0.6];
/// Highest tooth height counted in the score, dB.
const TOOTH_CAP_DB: f32 = 60.0;
/// A tooth is heard when it stands this far above the floor, dB (white
/// noise's highest bin in a tooth's reach is about this high); the 1st tooth
/// gives f1 when it is heard.
const TOOTH_HEARD_DB: f32 = 6.0;
/// Score lost per dB by which a comb's strongest tooth stands above its
/// first. A pour's fundamental is usually its strongest mode; without this
/// a lone loud f1, whose skirts lift the spectrum at f1 / 3 and 5 f1 / 3,
/// was scored as the 3rd tooth of f1 / 3 and the track locked there.
const FUNDAMENTAL_PRIOR: f32 = 0.2;
/// A tooth this many times above the floor counts half as much as a clear
/// one (10 dB): teeth barely above the noise sit anywhere in their reach.
const HALF_WEIGHT_EXCESS: f32 = 10.0;
/// Bands per octave of the floor, and their least width in bins.
const BANDS_PER_OCTAVE: f32 = 6.0;
const MIN_BAND_BINS: usize = 4;
/// The floor looks this many bands either side (one octave).
const FLOOR_REACH: usize = 6;
/// Teeth above this fraction of Nyquist are absent (anti-alias roll-off).
const MAX_TOOTH_NYQUIST: f32 = 0.95;
/// Power treated as zero (digital silence).
const TINY_POWER: f32 = 1e-30;

/// Window, FFT plan and band layout: built once, shared by every tracker.
#[derive(Clone)]
pub(crate) struct SpectrumPlan {
    config: SpectrumConfig,
    taper: Taper,
    fft: Arc<dyn RealToComplex<f32>>,
    /// `[start, end)` bins of each floor band.
    bands: Arc<[(usize, usize)]>,
    band_of_bin: Arc<[u16]>,
    bin_hz: f32,
    /// Highest bin a tooth may fall on, and lowest a peak may (constant:
    /// kept, not recomputed per frame and per tooth).
    max_tooth_bin: usize,
    min_peak_bin: usize,
}

impl std::fmt::Debug for SpectrumPlan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SpectrumPlan")
            .field("config", &self.config)
            .field("bands", &self.bands.len())
            .finish()
    }
}

/// A peak of the power spectrum.
#[derive(Debug, Clone, Copy)]
struct Peak {
    bin: usize,
    power: f32,
    /// Over the floor, linear.
    excess: f32,
}

/// Per-stream buffers, sized once.
#[derive(Debug, Clone)]
pub(crate) struct SpectrumScratch {
    input: Vec<f32>,
    spectrum: Vec<Complex32>,
    fft_scratch: Vec<Complex32>,
    power: Vec<f32>,
    /// The local maxima of `power` (above the bin below, at least the one
    /// above), ascending: found once per frame for the peaks and every
    /// tooth, which then visit a third of the bins. `maxima_len` of them
    /// are this frame's (the buffer holds one per bin).
    maxima: Vec<u32>,
    maxima_len: usize,
    band_mean: Vec<f32>,
    floor: Vec<f32>,
    peaks: Vec<Peak>,
    /// This frame's hypotheses, best score first.
    pub(crate) combs: Vec<Comb>,
}

impl SpectrumPlan {
    /// Panics on a configuration that cannot work (documented on the fields).
    pub(crate) fn new(config: SpectrumConfig) -> Self {
        assert!(config.window >= 2, "window too short");
        assert!(
            config.fft_len >= config.window && config.fft_len.is_multiple_of(2),
            "fft_len must be even and at least window"
        );
        let nyquist = SAMPLE_RATE_HZ as f32 / 2.0;
        assert!(
            0.0 < config.min_hz && config.min_hz < config.max_hz && config.max_hz < nyquist,
            "need 0 < min_hz < max_hz < Nyquist"
        );
        assert!(
            config.tapers == 0 || config.fft_len == 2 * (config.window + 1),
            "sine tapers need fft_len = 2 (window + 1)"
        );
        let taper = Taper::new(config.tapers, config.window);
        let fft = RealFftPlanner::new().plan_fft_forward(config.fft_len);
        let bin_hz = SAMPLE_RATE_HZ as f32 / config.fft_len as f32;
        let bins = config.fft_len / 2 + 1;
        let first = ((config.min_hz / 2.0 / bin_hz) as usize).max(1);
        let bands = band_layout(first, bins);
        let mut band_of_bin = vec![0u16; bins];
        for (b, &(start, end)) in bands.iter().enumerate() {
            band_of_bin[start..end].fill(b as u16);
        }
        let top = (5.0 * config.max_hz).min(MAX_TOOTH_NYQUIST * nyquist);
        Self {
            max_tooth_bin: (top / bin_hz) as usize,
            min_peak_bin: ((config.min_hz / bin_hz) as usize).max(1),
            config,
            taper,
            fft,
            bands: bands.into(),
            band_of_bin: band_of_bin.into(),
            bin_hz,
        }
    }

    /// Delay of the analysis window's centre behind the model frame's
    /// centre, frames (the windows end together).
    pub(crate) fn lag_frames(&self) -> f64 {
        (self.config.window as f64 - N_FFT as f64) / 2.0 / HOP as f64
    }

    pub(crate) fn config(&self) -> &SpectrumConfig {
        &self.config
    }

    pub(crate) fn scratch(&self) -> SpectrumScratch {
        let bins = self.config.fft_len / 2 + 1;
        SpectrumScratch {
            input: self.fft.make_input_vec(),
            spectrum: self.fft.make_output_vec(),
            fft_scratch: self.fft.make_scratch_vec(),
            power: vec![0.0; bins],
            maxima: vec![0; bins],
            maxima_len: 0,
            band_mean: vec![0.0; self.bands.len()],
            floor: vec![0.0; self.bands.len()],
            peaks: Vec::with_capacity(self.config.max_peaks + 1),
            combs: Vec::with_capacity(3 * self.config.max_peaks),
        }
    }

    /// Whether `s` has this plan's sizes (scratch made by another plan
    /// does not fit).
    pub(crate) fn fits(&self, s: &SpectrumScratch) -> bool {
        let bins = self.config.fft_len / 2 + 1;
        s.input.len() == self.config.fft_len
            && s.spectrum.len() == bins
            && s.fft_scratch.len() == self.fft.get_scratch_len()
            && s.power.len() == bins
            && s.maxima.len() == bins
            && s.band_mean.len() == self.bands.len()
            && s.floor.len() == self.bands.len()
            && s.peaks.capacity() > self.config.max_peaks
            && s.combs.capacity() >= 3 * self.config.max_peaks
    }

    /// Fills `s.combs` with this frame's hypotheses, best first, from the
    /// last `window` samples.
    pub(crate) fn analyse(&self, samples: &[f32], s: &mut SpectrumScratch) {
        assert_eq!(samples.len(), self.config.window);
        self.power_spectrum(samples, s);
        self.floor(s);
        self.peaks(s);
        s.combs.clear();
        for i in 0..s.peaks.len() {
            let peak = s.peaks[i];
            let peak_hz = self.interpolate(s, peak.bin);
            for order in [1, 3, 5] {
                if let Some(comb) = self.comb(s, peak, peak_hz, order) {
                    s.combs.push(comb);
                }
            }
        }
        s.combs.sort_by(|a, b| b.score.total_cmp(&a.score));
    }

    fn power_spectrum(&self, samples: &[f32], s: &mut SpectrumScratch) {
        self.taper.load(samples, &mut s.input);
        self.fft
            .process_with_scratch(&mut s.input, &mut s.spectrum, &mut s.fft_scratch)
            .expect("buffers sized by the plan");
        self.taper.power(&s.spectrum, &mut s.power);
        // The first and last bins have one neighbour: never a maximum.
        // Without a branch: every bin is written, a maximum is kept.
        let mut n = 0;
        for (i, w) in s.power.windows(3).enumerate() {
            s.maxima[n] = (i + 1) as u32;
            n += usize::from((w[1] > w[0]) & (w[1] >= w[2]));
        }
        s.maxima_len = n;
    }

    /// Band means, then each band's floor: the second lowest mean within
    /// [`FLOOR_REACH`] bands.
    fn floor(&self, s: &mut SpectrumScratch) {
        for (mean, &(start, end)) in s.band_mean.iter_mut().zip(self.bands.iter()) {
            let m = s.power[start..end].iter().sum::<f32>() / (end - start) as f32;
            // A NaN (which no comparison admits) is passed over.
            *mean = if m.is_nan() { f32::INFINITY } else { m };
        }
        let nb = self.bands.len();
        for b in 0..nb {
            let lo = b.saturating_sub(FLOOR_REACH);
            let hi = (b + FLOOR_REACH + 1).min(nb);
            // The two lowest, in two independent runs merged at the end
            // (one run's chain of min and max was the loop's latency).
            let (left, right) = s.band_mean[lo..hi].split_at((hi - lo) / 2);
            let two_lowest = |run: &[f32]| {
                let (mut min1, mut min2) = (f32::INFINITY, f32::INFINITY);
                // Plain selects: no NaN is left, and f32::min's care for
                // one was most of the loop.
                for &m in run {
                    let above = if m > min1 { m } else { min1 };
                    min2 = if above < min2 { above } else { min2 };
                    min1 = if m < min1 { m } else { min1 };
                }
                (min1, min2)
            };
            let ((a1, a2), (b1, b2)) = (two_lowest(left), two_lowest(right));
            let (min1, min2) = (a1.min(b1), a1.max(b1).min(a2.min(b2)));
            let floor = if min2.is_finite() { min2 } else { min1 };
            s.floor[b] = floor.max(TINY_POWER);
        }
    }

    fn floor_at(&self, s: &SpectrumScratch, bin: usize) -> f32 {
        s.floor[self.band_of_bin[bin] as usize]
    }

    /// The `max_peaks` local maxima standing highest above the floor, among
    /// the bins a tooth of an f1 in range can fall on.
    fn peaks(&self, s: &mut SpectrumScratch) {
        let lo = self.min_peak_bin;
        let hi = self.max_tooth_bin.min(s.power.len() - 2);
        let maxima = maxima_in(&s.maxima[..s.maxima_len], lo, hi);
        let (p, floor, peaks) = (&s.power, &s.floor, &mut s.peaks);
        peaks.clear();
        // Excess a peak needs to enter the list (0 until it is full).
        let mut entry = 0.0f32;
        for &bin in maxima {
            let bin = bin as usize;
            let (pk, floor) = (p[bin], floor[self.band_of_bin[bin] as usize]);
            if pk > entry * floor {
                let excess = pk / floor;
                let at = peaks.partition_point(|q| q.excess >= excess);
                peaks.insert(
                    at,
                    Peak {
                        bin,
                        power: pk,
                        excess,
                    },
                );
                peaks.truncate(self.config.max_peaks);
                if peaks.len() == self.config.max_peaks {
                    entry = peaks[self.config.max_peaks - 1].excess;
                }
            }
        }
    }

    /// Gaussian (log-parabolic) interpolation of a peak at `bin`, Hz.
    fn interpolate(&self, s: &SpectrumScratch, bin: usize) -> f32 {
        if bin == 0 || bin + 1 >= s.power.len() {
            return bin as f32 * self.bin_hz;
        }
        let ln = |k: usize| crate::approx::ln(s.power[k].max(TINY_POWER));
        let (a, b, c) = (ln(bin - 1), ln(bin), ln(bin + 1));
        let denom = a - 2.0 * b + c;
        let delta = if denom < 0.0 {
            (0.5 * (a - c) / denom).clamp(-0.5, 0.5)
        } else {
            0.0
        };
        (bin as f32 + delta) * self.bin_hz
    }

    /// The highest local maximum within the tolerance of `hz` (the slope of
    /// a stronger peak nearby is not a tooth; without a maximum the tooth is
    /// at the floor), or None above the highest tooth bin.
    fn tooth_near(&self, s: &SpectrumScratch, hz: f32) -> Option<Peak> {
        let centre = hz / self.bin_hz;
        let reach = (centre * self.config.harmonic_tolerance).max(1.5);
        let lo = ((centre - reach).round() as usize).max(1);
        let hi = (centre + reach).round() as usize;
        if hi > self.max_tooth_bin || hi + 1 >= s.power.len() {
            return None;
        }
        let p = &s.power;
        // The strongest maximum, the last of equals (as `max_by`).
        let mut best: Option<usize> = None;
        for &bin in maxima_in(&s.maxima[..s.maxima_len], lo, hi) {
            let bin = bin as usize;
            if best.is_none_or(|b| p[bin].total_cmp(&p[b]).is_ge()) {
                best = Some(bin);
            }
        }
        Some(match best {
            Some(bin) => Peak {
                bin,
                power: p[bin],
                excess: p[bin] / self.floor_at(s, bin),
            },
            None => {
                let bin = centre.round() as usize;
                Peak {
                    bin,
                    power: self.floor_at(s, bin),
                    excess: 1.0,
                }
            }
        })
    }

    /// The comb in which `peak` (at `peak_hz`) is tooth `order` (1, 3 or 5),
    /// if its f1 is in the search range.
    fn comb(&self, s: &SpectrumScratch, peak: Peak, peak_hz: f32, order: u32) -> Option<Comb> {
        let f1_guess = peak_hz / order as f32;
        if f1_guess < self.config.min_hz || f1_guess > self.config.max_hz {
            return None;
        }
        let teeth: [Option<Peak>; 3] = [1u32, 3, 5].map(|m| {
            if m == order {
                Some(peak)
            } else {
                self.tooth_near(s, m as f32 * f1_guess)
            }
        });
        let height_db = |t: &Peak| db(t.excess);
        let mut score = 0.0;
        let (mut power, mut floor) = (0.0f32, 0.0f32);
        let mut strongest = (0usize, f32::NEG_INFINITY);
        for (i, t) in teeth.iter().enumerate() {
            let Some(t) = t else { continue };
            let h = height_db(t);
            score += TOOTH_WEIGHT[i] * (h.clamp(0.0, TOOTH_CAP_DB) - TOOTH_HEARD_DB);
            power += t.power;
            floor += t.power / t.excess.max(TINY_POWER);
            if h > strongest.1 {
                strongest = (i, h);
            }
        }
        let first = teeth[0]?;
        let above_first =
            strongest.1.min(TOOTH_CAP_DB) - height_db(&first).clamp(0.0, TOOTH_CAP_DB);
        score -= FUNDAMENTAL_PRIOR * above_first.max(0.0);
        let mut tooth_f1_hz = [None; 3];
        let mut tooth_weight = [0.0; 3];
        for (i, t) in teeth.iter().enumerate() {
            if let Some(t) = t
                && height_db(t) >= TOOTH_HEARD_DB
            {
                let order = (2 * i + 1) as f32;
                let hz = if t.bin == peak.bin {
                    peak_hz
                } else {
                    self.interpolate(s, t.bin)
                };
                tooth_f1_hz[i] = Some(hz / order);
                let above = t.excess - 1.0;
                tooth_weight[i] = order * above / (above + HALF_WEIGHT_EXCESS);
            }
        }
        let f1_hz = match (tooth_f1_hz[0], tooth_f1_hz[strongest.0]) {
            (Some(f), _) | (None, Some(f)) => f,
            (None, None) => {
                let t = teeth[strongest.0]?;
                self.interpolate(s, t.bin) / (2 * strongest.0 + 1) as f32
            }
        };
        if f1_hz < self.config.min_hz || f1_hz > self.config.max_hz {
            return None;
        }
        let relative =
            |t: Option<Peak>| t.map(|t| db(t.power.max(TINY_POWER) / first.power.max(TINY_POWER)));
        Some(Comb {
            f1_hz,
            score,
            tooth_f1_hz,
            tooth_weight,
            salience_db: db(power.max(TINY_POWER) / floor.max(TINY_POWER)),
            h3_db: relative(teeth[1]),
            h5_db: relative(teeth[2]),
        })
    }
}

/// The bins of ascending `all` in `lo..=hi`.
fn maxima_in(all: &[u32], lo: usize, hi: usize) -> &[u32] {
    let from = all.partition_point(|&b| (b as usize) < lo);
    let to = all.partition_point(|&b| b as usize <= hi);
    &all[from..to.max(from)]
}

/// A power ratio in dB.
fn db(ratio: f32) -> f32 {
    10.0 / std::f32::consts::LN_10 * crate::approx::ln(ratio.max(TINY_POWER))
}

/// Sixth-octave bands from `first` to the last bin, each at least
/// [`MIN_BAND_BINS`] wide.
fn band_layout(first: usize, bins: usize) -> Vec<(usize, usize)> {
    let ratio = 2f32.powf(1.0 / BANDS_PER_OCTAVE);
    let mut bands = Vec::new();
    let mut start = first;
    while start < bins {
        let end = ((start as f32 * ratio).ceil() as usize)
            .max(start + MIN_BAND_BINS)
            .min(bins);
        bands.push((start, end));
        start = end;
    }
    bands
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tone(hz: &[(f32, f32)], n: usize) -> Vec<f32> {
        (0..n)
            .map(|i| {
                let t = i as f32 / SAMPLE_RATE_HZ as f32;
                hz.iter()
                    .map(|&(f, a)| a * (std::f32::consts::TAU * f * t).sin())
                    .sum()
            })
            .collect()
    }

    #[test]
    fn a_tone_between_bins_is_found_to_a_fraction_of_a_bin() {
        let plan = SpectrumPlan::new(SpectrumConfig::default());
        let mut s = plan.scratch();
        for f in [431.3, 1003.9, 2718.2] {
            let x = tone(&[(f, 1.0), (3.0 * f, 0.3)], plan.config.window);
            plan.analyse(&x, &mut s);
            let best = s.combs[0];
            // Bins are 7.8 Hz: a tenth of a bin is under 1 Hz.
            assert!((best.f1_hz - f).abs() < 0.8, "{f}: {best:?}");
            assert!(best.salience_db > 40.0, "{best:?}");
        }
    }

    #[test]
    fn bands_tile_the_spectrum_without_gaps() {
        let bands = band_layout(9, 1025);
        assert_eq!(bands[0].0, 9);
        assert_eq!(bands.last().unwrap().1, 1025);
        assert!(bands.windows(2).all(|w| w[0].1 == w[1].0));
        assert!(
            bands
                .iter()
                .all(|&(a, b)| b - a >= MIN_BAND_BINS || b == 1025)
        );
    }
}
