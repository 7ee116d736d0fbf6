//! The paper's network evaluation: the fraction of frames whose |H_hat - H_a|
//! is below a threshold, in 4 s windows from a zero state (as trained) and run
//! statefully over whole pours (as served).

use candle_core::{Device, Tensor};
use pour_features::contract::{AUDIO_BINS, FT_VALUES};
use pour_features::frames::clip_features;
use pour_sim::rng::Rng;

use crate::augment::NoiseBank;
use crate::data::Pour;
use crate::train::Trained;

/// Absolute errors (mm) of every evaluated frame, with the true air column,
/// the frame's position in its run (frames since the zero state) and its
/// pour (index in the evaluated set).
#[derive(Debug, Clone, Default)]
pub struct Errors {
    pub abs_mm: Vec<f32>,
    /// Estimate minus truth: a model that lags an emptying target reads high.
    pub signed_mm: Vec<f32>,
    pub true_mm: Vec<f32>,
    pub position: Vec<u32>,
    pub pour: Vec<u32>,
}

impl Errors {
    /// Fraction of frames with |error| < `threshold_mm`.
    pub fn within(&self, threshold_mm: f32) -> f64 {
        if self.abs_mm.is_empty() {
            return 0.0;
        }
        self.abs_mm.iter().filter(|e| **e < threshold_mm).count() as f64 / self.abs_mm.len() as f64
    }

    /// A 95 % interval for [`Errors::within`] from a bootstrap over pours
    /// (frames of one pour are not independent, pours are): on 30 held-out
    /// pours it is several points wide, so two models closer than that are
    /// not told apart by one set. Seeded, so a report is reproducible.
    pub fn within_interval(&self, threshold_mm: f32) -> (f64, f64) {
        let pours = self.per_pour(threshold_mm);
        bootstrap(pours.len(), |pick| share(&pours, pick))
    }

    /// A 95 % interval for `self.within - other.within`, both evaluated on
    /// the same pours: each resample draws the same pours for both models.
    pub fn gap_interval(&self, other: &Errors, threshold_mm: f32) -> (f64, f64) {
        let (a, b) = (self.per_pour(threshold_mm), other.per_pour(threshold_mm));
        if a.len() != b.len() {
            return (f64::NAN, f64::NAN);
        }
        bootstrap(a.len(), |pick| share(&a, pick) - share(&b, pick))
    }

    /// (frames within, frames) of each pour, in pour order.
    fn per_pour(&self, threshold_mm: f32) -> Vec<(u64, u64)> {
        let mut per_pour: std::collections::BTreeMap<u32, (u64, u64)> = Default::default();
        for (e, p) in self.abs_mm.iter().zip(&self.pour) {
            let (hit, all) = per_pour.entry(*p).or_default();
            *hit += u64::from(*e < threshold_mm);
            *all += 1;
        }
        per_pour.into_values().collect()
    }

    pub fn mean(&self) -> f64 {
        self.abs_mm.iter().map(|e| f64::from(*e)).sum::<f64>() / self.abs_mm.len().max(1) as f64
    }

    /// Mean of estimate minus truth.
    pub fn bias(&self) -> f64 {
        self.signed_mm.iter().map(|e| f64::from(*e)).sum::<f64>()
            / self.signed_mm.len().max(1) as f64
    }

    pub fn extend(&mut self, other: Errors) {
        self.abs_mm.extend(other.abs_mm);
        self.signed_mm.extend(other.signed_mm);
        self.true_mm.extend(other.true_mm);
        self.position.extend(other.position);
        self.pour.extend(other.pour);
    }

    fn push(&mut self, predicted: f32, truth: f32, position: usize) {
        self.abs_mm.push((predicted - truth).abs());
        self.signed_mm.push(predicted - truth);
        self.true_mm.push(truth);
        self.position.push(position as u32);
    }

    /// The frames for which `keep(true_mm, position)` holds.
    pub fn filter(&self, keep: impl Fn(f32, u32) -> bool) -> Errors {
        self.select(|i| keep(self.true_mm[i], self.position[i]))
    }

    /// The frames of the pours (indices in the evaluated set) `keep` accepts.
    pub fn of_pours(&self, keep: impl Fn(usize) -> bool) -> Errors {
        self.select(|i| keep(self.pour[i] as usize))
    }

