//! The statistics of a pour's sound that matter to the estimator, measured
//! the same way on a real recording and on a simulated pour, so the two can
//! be compared (`pour-sim compare-real`, `docs/results/sim-vs-real.md`).
//!
//! Input: mono samples at 16 kHz (the model's rate). Frames are the model's
//! STFT frames (512 samples, hop 256), so frame k of every statistic is
//! frame k of the resonance tracker. Only "flow frames" count: frames whose
//! RMS is within [`StatsConfig::flow_window_db`] of the clip's loud level
//! (the level its loudest [`StatsConfig::loud_share`] of frames reach); the
//! silence before and after a simulated pour would otherwise weigh in.

use pour_features::contract::{HOP, N_FFT, SAMPLE_RATE_HZ};
use pour_features::resonance::{ResonanceConfig, ResonanceFrame, ResonancePlan};
use pour_features::stft::{Stft, StftConfig};

/// Levels below this are counted as this, dBFS (digital silence is finite).
const FLOOR_DB: f64 = -140.0;

/// How the statistics are measured; [`Default`] is what the report states.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatsConfig {
    /// Flow frames are at most this far below the loud level, dB.
    pub flow_window_db: f64,
    /// The loud level is that of this share of the loudest frames.
    pub loud_share: f64,
    /// The background is the mean power of this share of the quietest frames...
    pub background_share: f64,
    /// ...leaving out frames below this, dBFS: digital silence (a clip's
    /// zero padding) is no background.
    pub silence_dbfs: f64,
    /// Spectral tilt is fitted over this band, Hz, in third-octave bands.
    pub tilt_band_hz: (f64, f64),
    /// Transients are looked for above this frequency (one-pole high-pass), Hz.
    pub click_highpass_hz: f64,
    /// Energy block of the transient detector, samples (2 ms).
    pub click_block: usize,
    /// A click: a block's energy above this many times the running median.
    pub click_factor: f64,
    /// The running median spans this many blocks, centred (about 100 ms).
    pub click_median_blocks: usize,
}

impl Default for StatsConfig {
    fn default() -> Self {
        Self {
            flow_window_db: 20.0,
            loud_share: 0.05,
            background_share: 0.10,
            silence_dbfs: -120.0,
            tilt_band_hz: (200.0, 7000.0),
            click_highpass_hz: 1000.0,
            click_block: 32,
            click_factor: 4.0,
            click_median_blocks: 51,
        }
    }
}

/// One clip's statistics. Medians and percentiles are over flow frames;
/// `None` where no flow frame gave a value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClipStats {
    pub seconds: f64,
    pub frames: usize,
    pub flow_frames: usize,
    /// Salience of the first resonance's comb over the background, dB.
    pub salience_median_db: Option<f64>,
    pub salience_p90_db: Option<f64>,
    /// Share of flow frames in which the tracker is locked and updated.
    pub locked_share: f64,
    /// 3rd and 5th comb teeth relative to the first, dB (median).
    pub h3_median_db: Option<f64>,
    pub h5_median_db: Option<f64>,
    /// Slope of the log spectrum against log2 frequency, dB/octave (median).
    pub tilt_db_per_octave: Option<f64>,
    /// Transient onsets per second of flow.
    pub clicks_per_s: f64,
    /// RMS over the flow frames, dBFS.
    pub flow_level_dbfs: f64,
    /// Flow level over the quietest frames' level, dB.
    pub flow_over_background_db: f64,
}

/// Measures `signal` (mono, 16 kHz); `None` when it is shorter than a frame.
pub fn clip_stats(signal: &[f32], cfg: &StatsConfig) -> Option<ClipStats> {
    let powers = frame_powers(signal);
    if powers.is_empty() {
        return None;
    }
    let flow = flow_mask(&powers, cfg);
    let n_flow = flow.iter().filter(|&&f| f).count();
    let resonance = ResonancePlan::new(ResonanceConfig::default()).track_clip(signal);
    let r = resonance_stats(&resonance, &flow);
    let tilts = frame_tilts(signal, cfg.tilt_band_hz);
    let flow_power = mean(flow_only(&powers, &flow).copied());
    let background = background_power(&powers, cfg);
    let flow_seconds = n_flow as f64 * HOP as f64 / f64::from(SAMPLE_RATE_HZ);
    let clicks = click_onsets(signal, cfg);
    let flow_clicks = clicks
        .iter()
        .filter(|&&s| flow[frame_of_sample(s, flow.len())])
        .count();
    Some(ClipStats {
        seconds: signal.len() as f64 / f64::from(SAMPLE_RATE_HZ),
        frames: powers.len(),
        flow_frames: n_flow,
        salience_median_db: r.salience_median,
        salience_p90_db: r.salience_p90,
        locked_share: r.locked_share,
        h3_median_db: r.h3_median,
        h5_median_db: r.h5_median,
        tilt_db_per_octave: median(flow_only(&tilts, &flow).filter_map(|t| *t)),
        clicks_per_s: flow_clicks as f64 / flow_seconds.max(f64::MIN_POSITIVE),
        flow_level_dbfs: db(flow_power),
        flow_over_background_db: db(flow_power) - db(background),
    })
}

