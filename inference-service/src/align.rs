//! Stream alignment: one cell's audio hops and F/T samples become model
//! frames, by acquisition time.
//!
//! Audio is placed by its sample index (the edge agent counts samples at
//! 16 kHz), F/T by its own sample index at its own rate; each stream's first
//! message fixes the time of its index 0. Chunks arriving out of order within
//! the reorder window are put back in order; a hole still open after the
//! window is filled (silence, or the last F/T sample) and counted as a gap,
//! which marks the cell degraded. Frame `k` is complete when its audio window
//! has arrived and the 8 F/T samples acquired during its newest hop have too
//! (or F/T is late by more than the window: then the last sample is held).
//!
//! No clock here: `now_ns` is an argument.

use std::collections::VecDeque;

use pour_features::contract::{
    AUDIO_BINS, FT_CHANNELS, FT_PER_FRAME, FT_RATE_HZ, FT_VALUES, HOP, N_FFT, Normalization,
    SAMPLE_RATE_HZ,
};
use pour_features::frames::{AudioFeaturizer, ft_block};
use pour_features::resonance::{ResonanceFrame, ResonancePlan, ResonanceTracker};
use pour_proto::v1::{AudioFrame, WrenchBatch};
use pour_proto::view::AudioFrameView;

mod stream;

use stream::{Gap, Stream};

const NS_PER_S: i64 = 1_000_000_000;

/// Limits of what the aligner accepts and waits for.
#[derive(Debug, Clone, Copy)]
pub struct AlignConfig {
    /// How long a hole may stay open waiting for a late chunk.
    pub reorder_window_ns: i64,
    /// Largest hole filled in; beyond it the stream restarts.
    pub max_gap_ns: i64,
    /// Largest audio chunk accepted, in samples.
    pub max_audio_samples: usize,
    /// Largest F/T batch accepted, in samples.
    pub max_ft_samples: usize,
    /// Acquisition times further than this from `now` are refused.
    pub max_clock_offset_ns: i64,
    /// Largest |force| (N) or |torque| (N m) accepted: above any F/T
    /// sensor's range (a Net F/T Omega160 saturates near 2500 N).
    pub max_ft_abs: f32,
}

impl Default for AlignConfig {
    fn default() -> Self {
        Self {
            reorder_window_ns: 48_000_000,
            max_gap_ns: NS_PER_S,
            max_audio_samples: 16_384,
            max_ft_samples: 512,
            max_clock_offset_ns: 10 * NS_PER_S,
            max_ft_abs: 10_000.0,
        }
    }
}

/// Why a message was dropped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Reject {
    #[error("audio at {0} Hz; the service takes {SAMPLE_RATE_HZ} Hz (resample at the edge)")]
    AudioRate(u32),
    #[error("F/T at {0} Hz; the service takes {FT_RATE_HZ} Hz")]
    FtRate(f32),
    #[error("{samples} samples in one message (at most {max})")]
    Oversized { samples: usize, max: usize },
    #[error("audio payload of {0} bytes is not whole s16le samples")]
    OddPcm(usize),
    #[error("empty message")]
    Empty,
    #[error("acquisition time {offset_ms} ms away from now")]
    FarFromNow { offset_ms: i64 },
    #[error("non-finite F/T sample")]
    NonFinite,
    #[error("F/T sample beyond {0} N (N m): outside any sensor's range")]
    OutOfRange(f32),
    #[error("already received or too late (sample {index})")]
    Late { index: u64 },
    #[error("sample index {0} is beyond any stream's")]
    Index(u64),
}

/// One model frame: normalised audio bins, normalised F/T block, and the
/// acquisition time of its newest sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub index: u64,
    /// Acquisition time of the newest sample (the sender's clock).
    pub t_ns: i64,
    /// When the input that completed the frame arrived (this service's
    /// clock): what the controller times stalls, stops and settling by.
    pub received_ns: i64,
    /// Inline, not a `Vec`: a frame costs no allocation on its way to the model.
    pub audio: [f32; AUDIO_BINS],
    pub ft: [f32; FT_VALUES],
    /// F/T was missing and the last sample was held.
    pub ft_held: bool,
    /// The air column's first resonance in this frame's audio (the same
    /// window's end as the model's frame).
    pub resonance: Option<ResonanceFrame>,
}