    fn select(&self, keep: impl Fn(usize) -> bool) -> Errors {
        let mut out = Errors::default();
        for i in (0..self.abs_mm.len()).filter(|&i| keep(i)) {
            out.abs_mm.push(self.abs_mm[i]);
            out.signed_mm.push(self.signed_mm[i]);
            out.true_mm.push(self.true_mm[i]);
            out.position.push(self.position[i]);
            out.pour.push(self.pour[i]);
        }
        out
    }
}

/// The 2.5th and 97.5th percentiles of `stat` over resamples of `n` pours
/// drawn with replacement ((0, 0) without pours).
fn bootstrap(n: usize, stat: impl Fn(&[usize]) -> f64) -> (f64, f64) {
    const RESAMPLES: usize = 2000;
    if n == 0 {
        return (0.0, 0.0);
    }
    let mut rng = Rng::new(0x626f_6f74);
    let mut pick = vec![0; n];
    let mut stats: Vec<f64> = (0..RESAMPLES)
        .map(|_| {
            for p in pick.iter_mut() {
                *p = rng.below(n);
            }
            stat(&pick)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    (stats[RESAMPLES / 40], stats[RESAMPLES - 1 - RESAMPLES / 40])
}

/// Share of frames within the threshold over the picked pours.
fn share(pours: &[(u64, u64)], pick: &[usize]) -> f64 {
    let (hit, all) = pick
        .iter()
        .fold((0, 0), |(h, a), &i| (h + pours[i].0, a + pours[i].1));
    hit as f64 / all.max(1) as f64
}

/// Frames from the first to the last with flow at the lip (the pour itself).
fn pour_span(pour: &Pour) -> Option<(usize, usize)> {
    let first = pour.flowing.iter().position(|f| *f)?;
    let last = pour.flowing.iter().rposition(|f| *f)?;
    Some((first, last + 1))
}

/// Audio with noise mixed in at `snr_db` (None: clean), reproducibly per
/// pour: the offset into the noise is drawn from the pour's name, so a pour
/// hears the same noise in any set it is evaluated in.
fn noisy_audio(pour: &Pour, noise: Option<(&NoiseBank, f64)>) -> Vec<f32> {
    let mut audio = pour.audio.clone();
    if let Some((bank, snr)) = noise {
        let seed = pour.name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
        });
        bank.mix(&mut audio, snr, &mut Rng::new(seed));
    }
    audio
}

/// `one` for each pour, once per kind of noise in the bank (clean: once),
/// so which kind a pour happens to draw does not sway the figure: with one
/// draw per pour, 30 pours moved the fraction within 5 mm by 2-3 points.
fn per_kind(
    pours: &[Pour],
    noise: Option<(&NoiseBank, f64)>,
    one: impl Fn(&Pour, Option<(&NoiseBank, f64)>) -> anyhow::Result<Errors>,
) -> anyhow::Result<Errors> {
    let runs: Vec<Option<(NoiseBank, f64)>> = match noise {
        None => vec![None],
        Some((bank, snr)) => bank.kinds().into_iter().map(|b| Some((b, snr))).collect(),
    };
    let mut errors = Errors::default();
    for run_noise in &runs {
        let noise = run_noise.as_ref().map(|(b, snr)| (b, *snr));
        for (index, pour) in pours.iter().enumerate() {
            let mut e = one(pour, noise)?;
            e.pour = vec![index as u32; e.abs_mm.len()];
            errors.extend(e);
        }
    }
    Ok(errors)
}

fn run(
    model: &Trained,
    audio: Vec<f32>,
    ft: Vec<f32>,
    b: usize,
    t: usize,
) -> anyhow::Result<Vec<f32>> {
    let dev = Device::Cpu;
    let a = Tensor::from_vec(audio, (b, t, AUDIO_BINS), &dev)?;
    let f = Tensor::from_vec(ft, (b, t, FT_VALUES), &dev)?;
    let y = crate::train::predict_mm(&model.net, &a, &f)?;
    Ok(y.flatten_all()?.to_vec1()?)
}

/// Errors over each whole pour, run from a zero state in one pass.
pub fn stateful(
    model: &Trained,
    pours: &[Pour],
    noise: Option<(&NoiseBank, f64)>,
) -> anyhow::Result<Errors> {
    per_kind(pours, noise, |pour, noise| stateful_one(model, pour, noise))
}

