//! One cell's raw signals for its dashboard view: a spectrogram waterfall
//! from its audio (the shared STFT of pour-features, the same the model
//! hears) and its force/torque, both kept short and sent as deltas. Sans-IO.

use std::collections::VecDeque;

use pour_features::contract::SAMPLE_RATE_HZ;
use pour_features::frames::mpnet_stft;
use pour_features::stft::{StreamingStft, to_db};
use pour_proto::pcm::decode_s16le_into;
use pour_proto::v1::{AudioFrame, WrenchBatch};
use serde::Serialize;

/// Bins shown: 0-4 kHz of the 257 (31.25 Hz each), where air-column
/// resonances and their first harmonics live.
pub const BINS: usize = 128;
/// Every `COLUMN_EVERY`-th STFT frame becomes a column (31 columns/s).
const COLUMN_EVERY: u32 = 2;
/// dB (of the unnormalised 512-point STFT magnitude) mapped to 0..=255:
/// quiet rooms sit near the bottom, pouring sound fills the upper half.
const DB_MIN: f32 = -60.0;
const DB_MAX: f32 = 40.0;
const KEEP_COLUMNS: usize = 256;
const KEEP_FT: usize = 640;

/// What changed since the client's last view.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Delta {
    /// Spectrogram columns, oldest first: `BINS` values 0-255 (dB, -60..40).
    pub columns: Vec<Vec<u8>>,
    /// F/T points, oldest first: [time s (acquisition), Fx, Fy, Fz, |F|] in N.
    pub ft: Vec<[f64; 5]>,
}

#[derive(Debug)]
pub struct Signals {
    stft: StreamingStft,
    pcm: Vec<f32>,
    frames: u32,
    columns: VecDeque<(u64, Vec<u8>)>,
    next_column: u64,
    ft: VecDeque<(u64, [f64; 5])>,
    next_ft: u64,
    sent_column: u64,
    sent_ft: u64,
}

impl Default for Signals {
    fn default() -> Self {
        Self {
            stft: StreamingStft::new(mpnet_stft()),
            pcm: Vec::new(),
            frames: 0,
            columns: VecDeque::new(),
            next_column: 0,
            ft: VecDeque::new(),
            next_ft: 0,
            sent_column: 0,
            sent_ft: 0,
        }
    }
}

impl Signals {
    /// An audio hop (16 kHz s16le); others are ignored.
    pub fn push_audio(&mut self, frame: &AudioFrame) {
        if frame.sample_rate_hz != SAMPLE_RATE_HZ
            || decode_s16le_into(&frame.pcm_s16le, &mut self.pcm).is_err()
        {
            return;
        }
        let (frames, columns, next) = (&mut self.frames, &mut self.columns, &mut self.next_column);
        let pcm = std::mem::take(&mut self.pcm);
        self.stft.push(&pcm, |mags| {
            *frames += 1;
            if *frames % COLUMN_EVERY != 0 {
                return;
            }
            let mut db = mags[..BINS.min(mags.len())].to_vec();
            to_db(&mut db);
            let col = db
                .iter()
                .map(|d| ((d - DB_MIN) / (DB_MAX - DB_MIN) * 255.0).clamp(0.0, 255.0) as u8)
                .collect();
            columns.push_back((*next, col));
            *next += 1;
            if columns.len() > KEEP_COLUMNS {
                columns.pop_front();
            }
        });
        self.pcm = pcm;
    }

    /// An F/T batch becomes one point: its mean.
    pub fn push_ft(&mut self, batch: &WrenchBatch) {
        let n = batch.samples.len();
        if n == 0 {
            return;
        }
        let mut m = [0.0f64; 3];
        for w in &batch.samples {
            m[0] += f64::from(w.force_x_n);
            m[1] += f64::from(w.force_y_n);
            m[2] += f64::from(w.force_z_n);
        }
        m.iter_mut().for_each(|v| *v /= n as f64);
        if !m.iter().all(|v| v.is_finite()) {
            return;
        }
        let norm = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
        let t = batch.first_sample_time_ns as f64 / 1e9;
        self.ft
            .push_back((self.next_ft, [t, m[0], m[1], m[2], norm]));
        self.next_ft += 1;
        if self.ft.len() > KEEP_FT {
            self.ft.pop_front();
        }
    }

    /// Everything new since the last call (at most what is kept).
    pub fn take_delta(&mut self) -> Delta {
        let columns = self
            .columns
            .iter()
            .filter(|(k, _)| *k >= self.sent_column)
            .map(|(_, c)| c.clone())
            .collect();
        let ft = self
            .ft
            .iter()
            .filter(|(k, _)| *k >= self.sent_ft)
            .map(|(_, p)| *p)
            .collect();
        self.sent_column = self.next_column;
        self.sent_ft = self.next_ft;
        Delta { columns, ft }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pour_proto::pcm::encode_s16le;
    use pour_proto::v1::Wrench;

    #[test]
    fn a_tone_lights_its_bin_and_deltas_do_not_repeat() {
        let mut s = Signals::default();
        // 1 kHz = bin 32.
        for k in 0..40u64 {
            let hop: Vec<f32> = (0..256)
                .map(|i| {
                    (2.0 * std::f32::consts::PI * 1000.0 * (k * 256 + i) as f32 / 16_000.0).sin()
                        * 0.5
                })
                .collect();
            s.push_audio(&AudioFrame {
                pcm_s16le: encode_s16le(&hop),
                sample_rate_hz: SAMPLE_RATE_HZ,
                ..AudioFrame::default()
            });
        }
        let d = s.take_delta();
        assert!(d.columns.len() >= 18, "{}", d.columns.len());
        let col = d.columns.last().unwrap();
        assert_eq!(col.len(), BINS);
        assert!((0..BINS).all(|b| col[32] >= col[b]), "{col:?}");
        assert!(col[32] > col[16] + 60 && col[32] < 255, "{col:?}");
        assert!(
            s.take_delta().columns.is_empty(),
            "nothing new, nothing sent"
        );
        s.push_ft(&WrenchBatch {
            samples: vec![
                Wrench {
                    force_z_n: -3.0,
                    ..Wrench::default()
                };
                8
            ],
            first_sample_time_ns: 2_000_000_000,
            ..WrenchBatch::default()
        });
        let d = s.take_delta();
        assert_eq!(d.ft, vec![[2.0, 0.0, 0.0, -3.0, 3.0]]);
    }
}
