//! The served estimator over a recorded pour, offline: the same aligner,
//! resonance tracker, model step and height filter as a live cell, fed
//! from samples already decoded instead of from Zenoh. Sans-IO: the caller
//! reads the files (`pour-model track`).
//!
//! The recording is one pour from its start to its end, so no controller
//! starts it ([`CellPipeline::pour_throughout`]). Without F/T the aligner
//! holds the model's F/T input at its mean, the filter then trusts the
//! model as one that hears only, and the flow counts as established once
//! the tracker has locked on a resonance.

use pour_features::contract::{FT_RATE_HZ, HOP, SAMPLE_RATE_HZ};
use pour_geometry::ContainerShape;
use pour_proto::pcm::encode_s16le;
use pour_proto::v1::{AudioFrame, Wrench, WrenchBatch};

use crate::cell::{CellConfig, CellPipeline};
use crate::model::Model;

/// Host time of the recording's first sample (any fixed instant will do;
/// the aligner only needs times near `now`).
const T0_NS: i64 = 1_800_000_000_000_000_000;
/// The estimate is taken as published this long after its frame.
const LATENCY_NS: i64 = 1_000_000;
/// F/T samples per batch, as an edge agent sends them.
const FT_BATCH: usize = 8;

/// One row of a track: one model frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackRow {
    /// Time of the frame's newest sample from the recording's start, s.
    pub t_s: f64,
    /// The served (smoothed) air column, mm.
    pub h_air_mm: f32,
    /// Its standard deviation, mm (0 while it is a guess before the flow).
    pub sigma_mm: f32,
    /// The model's own estimate, mm.
    pub raw_h_air_mm: f32,
    /// The first resonance the tracker follows, Hz (NaN: none yet).
    pub f1_hz: f32,
    /// How far this frame's resonance stands above the background, dB.
    pub salience_db: f32,
    /// This frame's resonance moved the track (false: it coasted, and
    /// `f1_hz` is the track's prediction).
    pub f1_heard: bool,
    /// The sources' shares of the estimate (0 before the flow).
    pub weight_model: f32,
    pub weight_physics: f32,
    /// How loud the frame is: the mean of its normalised log-spectrum bins
    /// (the pour's jet is its loudest sound).
    pub loudness: f32,
}

#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    #[error("the recording has no audio")]
    NoAudio,
    #[error("the model failed: {0}")]
    Model(String),
    #[error("the recording was refused: {0}")]
    Refused(#[from] crate::align::Reject),
}

/// Runs the served estimator over `audio` (mono, 16 kHz, in [-1, 1]) and,
/// if given, `ft` (Fx, Fy, Fz N, Tx, Ty, Tz N m at 500 Hz, from the same
/// start) for a pour into `shape`; one row per model frame.
pub fn track<M: Model>(
    model: &mut M,
    shape: ContainerShape,
    cfg: CellConfig,
    audio: &[f32],
    ft: Option<&[[f32; 6]]>,
) -> Result<Vec<TrackRow>, TrackError> {
    if audio.is_empty() {
        return Err(TrackError::NoAudio);
    }
    let mut pipe = CellPipeline::new(
        cfg,
        model.norm(),
        Some(shape),
        model.zero_state(),
        model.id().to_owned(),
    );
    pipe.pour_throughout();
    let time_of = |index: usize, rate: f64| T0_NS + (index as f64 / rate * 1e9).round() as i64;
    let ft = ft.unwrap_or(&[]);
    let mut rows = Vec::new();
    let mut next_ft = 0;
    for (k, hop) in audio.chunks(HOP).enumerate() {
        let first = k * HOP;
        let now = time_of(first + hop.len(), f64::from(SAMPLE_RATE_HZ)) + LATENCY_NS;
        // The F/T acquired up to the end of this hop goes in first.
        while next_ft < ft.len() && time_of(next_ft, f64::from(FT_RATE_HZ)) < now {
            let end = (next_ft + FT_BATCH).min(ft.len());
            pipe.push_ft(
                &wrench_batch(
                    &ft[next_ft..end],
                    next_ft,
                    time_of(next_ft, f64::from(FT_RATE_HZ)),
                ),
                now,
            )?;
            next_ft = end;
        }
        let frame = AudioFrame {
            pcm_s16le: encode_s16le(hop),
            sample_rate_hz: SAMPLE_RATE_HZ,
            first_sample_time_ns: time_of(first, f64::from(SAMPLE_RATE_HZ)),
            sequence: k as u64,
            first_sample_index: first as u64,
            device: "recording".into(),
        };
        pipe.push_audio(&frame, now)?;
        // Without F/T the aligner holds it once it is overdue.
        let mut ignored = Vec::new();
        pipe.tick(now + 100_000_000, &mut ignored);
        while let Some(frame) = pipe.next_frame() {
            let mut state = pipe.state.clone();
            let h = model
                .step(&[(&frame.audio, &frame.ft)], &mut [&mut state])
                .map_err(|e| TrackError::Model(e.to_string()))?;
            pipe.state = state;
            let out = pipe.on_estimate(&frame, h[0], now);
            let Some(e) = out.estimate else { continue };
            let w = e.weights.unwrap_or_default();
            let r = frame.resonance;
            rows.push(TrackRow {
                t_s: (frame.t_ns - T0_NS) as f64 / 1e9,
                h_air_mm: e.h_air_smoothed_mm,
                sigma_mm: e.sigma_mm,
                raw_h_air_mm: e.h_air_mm,
                f1_hz: r.and_then(|r| r.f1_hz).unwrap_or(f32::NAN),
                salience_db: r.map_or(0.0, |r| r.salience_db),
                f1_heard: r.is_some_and(|r| r.updated),
                weight_model: w.model,
                weight_physics: w.physics,
                loudness: crate::controller::loudness(&frame.audio),
            });
        }
    }
    Ok(rows)
}

fn wrench_batch(samples: &[[f32; 6]], first_index: usize, t_ns: i64) -> WrenchBatch {
    WrenchBatch {
        samples: samples.iter().map(|w| Wrench::from_array(*w)).collect(),
        sample_rate_hz: FT_RATE_HZ as f32,
        first_sample_time_ns: t_ns,
        sequence: (first_index / FT_BATCH) as u64,
        first_sample_index: first_index as u64,
        sensor_status: 0,
        lost_samples: 0,
    }
}
