//! The first resonance f1 of the air column, frame by frame, and the air
//! column it implies (`docs/resonance.md`).
//!
//! One output per model frame: frame k is emitted when the model's STFT
//! frame k is (after sample `k*HOP + N_FFT`), from a longer analysis window
//! that ends there. Each frame the spectrum offers combs over f1, 3 f1, 5 f1
//! (a quarter-wave resonator has odd modes only); a causal tracker follows f1
//! across frames and coasts, without falling, through frames where nothing
//! stands out.
//!
//! - [`ResonancePlan`]: window, FFT plan and parameters, built once and
//!   shared by every tracker; [`ResonancePlan::track_clip`] is the batch API.
//! - [`ResonanceTracker`]: one stream, one hop in, at most one frame out;
//!   it gives the frames of `track_clip` on the concatenated input, bit for
//!   bit (both go through one `Core::step`).
//! - `spectrum`: one frame's combs; `track`: the Kalman track on 1/f1;
//!   [`physics`]: f1 to air column and back.

pub mod column;
pub mod physics;
mod spectrum;
mod taper;
mod track;

pub use spectrum::SpectrumConfig;
pub use track::TrackConfig;

use crate::contract::{HOP, N_FFT};
use spectrum::{SpectrumPlan, SpectrumScratch};
use track::F1Track;

/// Everything the tracker can be tuned by; [`Default`] is documented on each part.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ResonanceConfig {
    pub spectrum: SpectrumConfig,
    pub track: TrackConfig,
}

/// One frame's answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResonanceFrame {
    /// Index of the model's STFT frame this belongs to.
    pub frame: u64,
    /// Tracked first resonance, Hz; None until the tracker has locked on.
    pub f1_hz: Option<f32>,
    /// One sigma of `f1_hz`, Hz (infinite before the lock); it grows while
    /// the track coasts.
    pub sigma_hz: f32,
    /// Whether this frame's measurement moved the track (false: coasted).
    pub updated: bool,
    /// This frame's best comb, whatever the tracker made of it: its f1, Hz
    /// (its heard teeth averaged, the higher ones over their learnt ratios).
    pub raw_f1_hz: Option<f32>,
    /// How far that comb's teeth stand above the background, dB (0 when the
    /// frame has no peak in range). White noise alone averages about 9 dB.
    pub salience_db: f32,
    /// Its 3rd and 5th teeth relative to the first, dB (None when the tooth
    /// is above Nyquist or there is no comb).
    pub h3_db: Option<f32>,
    pub h5_db: Option<f32>,
}

/// Window, FFT plan and parameters: cheap to clone, shared by trackers.
#[derive(Debug, Clone)]
pub struct ResonancePlan {
    config: ResonanceConfig,
    spectrum: SpectrumPlan,
    /// Delay of the analysed spectrum behind the model frame's centre.
    lag_frames: f64,
}

impl ResonancePlan {
    /// Panics on an impossible configuration: an odd or too short FFT, or a
    /// search range outside 0..Nyquist.
    pub fn new(config: ResonanceConfig) -> Self {
        let spectrum = SpectrumPlan::new(config.spectrum);
        Self {
            config,
            lag_frames: spectrum.lag_frames(),
            spectrum,
        }
    }

    /// The plan of [`ResonanceConfig::default`], built once per process:
    /// a tracker made from it (a clone) plans no FFT of its own.
    pub fn standard() -> &'static ResonancePlan {
        static PLAN: std::sync::OnceLock<ResonancePlan> = std::sync::OnceLock::new();
        PLAN.get_or_init(|| ResonancePlan::new(ResonanceConfig::default()))
    }

    pub fn config(&self) -> &ResonanceConfig {
        &self.config
    }

    /// Number of frames in `len` samples: that of the model's STFT.
    pub fn frame_count(&self, len: usize) -> usize {
        if len < N_FFT {
            0
        } else {
            (len - N_FFT) / HOP + 1
        }
    }

    /// The frames of a whole clip (batch API); samples before the clip's
    /// start count as zeros, as in the streaming tracker.
    pub fn track_clip(&self, signal: &[f32]) -> Vec<ResonanceFrame> {
        let window = self.spectrum.config().window;
        let mut core = Core::new(self);
        let mut padded = vec![0.0; window];
        (0..self.frame_count(signal.len()))
            .map(|k| {
                let end = k * HOP + N_FFT;
                let samples = if end >= window {
                    &signal[end - window..end]
                } else {
                    padded[window - end..].copy_from_slice(&signal[..end]);
                    &padded[..]
                };
                core.step(samples)
            })
            .collect()
    }
}

thread_local! {
    /// The analysis buffers, one set per thread for all its streams: they
    /// carry nothing from one frame to the next, and ~36 KB per stream
    /// kept a worker of hundreds of cells out of its caches.
    static SCRATCH: std::cell::RefCell<Option<SpectrumScratch>> =
        const { std::cell::RefCell::new(None) };
}

/// Track state of one stream: the code both APIs share.
#[derive(Debug, Clone)]
struct Core {
    plan: ResonancePlan,
    track: F1Track,
    next_frame: u64,
}