/// Mean square of each model frame (rectangular window).
pub fn frame_powers(signal: &[f32]) -> Vec<f64> {
    if signal.len() < N_FFT {
        return Vec::new();
    }
    (0..=(signal.len() - N_FFT) / HOP)
        .map(|k| {
            mean(
                signal[k * HOP..k * HOP + N_FFT]
                    .iter()
                    .map(|&x| f64::from(x).powi(2)),
            )
        })
        .collect()
}

/// Flow frames: within `flow_window_db` of the `1 - loud_share` percentile.
pub fn flow_mask(powers: &[f64], cfg: &StatsConfig) -> Vec<bool> {
    let levels: Vec<f64> = powers.iter().map(|&p| db(p)).collect();
    let loud = percentile(&levels, 1.0 - cfg.loud_share).unwrap_or(FLOOR_DB);
    levels
        .iter()
        .map(|&l| l >= loud - cfg.flow_window_db)
        .collect()
}

/// Mean power of the quietest `background_share` of the frames that are not
/// digital silence (the floor when every frame is).
fn background_power(powers: &[f64], cfg: &StatsConfig) -> f64 {
    let mut sorted: Vec<f64> = powers
        .iter()
        .copied()
        .filter(|&p| db(p) >= cfg.silence_dbfs)
        .collect();
    if sorted.is_empty() {
        return 0.0;
    }
    sorted.sort_by(f64::total_cmp);
    let n = ((sorted.len() as f64 * cfg.background_share).ceil() as usize).clamp(1, sorted.len());
    mean(sorted[..n].iter().copied())
}

struct ResonanceStats {
    salience_median: Option<f64>,
    salience_p90: Option<f64>,
    locked_share: f64,
    h3_median: Option<f64>,
    h5_median: Option<f64>,
}

fn resonance_stats(frames: &[ResonanceFrame], flow: &[bool]) -> ResonanceStats {
    let on: Vec<&ResonanceFrame> = flow_only(frames, flow).collect();
    let salience: Vec<f64> = on.iter().map(|f| f64::from(f.salience_db)).collect();
    let locked = on.iter().filter(|f| f.f1_hz.is_some() && f.updated).count();
    ResonanceStats {
        salience_median: percentile(&salience, 0.5),
        salience_p90: percentile(&salience, 0.9),
        locked_share: locked as f64 / on.len().max(1) as f64,
        h3_median: median(on.iter().filter_map(|f| f.h3_db.map(f64::from))),
        h5_median: median(on.iter().filter_map(|f| f.h5_db.map(f64::from))),
    }
}

/// Each model frame's spectral tilt: a least-squares line through the
/// third-octave band levels (dB) against log2 of the band centres, so each
/// octave weighs the same however many FFT bins it holds.
pub fn frame_tilts(signal: &[f32], band_hz: (f64, f64)) -> Vec<Option<f64>> {
    let stft = Stft::new(StftConfig::MPNET);
    let bin_hz = f64::from(SAMPLE_RATE_HZ) / N_FFT as f64;
    let bands = third_octave_bands(band_hz);
    stft.frames(signal)
        .iter()
        .map(|mags| {
            let points: Vec<(f64, f64)> = bands
                .iter()
                .filter_map(|&(lo, hi)| band_point(mags, bin_hz, lo, hi))
                .collect();
            slope(&points)
        })
        .collect()
}

/// Third-octave bands (lower, upper edge) covering `lo..hi`.
fn third_octave_bands((lo, hi): (f64, f64)) -> Vec<(f64, f64)> {
    let step = 2f64.powf(1.0 / 3.0);
    std::iter::successors(Some(lo), |&f| Some(f * step))
        .take_while(|&f| f * step <= hi * 1.0001)
        .map(|f| (f, f * step))
        .collect()
}