/// Counters of one cell's streams.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AlignStats {
    pub frames: u64,
    pub audio_gaps: u64,
    pub ft_gaps: u64,
    pub restarts: u64,
    pub held_ft_frames: u64,
    pub non_finite_audio: u64,
}

/// Aligns one cell's audio and F/T into model frames.
#[derive(Debug)]
pub struct Aligner {
    cfg: AlignConfig,
    norm: Normalization,
    audio: Stream<f32>,
    ft: Stream<[f32; FT_CHANNELS]>,
    featurizer: AudioFeaturizer,
    /// Fed the same samples as the featurizer, so its frame k is the model's.
    tracker: ResonanceTracker,
    /// Index of the first audio sample the featurizer saw, and frames made since.
    audio_origin: Option<u64>,
    since_origin: u64,
    /// Audio frames waiting for their F/T: (frame index, end sample, bins).
    waiting: VecDeque<(u64, u64, [f32; AUDIO_BINS])>,
    /// The tracker's frames not yet joined to their model frame.
    resonance: VecDeque<ResonanceFrame>,
    /// Released F/T samples from index `ft_first` on.
    ft_samples: VecDeque<[f32; FT_CHANNELS]>,
    ft_first: u64,
    last_ft: [f32; FT_CHANNELS],
    frames_made: u64,
    scratch_audio: Vec<f32>,
    scratch_ft: Vec<[f32; FT_CHANNELS]>,
    /// The service's clock at the latest input or poll.
    received_ns: i64,
    stats: AlignStats,
}

impl Aligner {
    pub fn new(norm: Normalization, cfg: AlignConfig) -> Self {
        Self {
            cfg,
            norm,
            audio: Stream::new(f64::from(SAMPLE_RATE_HZ)),
            ft: Stream::new(f64::from(FT_RATE_HZ)),
            featurizer: AudioFeaturizer::new(norm),
            tracker: ResonanceTracker::new(ResonancePlan::standard()),
            audio_origin: None,
            since_origin: 0,
            waiting: VecDeque::new(),
            resonance: VecDeque::new(),
            ft_samples: VecDeque::new(),
            ft_first: 0,
            last_ft: norm.ft_mean,
            frames_made: 0,
            scratch_audio: Vec::new(),
            scratch_ft: Vec::new(),
            received_ns: 0,
            stats: AlignStats::default(),
        }
    }

    pub fn stats(&self) -> AlignStats {
        AlignStats {
            non_finite_audio: self.featurizer.non_finite_samples(),
            ..self.stats
        }
    }

    /// Where the resonance tracker looks for f1 from now on, Hz.
    pub fn set_resonance_band(&mut self, band: Option<(f32, f32)>) {
        self.tracker.set_band(band);
    }

    fn check_time(&self, t_ns: i64, now_ns: i64) -> Result<(), Reject> {
        let offset = t_ns.saturating_sub(now_ns);
        // unsigned: |i64::MIN| (a hostile stamp) does not fit an i64.
        if offset.unsigned_abs() > self.cfg.max_clock_offset_ns.unsigned_abs() {
            return Err(Reject::FarFromNow {
                offset_ms: offset / 1_000_000,
            });
        }
        Ok(())
    }

    /// Takes one audio message; frames that became complete go to `out`.
    pub fn push_audio(
        &mut self,
        msg: &AudioFrame,
        now_ns: i64,
        out: &mut Vec<Frame>,
    ) -> Result<(), Reject> {
        self.push_audio_view(&AudioFrameView::from(msg), now_ns, out)
    }