impl Core {
    fn new(plan: &ResonancePlan) -> Self {
        Self {
            plan: plan.clone(),
            track: F1Track::new(
                plan.config.track,
                plan.lag_frames,
                plan.config.spectrum.harmonic_tolerance,
            ),
            next_frame: 0,
        }
    }

    fn reset(&mut self) {
        self.track.reset();
        self.next_frame = 0;
    }

    /// One frame from the last `window` samples.
    fn step(&mut self, samples: &[f32]) -> ResonanceFrame {
        SCRATCH.with_borrow_mut(|slot| {
            let scratch = match slot {
                Some(s) if self.plan.spectrum.fits(s) => s,
                _ => slot.insert(self.plan.spectrum.scratch()),
            };
            self.analyse(samples, scratch)
        })
    }

    fn analyse(&mut self, samples: &[f32], scratch: &mut SpectrumScratch) -> ResonanceFrame {
        self.plan.spectrum.analyse(samples, scratch);
        let combs = &scratch.combs;
        let t = self.track.step(combs);
        let best = combs.first();
        let frame = ResonanceFrame {
            frame: self.next_frame,
            f1_hz: t.f1_hz,
            sigma_hz: t.sigma_hz,
            updated: t.updated,
            raw_f1_hz: best.map(|c| self.track.measured_f1(c) as f32),
            salience_db: best.map_or(0.0, |c| c.salience_db),
            h3_db: best.and_then(|c| c.h3_db),
            h5_db: best.and_then(|c| c.h5_db),
        };
        self.next_frame += 1;
        frame
    }
}

/// The streaming tracker of one audio stream at 16 kHz.
#[derive(Debug, Clone)]
pub struct ResonanceTracker {
    core: Core,
    /// The last `window` samples or more (zeros before the stream's start).
    history: Vec<f32>,
    received: u64,
}

impl ResonanceTracker {
    pub fn new(plan: &ResonancePlan) -> Self {
        let window = plan.spectrum.config().window;
        let mut history = Vec::with_capacity(2 * window);
        history.resize(window, 0.0);
        Self {
            core: Core::new(plan),
            history,
            received: 0,
        }
    }

    /// Forgets the stream: the next sample is the first of a new one.
    pub fn reset(&mut self) {
        let window = self.core.plan.spectrum.config().window;
        self.history.clear();
        self.history.resize(window, 0.0);
        self.received = 0;
        self.core.reset();
    }

    /// Narrows the search to f1 in `band` Hz from the next frame on (None:
    /// the whole range): a caller that knows roughly how long the air
    /// column is keeps the track off tones that cannot be its resonance.
    pub fn set_band(&mut self, band: Option<(f32, f32)>) {
        self.core.track.set_band(band);
    }

    /// Appends samples (any number) and calls `on_frame` with every frame
    /// they complete.
    pub fn push(&mut self, samples: &[f32], mut on_frame: impl FnMut(&ResonanceFrame)) {
        let window = self.core.plan.spectrum.config().window;
        let (n_fft, hop) = (N_FFT as u64, HOP as u64);
        let mut rest = samples;
        // A run of samples at a time, up to the next frame or the point
        // where the history is compacted (the same frames as one by one).
        while !rest.is_empty() {
            let to_frame = if self.received < n_fft {
                n_fft - self.received
            } else {
                hop - (self.received - n_fft) % hop
            };
            let to_full = 2 * window - self.history.len();
            let n = rest.len().min(to_full).min(to_frame as usize);
            debug_assert!(n > 0, "a frame or the compaction is always ahead");
            self.history.extend_from_slice(&rest[..n]);
            self.received += n as u64;
            rest = &rest[n..];
            if n as u64 == to_frame {
                let start = self.history.len() - window;
                let frame = self.core.step(&self.history[start..]);
                on_frame(&frame);
            }
            if self.history.len() == 2 * window {
                self.history.drain(..window);
            }
        }
    }

    /// One hop of [`HOP`] samples in, the frame it completes out (None for
    /// the first hop, whose frame also needs the second).
    pub fn push_hop(&mut self, hop: &[f32]) -> Option<ResonanceFrame> {
        assert_eq!(hop.len(), HOP, "push_hop takes exactly one hop");
        let mut out = None;
        self.push(hop, |f| out = Some(*f));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_is_shared_across_threads_and_a_tracker_moves_to_one() {
        fn shared<T: Send + Sync>() {}
        fn sent<T: Send>() {}
        shared::<ResonancePlan>();
        sent::<ResonanceTracker>();
    }

    #[test]
    fn frames_come_out_with_the_models_stft_frames() {
        let plan = ResonancePlan::new(ResonanceConfig::default());
        let stft = crate::stft::Stft::new(crate::stft::StftConfig::MPNET);
        for len in [0, 511, 512, 767, 768, 5000] {
            assert_eq!(plan.frame_count(len), stft.frame_count(len), "{len}");
            assert_eq!(
                plan.track_clip(&vec![0.0; len]).len(),
                stft.frame_count(len)
            );
        }
    }
}