/// (log2 centre, dB of the mean bin power) of one band; `None` if silent or
/// if no bin falls in it.
fn band_point(mags: &[f32], bin_hz: f64, lo: f64, hi: f64) -> Option<(f64, f64)> {
    let first = (lo / bin_hz).ceil() as usize;
    let last = ((hi / bin_hz).ceil() as usize).min(mags.len());
    if first >= last {
        return None;
    }
    let power = mean(mags[first..last].iter().map(|&m| f64::from(m).powi(2)));
    (power > 0.0).then(|| ((lo * hi).sqrt().log2(), 10.0 * power.log10()))
}

/// Least-squares slope of y on x; `None` with fewer than two distinct x.
fn slope(points: &[(f64, f64)]) -> Option<f64> {
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (points.len() >= 2 && sxx > 0.0).then(|| sxy / sxx)
}

/// Sample indices of transient onsets: the high-passed energy of a block
/// rising above `click_factor` times the running median of its neighbours
/// (the block before was not above: one onset per transient).
pub fn click_onsets(signal: &[f32], cfg: &StatsConfig) -> Vec<usize> {
    let energy = block_energies(&highpass(signal, cfg.click_highpass_hz), cfg.click_block);
    let medians = running_median(&energy, cfg.click_median_blocks);
    let above: Vec<bool> = energy
        .iter()
        .zip(&medians)
        .map(|(&e, &m)| e > cfg.click_factor * m && e > 0.0)
        .collect();
    (0..above.len())
        .filter(|&i| above[i] && (i == 0 || !above[i - 1]))
        .map(|i| i * cfg.click_block + cfg.click_block / 2)
        .collect()
}

/// One-pole high-pass at `cutoff_hz` (16 kHz).
fn highpass(signal: &[f32], cutoff_hz: f64) -> Vec<f64> {
    let a = (-std::f64::consts::TAU * cutoff_hz / f64::from(SAMPLE_RATE_HZ)).exp();
    let (mut prev_x, mut prev_y) = (0.0, 0.0);
    signal
        .iter()
        .map(|&x| {
            let x = f64::from(x);
            let y = a * (prev_y + x - prev_x);
            (prev_x, prev_y) = (x, y);
            y
        })
        .collect()
}

fn block_energies(x: &[f64], block: usize) -> Vec<f64> {
    x.chunks_exact(block.max(1))
        .map(|b| b.iter().map(|v| v * v).sum())
        .collect()
}

/// Median of the `width` values centred on each (fewer at the ends).
fn running_median(x: &[f64], width: usize) -> Vec<f64> {
    let half = width / 2;
    let mut window = Vec::with_capacity(width + 1);
    (0..x.len())
        .map(|i| {
            window.clear();
            window.extend_from_slice(&x[i.saturating_sub(half)..(i + half + 1).min(x.len())]);
            window.sort_by(f64::total_cmp);
            window[window.len() / 2]
        })
        .collect()
}

/// The model frame a sample is counted in (the one starting at or before it).
fn frame_of_sample(sample: usize, frames: usize) -> usize {
    (sample / HOP).min(frames.saturating_sub(1))
}

fn flow_only<'a, T>(values: &'a [T], flow: &'a [bool]) -> impl Iterator<Item = &'a T> {
    values.iter().zip(flow).filter(|(_, f)| **f).map(|(v, _)| v)
}

/// The `q` quantile (0..1, nearest rank) of `values`; `None` if empty.
pub fn percentile(values: &[f64], q: f64) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    Some(v[i])
}

fn median(values: impl Iterator<Item = f64>) -> Option<f64> {
    percentile(&values.collect::<Vec<_>>(), 0.5)
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    sum / n.max(1) as f64
}

/// Power to dB, floored at [`FLOOR_DB`].
fn db(power: f64) -> f64 {
    (10.0 * power.log10()).max(FLOOR_DB)
}

#[cfg(test)]
mod tests {
    use super::*;

    const FS: f32 = SAMPLE_RATE_HZ as f32;

    /// Uniform white noise in [-amp, amp] (a fixed LCG: reproducible).
    fn noise(n: usize, amp: f32, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                amp * (((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0)
            })
            .collect()
    }

    fn tone(n: usize, hz: f32, amp: f32) -> Vec<f32> {
        (0..n)
            .map(|i| amp * (std::f32::consts::TAU * hz * i as f32 / FS).sin())
            .collect()
    }

    fn add(a: &[f32], b: &[f32]) -> Vec<f32> {
        a.iter().zip(b).map(|(x, y)| x + y).collect()
    }