    /// [`Self::push_audio`] of a message read in place (its PCM not copied).
    pub fn push_audio_view(
        &mut self,
        msg: &AudioFrameView<'_>,
        now_ns: i64,
        out: &mut Vec<Frame>,
    ) -> Result<(), Reject> {
        if msg.sample_rate_hz != SAMPLE_RATE_HZ {
            return Err(Reject::AudioRate(msg.sample_rate_hz));
        }
        if !msg.pcm_s16le.len().is_multiple_of(2) {
            return Err(Reject::OddPcm(msg.pcm_s16le.len()));
        }
        let n = msg.pcm_s16le.len() / 2;
        if n == 0 {
            return Err(Reject::Empty);
        }
        if n > self.cfg.max_audio_samples {
            return Err(Reject::Oversized {
                samples: n,
                max: self.cfg.max_audio_samples,
            });
        }
        self.check_time(msg.first_sample_time_ns, now_ns)?;
        self.received_ns = self.received_ns.max(now_ns);
        let mut samples = self.audio.buffer();
        if pour_proto::pcm::decode_s16le_into(msg.pcm_s16le, &mut samples).is_err() {
            self.audio.recycle(samples);
            return Err(Reject::OddPcm(msg.pcm_s16le.len()));
        }
        self.audio.insert(
            msg.first_sample_index,
            msg.first_sample_time_ns,
            samples,
            self.cfg.max_gap_ns,
        )?;
        self.drain_audio();
        self.emit(out);
        Ok(())
    }

    /// Takes one F/T message; frames that became complete go to `out`.
    pub fn push_ft(
        &mut self,
        msg: &WrenchBatch,
        now_ns: i64,
        out: &mut Vec<Frame>,
    ) -> Result<(), Reject> {
        if (msg.sample_rate_hz - FT_RATE_HZ as f32).abs() > 0.5 {
            return Err(Reject::FtRate(msg.sample_rate_hz));
        }
        if msg.samples.is_empty() {
            return Err(Reject::Empty);
        }
        if msg.samples.len() > self.cfg.max_ft_samples {
            return Err(Reject::Oversized {
                samples: msg.samples.len(),
                max: self.cfg.max_ft_samples,
            });
        }
        self.check_time(msg.first_sample_time_ns, now_ns)?;
        let mut samples = self.ft.buffer();
        samples.extend(msg.samples.iter().map(|w| w.to_array()));
        if samples.iter().flatten().any(|v| !v.is_finite()) {
            self.ft.recycle(samples);
            return Err(Reject::NonFinite);
        }
        // Beyond any F/T sensor's range: a corrupt or hostile sample, which
        // would fill the model's state with infinities.
        if samples
            .iter()
            .flatten()
            .any(|v| v.abs() > self.cfg.max_ft_abs)
        {
            self.ft.recycle(samples);
            return Err(Reject::OutOfRange(self.cfg.max_ft_abs));
        }
        self.received_ns = self.received_ns.max(now_ns);
        self.ft.insert(
            msg.first_sample_index,
            msg.first_sample_time_ns,
            samples,
            self.cfg.max_gap_ns,
        )?;
        self.drain_ft();
        self.emit(out);
        Ok(())
    }

    /// Lets frames whose F/T is overdue go out with the last sample held
    /// (call on a timer: F/T may have stopped altogether).
    pub fn poll(&mut self, now_ns: i64, out: &mut Vec<Frame>) {
        self.received_ns = self.received_ns.max(now_ns);
        self.emit_until(Some(now_ns), out);
    }

    fn drain_audio(&mut self) {
        let mut released = std::mem::take(&mut self.scratch_audio);
        released.clear();
        let gap = self.audio.release(
            self.cfg.reorder_window_ns,
            self.cfg.max_gap_ns,
            &0.0,
            &mut released,
        );
        match gap {
            Gap::None => {}
            Gap::Filled(_) => self.stats.audio_gaps += 1,
            Gap::Restart => {
                self.stats.restarts += 1;
                self.featurizer = AudioFeaturizer::new(self.norm);
                self.tracker.reset();
                self.audio_origin = None;
                self.since_origin = 0;
                self.waiting.clear();
                self.resonance.clear();
            }
        }
        if !released.is_empty() {
            let start = self.audio.next - released.len() as u64;
            let origin = *self.audio_origin.get_or_insert(start);
            let waiting = &mut self.waiting;
            let made = &mut self.frames_made;
            let since = &mut self.since_origin;
            self.featurizer.push(&released, |bins| {
                let k = *made;
                *made += 1;
                let end = origin + *since * HOP as u64 + N_FFT as u64;
                *since += 1;
                let mut row = [0.0; AUDIO_BINS];
                for (r, b) in row.iter_mut().zip(bins) {
                    *r = *b;
                }
                waiting.push_back((k, end, row));
            });
            let resonance = &mut self.resonance;
            self.tracker.push(&released, |f| resonance.push_back(*f));
        }
        self.scratch_audio = released;
    }