fn stateful_one(
    model: &Trained,
    pour: &Pour,
    noise: Option<(&NoiseBank, f64)>,
) -> anyhow::Result<Errors> {
    let mut errors = Errors::default();
    let Some((s, e)) = pour_span(pour) else {
        return Ok(errors);
    };
    let audio = noisy_audio(pour, noise);
    let mut feats = clip_features(&audio, &pour.ft, &model.info.norm);
    let n = feats.frames.min(pour.frames());
    feats.audio.truncate(n * AUDIO_BINS);
    feats.ft.truncate(n * FT_VALUES);
    let y = run(model, feats.audio, feats.ft, 1, n)?;
    let end = e.min(n);
    for (k, (pred, truth)) in y.iter().zip(&pour.h_air_mm).enumerate().take(end).skip(s) {
        errors.push(*pred, *truth, k);
    }
    Ok(errors)
}

/// Errors over consecutive windows of `frames` inside each pour, each from a zero state.
pub fn windows(
    model: &Trained,
    pours: &[Pour],
    frames: usize,
    noise: Option<(&NoiseBank, f64)>,
) -> anyhow::Result<Errors> {
    per_kind(pours, noise, |pour, noise| {
        windows_one(model, pour, frames, noise)
    })
}

fn windows_one(
    model: &Trained,
    pour: &Pour,
    frames: usize,
    noise: Option<(&NoiseBank, f64)>,
) -> anyhow::Result<Errors> {
    let mut errors = Errors::default();
    let Some((s, e)) = pour_span(pour) else {
        return Ok(errors);
    };
    let audio = noisy_audio(pour, noise);
    let mut batch_a = Vec::new();
    let mut batch_f = Vec::new();
    let mut starts = Vec::new();
    let mut start = s;
    while start + frames <= e.min(pour.frames()) {
        let (ra, rf) = pour.clip_ranges(start, frames);
        let (a, f) = (&audio[ra], &pour.ft[rf]);
        let feats = clip_features(a, f, &model.info.norm);
        if feats.frames < frames {
            break;
        }
        batch_a.extend_from_slice(&feats.audio[..frames * AUDIO_BINS]);
        batch_f.extend_from_slice(&feats.ft[..frames * FT_VALUES]);
        starts.push(start);
        start += frames;
    }
    if starts.is_empty() {
        return Ok(errors);
    }
    let y = run(model, batch_a, batch_f, starts.len(), frames)?;
    for (w, &st) in starts.iter().enumerate() {
        for k in 0..frames {
            errors.push(y[w * frames + k], pour.h_air_mm[st + k], k);
        }
    }
    Ok(errors)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `pours` pours of 100 frames; pour i has `hits(i)` frames within 5 mm.
    fn errors(pours: u32, hits: impl Fn(u32) -> u32) -> Errors {
        let mut e = Errors::default();
        for p in 0..pours {
            for k in 0..100 {
                let err = if k < hits(p) { 1.0 } else { 9.0 };
                e.push(50.0 + err, 50.0, k as usize);
                e.pour.push(p);
            }
        }
        e
    }

    #[test]
    fn the_interval_is_a_point_when_every_pour_scores_alike() {
        let e = errors(30, |_| 80);
        assert_eq!(e.within_interval(5.0), (0.8, 0.8));
    }

    #[test]
    fn the_interval_holds_the_share_and_narrows_with_more_pours() {
        let few = errors(4, |p| if p % 2 == 0 { 100 } else { 60 });
        let many = errors(40, |p| if p % 2 == 0 { 100 } else { 60 });
        for e in [&few, &many] {
            let (lo, hi) = e.within_interval(5.0);
            assert!(lo < e.within(5.0) && e.within(5.0) < hi, "{lo} {hi}");
        }
        let width = |e: &Errors| {
            let (lo, hi) = e.within_interval(5.0);
            hi - lo
        };
        assert!(width(&many) < 0.5 * width(&few));
        assert_eq!(Errors::default().within_interval(5.0), (0.0, 0.0));
    }

    #[test]
    fn a_gap_on_the_same_pours_is_tighter_than_the_shares_it_subtracts() {
        // Pours differ a lot in difficulty; the better model is 10 points
        // better on every one of them.
        let hard = |p: u32| 40 + 5 * (p % 10);
        let better = errors(30, |p| hard(p) + 10);
        let worse = errors(30, hard);
        let (lo, hi) = better.gap_interval(&worse, 5.0);
        assert!(
            (lo - 0.1).abs() < 1e-9 && (hi - 0.1).abs() < 1e-9,
            "{lo} {hi}"
        );
        let (a, b) = better.within_interval(5.0);
        assert!(b - a > 0.03, "{a} {b}");
        assert!(better.gap_interval(&errors(29, hard), 5.0).0.is_nan());
    }
}