    #[test]
    fn a_tone_over_noise_is_salient_and_noise_alone_is_not() {
        let n = 3 * SAMPLE_RATE_HZ as usize;
        let hiss = noise(n, 0.05, 1);
        let noise_only = clip_stats(&hiss, &StatsConfig::default()).unwrap();
        let s = noise_only.salience_median_db.unwrap();
        assert!(
            (4.0..14.0).contains(&s),
            "white noise salience {s} dB (about 9 documented)"
        );
        let with_tone = add(&hiss, &tone(n, 700.0, 0.2));
        let toned = clip_stats(&with_tone, &StatsConfig::default()).unwrap();
        let s = toned.salience_median_db.unwrap();
        assert!(
            s > 25.0,
            "a tone 22 dB over the noise's total power: salience {s} dB"
        );
        assert!(toned.locked_share > 0.8, "locked {}", toned.locked_share);
        assert_eq!(toned.flow_frames, toned.frames);
    }

    #[test]
    fn clicks_are_counted_on_a_click_train() {
        let n = 4 * SAMPLE_RATE_HZ as usize;
        let mut x = noise(n, 0.05, 2);
        let every = SAMPLE_RATE_HZ as usize / 25; // 25 clicks a second
        for start in (every / 2..n - 8).step_by(every) {
            for (k, v) in x[start..start + 8].iter_mut().enumerate() {
                *v += if k % 2 == 0 { 0.5 } else { -0.5 };
            }
        }
        let onsets = click_onsets(&x, &StatsConfig::default());
        assert_eq!(onsets.len(), 100, "{onsets:?}");
        let s = clip_stats(&x, &StatsConfig::default()).unwrap();
        assert!(
            (s.clicks_per_s - 25.0).abs() < 2.0,
            "{} clicks/s",
            s.clicks_per_s
        );
        let calm = clip_stats(&noise(n, 0.1, 3), &StatsConfig::default()).unwrap();
        assert!(
            calm.clicks_per_s < 5.0,
            "steady noise: {} clicks/s",
            calm.clicks_per_s
        );
    }

    #[test]
    fn tilt_is_flat_for_white_and_minus_six_for_integrated_noise() {
        let x = noise(2 * SAMPLE_RATE_HZ as usize, 0.3, 4);
        let white = median(frame_tilts(&x, (200.0, 7000.0)).into_iter().flatten()).unwrap();
        assert!(white.abs() < 1.0, "white noise tilt {white} dB/oct");
        // A leaky integrator (corner about 10 Hz): -6 dB/octave above it.
        let mut y = 0.0f32;
        let brown: Vec<f32> = x
            .iter()
            .map(|&v| {
                y = 0.996 * y + v;
                y * 0.01
            })
            .collect();
        // Below 3 kHz, where the discrete integrator is still a 1/f one.
        let t = median(frame_tilts(&brown, (200.0, 3000.0)).into_iter().flatten()).unwrap();
        assert!((t + 6.0).abs() < 1.0, "integrated noise tilt {t} dB/oct");
    }

    #[test]
    fn flow_frames_level_and_background() {
        let fs = SAMPLE_RATE_HZ as usize;
        let mut x = noise(4 * fs, 1e-4, 5);
        let loud = tone(2 * fs, 440.0, 0.5);
        for (v, l) in x[fs..3 * fs].iter_mut().zip(&loud) {
            *v += l;
        }
        x.extend(std::iter::repeat_n(0.0, 2 * fs)); // zero padding: not background
        let s = clip_stats(&x, &StatsConfig::default()).unwrap();
        // 2 s of a 0.5 sine: about 125 frames, RMS 0.354 (-9.0 dBFS).
        assert!(
            (123..=127).contains(&s.flow_frames),
            "{} flow frames",
            s.flow_frames
        );
        assert!(
            (s.flow_level_dbfs + 9.03).abs() < 0.3,
            "{} dBFS",
            s.flow_level_dbfs
        );
        // Background: uniform noise of 1e-4, RMS 5.8e-5 (-84.8 dBFS).
        assert!(
            (s.flow_over_background_db - 75.7).abs() < 1.0,
            "{}",
            s.flow_over_background_db
        );
    }

    #[test]
    fn short_or_silent_clips_do_not_panic() {
        assert!(clip_stats(&[0.0; 100], &StatsConfig::default()).is_none());
        let s = clip_stats(&[0.0; 8000], &StatsConfig::default()).unwrap();
        assert_eq!(s.clicks_per_s, 0.0);
        assert_eq!(s.flow_level_dbfs, FLOOR_DB);
        assert_eq!(percentile(&[], 0.5), None);
        assert_eq!(percentile(&[3.0, 1.0, 2.0], 0.5), Some(2.0));
    }
}