    fn drain_ft(&mut self) {
        let mut released = std::mem::take(&mut self.scratch_ft);
        released.clear();
        let fill = self.last_ft;
        match self.ft.release(
            self.cfg.reorder_window_ns,
            self.cfg.max_gap_ns,
            &fill,
            &mut released,
        ) {
            Gap::None => {}
            Gap::Filled(_) => self.stats.ft_gaps += 1,
            Gap::Restart => {
                self.stats.restarts += 1;
                self.ft_samples.clear();
            }
        }
        if self.ft_samples.is_empty() {
            self.ft_first = self.ft.next - released.len() as u64;
        }
        if let Some(last) = released.last() {
            self.last_ft = *last;
        }
        self.ft_samples.extend(released.drain(..));
        self.scratch_ft = released;
    }

    fn emit(&mut self, out: &mut Vec<Frame>) {
        self.emit_until(None, out);
    }

    /// Emits waiting frames in order while their F/T is there; with `now`,
    /// also frames whose F/T is overdue by more than the reorder window.
    fn emit_until(&mut self, now_ns: Option<i64>, out: &mut Vec<Frame>) {
        while let Some((k, end, _)) = self.waiting.front() {
            let (k, end) = (*k, *end);
            let Some(t_end) = self.audio.time_of(end) else {
                break;
            };
            let hop_start = t_end - (HOP as i64 * NS_PER_S) / i64::from(SAMPLE_RATE_HZ);
            let block = self.ft_block_for(hop_start);
            let overdue = now_ns.is_some_and(|now| now - t_end > self.cfg.reorder_window_ns);
            let ft_newer = self
                .ft
                .time_of(self.ft.next)
                .is_some_and(|t| t > t_end + self.cfg.reorder_window_ns);
            let (ft, held) = match block {
                Some(b) => (b, false),
                None if overdue || ft_newer => {
                    (ft_block(&[self.last_ft; FT_PER_FRAME], &self.norm), true)
                }
                None => break,
            };
            let Some((_, _, audio)) = self.waiting.pop_front() else {
                break;
            };
            if held {
                self.stats.held_ft_frames += 1;
            }
            self.stats.frames += 1;
            // The tracker's frames count from the same origin as the
            // featurizer's: frame n of the stream is model frame
            // `k - since_origin + n`; older ones are dropped.
            let first_of_stream = self.frames_made - self.since_origin;
            while self
                .resonance
                .front()
                .is_some_and(|r| first_of_stream + r.frame < k)
            {
                self.resonance.pop_front();
            }
            let resonance = self
                .resonance
                .front()
                .filter(|r| first_of_stream + r.frame == k)
                .copied();
            out.push(Frame {
                index: k,
                t_ns: t_end,
                received_ns: self.received_ns,
                audio,
                ft,
                ft_held: held,
                resonance,
            });
        }
    }

    /// The 8 F/T samples acquired from `hop_start` on, if all released;
    /// drops older samples.
    fn ft_block_for(&mut self, hop_start: i64) -> Option<[f32; FT_VALUES]> {
        let (i0, t0) = self.ft.base?;
        let rel = (hop_start - t0) as f64 * f64::from(FT_RATE_HZ) / NS_PER_S as f64;
        let first = (i0 as f64 + rel.ceil()).max(0.0) as u64;
        while self.ft_first < first && !self.ft_samples.is_empty() {
            self.ft_samples.pop_front();
            self.ft_first += 1;
        }
        if self.ft_first > first || self.ft_samples.len() < FT_PER_FRAME {
            return None;
        }
        let mut block = [[0.0; FT_CHANNELS]; FT_PER_FRAME];
        for (slot, s) in block.iter_mut().zip(&self.ft_samples) {
            *slot = *s;
        }
        Some(ft_block(&block, &self.norm))
    }
}
